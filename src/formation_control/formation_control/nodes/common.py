"""Shared pieces of the formation nodes: QoS profiles, parameter checks, process set-up,
executors and ``--help`` (how a node process lives and ends: :mod:`.lifecycle`).

The topic contract (names, types, QoS as plain data, ``expected_subscribers``,
the announced :class:`~formation_control.contract.Schedule`) is
:mod:`formation_control.contract`; :func:`qos_profile` turns its
:class:`~formation_control.contract.QosSpec` into rclpy's ``QoSProfile``.
"""

from __future__ import annotations

import gc
import os
import sys

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from formation_control.contract.discovery import FASTDDS_PROFILE, PROFILE_VARS
from formation_control.contract.topics import EDGE_SENSING, MODES, QosSpec
from formation_control.core.scenario import (
    Scenario,
    ScenarioError,
    check_run_bounds,
    load_scenario,
)

__all__ = [
    "ConfigError",
    "EXECUTORS",
    "qos_profile",
    "load_checked_scenario",
    "check_mode",
    "resolve_rate",
    "make_executor",
    "print_help",
    "settle_heap",
    "wants_help",
    "run_bound_param",
    "use_fastdds_profile",
    "FASTDDS_PROFILE",
]


class ConfigError(Exception):
    """Bad node configuration; main() prints it as one line and exits non-zero."""


def qos_profile(spec: QosSpec) -> QoSProfile:
    """rclpy's ``QoSProfile`` of a contract QoS (keep-last ``depth``)."""
    reliability = ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT
    if spec.transient_local:
        return QoSProfile(
            depth=spec.depth,
            history=HistoryPolicy.KEEP_LAST,
            reliability=reliability,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
    return QoSProfile(depth=spec.depth, history=HistoryPolicy.KEEP_LAST, reliability=reliability)


# ------------------------------------------------------------------ parameters
#: the scenarios this process has loaded: (absolute path, mtime, size) -> Scenario
_LOADED: dict[tuple[str, int, int], Scenario] = {}


def load_checked_scenario(path: str) -> Scenario:
    """The scenario file ``path``, loaded once per process: a robot's plant and controller
    (and every node of an in-process fleet) naming the same unchanged file share one
    :class:`~formation_control.core.scenario.Scenario` (the nodes only read it)."""
    if not path:
        raise ConfigError("parameter 'scenario' is required (path to a scenario YAML)")
    try:
        st = os.stat(path)
        key = (os.path.abspath(path), st.st_mtime_ns, st.st_size)
    except OSError:
        key = None  # load_scenario says why
    if key is not None and key in _LOADED:
        return _LOADED[key]
    try:
        sc = load_scenario(path)
        if key is not None:
            _LOADED[key] = sc
        return sc
    except ScenarioError as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read scenario {path!r}: {exc.strerror or exc}") from None


def check_edge_sensing(value: str, intra_process: bool) -> str:
    if value not in EDGE_SENSING:
        raise ConfigError(
            f"parameter 'edge_sensing' must be one of {', '.join(EDGE_SENSING)}, not {value!r}"
        )
    if value == "both_ends" and not intra_process:
        raise ConfigError(
            "parameter 'edge_sensing' both_ends needs intra_process (each plant hands its "
            "edges to its own controller in-process)"
        )
    return value


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ConfigError(f"parameter 'mode' must be one of {', '.join(MODES)}, not {mode!r}")
    return mode


def run_bound_param(name: str, value: float, zero: str = "") -> float:
    """Parameter ``name`` (``rate`` or ``duration``): >= 0 and within the scenario
    schema's run bounds (``check_run_bounds``); 0 means ``zero`` (named in the error)."""
    value = float(value)
    if value < 0 or value != value:
        hint = f" (0 = {zero})" if zero else ""
        raise ConfigError(f"parameter '{name}' must be >= 0{hint}, not {value}")
    try:
        check_run_bounds(**{name: value or None})
    except ScenarioError as exc:
        raise ConfigError(f"parameter {exc}") from None
    return value


def resolve_rate(rate: float, sc: Scenario) -> float:
    return run_bound_param("rate", rate, "scenario's") or float(sc.rate)


# ------------------------------------------------------------- process set-up
def use_fastdds_profile(env=None) -> str | None:
    """Point Fast DDS at the package's writer-timing profile unless the user chose one.

    Must run before ``rclpy.init`` (Fast DDS reads the variable when it starts).
    A user's ``FASTRTPS_DEFAULT_PROFILES_FILE`` (even empty) is left alone.
    Returns the profile in force, if any.  See ``fastdds_profile.xml``.
    """
    env = os.environ if env is None else env
    for var in PROFILE_VARS:
        if var in env:
            return env[var] or None
    if not FASTDDS_PROFILE.is_file():
        return None
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)
    return str(FASTDDS_PROFILE)


def settle_heap() -> None:
    """After start-up: move every object alive now out of the cyclic GC's reach.

    The per-step code allocates many small objects; with the default thresholds
    the collector would run every few steps over the long-lived objects of rclpy,
    numpy and scipy.  Freezing them and collecting the young generation less
    often keeps it off the step path (docs/performance.md has the figures).
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(20000, 20, 20)


# -------------------------------------------------------------------- executor
EXECUTORS = ("events", "single")


def make_executor(kind: str = "events"):
    """rclpy's EventsExecutor (``kind="events"``, if this rclpy has one), else a
    SingleThreadedExecutor (also for ``kind="single"``)."""
    if kind not in EXECUTORS:
        raise ConfigError(f"executor must be 'events' or 'single', not {kind!r}")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except Exception:  # not in this rclpy build
            pass
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def wants_help(args=None) -> bool:
    """``-h``/``--help`` among the program's own arguments (before ``--ros-args``)."""
    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    return "-h" in argv or "--help" in argv


def print_help(prog: str, summary: str, params: dict, stream=None) -> int:
    """The ``--help`` text: usage and every parameter with its default and description."""
    stream = stream or sys.stdout
    lines = [
        f"usage: ros2 run formation_control {prog} --ros-args [-r __ns:=NS] "
        "[-p NAME:=VALUE ...] [--params-file FILE]",
        "",
        summary.strip(),
        "",
        "parameters (read-only once the node runs; rclpy's use_sim_time as well):",
    ]
    width = max(len(n) for n in params)
    for name, (default, desc) in params.items():
        kind = type(default).__name__ if not isinstance(default, list) else "string array"
        kind = {"float": "double", "int": "integer", "str": "string", "bool": "bool"}.get(
            kind, kind
        )
        lines.append(f"  {name:<{width}}  {kind}, default {default!r}: {desc}")
    stream.write("\n".join(lines) + "\n")
    return 0
