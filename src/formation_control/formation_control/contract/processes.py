"""The processes of a formation run, described once (rclpy-free).

``formation_demo`` and ``launch/formation.launch.py`` both start exactly the
list :func:`run_processes` returns, so the two cannot drift apart:

============  =======================  ==========  ==============================  ========
process       executable               namespace   parameters (besides scenario)   required
============  =======================  ==========  ==============================  ========
recorder      formation_recorder       /           output, use_sim_time            yes
exosystem     formation_exosystem      /           mode, rate, expect_recorder     no
robot_i       formation_robot          /robot_i    robot_id, mode, rate, ...       no
visualizer    formation_visualizer     /           use_sim_time                    no
supervisor    formation_supervisor     /           mode, rate, duration, ...       yes
============  =======================  ==========  ==============================  ========

With ``robots_per_process`` K > 1 the robots are grouped K at a time, in the
scenario's order, into processes named ``robot_1+robot_2`` (executable
``formation_robot``, root namespace, parameter ``robots``): each robot still has
its own ``/<robot>/plant`` and ``/<robot>/controller`` nodes on the same topics,
so the fleet, the bag and the analysis do not change; the robots of one process
share its DDS participant and its executor (one thread), which saves the
process switches of a 2-core machine and the discovery of large fleets.

*Required* processes are the ones the run waits for: the run is over when
each of them has exited with status 0 (the supervisor after ``finished``, the
recorder after it closed the bag); every other process ends by itself on the
``finished`` phase, or is stopped then.  A process exiting with a non-zero
status before that is a failed run.

``use_sim_time`` follows the mode: lockstep nodes run on the supervisor's
``/clock``; in real time the robots and the exosystem run on wall-clock
timers.  The recorder and the visualizer always stamp with ``/clock``.

In real time the visualizer runs at niceness :data:`VIEWER_NICE` (``nice``):
on a machine the run keeps busy, a viewer that takes its turn on a core
delays the robots' timers (their edges then arrive stale), while the
visualizer itself only skips frames when it gets less CPU (it reads the
odometry best-effort).  The recorder keeps the default: a recorder that lags
loses samples from its writers' histories.

On several hosts each host starts its share of the same list
(:func:`select_processes`, ``formation_demo --only`` / the launch file's
``only:=``), every host with the same arguments (so ``expect_recorder`` agrees
everywhere), and discovery across the network (:func:`discovery_environment`).
A host then waits for the required processes among its own, or, with none of
them, for all of its own but the viewer (:func:`awaited`): robots end by themselves when the
supervisor announces ``finished``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from .topics import EDGE_SENSING, MODES

__all__ = [
    "DISCOVERY",
    "GROUP_SEPARATOR",
    "VIEWER_NICE",
    "Process",
    "robot_groups",
    "awaited",
    "discovery_environment",
    "repeated",
    "ros_arguments",
    "run_processes",
    "select_processes",
]

#: joins the robots' names into the name of a process that runs several of them
GROUP_SEPARATOR = "+"

#: niceness of the visualizer in real time (the robots' timers come first)
VIEWER_NICE = 10

#: ``--discovery`` / ``discovery:=`` choice -> ``ROS_AUTOMATIC_DISCOVERY_RANGE``
DISCOVERY = {"localhost": "LOCALHOST", "subnet": "SUBNET"}


@dataclass(frozen=True)
class Process:
    """One process of the run: ``ros2 run formation_control <executable> --ros-args ...``."""

    name: str  # short label (log file name, launch process name)
    executable: str
    parameters: dict = field(default_factory=dict)
    namespace: str = ""  # "" = the root namespace
    required: bool = False
    nice: int = 0  # niceness the process starts with (``nice -n``)


def robot_groups(robot_names: list[str], robots_per_process: int = 1) -> list[list[str]]:
    """The robots of each robot process: ``robots_per_process`` at a time, in order
    (the last group takes the rest).  Raises ``ValueError`` for a count below 1."""
    if isinstance(robots_per_process, bool) or not isinstance(robots_per_process, int):
        raise ValueError(f"robots per process must be an integer, not {robots_per_process!r}")
    if robots_per_process < 1:
        raise ValueError(f"robots per process must be at least 1, not {robots_per_process}")
    k = robots_per_process
    return [list(robot_names[i : i + k]) for i in range(0, len(robot_names), k)]


def run_processes(
    scenario_path: str | Path,
    robot_names: list[str],
    mode: str = "lockstep",
    rate: float = 0.0,
    duration: float = 0.0,
    bag: str | Path | None = None,
    visualize: bool = True,
    robots_per_process: int = 1,
    edge_sensing: str = "positive_end",
) -> list[Process]:
    """The processes of one run, in start order.

    ``rate`` and ``duration`` of 0 mean the scenario's own; ``bag`` (a directory
    that must not exist) adds the recorder, and every node then waits for its
    subscriptions at the start barrier (``expect_recorder``).  The robots'
    names come from the scenario (``robots[*].name``); ``robots_per_process``
    groups them (:func:`robot_groups`).  ``edge_sensing`` (``EDGE_SENSING``) goes
    to every node of the fleet.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
    if edge_sensing not in EDGE_SENSING:
        raise ValueError(
            f"edge sensing must be one of {', '.join(EDGE_SENSING)}, not {edge_sensing!r}"
        )
    groups = robot_groups(robot_names, robots_per_process)
    record = bag is not None
    sc = str(scenario_path)
    common = {
        "scenario": sc,
        "mode": mode,
        "rate": float(rate),
        "expect_recorder": record,
        "expect_visualizer": visualize,
    }
    if edge_sensing != "positive_end":
        common["edge_sensing"] = edge_sensing
    sim_time = mode == "lockstep"
    out: list[Process] = []
    if record:
        out.append(
            Process(
                "recorder",
                "formation_recorder",
                {"output": str(bag), "scenario": sc, "use_sim_time": True},
                required=True,
            )
        )
    out.append(Process("exosystem", "formation_exosystem", {**common, "use_sim_time": sim_time}))
    for group in groups:
        if len(group) == 1:
            name = group[0]
            params, namespace = {"robot_id": name}, f"/{name}"
        else:
            name, params, namespace = GROUP_SEPARATOR.join(group), {"robots": ",".join(group)}, ""
        out.append(
            Process(
                name,
                "formation_robot",
                {**common, **params, "use_sim_time": sim_time},
                namespace=namespace,
            )
        )
    if visualize:
        out.append(
            Process(
                "visualizer",
                "formation_visualizer",
                {"scenario": sc, "use_sim_time": True},
                nice=VIEWER_NICE if mode == "realtime" else 0,
            )
        )
    out.append(
        Process(
            "supervisor",
            "formation_supervisor",
            {**common, "duration": float(duration)},
            required=True,
        )
    )
    return out


def repeated(names: list[str]) -> list[str]:
    """The names that occur more than once in ``names``, sorted."""
    return sorted({n for n in names if names.count(n) > 1})


def select_processes(processes: list[Process], only: str | list[str] | None) -> list[Process]:
    """The processes named in ``only`` (a list, or names separated by commas), in
    start order; ``None`` or empty: all.  Raises ``ValueError`` naming unknown or
    repeated names and the valid ones."""
    if not only:
        return list(processes)
    names = [n.strip() for n in only.split(",")] if isinstance(only, str) else list(only)
    names = [n for n in names if n]
    valid = [p.name for p in processes]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise ValueError(
            f"no process {', '.join(map(repr, unknown))} in this run; "
            f"its processes are {', '.join(valid)}"
        )
    twice = repeated(names)
    if twice:
        raise ValueError(f"process {', '.join(map(repr, twice))} named twice")
    return [p for p in processes if p.name in names]


#: processes a host does not wait for when it has others: a viewer that missed a
#: short run (it discovered the supervisor only after the end) would wait forever
VIEWERS = frozenset({"visualizer"})


def awaited(processes: Iterable) -> set[str]:
    """The processes whose exit (status 0) ends the run on this host: the required
    ones among ``processes`` (anything with ``name`` and ``required``, e.g.
    :class:`Process`) or, when none of them is required, all of them but the
    viewer (:data:`VIEWERS`; unless it is all there is); the rest is then stopped."""
    processes = list(processes)
    required = {p.name for p in processes if p.required}
    names = {p.name for p in processes}
    return required or (names - VIEWERS) or names


def discovery_environment(discovery: str) -> dict[str, str]:
    """The environment of a discovery choice (``localhost`` or ``subnet``, see
    :data:`DISCOVERY`).  Raises ``ValueError`` for another."""
    try:
        return {"ROS_AUTOMATIC_DISCOVERY_RANGE": DISCOVERY[discovery]}
    except KeyError:
        raise ValueError(
            f"discovery must be one of {', '.join(DISCOVERY)}, not {discovery!r}"
        ) from None


def _param_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(float(value))  # always with a '.', so ROS types it as a double
    return str(value) or "''"  # rcl cannot parse an empty value; YAML '' is the empty string


def ros_arguments(process: Process) -> list[str]:
    """The ``--ros-args`` of ``process`` on a command line (namespace remap and ``-p``)."""
    out = ["--ros-args"]
    if process.namespace:
        out += ["-r", f"__ns:={process.namespace}"]
    for key, value in process.parameters.items():
        out += ["-p", f"{key}:={_param_text(value)}"]
    return out
