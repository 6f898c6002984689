"""``formation_supervisor``: schedule, start, clock, phases, watchdog and end of a run.

1. Publishes ``/formation/schedule`` (JSON, transient-local) at once: mode,
   rate, steps, the scenario's text and its digest (every node compares it
   with its own scenario and refuses to run on another; a node started
   without a scenario file runs from this text).
2. Waits until every node of the fleet (``contract.fleet.fleet_nodes``: the
   exosystem, each robot's plant and controller) has reported ``ready`` on
   ``/formation/status`` — each node reports it once its own publishers and
   subscriptions are matched — and its own ``/robot_i/estimates``
   subscriptions have their publishers; then publishes the one start event,
   the schedule again with its ``start_time`` (this host's system time, against
   which each node reports its clock offset), and ``/formation/phase`` =
   ``nominal``.  A node that
   refuses (its scenario differs) ends the run: phase ``aborted``, one error
   line naming the node and the differing keys, exit 2.
3. ``/clock``: lockstep — sim time = the progress of the slowest robot, seen
   through ``/robot_i/estimates`` (published at the log rate and at the final
   step), published whenever it advances.  Realtime — the time elapsed since
   the start on this host's monotonic clock, published at the log rate.
4. Announces ``mismatch`` and ``adaptation`` when the sim time reaches those
   times, ``finished`` when every robot reported the final step (realtime: or,
   past the duration, once no robot's step advanced for 1 s), lingers ``linger``
   s so the latched phase reaches everyone, and exits.
5. Watchdog: a node of which no process-mate (a node of the same process
   instance, itself included) has reported for ``watchdog_timeout`` s is named
   (its process, its last step), the longest silent first, and only while
   other processes are heard: while nobody is, the statuses queued meanwhile
   come first (``contract.fleet.process_last_seen``, ``overdue``).  Where this
   machine runs the process (the status says where: ``process_alive``), one
   that has exited is named first, after 0.5 s of silence, and one that still
   runs, only held up (a neighbour of a killed process can be), 0.4 s later
   than the others.
   Lockstep: the run cannot go on —
   phase ``aborted`` (the recorder closes the bag, the nodes exit), one error
   line, exit 1.  Real time: a warning, the others go on; a restarted robot
   process gets the robot's last checkpoint (``/robot_i/checkpoint``, held
   here and handed over on ``/formation/rejoin``) and rejoins; a process still
   silent at the end makes the exit code 1.

Parameters: ``scenario``, ``mode``, ``rate`` (0 = scenario's),
``expect_recorder``, ``duration`` (0 = scenario's), ``linger`` (s),
``watchdog_timeout`` (s).
"""

from __future__ import annotations

import sys
import time

from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String

from formation_control.contract.fleet import (
    EXOSYSTEM_PROCESS,
    HEARD,
    REJOIN_DETAIL,
    WATCHDOG_PERIOD,
    WATCHDOG_TIMEOUT,
    Rejoin,
    Status,
    fleet_nodes,
    overdue,
    process_alive,
    process_last_seen,
)
from formation_control.contract.processes import GROUP_SEPARATOR
from formation_control.contract.schedule import Schedule
from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    NODE_SUPERVISOR,
    QOS_CLOCK,
    QOS_DATA,
    QOS_LATCHED,
    QOS_REJOIN,
    QOS_STATUS_READER,
    TOPIC_CLOCK,
    TOPIC_PHASE,
    TOPIC_REJOIN,
    TOPIC_SCHEDULE,
    TOPIC_STATUS,
    expected_subscribers,
    topic_checkpoint,
    topic_estimates,
)
from formation_control.core.scenario import Scenario

from . import conversions as cv
from .base import FormationNode
from .common import ConfigError, print_help, qos_profile, run_bound_param, wants_help
from .lifecycle import run_node
from .params import PARAMS

__all__ = ["SupervisorNode", "main"]

SUP_PARAMS = {
    "duration": (0.0, "simulated duration [s]; 0 = the scenario's schedule.duration"),
    "linger": (0.5, "wall seconds to stay up after announcing 'finished'"),
    "watchdog_timeout": (
        WATCHDOG_TIMEOUT,
        "seconds without a node's status after which the watchdog names it",
    ),
}


RT_END_GRACE = 1.0  # s: real time, how long after the duration the supervisor waits for a robot


class SupervisorNode(FormationNode):
    def __init__(self, scenario: Scenario | None = None, **kwargs):
        super().__init__(NODE_SUPERVISOR, scenario=scenario, extra_params=SUP_PARAMS, **kwargs)
        sc = self.sc
        dur = run_bound_param("duration", self.params["duration"])
        try:
            self.own_schedule = Schedule.from_scenario(
                sc, self.mode, self.rate_param, dur or sc.schedule.duration
            )
        except ValueError as exc:  # the rate is off the scenario's log grid
            raise ConfigError(str(exc)) from None
        self.own_schedule.edge_sensing = self.edge_sensing
        self.linger = float(self.params["linger"])
        self.watchdog_timeout = float(self.params["watchdog_timeout"])
        if not self.watchdog_timeout > 0:
            raise ConfigError(
                f"parameter 'watchdog_timeout' must be > 0, not {self.params['watchdog_timeout']}"
            )
        self.names = [r.name for r in sc.robots]
        self.fleet = fleet_nodes(sc)  # node -> process
        latched = qos_profile(QOS_LATCHED)
        self.pub_schedule = self.create_publisher(String, TOPIC_SCHEDULE, latched)
        self.pub_phase = self.create_publisher(String, TOPIC_PHASE, latched)
        self.pub_clock = self.create_publisher(ClockMsg, TOPIC_CLOCK, qos_profile(QOS_CLOCK))
        self.progress = {n: -1 for n in self.names}
        self.est_subs = [
            self.create_subscription(
                Float64MultiArray,
                topic_estimates(n),
                lambda m, n=n: self._on_estimates(n, m),
                qos_profile(QOS_DATA),
            )
            for n in self.names
        ]
        # the supervisor reports foreign publishers on every per-step topic of the run
        self.guard.watch(
            expected_subscribers(
                sc,
                self.expect_recorder,
                self.intra_process,
                self.expect_visualizer,
                self.edge_sensing,
            )
        )
        self.status: dict[str, tuple[Status, float]] = {}  # node -> (last status, arrival)
        self.silent: dict[str, float] = {}  # node -> when the watchdog named it
        self.lost: list[str] = []  # processes named by the watchdog, in order
        self.checkpoints: dict[str, str] = {}  # robot -> latest checkpoint JSON
        self.rejoins: set[str] = set()  # process instances whose rejoin was handed over
        self.create_subscription(
            String, TOPIC_STATUS, self._on_status, qos_profile(QOS_STATUS_READER), raw=True
        )
        self.pub_rejoin = None
        if self.own_schedule.mode == "realtime":
            self.pub_rejoin = self.create_publisher(String, TOPIC_REJOIN, qos_profile(QOS_REJOIN))
            for n in self.names:
                self.create_subscription(
                    String,
                    topic_checkpoint(n),
                    lambda raw, n=n: self.checkpoints.__setitem__(n, raw),
                    latched,
                    raw=True,
                )
        self.started = False
        self.announced: list[str] = []
        self.clock_step = -1
        self._wall0 = 0.0
        self._past_end: float | None = None  # realtime: when a tick first saw the duration passed
        self._advanced = 0.0  # realtime: when a robot's reported step last advanced (monotonic)
        self.schedule = self.own_schedule
        self.h = 1.0 / self.own_schedule.rate
        self.pub_schedule.publish(String(data=self.own_schedule.to_json()))
        self._graph_timer = self.create_timer(0.05, self._check_fleet, clock=self._steady)
        self.create_timer(WATCHDOG_PERIOD, self._watchdog, clock=self._steady)
        self._rt_timer = None

    def waiting_for(self) -> list[str]:
        miss = getattr(self, "_missing", None) or self.missing()
        if len(miss) > 10:
            miss = miss[:10] + [f"{len(miss) - 10} more"]
        return ["the fleet: " + ", ".join(miss)] if miss else []

    def _on_schedule(self, msg: String) -> None:  # our own schedule: nothing to do
        pass

    def _on_phase(self, msg: String) -> None:  # our own phases: nothing to do
        pass

    def report_status(self) -> None:  # nobody watches the supervisor
        pass

    # ------------------------------------------------------------------ fleet
    def _on_status(self, raw: bytes) -> None:
        st = Status.from_json(deserialize_message(raw, String).data)
        if st is None or st.node not in self.fleet:
            return
        self.status[st.node] = (st, time.monotonic())
        process = self.fleet[st.node]
        if st.node in self.silent:
            del self.silent[st.node]
            self.get_logger().warning(f"watchdog: {st.node} ({process}) reports again: {st.state}")
        if st.state == "refused":
            if not self.started or self.schedule.mode == "lockstep":
                self.abort(2, f"{st.detail or st.node + ' refused'}; the run cannot start")
            else:
                self.warn_throttled(st.node, lambda: f"{st.detail}")
        elif self.started and st.state == "waiting" and st.detail == REJOIN_DETAIL:
            self._hand_over(process, st.instance)
        elif not self.started and st.state == "ready":
            self._check_fleet()  # the last node's ready starts the run now, not a poll later

    def _hand_over(self, process: str, instance: str) -> None:
        """Give a restarted process the run time (real time) and, a robot's, its robot's
        last checkpoint, once all its nodes ask for it (each has matched the hand-over
        topic, so it arrives now).  The exosystem needs no checkpoint: its state at any
        step follows from the schedule."""
        if self.pub_rejoin is None or instance in self.rejoins:
            return
        if process not in self.progress and process != EXOSYSTEM_PROCESS:
            return
        asking = [self.status.get(n, (None,))[0] for n, p in self.fleet.items() if p == process]
        if not all(
            st is not None and st.detail == REJOIN_DETAIL and st.instance == instance
            for st in asking
        ):
            return
        self.rejoins.add(instance)
        raw = self.checkpoints.get(process)
        ckpt = deserialize_message(raw, String).data if raw is not None else ""
        run_time = time.monotonic() - self._wall0
        self.pub_rejoin.publish(String(data=Rejoin(process, run_time, ckpt, instance).to_json()))
        if process == EXOSYSTEM_PROCESS:
            how = "(its state follows from the schedule)"
        else:
            how = "from its last checkpoint" if ckpt else "(no checkpoint yet: initial state)"
        self.get_logger().info(f"{process} rejoins at t = {run_time:.2f} s {how}")

    def missing(self) -> list[str]:
        """Nodes of the fleet not ready yet, with what they wait for, and own subscriptions."""
        out = []
        for node in self.fleet:
            got = self.status.get(node)
            if got is None:
                out.append(f"{node} (no status yet)")
            elif got[0].state not in ("ready", "running"):
                out.append(f"{node} ({got[0].state}: {got[0].detail})")
        out += [
            f"{s.topic_name} (no publisher)" for s in self.est_subs if not s.get_publisher_count()
        ]
        return out

    def _check_fleet(self) -> None:
        if self.started or self.failure is not None:
            return
        miss = self.missing()
        if miss:
            self._missing = miss
            return
        self._graph_timer.cancel()
        self.started = True
        self.ready = True  # nothing more to wait for
        sch = self.own_schedule
        self._wall0 = time.monotonic()
        sch.start_time = time.time()  # the start: the schedule again, with its start time
        self.pub_schedule.publish(String(data=sch.to_json()))
        self._announce("nominal")
        self._publish_clock(0)
        self.get_logger().info(
            f"graph complete (every node ready); started: K={sch.n_steps} at {sch.rate:g} Hz "
            f"({sch.mode})"
        )
        if sch.mode == "realtime":
            # real time: /clock follows this host's clock at the log rate (for the recorder
            # and tools); the others time their steps from the start's arrival
            self._rt_timer = self.create_timer(
                1.0 / sch.log_rate, self._rt_tick, clock=self._steady
            )

    def _watchdog(self) -> None:
        if self.failure is not None or "finished" in self.announced:
            return
        now = time.monotonic()
        last_seen = process_last_seen(
            {node: (st.instance, t) for node, (st, t) in self.status.items()}
        )
        # a process instance is the unit that stops (several robots may share one)
        instance = {node: st.instance or self.fleet[node] for node, (st, _) in self.status.items()}
        # where the watcher sees a quiet process: has it exited, or is it held up?
        alive = {
            node: process_alive(st.host, st.pid, st.pid_start)
            for node, (st, _) in self.status.items()
            if now - last_seen[node] >= HEARD and node not in self.silent
        }
        for node in overdue(last_seen, now, self.watchdog_timeout, self.silent, instance, alive):
            st, t = self.status[node][0], last_seen[node]
            self.silent[node] = now
            process = self.fleet[node]
            # the robots of its process instance (one, or several in one process)
            mates = [n for n in self.fleet if instance.get(n) == instance[node]]
            label = GROUP_SEPARATOR.join(dict.fromkeys(self.fleet[n] for n in mates))
            gone = "; its process has exited" if alive.get(node) is False else ""
            what = (
                f"{node} ({label}) has not reported for {now - t:.1f} s (last at step {st.k})"
                + gone
            )
            if self.started and self.schedule.mode == "lockstep":
                names = ", ".join([node] + [n for n in mates if n != node])
                self.abort(
                    1,
                    f"watchdog: {label} stopped ({names} silent for {now - t:.1f} s, last at "
                    f"step {st.k}{gone}); a lockstep run cannot go on without it",
                )
                return
            if process not in self.lost:
                self.lost.append(process)
            self.get_logger().warning(f"watchdog: {what}; the others go on")

    def abort(self, code: int, line: str) -> None:
        """End the run early: phase ``aborted`` (the recorder closes its bag), exit ``code``."""
        if self.failure is not None:
            return
        self.failure = (code, line)
        self.get_logger().error(line)
        self._announce("aborted")

    # ------------------------------------------------------------- clock/phase
    def _announce(self, phase: str) -> None:
        if phase in self.announced:
            return
        self.announced.append(phase)
        self.pub_phase.publish(String(data=phase))
        self.get_logger().info(f"phase {phase}")
        if phase in ("finished", "aborted"):
            if phase == "finished":
                still = [p for p in self.lost if self._silent_process(p)]
                if still:
                    self.failure = (1, f"watchdog: lost during the run: {', '.join(still)}")
            # aborted: stay longer, so that a node still starting up sees the latched phase
            linger = (
                self.linger if phase == "finished" else max(self.linger, 2 * self.watchdog_timeout)
            )
            self.create_timer(max(linger, 1e-3), self.finish, clock=self._steady)

    def _silent_process(self, process: str) -> bool:
        return any(self.fleet[n] == process for n in self.silent)

    def _publish_clock(self, k: int) -> None:
        if k <= self.clock_step:
            return
        self.clock_step = k
        self.pub_clock.publish(ClockMsg(clock=cv.step_to_time(k, self.schedule.rate)))
        self._phases(k)

    def _phases(self, k: int) -> None:
        sch = self.schedule
        if k >= sch.k_mismatch:
            self._announce("mismatch")
        if k >= sch.k_adaptation:
            self._announce("adaptation")

    def _on_estimates(self, name: str, msg: Float64MultiArray) -> None:
        got = cv.estimates_from_msg(msg)
        if got is None:
            self.drop(topic_estimates(name), "non-finite or unlabelled estimates")
            return
        if not self.started or self.failure is not None:
            return
        if got[0] > self.progress[name]:
            self.progress[name] = got[0]
            self._advanced = time.monotonic()
        slowest = min(self.progress.values())
        if self.schedule.mode == "lockstep" and slowest >= 0:
            self._publish_clock(slowest)
        if slowest >= self.schedule.n_steps:
            self._announce("finished")

    def _rt_tick(self) -> None:
        sch = self.schedule
        k = step_index(time.monotonic() - self._wall0, sch.rate)
        self._publish_clock(min(k, sch.n_steps + sch.log_every))
        # every node's step 0 is the start's arrival there, a little after ours: the
        # robots' final estimates end the run (_on_estimates); this is for a lost one,
        # a robot that no longer advances.  The grace counts from the later of the
        # first tick that saw the end passed and a robot's last advance: after the
        # machine stalled, every process wakes late together and the robots catch up
        # their steps instead of being cut off
        if k > sch.n_steps + sch.log_every:
            now = time.monotonic()
            if self._past_end is None:
                self._past_end = now
            elif now - max(self._past_end, self._advanced) > RT_END_GRACE:
                self._announce("finished")


def main(args=None) -> int:
    if wants_help(args):
        return print_help(
            "formation_supervisor", __doc__.split("\n\n")[0], {**PARAMS, **SUP_PARAMS}
        )
    return run_node("formation_supervisor", SupervisorNode, args)


if __name__ == "__main__":
    sys.exit(main())
