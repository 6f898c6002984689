"""How every process of a run takes a stop signal (SIGINT/SIGTERM), rclpy-free.

The first stop signal stops the process cleanly (status 0 for the nodes; the
demo's documented ``128 + signal``).  While the process is still importing
(:func:`install_early`) it has created nothing, so it ends at once
(``os._exit``): raising ``SystemExit`` there is not safe, because an import
running in C turns it into an ``ImportError`` traceback (numpy's
``PyCapsule_Import could not import module "datetime"``).  Once the process
creates its DDS participant, its own handler takes over and the process
stops where it is safe to, deleting the participant
(``nodes.common.StopSignals``).  Further SIGINTs are ignored: a terminal's
Ctrl-C reaches the whole process group, and ``ros2 launch`` forwards its own
SIGINT on top, so a node often gets two.  A Python-level handler cannot take
the second one during interpreter finalization (Python then resets its handlers
to the default action, and the process would die of SIGINT, exit code -2),
but an *ignored* SIGINT stays ignored to the end.  A later SIGTERM (the launch
system's escalation) still ends a process that is still running; one that is
shutting down already ignores both (:func:`ignore_all`): it ends by itself.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable
from typing import NoReturn

__all__ = ["STOP_SIGNALS", "exit_now", "ignore_all", "ignore_repeats", "install_early"]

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
    its files and destroyed its ROS context (``nodes.common.release_ros``).
    """
    ignore_all()
    _flush_std()
    os._exit(status)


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
