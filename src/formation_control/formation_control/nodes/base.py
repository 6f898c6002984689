"""Base class of the formation nodes: parameters, schedule/phase, start barrier, drops,
foreign publishers (:class:`~.guard.PublisherGuard`)."""

from __future__ import annotations

import time
from collections.abc import Callable

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from formation_control.contract.schedule import Schedule
from formation_control.contract.topics import QOS_LATCHED, TOPIC_PHASE, TOPIC_SCHEDULE
from formation_control.core.scenario import Scenario

from .common import ConfigError, check_mode, load_checked_scenario, qos_profile, resolve_rate
from .guard import PublisherGuard

WAIT_LOG_PERIOD = 3.0  # s between "waiting for ..." lines before the start

PARAMS = {
    "scenario": ("", "path to the scenario YAML"),
    "mode": ("lockstep", "lockstep (bit-exact with simulate_sampled) or realtime (timers, ZOH)"),
    "rate": (0.0, "control/plant rate in Hz; 0 = the scenario's controller.rate"),
    "expect_recorder": (False, "wait for formation_recorder's subscriptions at the start barrier"),
    "expect_visualizer": (
        False,
        "count formation_visualizer's odom subscriptions at the start barrier (it reads every "
        "robot's odom; without this a neighbour's plant could be taken for matched)",
    ),
    "intra_process": (
        True,
        "deliver a robot's own odom, owned edges and control between its plant and controller "
        "in-process (the same serialized messages, still published for everyone else)",
    ),
}


_TYPE_NAMES = {bool: "a bool", int: "an integer", float: "a double", str: "a string"}


def _type_error(name: str, default: object, rclpy_text: str) -> str:
    given = rclpy_text.split(" to '", 1)[-1].split("' of type", 1)[0]
    want = _TYPE_NAMES.get(type(default), f"a {type(default).__name__}")
    hint = ""
    if isinstance(default, float):
        try:
            hint = f" (write {float(given)!r})"
        except ValueError:
            pass
    return f"parameter {name!r} must be {want}{hint}, not {given!r}"


def declare(node: Node, extra: dict | None = None, common: bool = True) -> dict:
    """Declare the common (and ``extra``) parameters, read-only, with descriptions.

    Read-only: every value is used once, at construction, so a change at run time
    would be silently ignored; ``ros2 param set`` is refused instead.  A value of
    the wrong type (``-p rate:=1000`` for a double) is a :class:`ConfigError`.
    Returns the values.
    """
    from rclpy.exceptions import InvalidParameterTypeException

    values = {}
    for name, (default, desc) in {**(PARAMS if common else {}), **(extra or {})}.items():
        if not node.has_parameter(name):
            try:
                node.declare_parameter(
                    name, default, ParameterDescriptor(description=desc, read_only=True)
                )
            except InvalidParameterTypeException as exc:
                raise ConfigError(_type_error(name, default, str(exc))) from None
        values[name] = node.get_parameter(name).value
    return values


class FormationNode(Node):
    """Scenario + mode + rate parameters, schedule/phase subscriptions, start barrier."""

    def __init__(
        self,
        name: str,
        namespace: str = "",
        scenario: Scenario | None = None,
        extra_params: dict | None = None,
        **kwargs,
    ):
        super().__init__(name, namespace=namespace, **kwargs)
        self.params = declare(self, extra_params)
        self.sc = (
            scenario if scenario is not None else load_checked_scenario(self.params["scenario"])
        )
        self.mode = check_mode(self.params["mode"])
        self.rate_param = resolve_rate(self.params["rate"], self.sc)
        self.expect_recorder = bool(self.params["expect_recorder"])
        self.expect_visualizer = bool(self.params["expect_visualizer"])
        self.intra_process = bool(self.params["intra_process"])
        self.schedule: Schedule | None = None
        self.phase = ""
        self.dropped = 0
        self.ready = False  # schedule received and start barrier passed
        self.finished = False
        self.on_finished = None  # callable set by main()/tests
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._barrier_pubs: list[tuple] = []
        self._barrier_timer = None
        self._warned: dict[str, float] = {}
        self.guard = PublisherGuard(self, self.sc)  # foreign publishers of what it reads
        # the subscriptions rclpy made before the guard existed (with use_sim_time, the
        # time source's /clock, from Node.__init__): the guard's steady check covers them
        self.guard.watch(self.__dict__.get("_early_topics", []))
        latched = qos_profile(QOS_LATCHED)
        self.create_subscription(String, TOPIC_SCHEDULE, self._on_schedule, latched)
        self.create_subscription(String, TOPIC_PHASE, self._on_phase, latched)
        self._wait_timer = self.create_timer(WAIT_LOG_PERIOD, self._log_waiting, clock=self._steady)

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """rclpy's, with the guard's ``matched`` check on a contract topic (nodes/guard.py)."""
        guard = self.__dict__.get("guard")
        if guard is None:  # rclpy's own, from Node.__init__ (see __init__)
            self.__dict__.setdefault("_early_topics", []).append(topic)
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        events = guard.subscription_events(topic)
        if events is not None and kwargs.get("event_callbacks") is None:
            kwargs["event_callbacks"] = events
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)

    # ------------------------------------------------------------------ waiting
    def topic_source(self, topic: str) -> str:
        """Who publishes ``topic`` (for the waiting log); overridden where known."""
        return ""

    def waiting_for(self) -> list[str]:
        """What the start barrier still lacks: the schedule, publishers, subscribers."""
        out = []
        if self.schedule is None:
            out.append(f"the supervisor's schedule on {TOPIC_SCHEDULE}")
        for sub in self.subscriptions:
            topic = sub.topic_name
            if topic in (TOPIC_SCHEDULE, TOPIC_PHASE) or self.count_publishers(topic) > 0:
                continue
            src = self.topic_source(topic)
            out.append(f"a publisher on {topic}" + (f" ({src})" if src else ""))
        for pub, n in self._barrier_pubs:
            have = pub.get_subscription_count()
            if have < n:
                out.append(f"subscribers of {pub.topic_name} ({have}/{n})")
        return out

    def _log_waiting(self) -> None:
        if self.ready:
            self._wait_timer.cancel()
            return
        missing = self.waiting_for()
        if missing:
            self.get_logger().info("waiting for " + "; ".join(missing))

    # ------------------------------------------------------------ schedule/phase
    def _on_schedule(self, msg: String) -> None:
        if self.schedule is not None:
            return
        sch = Schedule.from_json(msg.data)
        if sch is None:
            self.drop("schedule", "unparsable JSON")
            return
        if sch.mode != self.mode:
            self.get_logger().warning(
                f"schedule mode {sch.mode!r} overrides parameter mode {self.mode!r}"
            )
            self.mode = sch.mode
        if abs(sch.rate - self.rate_param) > 1e-9 * sch.rate:
            self.get_logger().warning(
                f"schedule rate {sch.rate:g} Hz overrides parameter rate {self.rate_param:g} Hz"
            )
        self.schedule = sch
        self.h = 1.0 / sch.rate
        self.on_schedule(sch)
        self._barrier_timer = self.create_timer(0.005, self._check_barrier, clock=self._steady)

    def _on_phase(self, msg: String) -> None:
        self.phase = msg.data
        if msg.data == "finished":
            self.finish()

    def finish(self) -> None:
        if not self.finished:
            self.finished = True
            if self.on_finished is not None:
                self.on_finished()

    # ------------------------------------------------------------------ barrier
    def barrier(self, pub, count: int) -> None:
        """Require ``pub`` to be matched with ``count`` subscriptions before starting."""
        self._barrier_pubs.append((pub, count))

    def _check_barrier(self) -> None:
        if all(p.get_subscription_count() >= n for p, n in self._barrier_pubs):
            self._barrier_timer.cancel()
            self.destroy_timer(self._barrier_timer)
            self._barrier_timer = None
            self.ready = True
            self.start()

    # -------------------------------------------------------------------- time
    @property
    def step_rate(self) -> float:
        """Rate of the step stamps: the schedule's, or the parameter's before it arrives."""
        return self.rate_param if self.schedule is None else self.schedule.rate

    def now_seconds(self) -> float:
        """Run time on this node's ROS clock [s]: sim time, or the system time since
        the schedule's ``start_time`` (real time without ``use_sim_time``)."""
        t = self.get_clock().now().nanoseconds * 1e-9
        if not self.get_parameter("use_sim_time").value and self.schedule is not None:
            t -= getattr(self.schedule, "start_time", 0.0) or 0.0
        return t

    # --------------------------------------------------------------- overrides
    def on_schedule(self, sch: Schedule) -> None:  # set up step data
        pass

    def start(self) -> None:  # barrier passed
        pass

    # ------------------------------------------------------------------- drops
    def warn_throttled(self, key: str, message: Callable[[], str], period: float = 2.0) -> None:
        """A warning at most every ``period`` s per ``key``; ``message`` is built only then.

        rclpy's ``throttle_duration_sec`` inspects the caller's frame on every call,
        even a suppressed one, which is too slow for a per-step path.
        """
        now = time.monotonic()
        if now - self._warned.get(key, -1e18) >= period:
            self._warned[key] = now
            self.get_logger().warning(message())

    def drop(self, topic: str, why: str = "non-finite value") -> None:
        self.dropped += 1
        self.warn_throttled(
            "drop", lambda: f"dropped a message on {topic}: {why} ({self.dropped} dropped so far)"
        )

    def report(self) -> None:
        """Counters printed at shutdown."""
        self.get_logger().info(f"shutdown: dropped={self.dropped} foreign={self.guard.foreign}")


__all__ = ["FormationNode", "declare", "ConfigError"]
