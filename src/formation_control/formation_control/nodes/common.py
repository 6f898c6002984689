"""Shared pieces of the formation nodes: QoS profiles, parameter checks, process set-up, main().

The topic contract (names, types, QoS as plain data, ``expected_subscribers``,
the announced :class:`~formation_control.contract.Schedule`) is
:mod:`formation_control.contract`; :func:`qos_profile` turns its
:class:`~formation_control.contract.QosSpec` into rclpy's ``QoSProfile``.
"""

from __future__ import annotations

import gc
import os
import sys
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from formation_control.contract.topics import MODES, QosSpec
from formation_control.core.scenario import Scenario, ScenarioError, load_scenario

__all__ = [
    "ConfigError",
    "EXECUTORS",
    "qos_profile",
    "load_checked_scenario",
    "check_mode",
    "resolve_rate",
    "make_executor",
    "run_node",
    "run_nodes",
    "settle_heap",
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
def load_checked_scenario(path: str) -> Scenario:
    if not path:
        raise ConfigError("parameter 'scenario' is required (path to a scenario YAML)")
    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read scenario {path!r}: {exc.strerror or exc}") from None


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ConfigError(f"parameter 'mode' must be one of {', '.join(MODES)}, not {mode!r}")
    return mode


def resolve_rate(rate: float, sc: Scenario) -> float:
    rate = float(rate)
    if rate < 0 or rate != rate:
        raise ConfigError(f"parameter 'rate' must be >= 0 (0 = scenario's), not {rate}")
    return rate or float(sc.rate)


# ------------------------------------------------------------- process set-up
FASTDDS_PROFILE = Path(__file__).with_name("fastdds_profile.xml")
_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def use_fastdds_profile(env=None) -> str | None:
    """Point Fast DDS at the package's writer-timing profile unless the user chose one.

    Must run before ``rclpy.init`` (Fast DDS reads the variable when it starts).
    A user's ``FASTRTPS_DEFAULT_PROFILES_FILE`` (even empty) is left alone.
    Returns the profile in force, if any.  See ``fastdds_profile.xml``.
    """
    env = os.environ if env is None else env
    for var in _PROFILE_VARS:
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


def run_node(prog: str, make_node, args=None) -> int:
    """``main`` of a one-node executable: run ``make_node()`` until it reports finished."""
    from rclpy.task import Future

    def build():
        node = make_node()
        done = Future()
        node.on_finished = lambda: done.done() or done.set_result("finished")
        return [node], done

    return run_nodes(prog, build, args)


def run_nodes(prog: str, build, args=None) -> int:
    """Common ``main``: init, ``build() -> (nodes, done_future)``, spin, clean shutdown.

    Configuration errors (:class:`ConfigError`) print one line on stderr and
    return 2.  SIGINT/SIGTERM resolve the done future, so spinning ends
    normally and every node is destroyed.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    use_fastdds_profile()
    # rclpy's own SIGINT/SIGTERM handlers (C level): they shut the context down, which
    # wakes the executor even inside C++ spin (a Python-level handler would not run there).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.ALL)
    nodes = []
    try:
        try:
            nodes, done = build()
        except ConfigError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2

        settle_heap()
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        try:
            while rclpy.ok() and not done.done():
                executor.spin_until_future_complete(done, timeout_sec=1.0)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        for n in nodes:
            closer = getattr(n, "report", None)
            if closer is not None:
                closer()
        return 0
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:
                pass
        if rclpy.ok():
            rclpy.try_shutdown()
