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

from formation_control.core.scenario import (
    Scenario,
    ScenarioError,
    check_run_bounds,
    load_scenario,
)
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
    "run_nodes",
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
            except Exception:  # noqa: BLE001
                pass
        if rclpy.ok():
            rclpy.try_shutdown()
