"""``formation_supervisor``: start, clock, phases and end of a formation run.

1. Waits until the graph is complete: every contract topic of the scenario
   (odom, control, disturbance, estimates of each robot, every edge) has its
   publisher and at least the subscriptions the graph implies (+ the recorder
   when ``expect_recorder``), checked with ``count_publishers`` /
   ``count_subscribers`` every 50 ms.
2. Publishes ``/formation/schedule`` (JSON, transient-local) and
   ``/formation/phase`` = ``nominal``.
3. ``/clock``: lockstep — sim time = the progress of the slowest robot, seen
   through ``/robot_i/estimates`` (published at the log rate and at the final
   step), published whenever it advances.  Realtime — the wall clock elapsed
   since the schedule was published, published at the log rate.
4. Announces ``mismatch`` and ``adaptation`` when the sim time reaches those
   times, ``finished`` when every robot reported the final step (realtime:
   or when the sim time passes the duration), lingers ``linger`` s so the
   latched phase reaches everyone, and exits.

Parameters: ``scenario``, ``mode``, ``rate`` (0 = scenario's),
``expect_recorder``, ``duration`` (0 = scenario's), ``linger`` (s).
"""

from __future__ import annotations

import sys
import time

from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String

from formation_control.contract.schedule import Schedule
from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    NODE_SUPERVISOR,
    QOS_CLOCK,
    QOS_DATA,
    QOS_LATCHED,
    TOPIC_CLOCK,
    TOPIC_PHASE,
    TOPIC_SCHEDULE,
    expected_subscribers,
    topic_estimates,
)
from formation_control.core.scenario import Scenario

from . import conversions as cv
from .base import PARAMS, FormationNode
from .common import ConfigError, print_help, qos_profile, run_bound_param, run_node, wants_help

__all__ = ["SupervisorNode", "main"]

SUP_PARAMS = {
    "duration": (0.0, "simulated duration [s]; 0 = the scenario's schedule.duration"),
    "linger": (0.5, "wall seconds to stay up after announcing 'finished'"),
}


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
        self.linger = float(self.params["linger"])
        self.names = [r.name for r in sc.robots]
        self.expected = expected_subscribers(
            sc, self.expect_recorder, self.intra_process, self.expect_visualizer
        )
        latched = qos_profile(QOS_LATCHED)
        self.pub_schedule = self.create_publisher(String, TOPIC_SCHEDULE, latched)
        self.pub_phase = self.create_publisher(String, TOPIC_PHASE, latched)
        self.pub_clock = self.create_publisher(ClockMsg, TOPIC_CLOCK, qos_profile(QOS_CLOCK))
        self.progress = {n: -1 for n in self.names}
        for n in self.names:
            self.create_subscription(
                Float64MultiArray,
                topic_estimates(n),
                lambda m, n=n: self._on_estimates(n, m),
                qos_profile(QOS_DATA),
            )
        # the supervisor reports foreign publishers on every per-step topic of the run
        self.guard.watch(self.expected)
        self.started = False
        self.announced: list[str] = []
        self.clock_step = -1
        self._wall0 = 0.0
        self._graph_timer = self.create_timer(0.05, self._check_graph, clock=self._steady)
        self._rt_timer = None

    def waiting_for(self) -> list[str]:
        miss = getattr(self, "_missing", None) or self.missing()
        if len(miss) > 10:
            miss = miss[:10] + [f"{len(miss) - 10} more topics"]
        return ["the graph: " + ", ".join(miss)] if miss else []

    def _on_schedule(self, msg: String) -> None:  # our own schedule: nothing to do
        pass

    def _on_phase(self, msg: String) -> None:  # our own phases: nothing to do
        pass

    def missing(self) -> list[str]:
        """Contract topics still lacking their publisher or subscriptions."""
        out = []
        for topic, n_sub in self.expected.items():
            if self.count_publishers(topic) < 1:
                out.append(f"{topic} (no publisher)")
            elif self.count_subscribers(topic) < n_sub:
                out.append(f"{topic} ({self.count_subscribers(topic)}/{n_sub} subscribers)")
        return out

    def _check_graph(self) -> None:
        if self.started:
            return
        miss = self.missing()
        if miss:
            self._missing = miss
            return
        self._graph_timer.cancel()
        self.started = True
        self.ready = True  # nothing more to wait for
        sch = self.own_schedule
        sch.start_time = time.time()
        self._wall0 = time.monotonic()
        self.schedule = sch
        self.h = 1.0 / sch.rate
        self.pub_schedule.publish(String(data=sch.to_json()))
        self._announce("nominal")
        self._publish_clock(0)
        self.get_logger().info(
            f"graph complete; schedule published: K={sch.n_steps} at {sch.rate:g} Hz ({sch.mode})"
        )
        if sch.mode == "realtime":
            # real time: /clock follows the wall clock at the log rate (for the recorder
            # and tools); the robots and the exosystem time themselves on the wall clock
            self._rt_timer = self.create_timer(
                1.0 / sch.log_rate, self._rt_tick, clock=self._steady
            )

    def _announce(self, phase: str) -> None:
        if phase in self.announced:
            return
        self.announced.append(phase)
        self.pub_phase.publish(String(data=phase))
        self.get_logger().info(f"phase {phase}")
        if phase == "finished":
            self.create_timer(max(self.linger, 1e-3), self.finish, clock=self._steady)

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
        if not self.started:
            return
        self.progress[name] = max(self.progress[name], got[0])
        slowest = min(self.progress.values())
        if self.schedule.mode == "lockstep" and slowest >= 0:
            self._publish_clock(slowest)
        if slowest >= self.schedule.n_steps:
            self._announce("finished")

    def _rt_tick(self) -> None:
        sch = self.schedule
        k = step_index(time.monotonic() - self._wall0, sch.rate)
        self._publish_clock(min(k, sch.n_steps + sch.log_every))
        if k > sch.n_steps + sch.log_every:
            self._announce("finished")


def main(args=None) -> int:
    if wants_help(args):
        return print_help(
            "formation_supervisor", __doc__.split("\n\n")[0], {**PARAMS, **SUP_PARAMS}
        )
    return run_node("formation_supervisor", SupervisorNode, args)


if __name__ == "__main__":
    sys.exit(main())
