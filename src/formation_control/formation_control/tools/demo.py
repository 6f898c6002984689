"""``formation_demo``: run the whole formation as separate ROS 2 processes, record, analyze.

    formation_demo [--scenario FILE] [--mode lockstep|realtime] [--rate HZ]
                   [--out DIR] [--duration S] [--no-record]

One process per robot (``formation_robot``), the exosystem, the supervisor
(sim clock and schedule) and the recorder (``DIR/bag``), all started from the
installed package (``<prefix>/lib/formation_control/<exe>``, as ``ros2 run``
resolves them) in one process group of their own, so a terminal Ctrl-C reaches
only the demo, which forwards SIGINT to every child, waits up to
:data:`GRACE` s and SIGKILLs stragglers.  Each child's stdout/stderr go to
``DIR/logs/<name>.{out,err}``; the children's pids are printed (``[demo]
started <name> pid <pid>``) and written to ``DIR/pids.json``.
``FORMATION_DEMO_PROFILE=robot_1[,supervisor...]`` runs those children under
cProfile (``DIR/logs/<name>.prof``).

Progress comes from ``/formation/phase`` and ``/clock`` through a small rclpy
listener node in this process (a one-line bar on a terminal, plain periodic
lines otherwise).  When the supervisor and the recorder have exited, the rest
is stopped and the analysis (:func:`formation_control.tools.analyze.analyze`)
writes ``DIR/{timeseries.csv, metrics.json, figure2.png, paths.png}``.

Exit codes: 0 success, 2 bad arguments, 1 a child failed (one line naming it
and its last stderr line) or the analysis failed, 130/143 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .sim import positive_float

__all__ = ["main", "DemoError", "parse_args", "default_scenario", "executable"]

PKG = "formation_control"
GRACE = 1.5  # s between the forwarded SIGINT and SIGKILL
POLL = 0.05  # s, main loop period
STALL_TIMEOUT = 60.0  # s without sim-time progress (after the first /clock) = stalled
START_TIMEOUT = 120.0  # s until the first /clock message
RECORDER_TIMEOUT = 30.0  # s the recorder may keep running after the supervisor exited


class DemoError(Exception):
    """A failure reported as one line (``formation_demo: <message>``)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # noqa: D102 - one line, exit 2, no usage block
        raise DemoError(message, 2)


# ------------------------------------------------------------------ arguments
def default_scenario() -> Path:
    """The installed ``share/formation_control/config/paper_scenario.yaml`` (or the repo's)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            p = Path(get_package_share_directory(PKG)) / "config" / "paper_scenario.yaml"
            if p.is_file():
                return p
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    here = Path(__file__).resolve()
    for cand in (
        here.parents[2] / "config",
        here.parents[3] / "config" if len(here.parents) > 3 else None,
    ):
        if cand is not None and (cand / "paper_scenario.yaml").is_file():
            return cand / "paper_scenario.yaml"
    return Path("config") / "paper_scenario.yaml"


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(prog="formation_demo", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--scenario", type=Path, default=None, help="scenario YAML (default: the paper scenario)"
    )
    p.add_argument("--mode", default="lockstep", help="lockstep (deterministic) or realtime")
    p.add_argument(
        "--rate", type=positive_float, default=None, help="control rate [Hz] (default: scenario's)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: runs/<timestamp>/)"
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="simulated seconds (default: scenario's)",
    )
    p.add_argument("--no-record", action="store_true", help="no recorder, no bag, no analysis")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    args = p.parse_args(argv)
    if args.mode not in ("lockstep", "realtime"):
        raise DemoError(
            f"argument --mode: invalid choice {args.mode!r} (choose lockstep or realtime)", 2
        )
    return args


MAX_DOMAIN_ID = 232  # the largest domain id whose RTPS ports fit (ROS 2 docs, Fast DDS)


def _validate(args: argparse.Namespace):
    """Load the scenario and check rate/duration/out; returns the Scenario."""
    from formation_control.core.scenario import ScenarioError, load_scenario

    path = args.scenario if args.scenario is not None else default_scenario()
    path = Path(path).expanduser()
    if not path.is_file():
        raise DemoError(f"scenario file {path} does not exist", 2)
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        raise DemoError(f"bad scenario {path}: {exc}", 2) from None
    except Exception as exc:  # noqa: BLE001 - unreadable file, YAML error, ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DemoError(f"cannot load scenario {path}: {first}", 2) from None
    args.scenario = path.resolve()
    if args.rate is None:
        args.rate = float(scenario.rate)
    ratio = args.rate / scenario.log_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise DemoError(
            f"argument --rate: {args.rate:g} Hz must be an integer multiple of the scenario's "
            "log rate "
            f"{scenario.log_rate:g} Hz",
            2,
        )
    if args.duration is None:
        args.duration = float(scenario.schedule.duration)
    domain = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and int(domain) <= MAX_DOMAIN_ID):
        # rcl would start the children anyway; Fast DDS then fails on its port numbers
        raise DemoError(
            f"ROS_DOMAIN_ID={domain!r} is not a usable domain id (an integer "
            f"0-{MAX_DOMAIN_ID}; Fast DDS derives its UDP ports from it)",
            2,
        )
    if args.out is None:
        args.out = Path.cwd() / "runs" / time.strftime("%Y%m%d-%H%M%S")
    args.out = Path(args.out).expanduser().resolve()
    if not args.no_record and (args.out / "bag").exists():
        raise DemoError(f"output {args.out / 'bag'} exists already; choose another --out", 2)
    return scenario


# ------------------------------------------------------------------ children
def executable(name: str) -> list[str]:
    """The command of an installed executable, resolved like ``ros2 run`` does.

    Falls back to ``python -c 'from formation_control.nodes.<m> import main; main()'``
    when the package is not installed (running from source).
    """
    override = os.environ.get("FORMATION_DEMO_LIBEXEC")  # tests: a directory of stand-ins
    if override:
        return [str(Path(override) / name)]
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        try:
            exe = Path(get_package_prefix(PKG)) / "lib" / PKG / name
            if exe.is_file() and os.access(exe, os.X_OK):
                return [str(exe)]
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    module = name.removeprefix("formation_")
    return [sys.executable, "-m", "formation_control.nodes.entry", module]


@dataclass
class Child:
    name: str
    cmd: list[str]
    required: bool = False  # the run is over when every required child has exited
    proc: subprocess.Popen | None = None
    out_path: Path | None = None
    err_path: Path | None = None
    returncode: int | None = None
    files: list = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.proc.pid if self.proc else -1

    def poll(self) -> int | None:
        if self.proc is not None and self.returncode is None:
            self.returncode = self.proc.poll()
        return self.returncode

    def last_stderr_line(self) -> str:
        for path in (self.err_path, self.out_path):
            try:
                lines = [
                    ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()
                ]
            except (OSError, AttributeError):
                continue
            if lines:
                return lines[-1]
        return "(no output)"


def _pdeathsig():
    """Child side (preexec): die with SIGTERM if the demo itself dies (Linux only)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001
        pass


def _batch_child():
    """Child side (preexec) of a lockstep run: :func:`_pdeathsig` and ``SCHED_BATCH``.

    Lockstep processes only wait for each other's data, never for the wall clock;
    as batch tasks (inherited by Fast DDS's threads) a wake-up does not preempt the
    process that is computing (measured: ≈ 10-15 % higher real-time factor on two
    cores, docs/design.md).  Real-time runs keep the default policy.
    """
    _pdeathsig()
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass


class ProcessGroup:
    """The children, all in one process group (the first child's pid)."""

    def __init__(self, log_dir: Path, batch: bool = False):
        self.log_dir = log_dir
        self.children: list[Child] = []
        self.pgid: int | None = None
        self.batch = batch  # start the children as SCHED_BATCH tasks (lockstep)

    def start(self, child: Child, env: dict) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        child.out_path = self.log_dir / f"{child.name}.out"
        child.err_path = self.log_dir / f"{child.name}.err"
        out = open(child.out_path, "wb")  # noqa: SIM115 - closed in close()
        err = open(child.err_path, "wb")  # noqa: SIM115
        child.files = [out, err]
        child.proc = subprocess.Popen(
            child.cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            env=env,
            process_group=0 if self.pgid is None else self.pgid,
            preexec_fn=_batch_child if self.batch else _pdeathsig,
            close_fds=True,
        )
        if self.pgid is None:
            self.pgid = child.proc.pid
        self.children.append(child)

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.poll() is None]

    def signal_all(self, sig: int) -> None:
        if self.pgid is not None:
            try:
                os.killpg(self.pgid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        for c in self.alive():  # in case one left the group
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def stop(self, grace: float = GRACE, children: list[Child] | None = None) -> None:
        """SIGINT (to ``children`` or all), wait up to ``grace`` s, SIGKILL the rest; reap all."""
        targets = [
            c for c in (children if children is not None else self.children) if c.poll() is None
        ]
        if children is None:
            if targets:
                self.signal_all(signal.SIGINT)
        else:
            for c in targets:
                try:
                    c.proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(c.poll() is None for c in targets):
            time.sleep(0.02)
        for c in targets:
            if c.poll() is None:
                try:
                    c.proc.kill()
                except ProcessLookupError:
                    pass
        if children is None and self.pgid is not None:
            try:  # grandchildren, if any
                os.killpg(self.pgid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        for c in targets:
            try:
                c.returncode = c.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def close(self) -> None:
        for c in self.children:
            for f in c.files:
                try:
                    f.close()
                except OSError:
                    pass


# ------------------------------------------------------------------ progress
class Progress:
    """One-line bar on a TTY, plain lines every ``period`` s otherwise."""

    def __init__(self, total: float, stream=None, quiet: bool = False, period: float = 2.0):
        self.total = total
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.quiet = quiet
        self.period = period
        self.start = time.monotonic()
        self._last_print = -1e9
        self._last_text = ""
        self._open_line = False

    def update(self, t: float | None, phase: str | None, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        wall = now - self.start
        tt = t if t is not None else 0.0
        frac = min(tt / self.total, 1.0) if self.total > 0 else 1.0
        rtf = tt / wall if wall > 0 else 0.0
        ph = phase or "waiting"
        if self.tty:
            if not force and now - self._last_print < 0.1:
                return
            width = 30
            fill = int(round(frac * width))
            text = (
                f"\r[{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}%"
                f"  t={tt:7.3f}/{self.total:g}s"
                f"  {ph:<10s} wall {wall:6.1f}s  RTF {rtf:5.2f}"
            )
            self.stream.write(text)
            self.stream.flush()
            self._open_line = True
        else:
            if not force and now - self._last_print < self.period:
                return
            self.stream.write(
                f"[demo] t={tt:.3f}/{self.total:g} s ({100 * frac:.0f}%) phase={ph}"
                f" wall={wall:.1f} s RTF={rtf:.2f}\n"
            )
            self.stream.flush()
        self._last_print = now

    def newline(self) -> None:
        if self._open_line:
            self.stream.write("\n")
            self.stream.flush()
            self._open_line = False


class Listener:
    """A tiny rclpy node: latest ``/clock`` (raw CDR, not deserialized) and the phase."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("formation_demo_monitor", context=self.context)
        self.t: float | None = None
        self.phase: str | None = None
        self.phases: list[str] = []
        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.node.create_subscription(String, "/formation/phase", self._on_phase, latched)
        # best effort, keep-last 1: never back-pressures the supervisor's reliable /clock
        clock_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT
        )
        self.node.create_subscription(Clock, "/clock", self._on_clock, clock_qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_phase(self, msg) -> None:  # noqa: ANN001
        self.phase = msg.data
        if not self.phases or self.phases[-1] != msg.data:
            self.phases.append(msg.data)

    def _on_clock(self, raw: bytes) -> None:
        # CDR: 4-byte encapsulation header, int32 sec, uint32 nanosec
        if len(raw) >= 12:
            sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
            self.t = sec + 1e-9 * nsec

    def spin_once(self, timeout: float) -> None:
        try:
            self.executor.spin_once(timeout_sec=timeout)
        except Exception:  # noqa: BLE001 - context shut down
            time.sleep(timeout)

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
            self._rclpy.shutdown(context=self.context)
        except Exception:  # noqa: BLE001
            pass


# ------------------------------------------------------------------ run
class _Signals:
    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ANN001
        if self.received is None:
            self.received = signum

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _children(args, scenario) -> list[Child]:
    """The run's processes (:func:`~formation_control.contract.processes.run_processes`)."""
    from formation_control.contract.processes import ros_arguments, run_processes

    procs = run_processes(
        args.scenario,
        [r.name for r in scenario.robots],
        mode=args.mode,
        rate=float(args.rate),
        duration=float(args.duration),
        bag=None if args.no_record else args.out / "bag",
    )
    return [Child(p.name, executable(p.executable) + ros_arguments(p), p.required) for p in procs]


def _say(text: str, stream=None) -> None:
    stream = stream or sys.stdout
    stream.write(text + "\n")
    stream.flush()


def run(args, scenario) -> int:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # our listener too
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")  # child logs reach the files at once
    args.out.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup(args.out / "logs", batch=args.mode == "lockstep")
    sigs = _Signals()
    sigs.install()
    listener = None
    progress = Progress(args.duration, quiet=args.quiet)
    try:
        _say(
            f"[demo] scenario {args.scenario} ({scenario.n_robots} robots), mode {args.mode}, "
            f"rate {args.rate:g} Hz, duration {args.duration:g} s, "
            f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}, output {args.out}"
        )
        profiled = {n for n in os.environ.get("FORMATION_DEMO_PROFILE", "").split(",") if n}
        for child in _children(args, scenario):
            if sigs.received:
                break
            if child.name in profiled:  # python -m cProfile -o logs/<name>.prof <exe> ...
                prof = group.log_dir / f"{child.name}.prof"
                group.log_dir.mkdir(parents=True, exist_ok=True)
                exe = child.cmd[0] if child.cmd[0] != sys.executable else None
                if exe is not None:
                    child.cmd = [sys.executable, "-m", "cProfile", "-o", str(prof)] + child.cmd
            group.start(child, env)
            _say(f"[demo] started {child.name} pid {child.pid}")
        (args.out / "pids.json").write_text(
            json.dumps(
                {"demo": os.getpid(), "pgid": group.pgid, **{c.name: c.pid for c in group.children}}
            )
            + "\n"
        )
        if not sigs.received:
            try:
                listener = Listener()
            except Exception as exc:  # noqa: BLE001 - progress is optional
                _say(f"[demo] no progress display: {exc}", sys.stderr)
        waited_for = {c.name for c in group.children if c.required}
        started = time.monotonic()
        last_t, last_change = None, time.monotonic()
        sup_done_at = None
        first_clock = None
        while True:
            if sigs.received:
                break
            if listener is not None:
                listener.spin_once(POLL)
            else:
                time.sleep(POLL)
            t = listener.t if listener else None
            phase = listener.phase if listener else None
            progress.update(t, phase)
            now = time.monotonic()
            if t != last_t:
                last_t, last_change = t, now
                if first_clock is None:
                    first_clock = now
            # failures
            sup_done = any(c.name == "supervisor" and c.poll() is not None for c in group.children)
            for c in group.children:
                rc = c.poll()
                if rc is None:
                    continue
                if rc != 0 and not (c.name not in waited_for and (sup_done or phase == "finished")):
                    progress.newline()
                    group.stop()
                    raise DemoError(
                        f"{c.name} (pid {c.pid}) exited with code {rc}: {c.last_stderr_line()}"
                    )
            if all(c.poll() is not None for c in group.children if c.name in waited_for):
                break
            if sup_done and sup_done_at is None:
                sup_done_at = now
            if sup_done_at is not None and now - sup_done_at > RECORDER_TIMEOUT:
                rec = [c for c in group.alive() if c.name == "recorder"]
                _say(
                    f"[demo] recorder still running {RECORDER_TIMEOUT:g} s after the supervisor; "
                    "stopping it",
                    sys.stderr,
                )
                group.stop(grace=10.0, children=rec)
                sup_done_at = now
            if last_t is None and now - started > START_TIMEOUT:
                progress.newline()
                group.stop()
                raise DemoError(f"no /clock after {START_TIMEOUT:g} s; see {group.log_dir}")
            if last_t is not None and phase != "finished" and now - last_change > STALL_TIMEOUT:
                progress.newline()
                group.stop()
                raise DemoError(
                    f"simulated time stuck at {last_t:.3f} s for {STALL_TIMEOUT:g} s; "
                    f"see {group.log_dir}"
                )
        if sigs.received:
            progress.newline()
            name = signal.Signals(sigs.received).name
            alive = group.alive()
            _say(f"[demo] {name}: stopping {len(alive)} processes", sys.stderr)
            group.stop()
            for c in alive:
                if c.returncode != 0:
                    _say(
                        f"[demo] {c.name} (pid {c.pid}) exited with code {c.returncode} "
                        "while stopping",
                        sys.stderr,
                    )
            return 128 + sigs.received
        progress.update(
            listener.t if listener else args.duration,
            listener.phase if listener else "finished",
            force=True,
        )
        progress.newline()
        end = time.monotonic()
        startup = (first_clock if first_clock is not None else end) - progress.start
        wall = end - (first_clock if first_clock is not None else progress.start)
        group.stop()  # robots and exosystem (they may already have exited)
    finally:
        if listener is not None:
            listener.close()
        if group.alive():
            group.stop()
        group.close()
    if sigs.received:  # arrived while stopping
        return 128 + sigs.received
    sim_t = args.duration
    _say(
        f"[demo] run finished: {sim_t:g} s simulated in {wall:.2f} s wall "
        f"(RTF {sim_t / wall:.3f}, {sim_t * args.rate / wall:.0f} steps/s; "
        f"startup {startup:.1f} s before the first /clock)"
    )
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
    _say(
        f"[demo] CPU of the children: {cpu.ru_utime + cpu.ru_stime:.1f} s "
        f"(user {cpu.ru_utime:.1f} s, system {cpu.ru_stime:.1f} s, start-up included)"
    )
    if args.no_record:
        _say("[demo] --no-record: no bag, no analysis")
        return 0
    try:
        return _analyze(args, scenario, sigs)
    finally:
        sigs.restore()


def _analyze(args, scenario, sigs) -> int:
    bag = args.out / "bag"
    _say(f"[demo] analyzing {bag}")
    try:
        from formation_control.tools.analyze import analyze
    except ImportError as exc:
        raise DemoError(f"analysis unavailable: {exc}") from None
    try:
        result = analyze(bag, args.out, scenario)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - one line, the bag stays for formation_analyze
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DemoError(f"analysis of {bag} failed: {type(exc).__name__}: {first}") from None
    if sigs.received:
        return 128 + sigs.received
    _say(f"[demo] outputs in {args.out}:")
    for name in ("bag", "timeseries.csv", "metrics.json", "figure2.png", "paths.png", "logs"):
        p = args.out / name
        if p.exists():
            _say(f"  {p}")
    _headline(args.out, scenario, result)
    return 0


def _headline(out: Path, scenario, result) -> None:
    try:
        from formation_control.core.simulation import fleet_norms

        fn = fleet_norms(scenario, result.q, result.nu, result.u, result.d)
        e = fn["formation_error"]
        _say(
            f"[demo] formation error |z~|: initial {e[0]:.4g}, final {e[-1]:.4g} "
            f"({100 * e[-1] / e[0] if e[0] > 0 else 0:.3g}% of initial), samples {len(e)}"
        )
    except Exception:  # noqa: BLE001
        pass
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return
    flat = {
        k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
    }
    for key, sub in metrics.items():  # one level of nested metric groups, not the counts
        if isinstance(sub, dict) and "count" not in key:
            flat.update(
                {
                    f"{key}.{k}": v
                    for k, v in sub.items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)
                }
            )
    if flat:
        _say("[demo] metrics: " + ", ".join(f"{k}={v:.4g}" for k, v in list(flat.items())[:12]))


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        scenario = _validate(args)
        return run(args, scenario)
    except DemoError as exc:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.stderr.write(f"formation_demo: {'error: ' if exc.code == 2 else ''}{exc}\n")
        sys.stderr.flush()
        return exc.code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
