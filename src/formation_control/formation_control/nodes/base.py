"""Base class of the formation nodes: schedule/phase, start, status, drops,
foreign publishers (:class:`~.guard.PublisherGuard`).

A node's life (``contract/fleet.py``): it reports ``waiting`` on
``/formation/status``; once the supervisor's schedule is in it compares the
schedule's scenario digest with its own scenario's (a mismatch: ``refused``,
one line naming the differing keys, exit 2), waits until its own publishers
and subscriptions are matched (:meth:`FormationNode.barrier`,
:meth:`FormationNode.barrier_sub`), reports ``ready``, and starts when the
supervisor's schedule comes again with its ``start_time`` set.  A node whose
first schedule is one already started joins a running run: in real time from
the robot's checkpoint (:meth:`FormationNode.rejoin`), in lockstep never
(refused).

One cohesive thing, that life every formation node shares, hence one module;
the parameters it declares are :mod:`.params`.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from formation_control.contract.discovery import replaced_shm_ports
from formation_control.contract.fleet import (
    CLOCK_OFFSET_WARN,
    HEARTBEAT_PERIOD,
    REJOIN_DETAIL,
    Checkpoint,
    Rejoin,
    Status,
    this_process,
)
from formation_control.contract.schedule import Schedule
from formation_control.contract.topics import (
    QOS_LATCHED,
    QOS_REJOIN,
    QOS_STATUS,
    TOPIC_PHASE,
    TOPIC_REJOIN,
    TOPIC_SCHEDULE,
    TOPIC_STATUS,
)
from formation_control.core.scenario import (
    Scenario,
    ScenarioError,
    parse_scenario_text,
    scenario_differences,
    scenario_digest,
)

from .common import (
    check_edge_sensing,
    check_mode,
    load_checked_scenario,
    qos_profile,
    resolve_rate,
)
from .guard import PublisherGuard
from .params import declare

#: this process's instance in the fleet's status reports (a restart is a new one)
INSTANCE = uuid.uuid4().hex[:12]
WAIT_LOG_PERIOD = 3.0  # s between "waiting for ..." lines before the start
#: s a matched schedule publisher may have delivered nothing before the node
#: subscribes again (the supervisor publishes the schedule as it starts); doubled
#: after each try, up to ``SCHEDULE_RESUBSCRIBE_MAX``: on a loaded start-up every new
#: reader is discovery traffic to every participant
SCHEDULE_RESUBSCRIBE_AFTER = 2.0
SCHEDULE_RESUBSCRIBE_MAX = 16.0
KEEP_ALIVE_PERIOD = HEARTBEAT_PERIOD  # s: a long callback sends the heartbeat this often
#: the start's first arrival in this process (monotonic, system time) by the run's
#: ``start_time``: every node of a process times its steps from it.  A node's own
#: start callback can run well after its process-mates' (one executor thread), and a
#: plant and a controller on different step 0s see each other's data that much older.
_STARTS: dict[float, tuple[float, float]] = {}


def _where() -> tuple[str, int, int]:
    """This process's :func:`~formation_control.contract.fleet.this_process` (read once
    per pid: a forked child reads its own)."""
    pid = os.getpid()
    if _WHERE.get("pid") != pid:
        _WHERE.update(pid=pid, where=this_process())
    return _WHERE["where"]


_WHERE: dict = {}


def fleet_mismatch(sc: Scenario, sch: Schedule) -> str | None:
    """Why ``sc`` is not the scenario of the schedule ``sch``, or ``None`` if it is."""
    if not sch.scenario_digest or sch.scenario_digest == scenario_digest(sc):
        return None
    try:
        keys = scenario_differences(sc, parse_scenario_text(sch.scenario_yaml, "<schedule>"))
    except ScenarioError:
        keys = []
    shown = ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else "")
    return f"its scenario differs from the fleet's (the supervisor's) in {shown or 'its digest'}"


class FormationNode(Node):
    """Scenario + mode + rate parameters, schedule/phase/start, status reports."""

    #: a node of the fleet (``contract.fleet.fleet_nodes``): it reports its status and
    #: may join a running run only as a rejoin; a viewer (``False``) joins at any time
    FLEET = True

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
        self.edge_sensing = check_edge_sensing(str(self.params["edge_sensing"]), self.intra_process)
        self.schedule: Schedule | None = None
        self.phase = ""
        self.dropped = 0
        self.ready = False  # schedule received and own matching done
        self.running = False  # started (on the supervisor's start)
        self.finished = False
        self.failure: tuple[int, str] | None = None  # (exit code, one line) for main()
        self.on_finished = None  # callable set by main()/tests
        self.process = self.get_namespace().strip("/") or name
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._barrier_pubs: list[tuple] = []
        self._barrier_subs: list[tuple] = []
        self._barrier_timer = None
        self._warned: dict[str, float] = {}
        self._started = False  # the schedule with its start_time has arrived
        self._start_mono = 0.0  # monotonic time of this node's step 0 [s]
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._rejoining = False
        self.fleet_state = "waiting"
        self.wait_detail = "the supervisor's schedule"
        self.guard = PublisherGuard(self, self.sc)  # foreign publishers of what it reads
        # the subscriptions rclpy made before the guard existed (with use_sim_time, the
        # time source's /clock, from Node.__init__): the guard's steady check covers them
        self.guard.watch(self.__dict__.get("_early_topics", []))
        latched = qos_profile(QOS_LATCHED)
        self.pub_status = self.create_publisher(String, TOPIC_STATUS, qos_profile(QOS_STATUS))
        self._schedule_sub = self.create_subscription(
            String, TOPIC_SCHEDULE, self._on_schedule, latched
        )
        self._schedule_matched_at: float | None = None  # monotonic, while nothing came
        self.schedule_resubscribed = 0
        self._schedule_timer = self.create_timer(
            0.25, self._check_schedule_delivery, clock=self._steady
        )
        self.create_subscription(String, TOPIC_PHASE, self._on_phase, latched)
        self.create_timer(HEARTBEAT_PERIOD, self.report_status, clock=self._steady)
        self.checkpoint: Checkpoint | None = None  # joining late: the state to go on from
        self._rejoin: tuple[Rejoin, float] | None = None
        self._rejoin_sub = None  # made only when joining a running real-time run
        self._rejoin_timer = None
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

    # ------------------------------------------------------------------ status
    def report_status(self) -> None:
        """Publish this node's :class:`~formation_control.contract.fleet.Status` (heartbeat)."""
        if not self.FLEET:
            return
        detail = self.wait_detail if self.fleet_state == "waiting" else ""
        if self.failure is not None:
            detail = self.failure[1]
        name = self.get_fully_qualified_name()
        st = Status(name, self.process, self.fleet_state, self.k, detail, INSTANCE, *_where())
        self.pub_status.publish(String(data=st.to_json()))
        self._status_at = time.monotonic()

    _status_at = 0.0  # monotonic time of the last status sent

    def keep_alive(self) -> None:
        """The heartbeat now if one is due: for long work in a callback, where the
        heartbeat's timer may not get its turn (on a loaded machine rclpy's
        EventsExecutor ran it seconds late behind a stream of short callbacks)."""
        if time.monotonic() - self._status_at >= KEEP_ALIVE_PERIOD:
            self.report_status()

    k = -1  # the node's step (subclasses keep their own)

    def refuse(self, why: str) -> None:
        """Stop this node: ``refused`` to the supervisor, ``why`` as main()'s one line."""
        if self.failure is not None:
            return
        self.failure = (2, f"{self.get_fully_qualified_name()}: {why}")
        self.fleet_state = "refused"
        self.report_status()
        self.pub_status.wait_for_all_acked(Duration(seconds=1.0))  # the supervisor has it
        self.finish()

    # ------------------------------------------------------------------ waiting
    def topic_source(self, topic: str) -> str:
        """Who publishes ``topic`` (for the waiting log); overridden where known."""
        return ""

    def waiting_for(self) -> list[str]:
        """What the start barrier still lacks: the schedule, publishers, subscribers."""
        out = []
        if self.schedule is None:
            matched = self._schedule_sub.get_publisher_count()
            out.append(
                f"the supervisor's schedule on {TOPIC_SCHEDULE} ("
                + (f"{matched} publisher matched, nothing received" if matched else "no publisher")
                + f"; {self.count_publishers(TOPIC_SCHEDULE)} in the graph)"
            )
        for sub in self.subscriptions:
            topic = sub.topic_name
            if topic in (TOPIC_SCHEDULE, TOPIC_PHASE, TOPIC_REJOIN):
                continue
            if self.count_publishers(topic) > 0:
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
        replaced = replaced_shm_ports()
        if replaced and replaced != self._replaced_ports:
            self._replaced_ports = replaced
            self.get_logger().warning(
                "this process's Fast DDS shared-memory port(s) "
                f"{', '.join(map(str, replaced))} were made anew by another participant "
                "(a start-up race): what is sent to this process over shared memory does "
                "not reach it; restart it"
            )

    _replaced_ports: list[int] = []  # the last replaced_shm_ports() warned of

    # ------------------------------------------------------------ schedule/phase
    def _check_schedule_delivery(self) -> None:
        """Subscribe to the schedule again when its matched publisher delivered nothing.

        The supervisor publishes the schedule latched (transient local) as it
        starts, so a reader that matches it gets it from the writer's history at
        once.  Fast DDS has left a late joiner matched with nothing received for
        the rest of a run (a restarted robot in CI).  A new reader is a new match,
        to which the writer sends its history again.  A process whose own
        shared-memory port was made anew receives nothing from anyone, and this
        does not help it (:meth:`_log_waiting` warns of that).
        """
        if self.schedule is not None or self.failure is not None:
            self._schedule_timer.cancel()
            return
        now = time.monotonic()
        if self._schedule_sub.get_publisher_count() < 1:
            self._schedule_matched_at = None
            return
        if self._schedule_matched_at is None:
            self._schedule_matched_at = now
            return
        wait = min(SCHEDULE_RESUBSCRIBE_AFTER * 2**self.schedule_resubscribed,
                   SCHEDULE_RESUBSCRIBE_MAX)  # fmt: skip
        if now - self._schedule_matched_at < wait:
            return
        self.get_logger().warning(
            f"nothing on {TOPIC_SCHEDULE} {wait:g} s after matching its publisher: "
            "subscribing again"
        )
        self.destroy_subscription(self._schedule_sub)
        self._schedule_sub = self.create_subscription(
            String, TOPIC_SCHEDULE, self._on_schedule, qos_profile(QOS_LATCHED)
        )
        self._schedule_matched_at = None
        self.schedule_resubscribed += 1

    def _on_schedule(self, msg: String) -> None:
        if self._started or self.failure is not None:
            return
        sch = Schedule.from_json(msg.data)
        if sch is None:
            self.drop("schedule", "unparsable JSON")
            return
        if self.schedule is None:
            self._take_schedule(sch)
        if sch.start_time and self.schedule is not None:
            self._on_start(sch.start_time)

    def _take_schedule(self, sch: Schedule) -> None:
        why = fleet_mismatch(self.sc, sch)
        if why is not None:
            self.refuse(why)
            return
        if self.FLEET and sch.edge_sensing != self.edge_sensing:  # a viewer reads no edge
            self.refuse(
                f"its edge_sensing {self.edge_sensing!r} is not the fleet's (the "
                f"supervisor's) {sch.edge_sensing!r}"
            )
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
        self.wait_detail = "its own publishers and subscriptions to match"
        self._barrier_timer = self.create_timer(0.005, self._check_barrier, clock=self._steady)

    def _on_phase(self, msg: String) -> None:
        self.phase = msg.data
        if msg.data == "aborted" and self.failure is None:
            self.failure = (1, "")  # the supervisor's line says why
            self.get_logger().info("the supervisor aborted the run")
        if msg.data in ("finished", "aborted"):
            self.finish()

    def _on_start(self, start_time: float) -> None:
        """The schedule came with its ``start_time``: the run's step 0 is now."""
        mono, wall = _STARTS.setdefault(start_time, (time.monotonic(), time.time()))
        self._started, self._start_mono = True, mono
        # a start given before this node was ready was given without it: it joins late
        self._rejoining = self.FLEET and not self.ready
        offset = wall - start_time
        if not self._rejoining:
            log = self.get_logger().warning if abs(offset) > CLOCK_OFFSET_WARN else None
            (log or self.get_logger().info)(
                f"start: this host's clock minus the supervisor's (+ the start's delivery) "
                f"is {offset * 1e3:+.1f} ms; steps are timed from the start's arrival"
            )
        self._try_begin()

    def _try_begin(self) -> None:
        if self.running or not self._started or self.failure is not None:
            return
        if self.schedule is None or not self.ready:
            return
        if self._rejoining:
            if self.mode == "lockstep":
                self.refuse(
                    "the lockstep run started without this node; a lockstep run cannot be "
                    "rejoined (restart the whole run)"
                )
                return
            if not self.rejoin():
                self._await_rejoin()
                return
        self.running = True
        self.fleet_state = "running"
        self.report_status()
        self.start()

    def rejoined_at(self, run_time: float) -> None:
        """Real time, joining late: the run is at ``run_time`` [s] on the supervisor's clock now."""
        self._start_mono = time.monotonic() - run_time

    def finish(self) -> None:
        if not self.finished:
            self.finished = True
            if self.on_finished is not None:
                self.on_finished()

    # ------------------------------------------------------------------ barrier
    def barrier(self, pub, count: int) -> None:
        """Require ``pub`` to be matched with ``count`` subscriptions before starting."""
        self._barrier_pubs.append((pub, count))

    def barrier_sub(self, sub, count: int = 1) -> None:
        """Require ``sub`` to be matched with ``count`` publishers before starting."""
        self._barrier_subs.append((sub, count))

    def unmatched(self) -> list[str]:
        """This node's own publishers and subscriptions not yet matched as required."""
        out = [
            f"{p.topic_name} ({p.get_subscription_count()}/{n} subscribers)"
            for p, n in self._barrier_pubs
            if p.get_subscription_count() < n
        ]
        return out + [
            f"{s.topic_name} (no publisher)"
            for s, n in self._barrier_subs
            if s.get_publisher_count() < n
        ]

    def _check_barrier(self) -> None:
        missing = self.unmatched()
        if missing:
            self.wait_detail = "matching " + ", ".join(missing[:3])
            return
        self._barrier_timer.cancel()
        self.destroy_timer(self._barrier_timer)
        self._barrier_timer = None
        self.ready = True
        if self.fleet_state == "waiting":
            self.fleet_state = "ready"
        self.report_status()
        self._try_begin()

    # ------------------------------------------------------------------ rejoin
    def _await_rejoin(self) -> None:
        """Subscribe to the supervisor's hand-overs; once matched (so that the hand-over
        arrives at once, and its run time is current) ask for it in the status."""
        self.fleet_state = "waiting"
        if self._rejoin_sub is None:
            self._rejoin_sub = self.create_subscription(
                String, TOPIC_REJOIN, self._on_rejoin, qos_profile(QOS_REJOIN), raw=True
            )
        if self._rejoin_sub.get_publisher_count() < 1:
            self.wait_detail = f"matching {TOPIC_REJOIN}"
            if self._rejoin_timer is None:
                self._rejoin_timer = self.create_timer(0.01, self._await_rejoin, clock=self._steady)
            return
        if self._rejoin_timer is not None:
            self._rejoin_timer.cancel()
            self.destroy_timer(self._rejoin_timer)
            self._rejoin_timer = None
        if self.wait_detail != REJOIN_DETAIL:
            self.wait_detail = REJOIN_DETAIL
            self.report_status()  # the supervisor hands it over on this

    def _on_rejoin(self, raw: bytes) -> None:
        if self._rejoin is not None or self.running:
            return
        msg = Rejoin.from_json(deserialize_message(raw, String).data)
        if msg is None or msg.robot != self.process or msg.instance != INSTANCE:
            return
        self._rejoin = (msg, time.monotonic())
        self._try_begin()

    def rejoin(self) -> bool:
        """Real time, joining late: the supervisor's clock (and a robot's last checkpoint);
        ``False`` until the supervisor's hand-over has arrived."""
        if self._rejoin is None:
            return False
        msg, arrived = self._rejoin
        self.rejoined_at(msg.run_time + (time.monotonic() - arrived))
        self.checkpoint = Checkpoint.from_json(msg.checkpoint) if msg.checkpoint else None
        self.get_logger().info(
            f"rejoining at t = {self.now_seconds():.2f} s {self.rejoined_from()}"
        )
        return True

    def rejoined_from(self) -> str:
        """Where a rejoining node takes its state from (for the log line)."""
        return (
            f"from the checkpoint of step {self.checkpoint.k}"
            if self.checkpoint
            else "from the start"
        )

    # -------------------------------------------------------------------- time
    @property
    def step_rate(self) -> float:
        """Rate of the step stamps: the schedule's, or the parameter's before it arrives."""
        return self.rate_param if self.schedule is None else self.schedule.rate

    def now_seconds(self) -> float:
        """Run time [s]: sim time with ``use_sim_time``, else this host's monotonic clock
        since the supervisor's start arrived (or, joining late, since the supervisor's
        step 0 as its clock tells), so the hosts' wall clocks need not agree."""
        if self._sim_time:
            return self.get_clock().now().nanoseconds * 1e-9
        return time.monotonic() - self._start_mono

    # --------------------------------------------------------------- overrides
    def on_schedule(self, sch: Schedule) -> None:  # set up step data
        pass

    def start(self) -> None:  # the run starts (or is joined)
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


__all__ = ["FormationNode", "fleet_mismatch"]
