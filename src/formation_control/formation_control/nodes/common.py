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

from formation_control.contract.signals import STOP_SIGNALS, ignore_repeats
from formation_control.contract.topics import MODES, QosSpec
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
    "run_node",
    "run_nodes",
    "settle_heap",
    "wants_help",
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
    try:
        check_run_bounds(rate=rate or None)
    except ScenarioError as exc:
        raise ConfigError(f"parameter {exc}") from None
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


class StopSignals:
    """SIGINT/SIGTERM while spinning: resolve the run's future and let spinning end.

    Nothing else happens in the handler: the context stays valid until every node
    (with its timers and publishers) is destroyed, so no callback can publish into
    a shut-down context (rclpy's own handlers shut the context down at once, from
    the signal, while a callback may still be publishing: ``Failed to publish:
    publisher's context is invalid``).
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._future = None
        self._old: dict = {}

    def install(self, future=None) -> None:
        """Take the stop signals from now on; ``future`` (or a later :meth:`attach`) is
        resolved by the first one."""
        import signal

        self._future = future
        for sig in STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, self._handler)

    def attach(self, future) -> None:
        """Resolve ``future`` on a stop signal (at once if one came already)."""
        self._future = future
        if self.received is not None and not future.done():
            future.set_result("signal")

    def _handler(self, signum, _frame) -> None:
        if self.received is None:
            self.received = signum
            ignore_repeats()
        if self._future is not None and not self._future.done():
            self._future.set_result("signal")

    def restore_exit(self) -> None:
        """After spinning: SIGINT stays ignored once one came (repeats are the
        terminal's and the launch system's copies); SIGTERM ends the process at
        once with status 0."""
        import signal

        def _exit(_signum, _frame):
            raise SystemExit(0)

        signal.signal(signal.SIGTERM, _exit)
        if self.received is None:
            signal.signal(signal.SIGINT, _exit)


SPIN_SLICE = 0.1  # s: the Python signal handler runs between slices at the latest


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
    return 2.  SIGINT/SIGTERM resolve the done future (:class:`StopSignals`),
    so spinning ends normally, every node is destroyed, then the context is
    shut down; the status is 0.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    use_fastdds_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    stop = StopSignals()
    # from here on a stop signal is only recorded: the nodes are built completely (a
    # SystemExit raised inside an import or an rclpy call would not be clean), then
    # spinning ends at once and they are destroyed
    stop.install()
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
        stop.attach(done)
        try:
            while rclpy.ok() and not done.done():
                executor.spin_until_future_complete(done, timeout_sec=SPIN_SLICE)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        stop.restore_exit()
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
