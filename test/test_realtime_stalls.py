"""Real time on a machine that stalls: a robot's plant never steps without its
controller, and a run whose processes all woke late still reaches its last step.

Both come from fresh-clone CI runs on a loaded 2-core VM: a restarted robot's plant
went on a fraction of a second before its controller (the rejoin reaches the two
nodes in separate callbacks), integrated its disturbance uncompensated and was
kicked back (|z~| 0.10-0.14 instead of 1e-3); and after a stall of every process the
supervisor's end-of-run grace had already passed when it woke, so it ended the run
before the robots had caught up (a bag that ended at 7.0 s of 8 s).

The whole fleet runs in this process on one executor (``inprocess.run_inprocess``), so
a callback that sleeps stalls every node at once, as a stalled machine does.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "paper_scenario.yaml"
RATE = 200.0


def _run_realtime(duration: float, extra_nodes=()):
    """A real-time run of the paper fleet at :data:`RATE` in this process
    (``run_inprocess``); the scenario, the nodes and whether it finished."""
    from formation_control.nodes.inprocess import run_inprocess

    sc, nodes, _wall, ok = run_inprocess(
        str(SCENARIO), duration, RATE, timeout=60.0, extra_nodes=extra_nodes, mode="realtime"
    )
    return sc, nodes, ok


def _formation_error(sc, nodes) -> float:
    """|z~| of the fleet's final states."""
    from formation_control.core.simulation import fleet_norms

    q = np.array([nodes[f"{r.name}/plant"].q for r in sc.robots])[None]
    nu = np.array([nodes[f"{r.name}/plant"].nu for r in sc.robots])[None]
    zero = np.zeros((1, sc.n_robots, 2))
    return float(fleet_norms(sc, q, nu, zero, zero)["formation_error"][0])


def test_a_plant_does_not_step_before_its_controller_runs(rclpy_module, monkeypatch):
    """robot_1's controller begins 0.3 s after the start (as when the start reaches its
    callback late): its plant waits for it, then the pair catches up from step 0
    together and the fleet converges as it does otherwise."""
    from formation_control.nodes.controller import ControllerNode
    from formation_control.nodes.inprocess import destroy
    from formation_control.nodes.plant import PlantNode

    held = 0.3
    steps: list[tuple[int, bool]] = []  # robot_1's plant: (k, its controller running)
    begin, advance = ControllerNode._try_begin, PlantNode.advance
    release: list[float] = []

    def late_begin(self):
        if self.robot_id == "robot_1" and self._started and not self.running:
            if not release:
                release.append(time.monotonic() + held)
                self._retry = self.create_timer(0.01, lambda: self._try_begin())
            if time.monotonic() < release[0]:
                return
            self._retry.cancel()
        begin(self)

    def counted_advance(self, *args):
        if self.robot_id == "robot_1":
            steps.append((self.k, self.link.controller.running))
        advance(self, *args)

    monkeypatch.setattr(ControllerNode, "_try_begin", late_begin)
    monkeypatch.setattr(PlantNode, "advance", counted_advance)
    sc, nodes, ok = _run_realtime(duration=4.0)
    try:
        assert ok, "the run did not finish"
        assert release, "the controller's start was not held back"
        assert steps and all(running for _, running in steps), steps[:5]
        # from step 0, every step once: the pair caught up the held time together
        assert [k for k, _ in steps] == list(range(len(steps)))
        assert nodes["robot_1/plant"].k == int(4.0 * RATE)
        e = _formation_error(sc, nodes)
        assert e < 1e-2, e
    finally:
        destroy(nodes)


def test_a_run_whose_processes_all_stalled_still_reaches_its_last_step(rclpy_module):
    """Every node stalls for 2.5 s, 0.5 s into a 1.5 s run: when they wake the duration
    has long passed, and the robots catch up their steps before the run ends."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    from formation_control.contract.topics import QOS_CLOCK, TOPIC_CLOCK
    from formation_control.nodes.common import qos_profile
    from formation_control.nodes.inprocess import destroy

    stalled: list[float] = []
    staller = rclpy.create_node("staller")

    def stall(msg: Clock) -> None:  # one callback that sleeps: every node of the run waits
        if not stalled and msg.clock.sec + msg.clock.nanosec * 1e-9 >= 0.5:
            stalled.append(time.monotonic())
            time.sleep(2.5)

    staller.create_subscription(Clock, TOPIC_CLOCK, stall, qos_profile(QOS_CLOCK))
    sc, nodes, ok = _run_realtime(duration=1.5, extra_nodes=[staller])
    try:
        assert ok and stalled, "the run did not finish, or nothing stalled"
        n = int(1.5 * RATE)
        assert all(nodes[f"{r.name}/plant"].k == n for r in sc.robots), [
            nodes[f"{r.name}/plant"].k for r in sc.robots
        ]
        # and the supervisor heard every robot's final step (the run ended on it)
        assert min(nodes["supervisor"].progress.values()) >= n
    finally:
        destroy(nodes)
        staller.destroy_node()
