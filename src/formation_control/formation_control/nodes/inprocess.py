"""Run a whole formation in this process with one executor (tests, bench).

``run_inprocess(scenario_path, duration=..., mode=...)`` (``lockstep`` or
``realtime``, ``edge_sensing``: every node's parameter) builds every robot's plant
and controller, the exosystem and the supervisor, spins them (and ``extra_nodes``)
with one EventsExecutor until the supervisor announces ``finished`` (or ``timeout``
wall seconds pass) and returns ``(scenario, nodes, wall_seconds, finished)``; the
nodes are destroyed by :func:`destroy`.  rclpy must be initialized by the caller.
"""

from __future__ import annotations

import time

from rclpy.parameter import Parameter
from rclpy.task import Future

from formation_control.core.scenario import load_scenario

from .common import make_executor
from .exosystem import ExosystemNode
from .robot import build_robot
from .supervisor import SupervisorNode

__all__ = ["build_all", "run_inprocess", "destroy"]


def build_all(
    scenario_path: str,
    duration: float = 0.0,
    rate: float = 0.0,
    mode: str = "lockstep",
    expect_recorder: bool = False,
    context=None,
    edge_sensing: str = "positive_end",
):
    sc = load_scenario(scenario_path)
    common = [
        Parameter("scenario", value=str(scenario_path)),
        Parameter("mode", value=mode),
        Parameter("rate", value=float(rate)),
        Parameter("expect_recorder", value=bool(expect_recorder)),
        Parameter("edge_sensing", value=edge_sensing),
    ]
    kw = {"context": context} if context is not None else {}
    nodes = {}
    for r in sc.robots:
        ov = common + [Parameter("robot_id", value=r.name)]
        plant, controller = build_robot(r.name, sc, parameter_overrides=ov, **kw)
        nodes[f"{r.name}/plant"] = plant
        nodes[f"{r.name}/controller"] = controller
    nodes["exosystem"] = ExosystemNode(sc, parameter_overrides=common, **kw)
    nodes["supervisor"] = SupervisorNode(
        sc,
        parameter_overrides=common
        + [Parameter("duration", value=float(duration)), Parameter("linger", value=0.0)],
        **kw,
    )
    return sc, nodes


def run_inprocess(
    scenario_path: str,
    duration: float = 0.0,
    rate: float = 0.0,
    timeout: float = 600.0,
    extra_nodes=(),
    executor=None,
    edge_sensing: str = "positive_end",
    mode: str = "lockstep",
):
    sc, nodes = build_all(scenario_path, duration, rate, mode=mode, edge_sensing=edge_sensing)
    done = Future()
    sup = nodes["supervisor"]
    sup.on_finished = lambda: done.done() or done.set_result(True)
    ex = executor or make_executor()
    for n in list(nodes.values()) + list(extra_nodes):
        ex.add_node(n)
    t0 = time.perf_counter()
    ex.spin_until_future_complete(done, timeout_sec=timeout)
    wall = time.perf_counter() - t0
    for n in list(nodes.values()) + list(extra_nodes):
        ex.remove_node(n)
    return sc, nodes, wall, done.done()


def destroy(nodes) -> None:
    for n in nodes.values():
        n.destroy_node()
