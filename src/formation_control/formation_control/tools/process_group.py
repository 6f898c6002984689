"""The demo's children: one process group, logs per child, signals forwarded, stragglers killed.

:class:`ProcessGroup` starts every :class:`Child` in one process group of its
own (the first child's pid), its stdout/stderr in ``<log_dir>/<name>.{out,err}``;
:meth:`ProcessGroup.stop` sends one SIGINT, waits up to :data:`GRACE` s (a
child's own ``grace`` if it has one: the recorder closing its bag gets
:data:`RECORDER_GRACE`) and SIGKILLs what is left.  :func:`executable` resolves an
installed executable like ``ros2 run`` does.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .fastdds_shm import clean_zombie_shm
from .forked import ForkedProcess, fork_node, node_module

__all__ = ["GRACE", "RECORDER_GRACE", "Child", "ProcessGroup", "executable"]

PKG = "formation_control"
GRACE = 1.5  # s between the forwarded SIGINT and SIGKILL
#: the recorder's: it drains what DDS still delivers and writes the MCAP summary
#: and metadata.yaml; its bag is valid before that too (checkpoints), this is margin
RECORDER_GRACE = 10.0
#: s a child may take to install its stop handlers before it is signalled regardless
READY_WAIT = 1.0


def process_stat(pid: int) -> list[str]:
    """The fields of ``/proc/<pid>/stat`` after the command name (``[0]`` is the state,
    ``[1]`` the parent pid, ``[11]``/``[12]`` utime/stime in clock ticks); ``OSError``
    where the process is gone."""
    with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
        return fh.read().rsplit(")", 1)[1].split()


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU time process ``pid`` has used so far [s] (Linux ``/proc``)."""
    fields = process_stat(pid)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stop_handlers_installed(pid: int) -> bool:
    """Whether process ``pid`` catches SIGTERM (Linux ``/proc``; ``True`` where unknown).

    Our executables set their SIGINT and SIGTERM handlers first thing; until then a
    SIGINT meets the interpreter's own start-up (``site``, ``.pth`` files: 0.1-0.2 s
    under load) and ends it with a ``KeyboardInterrupt`` traceback.  The interpreter
    catches SIGINT from the start but SIGTERM only once someone installs a handler.
    """
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except (OSError, ValueError):
        pass
    return True


def executable(name: str) -> list[str]:
    """The command of an installed executable, resolved like ``ros2 run`` does.

    Falls back to ``python -m formation_control.nodes.entry <m>`` when the package
    is not installed (running from source).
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
    if name == "formation_demo":
        return [sys.executable, "-m", "formation_control.tools.demo"]
    return [sys.executable, "-m", "formation_control.nodes.entry", name.removeprefix("formation_")]


@dataclass
class Child:
    name: str
    cmd: list[str]
    required: bool = False  # the run is over when every required child has exited
    nice: int = 0  # niceness increment the child starts with
    grace: float | None = None  # s from SIGINT to SIGKILL; None = the group's
    proc: subprocess.Popen | ForkedProcess | None = None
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
    except Exception:
        pass


def _batch_child():
    """Child side (preexec) of a lockstep run: :func:`_pdeathsig` and ``SCHED_BATCH``.

    Lockstep processes only wait for each other's data, never for the wall clock;
    as batch tasks (inherited by Fast DDS's threads) a wake-up does not preempt the
    process that is computing, which keeps the whole run moving on few cores
    (docs/performance.md).  Real-time runs keep the default policy.
    """
    _pdeathsig()
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def _child_setup(batch: bool, nice: int) -> None:
    """Child side (preexec): :func:`_batch_child` (lockstep) or :func:`_pdeathsig`, then
    ``nice`` added to the niceness (a viewer that must not delay the real-time loop)."""
    (_batch_child if batch else _pdeathsig)()
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass


class ProcessGroup:
    """The children, all in one process group (the first child's pid)."""

    def __init__(self, log_dir: Path, batch: bool = False, fork: bool = False):
        self.log_dir = log_dir
        #: start our node executables as forks of this process (:mod:`.forked`; the
        #: caller has preloaded their modules), anything else with an exec
        self.fork = fork
        self.children: list[Child] = []
        self.pgid: int | None = None
        self.batch = batch  # start the children as SCHED_BATCH tasks (lockstep)
        self.interrupted: set[int] = set()  # pids already sent SIGINT (never twice)

    def start(self, child: Child, env: dict) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        child.out_path = self.log_dir / f"{child.name}.out"
        child.err_path = self.log_dir / f"{child.name}.err"
        out = open(child.out_path, "wb")  # both closed in close()
        err = open(child.err_path, "wb")
        child.files = [out, err]
        if self.pgid is None:
            # what killed participants of earlier runs left (a port a dead creator left
            # half made would hang every child that opens it in its first node)
            clean_zombie_shm()
        setup = functools.partial(_child_setup, self.batch, child.nice)
        if self.fork and node_module(child.cmd) is not None:
            child.proc = fork_node(
                child.cmd,
                env,
                out.fileno(),
                err.fileno(),
                0 if self.pgid is None else self.pgid,
                setup,
                [f.fileno() for c in self.children for f in c.files if not f.closed],
            )
        else:
            child.proc = subprocess.Popen(
                child.cmd,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                env=env,
                process_group=0 if self.pgid is None else self.pgid,
                preexec_fn=setup,
                close_fds=True,
            )
        if self.pgid is None:
            self.pgid = child.proc.pid
        self.children.append(child)

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.poll() is None]

    def cpu_seconds(self) -> float | None:
        """CPU time (user + system) the running children have used so far (Linux ``/proc``;
        ``None`` where it cannot be read)."""
        try:
            return sum(process_cpu_seconds(c.pid) for c in self.alive())
        except (OSError, IndexError, ValueError):
            return None

    def interrupt(self, children: list[Child] | None = None, force: bool = False) -> bool:
        """SIGINT, once, to ``children`` (default: all) still running; returns at once.

        Once is enough (each node ends cleanly on its first signal) and a second one
        would end a child at once, in the middle of its clean shutdown.  A child that
        has not installed its stop handlers yet (:func:`stop_handlers_installed`) is
        left for a later call unless ``force``.  Returns whether every child running
        has been signalled.
        """
        done = True
        for c in children if children is not None else self.children:
            if c.poll() is None and c.pid not in self.interrupted:
                if not force and not stop_handlers_installed(c.pid):
                    done = False
                    continue
                self.interrupted.add(c.pid)
                try:
                    c.proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        return done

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
        """SIGINT (to ``children`` or all, unless :meth:`interrupt` sent it already), wait up
        to ``grace`` s (a child's own ``grace`` if longer), SIGKILL the rest; reap all."""
        targets = [
            c for c in (children if children is not None else self.children) if c.poll() is None
        ]
        start = time.monotonic()
        signalled = self.interrupt(targets)
        deadline = {
            id(c): start + (grace if c.grace is None else max(grace, c.grace)) for c in targets
        }
        while any(c.poll() is None and time.monotonic() < deadline[id(c)] for c in targets):
            if not signalled:
                signalled = self.interrupt(targets, force=time.monotonic() > start + READY_WAIT)
            time.sleep(0.02)
        killed = False
        for c in targets:
            if c.poll() is None:
                killed = True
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
        if killed:
            clean_zombie_shm()  # what the killed participants left in /dev/shm

    def close(self) -> None:
        for c in self.children:
            for f in c.files:
                try:
                    f.close()
                except OSError:
                    pass
