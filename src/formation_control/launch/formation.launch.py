"""Launch a formation run: the processes of ``formation_control.contract.processes``.

    ros2 launch formation_control formation.launch.py                      # paper scenario
    ros2 launch formation_control formation.launch.py record:=true duration:=5 bag:=/tmp/run1
    ros2 launch formation_control formation.launch.py scenario:=/path/s.yaml mode:=realtime
    ros2 launch formation_control formation.launch.py only:=robot_2 discovery:=subnet
    ros2 launch formation_control formation.launch.py robots_per_process:=2

One ``formation_robot`` process per robot of the scenario (namespace ``/<robot>``; with
``robots_per_process:=K``, one per K robots), the
exosystem, the visualizer, the supervisor and, with ``record:=true``, the recorder: the
same list ``formation_demo`` starts.  The launch ends by itself, with status 0, once the
supervisor (and the recorder) have exited after the run; a process that dies before that
shuts the others down and makes ``ros2 launch`` exit 1, naming the process.
"""

import os
import signal
import time

ARGUMENTS = {
    "scenario": ("", "scenario YAML (default: the installed config/paper_scenario.yaml)"),
    "mode": ("lockstep", "lockstep (deterministic, on /clock) or realtime (wall-clock timers)"),
    "rate": ("0", "control/plant rate [Hz]; 0 = the scenario's controller.rate"),
    "duration": ("0", "simulated seconds; 0 = the scenario's schedule.duration"),
    "record": ("false", "also run formation_recorder (true/false)"),
    "bag": ("", "bag directory to create with record:=true (default: ./formation_bag_<time>)"),
    "visualize": ("true", "run formation_visualizer (markers and paths for RViz/Foxglove)"),
    "output": ("screen", "process output: screen or log"),
    "only": (
        "",
        "start only these processes, separated by commas (this host's share of a run on "
        "several hosts: recorder, exosystem, robot names, visualizer, supervisor); "
        "empty = all",
    ),
    "robots_per_process": (
        "1",
        "robots per robot process; K > 1 runs K robots' nodes in one process each "
        "(named robot_1+robot_2), on the same topics",
    ),
    "edge_sensing": (
        "positive_end",
        "who computes z_l for the controllers: positive_end (its plant, for both ends) or "
        "both_ends (each end's plant for its own controller: for links with delay)",
    ),
    "discovery": (
        "",
        "DDS discovery: localhost or subnet (other hosts); empty = the environment's "
        "ROS_AUTOMATIC_DISCOVERY_RANGE",
    ),
}


def _default_scenario():
    from ament_index_python.packages import get_package_share_directory

    share = get_package_share_directory("formation_control")
    return os.path.join(share, "config", "paper_scenario.yaml")


class LaunchArgumentError(Exception):
    """A bad launch argument (ros2 launch prints the message and exits 1)."""


def _number(name, text):
    try:
        value = float(text)
    except ValueError:
        raise LaunchArgumentError(f"launch argument {name}:={text!r} is not a number") from None
    if not value >= 0:
        raise LaunchArgumentError(f"launch argument {name}:={text} must be >= 0")
    return value


def _flag(name, text):
    low = text.strip().lower()
    if low not in ("true", "false"):
        raise LaunchArgumentError(f"launch argument {name}:={text!r} must be true or false")
    return low == "true"


def _why(returncode):
    if returncode is not None and returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


def _signal_children_directly():
    """In this ``ros2 launch`` process: signal a child with ``os.kill``, not through
    ``subprocess.Popen.send_signal``, whose ``poll()`` reaps a child that has just
    exited before asyncio's child watcher does; the watcher then reports the clean
    exit as "Unknown child process pid N, will report returncode 255" and launch says
    the process died (python/cpython#87744, fixed in Python 3.13 in the same way).
    Our nodes end within a fraction of a second of a Ctrl-C, so launch's own SIGINT
    to them often arrives just after they exited."""
    import sys

    if sys.version_info >= (3, 13) or sys.platform == "win32":
        return
    from asyncio import base_subprocess

    transport = base_subprocess.BaseSubprocessTransport
    if getattr(transport, "_formation_direct_signals", False):
        return

    def send_signal(self, signum):
        self._check_proc()
        if self._returncode is None:
            try:
                os.kill(self._proc.pid, signum)
            except ProcessLookupError:
                pass

    transport.send_signal = send_signal
    transport.terminate = lambda self: self.send_signal(signal.SIGTERM)
    transport.kill = lambda self: self.send_signal(signal.SIGKILL)
    transport._formation_direct_signals = True


def _launch_setup(context, *args, **kwargs):
    from launch.actions import EmitEvent, LogInfo, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch_ros.actions import Node

    from formation_control.contract.discovery import fleet_profile_environment
    from formation_control.contract.processes import (
        awaited,
        discovery_environment,
        run_processes,
        select_processes,
    )
    from formation_control.contract.topics import EDGE_SENSING, MODES
    from formation_control.core.scenario import ScenarioError, load_scenario

    _signal_children_directly()
    unknown = sorted(set(context.launch_configurations) - set(ARGUMENTS))
    if unknown:
        raise LaunchArgumentError(
            f"unknown launch argument(s) {', '.join(unknown)}; "
            f"the arguments are {', '.join(ARGUMENTS)} (see ros2 launch -s)"
        )
    cfg = context.launch_configurations
    scenario = cfg["scenario"] or _default_scenario()
    scenario = os.path.abspath(os.path.expanduser(scenario))
    try:
        sc = load_scenario(scenario)
    except (ScenarioError, OSError) as exc:
        raise LaunchArgumentError(f"scenario {scenario}: {exc}") from None
    mode = cfg["mode"]
    if mode not in MODES:
        raise LaunchArgumentError(f"launch argument mode:={mode!r}: one of {', '.join(MODES)}")
    if cfg["edge_sensing"] not in EDGE_SENSING:
        raise LaunchArgumentError(
            f"launch argument edge_sensing:={cfg['edge_sensing']!r}: one of "
            f"{', '.join(EDGE_SENSING)}"
        )
    rate = _number("rate", cfg["rate"])
    duration = _number("duration", cfg["duration"])
    record = _flag("record", cfg["record"])
    per_process = _number("robots_per_process", cfg["robots_per_process"])
    if per_process < 1 or per_process != int(per_process):
        raise LaunchArgumentError(
            f"launch argument robots_per_process:={cfg['robots_per_process']} must be an "
            "integer >= 1"
        )
    bag = None
    if record:
        bag = cfg["bag"] or os.path.join(os.getcwd(), time.strftime("formation_bag_%Y%m%d-%H%M%S"))
        bag = os.path.abspath(os.path.expanduser(bag))
        if os.path.exists(bag):
            raise LaunchArgumentError(f"bag {bag} exists already; choose another bag:=DIR")
    procs = run_processes(
        scenario,
        [r.name for r in sc.robots],
        mode=mode,
        rate=rate,
        duration=duration,
        bag=bag,
        visualize=_flag("visualize", cfg["visualize"]),
        robots_per_process=int(per_process),
        edge_sensing=cfg["edge_sensing"],
    )
    try:
        procs = select_processes(procs, cfg["only"])
        env = discovery_environment(cfg["discovery"]) if cfg["discovery"] else {}
    except ValueError as exc:
        raise LaunchArgumentError(f"launch argument: {exc}") from None
    extra, warning = fleet_profile_environment(len(procs), {**os.environ, **env})
    env.update(extra)
    if record and cfg["only"] and "recorder" not in {p.name for p in procs}:
        bag = None  # recorded on another host
    output = cfg["output"]
    actions = [
        LogInfo(
            msg=f"formation_control: scenario {scenario}, mode {mode}, "
            f"rate {rate or sc.rate:g} Hz, duration {duration or sc.schedule.duration:g} s"
            + (f", bag {bag}" if bag else "")
        )
    ]
    if warning:
        actions.append(LogInfo(msg=f"formation_control: warning: {warning}"))
    required = awaited(procs)
    exited = set()

    def on_exit(event, ctx):
        name = event.action.name
        label = next((p.name for p in procs if name.startswith(p.name + "-")), name)
        if event.returncode != 0 and not ctx.is_shutdown:
            # an exception makes ros2 launch shut everything down and exit 1
            raise RuntimeError(
                f"formation_control: process {label} (pid {event.pid}) died: "
                f"{_why(event.returncode)}; stopping the run"
            )
        if event.returncode == 0 and label in required:
            exited.add(label)
            if exited == required and not ctx.is_shutdown:
                return [EmitEvent(event=Shutdown(reason="run finished"))]
        return None

    for p in procs:
        actions.append(
            Node(
                package="formation_control",
                executable=p.executable,
                exec_name=p.name,
                namespace=p.namespace or None,
                parameters=[dict(p.parameters)],
                additional_env=env or None,
                output=output,
                prefix=f"nice -n {p.nice}" if p.nice else None,
                # the nodes stop cleanly on SIGINT within 2 s; SIGTERM after 5 s is a fallback
                sigterm_timeout="5",
                sigkill_timeout="5",
            )
        )
    actions.append(RegisterEventHandler(OnProcessExit(on_exit=on_exit)))
    return actions


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription(
        [
            DeclareLaunchArgument(k, default_value=v, description=d)
            for k, (v, d) in ARGUMENTS.items()
        ]
        + [OpaqueFunction(function=_launch_setup)]
    )
