"""How every process of a run takes a stop signal (SIGINT/SIGTERM), rclpy-free.

The first stop signal stops the process cleanly (status 0 for the nodes; the
demo's documented ``128 + signal``).  While the process is still importing
(:func:`install_early`) it has created nothing, so it ends at once
(``os._exit``): raising ``SystemExit`` there is not safe, because an import
running in C turns it into an ``ImportError`` traceback (numpy's
``PyCapsule_Import could not import module "datetime"``).  Once the process
creates its DDS participant, its own handler takes over and the process
stops where it is safe to, deleting the participant
(``nodes.lifecycle.StopSignals``).  Further SIGINTs are ignored: a terminal's
Ctrl-C reaches the whole process group, and ``ros2 launch`` forwards its own
SIGINT on top, so a node often gets two.  A Python-level handler cannot take
the second one during interpreter finalization (Python then resets its handlers
to the default action, and the process would die of SIGINT, exit code -2),
but an *ignored* SIGINT stays ignored to the end.  A later SIGTERM (the launch
system's escalation) still ends a process that is still running; one that is
shutting down already ignores both (:func:`ignore_all`): it ends by itself.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import NoReturn

__all__ = [
    "STOP_SIGNALS",
    "exit_now",
    "ignore_all",
    "ignore_repeats",
    "install_early",
    "leave_if_stalled",
]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_repeats() -> None:
    """After the first stop signal: ignore SIGINT from now on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def ignore_all() -> None:
    """While the process shuts down: ignore every stop signal (it ends by itself)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def _flush_std() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


def exit_now(status: int) -> NoReturn:
    """End the process with ``status`` once it has released everything it holds.

    The standard streams are flushed, then the process ends without the
    interpreter's teardown: freeing every module of rclpy, numpy and scipy one
    object at a time is CPU work, and the nodes of a run all stop together, so
    on a small machine it would hold up the stop itself.  The caller has closed
    its files and destroyed its ROS context (``nodes.lifecycle.release_ros``).
    """
    ignore_all()
    _dump_profile()
    _flush_std()
    os._exit(status)


#: where :func:`exit_now` writes the stats of the process's cProfile profiler
#: (``python -m cProfile``), if it runs under one; the teardown that would write
#: them is skipped
PROFILE_OUT = "FORMATION_PROFILE_OUT"


def _dump_profile() -> None:
    out = os.environ.get(PROFILE_OUT)
    profiler = sys.getprofile()
    if out and hasattr(profiler, "dump_stats"):
        try:
            profiler.disable()
            profiler.dump_stats(out)
        except OSError as exc:
            print(f"profile not written to {out}: {exc}", file=sys.stderr)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class _Sigevent(ctypes.Structure):
    """glibc's ``struct sigevent`` (64 bytes) for ``SIGEV_THREAD``."""

    _fields_ = [
        ("sigev_value", ctypes.c_void_p),
        ("sigev_signo", ctypes.c_int),
        ("sigev_notify", ctypes.c_int),
        ("sigev_notify_function", ctypes.c_void_p),
        ("sigev_notify_attributes", ctypes.c_void_p),
        ("_pad", ctypes.c_int * 8),
    ]


_SIGEV_THREAD = 2
_IOLBF = 1
_armed: dict[int, list] = {}  # what armed C timers point at: it must outlive them


def _c_timer(libc, keep: list, after: float, function, value) -> ctypes.c_void_p:
    event = _Sigevent()
    event.sigev_notify = _SIGEV_THREAD
    event.sigev_value = value
    event.sigev_notify_function = ctypes.cast(function, ctypes.c_void_p)
    timer = ctypes.c_void_p()
    if libc.timer_create(time.CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
        raise OSError(ctypes.get_errno(), "timer_create")
    when = _Itimerspec()
    when.it_value.tv_sec = int(after)
    when.it_value.tv_nsec = int((after - int(after)) * 1e9)
    if libc.timer_settime(timer, 0, ctypes.byref(when), None) != 0:
        libc.timer_delete(timer)
        raise OSError(ctypes.get_errno(), "timer_settime")
    keep.append((event, value))
    return timer


def leave_if_stalled(after: float, status: int, message: str) -> Callable[[], None]:
    """If the process still runs ``after`` s from now, print ``message`` and end it
    with ``status``, whatever the main thread is doing.  Returns the function that
    disarms it (call it once the guarded work is done; a no-op where it could not
    be armed).

    For a teardown that has nothing left to lose (files closed, nodes destroyed):
    Fast DDS can busy-wait for tens of seconds while deleting a participant or an
    entity whose listener a discovery callback is in (``set_listener`` with its
    infinite default timeout, eProsima/Fast-DDS#6513), and the other processes of a
    run, stopping at the same moment, send exactly those callbacks.  That wait holds
    the GIL, so no Python thread or signal handler can run: two POSIX timers
    (``SIGEV_THREAD``) call libc's ``puts`` and ``_exit`` in threads of their own.
    Needs glibc; elsewhere nothing is armed (``watch_teardown``'s dump stays).
    """
    _flush_std()  # what Python buffered: _exit does not flush
    timers: list[ctypes.c_void_p] = []
    line = ctypes.create_string_buffer(message.encode(errors="replace"))
    keep: list = [line]
    _armed[id(keep)] = keep
    libc = None

    def disarm() -> None:
        while timers:
            libc.timer_delete(timers.pop())
        _armed.pop(id(keep), None)

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.setvbuf(ctypes.c_void_p.in_dll(libc, "stdout"), None, _IOLBF, 0)
        text = ctypes.cast(line, ctypes.c_void_p)
        timers.append(_c_timer(libc, keep, after, libc.puts, text))
        timers.append(_c_timer(libc, keep, after + 0.02, libc._exit, status))
    except (OSError, AttributeError, ValueError):
        disarm()  # not both: neither (a line without the exit would be wrong)
    return disarm


def install_early(status: Callable[[int], int] = lambda _signum: 0) -> None:
    """Until the process installs its own: a stop signal ends it at once with
    ``status(signum)`` (nothing to clean up yet; see the module docstring).

    The first thing an executable does (``bin/formation_*``): importing rclpy,
    numpy and scipy takes seconds under load.
    """

    def _stop(signum, _frame):
        ignore_repeats()
        _flush_std()
        os._exit(status(signum))

    for sig in STOP_SIGNALS:
        signal.signal(sig, _stop)
