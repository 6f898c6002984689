"""The formation nodes' parameters: the common set (:data:`PARAMS`), declared
read-only with descriptions and one-line type errors (:func:`declare`), and the
scenario from a file or from the supervisor's schedule (:func:`scenario_or_schedule`).
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import String

from formation_control.contract.schedule import Schedule
from formation_control.contract.topics import QOS_LATCHED, TOPIC_SCHEDULE
from formation_control.core.scenario import Scenario, ScenarioError, parse_scenario_text

from .common import ConfigError, qos_profile

__all__ = ["PARAMS", "declare", "scenario_or_schedule"]

PARAMS = {
    "scenario": (
        "",
        "path to the scenario YAML; empty (robots, exosystem): the supervisor's, from its schedule",
    ),
    "mode": ("lockstep", "lockstep (bit-exact with simulate_sampled) or realtime (timers, ZOH)"),
    "rate": (0.0, "control/plant rate in Hz; 0 = the scenario's controller.rate"),
    "expect_recorder": (False, "wait for formation_recorder's subscriptions at the start barrier"),
    "expect_visualizer": (
        False,
        "wait for formation_visualizer's subscriptions of the odometry's log-rate view at the "
        "start barrier (its frames then start at step 0)",
    ),
    "edge_sensing": (
        "positive_end",
        "who computes z_l for the controllers: positive_end (the plant of the edge's positive "
        "end publishes /formation/edge_l, both ends' controllers read it) or both_ends (each "
        "end's plant computes it from the other end's odometry for its own controller: one "
        "network hop per lockstep step instead of two; needs intra_process; the edge topics "
        "are still published, for the recorder); the same in every node of a run",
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


def scenario_or_schedule(prog: str, probe: Node | None = None) -> Scenario | None:
    """``None`` if the process's ``scenario`` parameter names a file (the nodes load it),
    else the scenario of the supervisor's schedule, waited for (one file on one host).

    rclpy must be initialized.  A short-lived node without parameter services
    (``probe``, or one of its own) reads the parameter the way the nodes will and
    listens to ``/formation/schedule``.
    """
    import rclpy

    own = probe is None
    if own:
        probe = Node("_formation_scenario", start_parameter_services=False)
    got: list[Schedule] = []

    def on_schedule(msg: String) -> None:
        sch = Schedule.from_json(msg.data)
        if sch is not None and sch.scenario_yaml and not got:
            got.append(sch)

    try:
        if declare(probe, {"scenario": PARAMS["scenario"]}, common=False)["scenario"]:
            return None
        probe.create_subscription(String, TOPIC_SCHEDULE, on_schedule, qos_profile(QOS_LATCHED))
        probe.get_logger().info(
            f"{prog}: no scenario file; waiting for the supervisor's schedule on {TOPIC_SCHEDULE}"
        )
        try:
            while rclpy.ok() and not got:
                rclpy.spin_once(probe, timeout_sec=0.1)
        except KeyboardInterrupt:
            pass
    finally:
        if own:
            probe.destroy_node()
    if not got:
        raise ConfigError("stopped before the supervisor's schedule (and so the scenario) arrived")
    try:
        return parse_scenario_text(got[0].scenario_yaml, "the supervisor's schedule")
    except ScenarioError as exc:
        raise ConfigError(str(exc)) from None
