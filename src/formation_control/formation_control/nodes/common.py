"""Shared pieces of the formation nodes: topic names, QoS, the schedule, graph counts, main().

Topic contract: docs/design.md ("ROS graph").  ``expected_subscribers`` gives,
from the scenario graph alone, how many subscriptions each contract topic must
be matched with before step-0 data are published (the start barrier) and
before the supervisor declares the graph complete.
"""

from __future__ import annotations

import gc
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from formation_control.core.scenario import Scenario, ScenarioError, load_scenario
from formation_control.core.simulation import step_index

__all__ = [
    "ConfigError",
    "QOS_DATA",
    "QOS_DIST",
    "QOS_LATCHED",
    "QOS_CLOCK",
    "Schedule",
    "MODES",
    "topic_odom",
    "topic_control",
    "topic_disturbance",
    "topic_estimates",
    "topic_edge",
    "expected_subscribers",
    "make_executor",
    "print_help",
    "robot_identity",
    "run_nodes",
    "wants_help",
    "use_fastdds_profile",
    "FASTDDS_PROFILE",
]

MODES = ("lockstep", "realtime")
TOPIC_SCHEDULE = "/formation/schedule"
TOPIC_PHASE = "/formation/phase"

QOS_DATA = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
QOS_DIST = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
QOS_LATCHED = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
QOS_CLOCK = QoSProfile(
    depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)


class ConfigError(Exception):
    """Bad node configuration; main() prints it as one line and exits non-zero."""


def topic_odom(name: str) -> str:
    return f"/{name}/odom"


def topic_control(name: str) -> str:
    return f"/{name}/control"


def topic_disturbance(name: str) -> str:
    return f"/{name}/disturbance"


def topic_estimates(name: str) -> str:
    return f"/{name}/estimates"


def topic_edge(l: int) -> str:
    """Topic of edge ``l`` (0-based index; topics are 1-based)."""
    return f"/formation/edge_{l + 1}"


# --------------------------------------------------------------------- schedule
def _read_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except OSError:
        return ""


@dataclass
class Schedule:
    """What the supervisor announces on /formation/schedule (JSON)."""

    mode: str
    rate: float
    log_rate: float
    duration: float
    mismatch_time: float
    adaptation_time: float
    n_steps: int  # K = round(duration * rate)
    k_mismatch: int
    k_adaptation: int
    log_every: int
    adaptation: bool = True
    start_time: float = 0.0  # realtime without use_sim_time: system time of step 0 [s]
    scenario_path: str = ""
    scenario_yaml: str = ""  # the scenario file's text, so a bag is self-contained

    @classmethod
    def from_scenario(cls, sc: Scenario, mode: str, rate: float, duration: float) -> Schedule:
        ratio = rate / sc.log_rate
        every = int(round(ratio))
        if every < 1 or abs(ratio - every) > 1e-9:
            raise ConfigError(
                f"rate {rate:g} Hz must be an integer multiple of the log rate {sc.log_rate:g} Hz"
            )
        return cls(
            mode=mode,
            rate=float(rate),
            log_rate=float(sc.log_rate),
            duration=float(duration),
            mismatch_time=float(sc.schedule.mismatch_time),
            adaptation_time=float(sc.schedule.adaptation_time),
            n_steps=int(round(duration * rate)),
            k_mismatch=step_index(sc.schedule.mismatch_time, rate),
            k_adaptation=step_index(sc.schedule.adaptation_time, rate),
            log_every=every,
            scenario_path=str(sc.path),
            scenario_yaml=_read_text(sc.path),
        )

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Schedule | None:
        try:
            d = json.loads(text)
            return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})
        except (ValueError, TypeError, KeyError):
            return None


# --------------------------------------------------------------- graph counts
def odom_readers(sc: Scenario, i: int) -> list[int]:
    """Robots whose plant reads robot ``i``'s odom (positive ends of its negative edges)."""
    g = sc.graph
    return sorted({int(g.positive[l]) for l in range(g.n_edges) if int(g.negative[l]) == i})


def expected_subscribers(
    sc: Scenario, recorder: bool, intra_process: bool = True
) -> dict[str, int]:
    """Minimum matched DDS subscriptions per contract topic (``+1`` each with the recorder).

    With ``intra_process`` a robot's own odom and control and the edges it owns
    reach its other node in-process, so they have one DDS subscriber fewer.
    """
    rec = 1 if recorder else 0
    own = 0 if intra_process else 1
    out: dict[str, int] = {}
    for i, r in enumerate(sc.robots):
        out[topic_odom(r.name)] = own + len(odom_readers(sc, i)) + rec
        out[topic_control(r.name)] = own + rec
        out[topic_disturbance(r.name)] = 1 + rec
        out[topic_estimates(r.name)] = 1 + rec  # supervisor (+ recorder)
    for l in range(sc.graph.n_edges):
        out[topic_edge(l)] = 1 + own + rec
    return out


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

    The per-step code allocates many small arrays; with the default thresholds
    the collector ran every few steps over the ~10^5 objects of rclpy, numpy and
    scipy (measured: 11 % of a robot process's CPU in ``gc_collect_main``).
    Freezing them and collecting the young generation less often removes that.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(20000, 20, 20)


# -------------------------------------------------------------------- executor
def make_executor():
    """rclpy's EventsExecutor if available, else a SingleThreadedExecutor."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except Exception:  # noqa: BLE001 - not in this rclpy build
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

    def install(self, future) -> None:  # noqa: ANN001
        import signal

        self._future = future
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, _frame) -> None:  # noqa: ANN001
        if self.received is None:
            self.received = signum
        if self._future is not None and not self._future.done():
            self._future.set_result("signal")

    def restore_exit(self) -> None:
        """After spinning: a further signal ends the process at once with status 0."""
        import signal

        def _exit(_signum, _frame):  # noqa: ANN001
            raise SystemExit(0)

        for sig in self._old:
            signal.signal(sig, _exit)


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
        stop.install(done)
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
            except Exception:  # noqa: BLE001
                pass
        if rclpy.ok():
            rclpy.try_shutdown()


# ------------------------------------------------------------- robot identity
def _ros_arg_pairs(args) -> list[tuple[str, str]]:
    """``(flag, value)`` pairs of the ``--ros-args`` sections of a command line."""
    argv = list(sys.argv if args is None else args)
    out = []
    inside = False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif (
            inside
            and a in ("-r", "--remap", "-p", "--param", "--params-file")
            and i + 1 < len(argv)
        ):
            out.append((a, argv[i + 1]))
            i += 1
        i += 1
    return out


def robot_identity(args=None, node_name: str = "plant") -> tuple[str, str]:
    """``(robot_id, namespace)`` of ``formation_robot`` from its command line.

    The robot is named by its ROS namespace (``-r __ns:=/robot_1``, what a launch
    file's ``namespace=`` gives) or by ``-p robot_id:=robot_1`` (also from a
    ``/**:`` entry of a ``--params-file``); with both they must agree.  Node-keyed
    parameter entries (``/robot_1/plant:``) then apply as usual.
    """
    import yaml

    ns = None
    rid = None
    for flag, value in _ros_arg_pairs(args):
        if flag in ("-r", "--remap"):
            key, _, target = value.partition(":=")
            if key in ("__ns", f"{node_name}:__ns"):
                ns = target
        elif flag in ("-p", "--param"):
            key, _, target = value.partition(":=")
            if key in ("robot_id", f"{node_name}:robot_id"):
                rid = yaml.safe_load(target) if target else ""
        else:
            try:
                with open(value, encoding="utf-8") as fh:
                    data = yaml.safe_load(fh) or {}
            except (OSError, yaml.YAMLError):
                continue  # rcl reports an unreadable parameter file itself
            for key in ("/**", "**"):
                entry = data.get(key) if isinstance(data, dict) else None
                params = entry.get("ros__parameters") if isinstance(entry, dict) else None
                if isinstance(params, dict) and "robot_id" in params:
                    rid = params["robot_id"]
    if rid is not None and not isinstance(rid, str):
        raise ConfigError(f"parameter 'robot_id' must be a string, not {rid!r}")
    if ns is not None:
        ns = "/" + ns.strip("/")
        from_ns = ns.rsplit("/", 1)[-1]
        if rid and rid != from_ns:
            raise ConfigError(f"parameter robot_id {rid!r} does not match the namespace {ns!r}")
        if not from_ns:
            raise ConfigError("the namespace must name the robot, e.g. -r __ns:=/robot_1")
        return from_ns, ns
    if not rid:
        raise ConfigError(
            "which robot? give its namespace (--ros-args -r __ns:=/robot_1) or -p robot_id:=robot_1"
        )
    return rid, f"/{rid}"
