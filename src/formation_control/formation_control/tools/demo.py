"""``formation_demo``: run the whole formation as separate ROS 2 processes, record, analyze.

    formation_demo [--scenario FILE] [--mode lockstep|realtime] [--rate HZ]
                   [--out DIR] [--duration S] [--no-record]
                   [--only NAMES] [--discovery localhost|subnet]
                   [--robots-per-process K] [--exec]

One process per robot (``formation_robot``; ``--robots-per-process K``: K
robots per process), the exosystem, the supervisor
(sim clock and schedule) and the recorder (``DIR/bag``), all started from the
installed package (``<prefix>/lib/formation_control/<exe>``, as ``ros2 run``
resolves them) in one process group of their own, so a terminal Ctrl-C reaches
only the demo, which forwards SIGINT to every child, waits up to
:data:`~.process_group.GRACE` s (the recorder, closing its bag,
:data:`~.process_group.RECORDER_GRACE` s) and SIGKILLs stragglers
(:mod:`.process_group`).
The node processes are forks of the demo, which imports their modules once before
(:mod:`.forked`); ``--exec`` execs each installed executable instead.
Each child's stdout/stderr go to
``DIR/logs/<name>.{out,err}``; the children's pids are printed (``[demo]
started <name> pid <pid>``) and written to ``DIR/pids.json``.
``FORMATION_DEMO_PROFILE=robot_1[,supervisor...]`` runs those children under
cProfile (``DIR/logs/<name>.prof``).

Progress comes from ``/formation/phase`` and ``/clock`` through a small rclpy
listener node in this process (:mod:`.progress`) (a one-line bar on a terminal, plain periodic
lines otherwise).  The run's wall time and its start-up (launch to the first
``/clock``, printed with the children's CPU time by then) count from the start the
supervisor announces (the schedule's ``start_time``, latched: the listener may
discover the run late), or, with the supervisor on another host, from the first
``/clock`` the listener gets.  When the supervisor and the recorder have exited, the rest
is stopped and the analysis (:func:`formation_control.tools.analyze.analyze`)
writes ``DIR/{timeseries.csv, metrics.json, figure2.png, paths.png}``; a Ctrl-C
during the analysis stops it at once (the bag stays for ``formation_analyze``).

On several hosts, each host runs ``formation_demo --only <its processes>
--discovery subnet`` with the same other arguments
(:func:`~formation_control.contract.processes.select_processes`); a host waits
for its own required processes (or, with none, for all of its own but the
visualizer) and
analyses the bag only if it runs the recorder.

Exit codes: 0 success, 2 bad arguments, 1 a child failed (one line naming it
and its last stderr line) or the analysis failed, 130/143 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import sys
import time
from pathlib import Path

from formation_control.contract.discovery import fleet_profile_environment
from formation_control.contract.processes import (
    awaited,
    discovery_environment,
    ros_arguments,
    run_processes,
    select_processes,
)
from formation_control.contract.signals import PROFILE_OUT

from .demo_args import DemoError, default_scenario, parse_args, validate
from .fastdds_shm import port_locks_held
from .forked import ForkedProcess, can_fork, node_module, preload
from .process_group import GRACE, RECORDER_GRACE, Child, ProcessGroup, executable
from .progress import Listener, RunProgress, value_at

__all__ = [
    "main",
    "DemoError",
    "parse_args",
    "default_scenario",
    "executable",
    "GRACE",
    "Child",
    "ProcessGroup",
]

POLL = 0.05  # s, main loop period
STALL_TIMEOUT = 60.0  # s without sim-time progress (after the first /clock) = stalled
START_TIMEOUT = 120.0  # s until the first /clock message
#: fleets of more processes than this start them one participant at a time
#: (docs/design.md, "Process set-up"): the next child once the last holds its
#: shared-memory ports, or after ``STAGGER_WAIT`` s
STAGGER_ABOVE = 16
STAGGER_WAIT = 3.0  # s
RECORDER_TIMEOUT = 30.0  # s the recorder may keep running after the supervisor exited


# ------------------------------------------------------------------ run
class _Signals:
    """SIGINT/SIGTERM: noted, and forwarded at once to the children (``on_stop``), so they
    stop while the demo is still busy (starting a child, creating its listener); once the
    children are gone (:meth:`interrupting`), noted and raised as ``KeyboardInterrupt``,
    so that the analysis stops at once."""

    def __init__(self, on_stop=None):
        self.received: int | None = None
        self.on_stop = on_stop
        self.interrupt = False
        self._old: dict[int, object] = {}

    def interrupting(self) -> None:
        """From now on a signal interrupts this process: nothing is left to forward it to."""
        self.interrupt = True

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:
        if self.received is None:
            self.received = signum
            if self.on_stop is not None and not self.interrupt:
                self.on_stop()
        if self.interrupt:
            raise KeyboardInterrupt

    def finish(self) -> None:
        """The demo is ending: from now on a signal changes nothing (Python's default
        handler would end the process by that signal in the middle of its exit)."""
        for sig in self._old:
            signal.signal(sig, signal.SIG_IGN)


def _children(args, scenario) -> list[Child]:
    """The run's processes (:func:`~formation_control.contract.processes.run_processes`)."""
    procs = run_processes(
        args.scenario,
        [r.name for r in scenario.robots],
        mode=args.mode,
        rate=float(args.rate),
        duration=float(args.duration),
        bag=None if args.no_record else args.out / "bag",
        robots_per_process=args.robots_per_process,
        edge_sensing=args.edge_sensing,
    )
    procs = select_processes(procs, args.only)
    return [
        Child(
            p.name,
            executable(p.executable) + ros_arguments(p),
            p.required,
            nice=p.nice,
            grace=RECORDER_GRACE if p.executable == "formation_recorder" else None,
        )
        for p in procs
    ]


def _say(text: str, stream=None) -> None:
    stream = stream or sys.stdout
    stream.write(text + "\n")
    stream.flush()


def _await_ports(child: Child, sigs) -> None:
    """Until ``child``'s participant holds its shared-memory ports (or it exited, or
    ``STAGGER_WAIT`` passed): a participant that opens a port another has made but
    not yet locked, or whose listener a fleet's start starves of the CPU, takes it for
    a dead one's and makes it anew, and the maker then listens on a deleted file
    (``contract.discovery.replaced_shm_ports``; docs/design.md, "Process set-up")."""
    end = time.monotonic() + STAGGER_WAIT
    while time.monotonic() < end and not sigs.received and child.proc.poll() is None:
        if port_locks_held(child.pid) >= 2:
            return
        time.sleep(0.01)


def run(args, scenario) -> int:
    if args.discovery is not None:  # our listener too
        os.environ.update(discovery_environment(args.discovery))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")  # child logs reach the files at once
    args.out.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup(
        args.out / "logs", batch=args.mode == "lockstep", fork=not args.exec and can_fork()
    )
    sigs = _Signals(on_stop=lambda: group.interrupt())
    sigs.install()
    listener = None
    progress = RunProgress(args.duration, quiet=args.quiet)
    try:
        _say(
            f"[demo] scenario {args.scenario} ({scenario.n_robots} robots), mode {args.mode}, "
            f"rate {args.rate:g} Hz, duration {args.duration:g} s, "
            f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}, output {args.out}"
        )
        children = _children(args, scenario)
        # the run's participants: its processes and our listener
        extra, warning = fleet_profile_environment(len(children) + 1, env)
        if warning:
            _say(f"[demo] {warning}", sys.stderr)
        env.update(extra)
        os.environ.update(extra)  # our listener too
        profiled = {n for n in os.environ.get("FORMATION_DEMO_PROFILE", "").split(",") if n}
        if group.fork:  # before our listener's ROS context: a fork copies one thread
            preload(
                sorted({node_module(c.cmd) for c in children if c.name not in profiled} - {None})
            )
        for child in children:
            if sigs.received:
                break
            child_env = env
            if child.name in profiled:  # python -m cProfile -o logs/<name>.prof <exe> ...
                prof = group.log_dir / f"{child.name}.prof"
                group.log_dir.mkdir(parents=True, exist_ok=True)
                exe = child.cmd[0] if child.cmd[0] != sys.executable else None
                if exe is not None:
                    child.cmd = [sys.executable, "-m", "cProfile", "-o", str(prof)] + child.cmd
                    # our executables end without the interpreter's teardown, hence
                    # without cProfile's own dump (contract.signals.exit_now)
                    child_env = {**env, PROFILE_OUT: str(prof)}
            try:
                group.start(child, child_env)
            except OSError as exc:  # the started ones are stopped below
                raise DemoError(f"cannot start {child.name} ({child.cmd[0]}): {exc}") from None
            how = "fork" if isinstance(child.proc, ForkedProcess) else "exec"
            _say(f"[demo] started {child.name} pid {child.pid} ({how})")
            if len(children) > STAGGER_ABOVE:
                _await_ports(child, sigs)
        (args.out / "pids.json").write_text(
            json.dumps(
                {"demo": os.getpid(), "pgid": group.pgid, **{c.name: c.pid for c in group.children}}
            )
            + "\n"
        )
        if not sigs.received:
            try:
                listener = Listener()
            except Exception as exc:  # progress is optional
                _say(f"[demo] no progress display: {exc}", sys.stderr)
        waited_for = awaited(group.children)
        started = time.monotonic()
        last_t, last_change = None, time.monotonic()
        sup_done_at = None
        first_clock = None
        # the start (the supervisor's start_time, on this host's monotonic clock; else the
        # first /clock the listener got, which may be late: it discovers the run late)
        start_at = None
        local_supervisor = any(c.name == "supervisor" for c in group.children)
        cpu_samples: list[tuple[float, float]] = []  # (monotonic, children's CPU) until then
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
            if start_at is None:
                cpu = group.cpu_seconds()
                if cpu is not None:
                    cpu_samples.append((now, cpu))
                start_time = listener.start_time if listener else None
                if start_time and local_supervisor:
                    start_at = now - max(0.0, time.time() - start_time)
                elif first_clock is not None and not local_supervisor:
                    start_at = first_clock
            # failures
            sup_done = any(c.name == "supervisor" and c.poll() is not None for c in group.children)
            for c in group.children:
                rc = c.poll()
                if rc is None:
                    continue
                if rc != 0 and not (c.name not in waited_for and (sup_done or phase == "finished")):
                    if sigs.received:  # it came during the wait: this exit is the stop's
                        break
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
            alive = [c for c in group.children if c.pid in group.interrupted or c.poll() is None]
            _say(f"[demo] {name}: stopping {len(alive)} processes", sys.stderr)
            if listener is not None:  # while the children stop
                listener.close()
                listener = None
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
        if start_at is None:  # the start never reached the listener
            start_at = first_clock
        startup = (start_at if start_at is not None else end) - progress.start
        wall = end - (start_at if start_at is not None else progress.start)
        # the children's CPU at the start (between the samples around it)
        startup_cpu = value_at(cpu_samples, start_at if start_at is not None else end)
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
        f"startup {startup:.2f} s before the first /clock"
        + (f", the children's CPU by then {startup_cpu:.2f} s)" if startup_cpu is not None else ")")
    )
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
    _say(
        f"[demo] CPU of the children: {cpu.ru_utime + cpu.ru_stime:.1f} s "
        f"(user {cpu.ru_utime:.1f} s, system {cpu.ru_stime:.1f} s, start-up included)"
    )
    if args.no_record:
        _say("[demo] --no-record: no bag, no analysis")
        return 0
    if args.only is not None and "recorder" not in args.only:
        _say("[demo] the recorder runs on another host: no analysis here")
        return 0
    sigs.interrupting()
    try:
        return _analyze(args, scenario, sigs)
    except KeyboardInterrupt:
        return 128 + (sigs.received or signal.SIGINT)
    finally:
        sigs.finish()


def _analyze(args, scenario, sigs) -> int:
    bag = args.out / "bag"
    stopped = _recording_stopped(bag)
    if stopped:
        _say(f"[demo] warning: the recorder stopped early: {stopped}", sys.stderr)
    _say(f"[demo] analyzing {bag}")
    try:
        from formation_control.tools.analyze import analyze
    except ImportError as exc:
        raise DemoError(f"analysis unavailable: {exc}") from None
    try:
        result = analyze(bag, args.out, scenario)
    except Exception as exc:  # one line, the bag stays for formation_analyze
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
    _coverage_lines(args.out)
    return 0


def _recording_stopped(bag: Path) -> str:
    """Why the recorder stopped before the run ended (its bag's metadata), or ``""``."""
    from formation_control.bag.reader import custom_data

    return str(custom_data(bag).get("recording_stopped") or "")


def _coverage_lines(out: Path) -> None:
    """The analysis' coverage warnings (early end, stopped stream, restart), one line each."""
    try:
        cov = json.loads((out / "metrics.json").read_text()).get("coverage") or {}
    except (OSError, ValueError):
        return
    for line in cov.get("warnings") or []:
        _say(f"[demo] warning: {line}")


def _headline(out: Path, scenario, result) -> None:
    try:
        from formation_control.core.simulation import fleet_norms

        fn = fleet_norms(scenario, result.q, result.nu, result.u, result.d)
        e = fn["formation_error"]
        _say(
            f"[demo] formation error |z~|: initial {e[0]:.4g}, final {e[-1]:.4g} "
            f"({100 * e[-1] / e[0] if e[0] > 0 else 0:.3g}% of initial), samples {len(e)}"
        )
    except Exception:
        pass
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return
    flat = {
        k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
    }
    for key, sub in metrics.items():  # one level of nested metric groups, not the counts
        if isinstance(sub, dict) and "count" not in key and key not in ("coverage", "bag_recovery"):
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
        scenario = validate(args)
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
