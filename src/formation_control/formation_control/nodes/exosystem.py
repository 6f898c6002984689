"""``formation_exosystem``: the only source of the disturbances d_i (eq. (3)).

Holds ``w_i`` for every robot (one ``RobotGroup`` of one per robot) and
publishes ``/robot_i/disturbance`` = d_i(t_k) for k = 0..K, advancing
``w(t_{k+1}) = exp(Φ^σ h) w(t_k)`` exactly as ``simulate_sampled`` does
(``mismatched = k >= k_mismatch``).

Lockstep: runs ahead of the plants by at most ``window`` steps (default 200,
below the disturbance QoS depth 1000), paced by the supervisor's ``/clock``
(the progress of the slowest robot), in slices of at most ``PUMP_BUDGET`` s of
publishing per callback: the first window of a large fleet is thousands of
writes, and one callback that long would starve the node's heartbeat (the
supervisor's watchdog would name it silent) and every other callback.  Between
two slices it also sends its heartbeat when one is due (``keep_alive``): on a
loaded machine the heartbeat's timer can still fall seconds behind.
Realtime: publishes d(t_k) on a timer at the rate (ROS clock; see ``robot.py``
for the clock); a restarted exosystem process rejoins a running real-time run on
the supervisor's run time, stepping w from w(0) to it (the same steps as the
first process made).

Parameters: ``scenario``, ``mode``, ``rate`` (0 = scenario's),
``expect_recorder``, ``window``, and rclpy's ``use_sim_time``.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock as ClockMsg

from formation_control.contract.fleet import EXOSYSTEM_PROCESS
from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    NODE_EXOSYSTEM,
    QOS_CLOCK,
    QOS_DATA,
    TOPIC_CLOCK,
    expected_subscribers,
    frame_base,
    topic_disturbance,
)
from formation_control.core.group import RobotGroup
from formation_control.core.scenario import Scenario

from . import conversions as cv
from .base import FormationNode
from .common import ConfigError, print_help, qos_profile, wants_help
from .lifecycle import run_node
from .params import PARAMS, scenario_or_schedule

__all__ = ["ExosystemNode", "main"]

PUMP_BUDGET = 0.05  # s of lockstep publishing per callback before the executor's other work

EXO_PARAMS = {"window": (200, "lockstep: steps the exosystem may run ahead of the slowest robot")}


class ExosystemNode(FormationNode):
    def __init__(self, scenario: Scenario | None = None, **kwargs):
        super().__init__(NODE_EXOSYSTEM, scenario=scenario, extra_params=EXO_PARAMS, **kwargs)
        self.process = EXOSYSTEM_PROCESS  # its name in the fleet (contract.fleet.fleet_nodes)
        self.window = int(self.params["window"])
        if not 1 <= self.window < 1000:
            raise ConfigError(
                "parameter 'window' must be in [1, 999] (disturbance QoS depth 1000), "
                f"not {self.window}"
            )
        sc = self.sc
        self.groups = [RobotGroup(sc, [i]) for i in range(sc.n_robots)]
        self.names = [r.name for r in sc.robots]
        self.w = [g.initial_exosystem() for g in self.groups]
        exp = expected_subscribers(
            sc,
            self.expect_recorder,
            self.intra_process,
            self.expect_visualizer,
            self.edge_sensing,
        )
        self.pubs = []
        qos = qos_profile(QOS_DATA)
        for name in self.names:
            p = self.create_publisher(WrenchStamped, topic_disturbance(name), qos)
            self.barrier(p, exp[topic_disturbance(name)])
            self.pubs.append(p)
        self.barrier_sub(
            self.create_subscription(ClockMsg, TOPIC_CLOCK, self._on_clock, qos_profile(QOS_CLOCK))
        )
        self.k = 0  # next step to publish
        self.progress = 0
        # the rest of a window after a slice: once the executor has run what is ready
        self._more = self.create_timer(1e-4, self._pump_more, clock=self._steady)
        self._more.cancel()
        self._codecs = [cv.WrenchCodec(frame_base(name)) for name in self.names]

    def _on_clock(self, msg: ClockMsg) -> None:
        if self.schedule is None:
            return
        self.progress = max(self.progress, cv.time_to_step(msg.clock, self.schedule.rate))
        self._pump()

    def start(self) -> None:
        if self.mode == "realtime":
            self.create_timer(self.h, self._rt_tick)
        else:
            self._pump()

    def rejoined_from(self) -> str:
        return "from w(0), stepped to the run time as at the start"

    def _publish_one(self) -> None:
        sch = self.schedule
        k = self.k
        mism = k >= sch.k_mismatch
        for j, g in enumerate(self.groups):
            d = g.disturbance(self.w[j])
            self.pubs[j].publish(self._codecs[j].encode(k, sch.rate, d[0]))
            if k < sch.n_steps:
                self.w[j] = g.exosystem_step(self.w[j], self.h, mism)
        self.k = k + 1

    def _pump(self) -> None:
        """Lockstep: publish up to ``window`` steps ahead of ``/clock``, one slice of at
        most ``PUMP_BUDGET`` s (at least one step) now and the rest after the other
        ready callbacks; the steps and messages do not depend on the slicing."""
        if not self.ready or self.mode != "lockstep":
            return
        last = min(self.schedule.n_steps, self.progress + self.window)
        until = time.monotonic() + PUMP_BUDGET
        while self.k <= last:
            self._publish_one()
            if self.k <= last and time.monotonic() > until:
                self.keep_alive()
                self._more.reset()
                return

    def _pump_more(self) -> None:
        self._more.cancel()
        self._pump()

    def _rt_tick(self) -> None:
        sch = self.schedule
        k_now = min(step_index(self.now_seconds(), sch.rate), sch.n_steps)
        # advance w exactly to k_now (step by step), publish d(t_k_now) once
        while self.k < k_now:
            k = self.k
            for j, g in enumerate(self.groups):
                self.w[j] = g.exosystem_step(self.w[j], self.h, k >= sch.k_mismatch)
            self.k = k + 1
        if self.k == k_now and self.k <= sch.n_steps:
            for j, g in enumerate(self.groups):
                d = g.disturbance(self.w[j])
                self.pubs[j].publish(self._codecs[j].encode(k_now, sch.rate, d[0]))


def main(args=None) -> int:
    if wants_help(args):
        return print_help("formation_exosystem", __doc__.split("\n\n")[0], {**PARAMS, **EXO_PARAMS})
    return run_node(
        "formation_exosystem",
        lambda: ExosystemNode(scenario_or_schedule("formation_exosystem")),
        args,
    )


if __name__ == "__main__":
    sys.exit(main())
