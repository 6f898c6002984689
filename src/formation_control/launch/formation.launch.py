"""Launch the four-robot formation: one `formation_robot` process per robot in the scenario,
the exosystem, the supervisor (sim clock + schedule) and optionally the recorder.

    ros2 launch formation_control formation.launch.py \
        scenario:=/path/to/scenario.yaml mode:=lockstep rate:=1000.0 record:=true
"""

import os


def _default_scenario():
    from ament_index_python.packages import get_package_share_directory

    share = get_package_share_directory("formation_control")
    return os.path.join(share, "config", "paper_scenario.yaml")


def _robot_names(scenario_path):
    import yaml

    with open(scenario_path, encoding="utf-8") as f:
        data = yaml.safe_load(f) or {}
    robots = data.get("robots") or []
    names = [str(r["name"]) for r in robots if isinstance(r, dict) and "name" in r]
    if not names:
        raise RuntimeError(f"{scenario_path}: 'robots' must be a list of entries with a 'name'")
    return names


def _launch_setup(context, *args, **kwargs):
    from launch.actions import LogInfo
    from launch.conditions import IfCondition
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    scenario = os.path.abspath(os.path.expanduser(LaunchConfiguration("scenario").perform(context)))
    mode = LaunchConfiguration("mode").perform(context)
    rate = float(LaunchConfiguration("rate").perform(context))
    output = LaunchConfiguration("output").perform(context)
    common = {"scenario": scenario, "mode": mode, "rate": rate, "use_sim_time": True}

    # No `name=` overrides: a formation_robot process holds two nodes (controller and plant,
    # namespace /robot_i) and a __node remap would rename both. Parameters go to every node.
    actions = [LogInfo(msg=f"formation_control: scenario {scenario}, mode {mode}, rate {rate}")]
    for name in _robot_names(scenario):
        actions.append(
            Node(
                package="formation_control",
                executable="formation_robot",
                output=output,
                parameters=[dict(common, robot_id=name)],
            )
        )
    actions.append(
        Node(
            package="formation_control",
            executable="formation_exosystem",
            output=output,
            parameters=[common],
        )
    )
    actions.append(
        Node(
            package="formation_control",
            executable="formation_supervisor",
            output=output,
            parameters=[common],
        )
    )
    actions.append(
        Node(
            package="formation_control",
            executable="formation_recorder",
            output=output,
            parameters=[common],
            condition=IfCondition(LaunchConfiguration("record")),
        )
    )
    return actions


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "scenario",
                default_value=_default_scenario(),
                description="Scenario YAML (robots, graph, schedule, control)",
            ),
            DeclareLaunchArgument(
                "mode",
                default_value="lockstep",
                description="Stepping mode passed to every process (e.g. lockstep)",
            ),
            DeclareLaunchArgument(
                "rate", default_value="1000.0", description="Control/plant rate in Hz"
            ),
            DeclareLaunchArgument(
                "record", default_value="false", description="Also start formation_recorder"
            ),
            DeclareLaunchArgument(
                "output", default_value="screen", description="Process output: screen or log"
            ),
            OpaqueFunction(function=_launch_setup),
        ]
    )
