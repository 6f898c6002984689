"""The demo's node processes as forks of the demo, with the node modules loaded once.

Every node process of a run imports rclpy, numpy and its node module before it
makes its first node, and every process of the run starts at once on the same
cores (docs/performance.md has the figures).  :func:`preload` imports those modules into
the demo once, before its own ROS context exists (no DDS thread yet), and
:func:`fork_node` starts a node process as a fork of it that runs the
executable's entry point (:mod:`formation_control.nodes.entry`) as the installed
executable would: its own process, its own ROS context and DDS participant, the
same arguments, environment, process group, log files, scheduling and niceness.

What differs from an ``exec`` of the executable: ``/proc/PID/cmdline`` is the
demo's (``comm``, what ``ps -o comm`` and ``top`` show, is the executable's
name), and the process holds the demo's modules.  ``ros2 run`` and ``ros2
launch`` exec the executables as always; ``formation_demo --exec`` does too.
"""

from __future__ import annotations

import ctypes
import gc
import importlib
import io
import os
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from formation_control.contract.signals import STOP_SIGNALS

__all__ = ["NODE_MODULES", "ForkedProcess", "can_fork", "fork_node", "node_module", "preload"]

#: the node module of each executable (:mod:`formation_control.nodes.entry`)
NODE_MODULES = {
    "formation_robot": "robot",
    "formation_exosystem": "exosystem",
    "formation_supervisor": "supervisor",
    "formation_recorder": "recorder",
    "formation_visualizer": "visualizer",
}
_PR_SET_NAME = 15


def node_module(cmd: list[str]) -> str | None:
    """The node module ``cmd`` runs, if it is an installed executable of ours
    (``<prefix>/lib/formation_control/formation_<node> ...``), else ``None``."""
    if not cmd:
        return None
    exe = Path(cmd[0])
    if exe.parent.name != "formation_control" or exe.parent.parent.name != "lib":
        return None
    return NODE_MODULES.get(exe.name)


def can_fork() -> bool:
    """Whether a fork of this process can run a node: one Python thread (a fork copies
    only the caller's, with whatever locks the others held) and no ROS context yet.
    The native threads of the libraries loaded by then handle a fork: OpenBLAS's
    through its own fork handlers, LTTng-UST's through the hooks :func:`fork_node`
    calls."""
    import threading

    if threading.active_count() != 1:
        return False
    rclpy = sys.modules.get("rclpy")
    if rclpy is not None:
        from rclpy.utilities import get_default_context

        if get_default_context().ok():
            return False
    return True


def preload(modules: list[str] | None = None) -> None:
    """Import the node modules (all, or these) into this process; call it before
    ``rclpy.init``: a fork copies only the thread that makes it."""
    from formation_control.nodes.entry import skip_code_generator

    skip_code_generator()
    for module in sorted(set(NODE_MODULES.values())) if modules is None else modules:
        importlib.import_module(f"formation_control.nodes.{module}")
        if module == "recorder":  # the bag writer's type store, made when the bag opens
            importlib.import_module("rosbags.typesys.stores.ros2_jazzy")
    # what is alive now is the forks' too: out of the cyclic GC's reach, so that a
    # child's collections (``nodes.common.settle_heap``) neither walk it nor copy
    # the pages it shares with this process
    gc.collect()
    gc.freeze()


class ForkedProcess:
    """The part of :class:`subprocess.Popen` the demo's process group uses, for a fork."""

    def __init__(self, pid: int, args: list[str]):
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: ended, its status unknown
                self.returncode = -signal.SIGKILL
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


_SIGSET_BYTES = 128  # glibc's sigset_t
#: LTTng-UST's fork hooks (what ``liblttng-ust-fork.so`` calls around a fork), by ABI
_UST_HOOKS = (
    ("lttng_ust_before_fork", "lttng_ust_after_fork_parent", "lttng_ust_after_fork_child"),
    ("ust_before_fork", "ust_after_fork_parent", "ust_after_fork_child"),
)


def _ust_fork_hooks() -> tuple | None:
    """LTTng-UST's before/after-fork hooks, if this process has loaded LTTng-UST.

    rclpy's libraries come with LTTng-UST tracepoints (``tracetools``), whose listener
    threads take LTTng-UST's lock now and then; LTTng requires a process that forks
    without exec to call these hooks (which take and release that lock and reset the
    child's tracing state): a fork that catches the lock taken can leave the child
    hung at its first tracepoint registration.
    """
    try:
        with open("/proc/self/maps", encoding="ascii", errors="replace") as fh:
            paths = {line.split()[-1] for line in fh if "/liblttng-ust" in line}
    except OSError:
        return None
    for path in sorted(paths):
        name = Path(path).name
        if not name.startswith("liblttng-ust") or any(
            part in name for part in ("-tracepoint", "-fork", "-ctl", "-common", "-dl")
        ):
            continue
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        except OSError:
            continue
        for names in _UST_HOOKS:
            if all(hasattr(lib, n) for n in names):
                return tuple(getattr(lib, n) for n in names)
    return None


def _set_comm(name: str) -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def fork_node(
    cmd: list[str],
    env: dict[str, str],
    stdout: int,
    stderr: int,
    process_group: int,
    setup: Callable[[], None],
    close_fds: list[int],
) -> ForkedProcess:
    """Start ``cmd`` (an executable :func:`node_module` knows) as a fork of this process.

    The child joins ``process_group`` (0: a group of its own), takes ``stdout`` and
    ``stderr`` (file descriptors) as its own, closes ``close_fds``, takes ``env`` as
    its environment and ``cmd`` as its ``sys.argv``, runs ``setup`` (what a
    ``preexec_fn`` would) and then the executable's entry point, which ends the
    process itself.  Stop signals are blocked from before the fork until the entry
    point has installed its own handlers, so a signal sent meanwhile is handled as
    a fresh process would (``contract.signals.install_early``).
    """
    module = node_module(cmd)
    if module is None:
        raise ValueError(f"not a node executable: {cmd[:1]}")
    from formation_control.nodes import entry

    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    ust = _ust_fork_hooks()
    ust_mask = ctypes.create_string_buffer(_SIGSET_BYTES)
    try:
        if ust:
            ust[0](ust_mask)
        try:
            pid = os.fork()
        except OSError:
            if ust:
                ust[1](ust_mask)
            raise
        if ust:
            ust[2 if pid == 0 else 1](ust_mask)
        if pid == 0:  # the child: never returns
            status = 1
            try:
                for sig in STOP_SIGNALS:  # the demo's handlers are not the node's
                    signal.signal(sig, signal.SIG_DFL)
                os.setpgid(0, process_group)
                null = os.open(os.devnull, os.O_RDONLY)
                os.dup2(null, 0)
                os.dup2(stdout, 1)
                os.dup2(stderr, 2)
                for fd in {null, stdout, stderr, *close_fds} - {0, 1, 2}:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
                sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True)
                sys.stderr = io.TextIOWrapper(
                    io.FileIO(2, "w", closefd=False), write_through=True, errors="backslashreplace"
                )
                os.environ.clear()
                os.environ.update(env)
                sys.argv = list(cmd)
                _set_comm(Path(cmd[0]).name)
                setup()
                entry.start(module, unblock=blocked)  # ends the process
            except SystemExit as exc:
                code = exc.code
                if isinstance(code, int):
                    status = code
                elif code is not None:
                    print(code, file=sys.stderr)
                else:
                    status = 0
            except BaseException:  # a child never returns into the demo
                traceback.print_exc()
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(status)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    try:
        os.setpgid(pid, process_group or pid)
    except OSError:  # the child did it already, or has ended
        pass
    return ForkedProcess(pid, list(cmd))
