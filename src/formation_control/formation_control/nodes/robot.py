"""``formation_robot``: the plant and the controller of one robot, in one process.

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
  end's odom (k);
* controller i, with its odom (k) and all incident edges (k), publishes
  ``/robot_i/control`` u_k, then updates its states (not at the final step
  K), and publishes ``/robot_i/estimates`` (ξ̂ at t_k) at every log step and at K;
* plant i, with u_k and the exosystem's d_k and d_{k+1}, does one RK4 step and
  publishes odom (k+1).  After odom (K) and u_K nothing steps any more.

Nothing steps before ``/formation/schedule`` arrives (step indices of the
mismatch/adaptation switches, K, rate) and before every publisher is matched
with the subscriptions the scenario graph implies (start barrier).

Real-time mode: timers at the rate on the ROS clock.  With ``use_sim_time``
the ROS clock is the supervisor's ``/clock``, which in real-time mode is the
*wall clock* elapsed since the schedule was published, published at the
log rate (see ``supervisor.py``); without it, the system clock minus the
schedule's ``start_time``.  The plant integrates with the latest u and the
latest disturbance sample (zero-order hold on both), the controller computes
with the latest measurements; an incident edge whose stamp is older than
``stale_age`` is counted as stale (throttled warning, the counter is printed
at shutdown) and the controller still computes with the last data.

Parameters (both nodes, read from each node's own parameters): ``scenario``
(path), ``robot_id`` (e.g. robot_1), ``mode`` (lockstep|realtime), ``rate``
(Hz, 0 = scenario's), ``stale_age`` (s), ``expect_recorder`` (bool),
``intra_process`` (bool) and rclpy's own ``use_sim_time``.  The robot (and so
the nodes' namespace) is ``robot_id`` or, without it, the namespace the process
was started in (``--ros-args -r __ns:=/robot_1``).
"""

from __future__ import annotations

import sys

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from .common import ConfigError, run_nodes
from .controller import ControllerNode
from .plant import PlantNode
from .robot_base import ROBOT_PARAMS, IntraProcess, RobotNode

__all__ = ["PlantNode", "ControllerNode", "IntraProcess", "main", "build_robot", "robot_id"]


def robot_id() -> str:
    """The robot this process runs: parameter ``robot_id``, else the namespace's name.

    The namespace of ``/<robot_id>/plant`` has to be known before the node exists,
    so a short-lived node without parameter services reads it (global
    ``-p robot_id:=…`` or the process's ``__ns`` remapping).
    """
    probe = Node("_formation_robot_id", start_parameter_services=False)
    try:
        default, desc = ROBOT_PARAMS["robot_id"]
        probe.declare_parameter("robot_id", default, ParameterDescriptor(description=desc))
        name = probe.get_parameter("robot_id").value or probe.get_namespace().strip("/")
    finally:
        probe.destroy_node()
    if not name:
        raise ConfigError("parameter 'robot_id' is required (e.g. robot_1)")
    return name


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

    def build():
        nodes = build_robot(robot_id())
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
