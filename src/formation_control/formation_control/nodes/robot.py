"""``formation_robot``: the plant and the controller of one robot (or of several), in one process.

Nodes ``/<robot_id>/plant`` (:class:`~.plant.PlantNode`) and
``/<robot_id>/controller`` (:class:`~.controller.ControllerNode`) each build
``RobotGroup(scenario, [i])`` and step with its
:class:`~formation_control.core.kernel.RobotKernel` (docs/design.md,
"Discrete-time scheme" and "Core API"), linked in-process
(:class:`~.robot_base.IntraProcess`) unless ``intra_process`` is false.

Lockstep mode (default; bit-compatible with ``simulate_sampled``): every
message carries its step ``k`` in its stamp and is buffered by step, so the
arrival order across topics does not matter.  Step k:

* plant i publishes ``/robot_i/odom`` (k); for every edge l whose positive end
  is i it publishes ``/formation/edge_l`` (k) once it also has the negative
  end's odom (k) (with ``edge_sensing`` ``both_ends`` it also computes, for its own
  controller, the edges whose negative end is i, from the positive end's odom (k));
* controller i, with its odom (k) and all incident edges (k), publishes
  ``/robot_i/control`` u_k, then updates its states (not at the final step
  K), and publishes ``/robot_i/estimates`` (ξ̂ at t_k) at every log step and at K;
* plant i, with u_k and the exosystem's d_k and d_{k+1}, does one RK4 step and
  publishes odom (k+1).  After odom (K) and u_K nothing steps any more.

Nothing steps before ``/formation/schedule`` arrives (step indices of the
mismatch/adaptation switches, K, rate; its scenario digest must be this
process's), before each node's own publishers and subscriptions are matched as
the scenario graph implies (it then reports ``ready`` on ``/formation/status``)
and before the supervisor's start, the schedule again with its ``start_time``
(``contract/fleet.py``).  Without a ``scenario`` file the process waits for the
schedule and runs on its scenario text.

Real-time mode: timers at the rate on the ROS clock.  With ``use_sim_time``
the ROS clock is the supervisor's ``/clock``, which in real-time mode is the
supervisor's monotonic clock since the start, published at the log rate (see
``supervisor.py``); without it, this host's monotonic clock since the start
arrived (the hosts' wall clocks need not agree).  The plant integrates with the
latest u and the latest disturbance sample (zero-order hold on both), the
controller computes with the latest measurements (an incident edge without a
measurement yet counts as at its target, zero relative error); an incident edge
whose stamp is older than ``stale_age`` is counted as stale (throttled warning,
the counter is printed at shutdown) and the controller still computes with the
last data.  A robot process started while a real-time run is under way rejoins
it from the robot's last checkpoint (the supervisor hands it over).

Parameters (both nodes, read from each node's own parameters): ``scenario``
(path), ``robot_id`` (e.g. robot_1), ``mode`` (lockstep|realtime), ``rate``
(Hz, 0 = scenario's), ``stale_age`` (s), ``expect_recorder`` (bool),
``intra_process`` (bool), ``edge_sensing`` (positive_end|both_ends) and rclpy's own
``use_sim_time``.  The robot (and so
the nodes' namespace) is ``robot_id`` or, without it, the namespace the process
was started in (``--ros-args -r __ns:=/robot_1``).

Several robots in one process: ``-p robots:=robot_1,robot_2`` (root namespace,
no ``robot_id``) builds the two nodes of each, in its own namespace, on the same
topics as separate processes would use, spun by the process's one executor
(``formation_demo --robots-per-process``, ``contract/processes.py``).  The
process then lives and ends as one: it ends when one of its robots ends (the
run is over, or a node refused, which ends the run anyway).
"""

from __future__ import annotations

import sys

from rclpy.node import Node

from formation_control.contract.processes import repeated

from .common import ConfigError, print_help, wants_help
from .controller import ControllerNode
from .lifecycle import run_nodes
from .params import PARAMS, declare, scenario_or_schedule
from .plant import PlantNode
from .robot_base import ROBOT_PARAMS, IntraProcess, RobotNode

__all__ = [
    "PlantNode",
    "ControllerNode",
    "IntraProcess",
    "main",
    "build_robot",
    "robot_id",
    "robot_ids",
]


def robot_id(probe: Node | None = None) -> str:
    """The robot this process runs: the namespace's name, else parameter ``robot_id``.

    The namespace of ``/<robot_id>/plant`` has to be known before the node exists,
    so a short-lived node without parameter services (``probe``, or one of its own)
    reads it the way rcl parses the command line (the process's ``__ns`` remapping,
    what a launch file's ``namespace=`` gives; a global ``-p robot_id:=…`` or a
    ``/**:`` entry of a ``--params-file``).  With both, they must agree.  Node-keyed
    entries (``/robot_1/plant:``) then reach the robot's nodes as usual.
    """
    own = probe is None
    if own:
        probe = Node("_formation_robot_id", start_parameter_services=False)
    try:
        given = declare(probe, {"robot_id": ROBOT_PARAMS["robot_id"]}, common=False)["robot_id"]
        namespace = probe.get_namespace().strip("/")
    finally:
        if own:
            probe.destroy_node()
    from_ns = namespace.rsplit("/", 1)[-1]
    if given and from_ns and given != from_ns:
        raise ConfigError(
            f"parameter robot_id {given!r} does not match the namespace {'/' + namespace!r}"
        )
    name = from_ns or given
    if not name:
        raise ConfigError(
            "which robot? give its namespace (--ros-args -r __ns:=/robot_1) or -p robot_id:=robot_1"
        )
    return name


def robot_ids(probe: Node) -> list[str]:
    """The robots this process runs: parameter ``robots`` (names separated by commas,
    in the root namespace and without ``robot_id``), else the one of :func:`robot_id`."""
    given = declare(probe, {"robots": ROBOT_PARAMS["robots"]}, common=False)["robots"]
    names = [n.strip() for n in str(given).split(",") if n.strip()]
    if not names:
        return [robot_id(probe)]
    namespace = probe.get_namespace().strip("/")
    single = declare(probe, {"robot_id": ROBOT_PARAMS["robot_id"]}, common=False)["robot_id"]
    if namespace or single:
        where = f"namespace {'/' + namespace!r}" if namespace else f"robot_id {single!r}"
        raise ConfigError(
            f"parameter robots {given!r} runs several robots, each in its own namespace; "
            f"drop the {where}"
        )
    twice = repeated(names)
    if twice:
        raise ConfigError(f"parameter robots names {', '.join(map(repr, twice))} twice")
    return names


def build_robot(robot_id: str, scenario=None, **kwargs) -> list[RobotNode]:
    """The two nodes of robot ``robot_id`` (plant first), linked in-process if enabled.

    ``scenario``: a loaded :class:`~formation_control.core.scenario.Scenario`, or
    ``None`` to load each node's ``scenario`` parameter.
    """
    plant = PlantNode(robot_id, scenario, **kwargs)
    controller = ControllerNode(robot_id, scenario, **kwargs)
    if plant.intra_process and controller.intra_process:
        plant.link = controller.link = IntraProcess(plant, controller)
    return [plant, controller]


def main(args=None) -> int:
    from rclpy.task import Future

    if wants_help(args):
        return print_help("formation_robot", __doc__.split("\n\n")[0], {**PARAMS, **ROBOT_PARAMS})

    def build():
        # one short-lived probe reads the robot and the scenario (each node made and
        # destroyed is discovery traffic for every other process of the run)
        probe = Node("_formation_robot_probe", start_parameter_services=False)
        try:
            names = robot_ids(probe)
            scenario = scenario_or_schedule("formation_robot", probe)
        finally:
            probe.destroy_node()
        nodes = [node for name in names for node in build_robot(name, scenario)]
        done = Future()

        def check():
            if any(n.finished for n in nodes) and not done.done():
                done.set_result("finished")

        for n in nodes:
            n.on_finished = check
        return nodes, done

    return run_nodes("formation_robot", build, args)


if __name__ == "__main__":
    sys.exit(main())
