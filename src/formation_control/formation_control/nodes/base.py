"""Base class of the formation nodes: parameters, schedule/phase, start barrier, drops."""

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

PARAMS = {
    "scenario": ("", "path to the scenario YAML"),
    "mode": ("lockstep", "lockstep (bit-exact with simulate_sampled) or realtime (timers, ZOH)"),
    "rate": (0.0, "control/plant rate in Hz; 0 = the scenario's controller.rate"),
    "expect_recorder": (False, "wait for formation_recorder's subscriptions at the start barrier"),
    "intra_process": (
        True,
        "deliver a robot's own odom, owned edges and control between its plant and controller "
        "in-process (the same serialized messages, still published for everyone else)",
    ),
}


def declare(node: Node, extra: dict | None = None) -> dict:
    """Declare the common (and ``extra``) parameters with descriptions; return their values."""
    values = {}
    for name, (default, desc) in {**PARAMS, **(extra or {})}.items():
        if not node.has_parameter(name):
            node.declare_parameter(name, default, ParameterDescriptor(description=desc))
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
        latched = qos_profile(QOS_LATCHED)
        self.create_subscription(String, TOPIC_SCHEDULE, self._on_schedule, latched)
        self.create_subscription(String, TOPIC_PHASE, self._on_phase, latched)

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
        self.get_logger().info(f"shutdown: dropped={self.dropped}")


__all__ = ["FormationNode", "declare", "ConfigError"]
