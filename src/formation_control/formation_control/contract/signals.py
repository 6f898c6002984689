"""How every process of a run takes a stop signal (SIGINT/SIGTERM), rclpy-free.

The first stop signal stops the process cleanly (status 0 for the nodes; the
demo's documented ``128 + signal``).  While the process is still importing
(:func:`install_early`) it has created nothing, so it ends at once
(``os._exit``): raising ``SystemExit`` there is not safe, because an import
running in C turns it into an ``ImportError`` traceback (numpy's
``PyCapsule_Import could not import module "datetime"``).  Once the process
builds its nodes, its own handler only records the signal and the process
stops where it is safe to.  Further SIGINTs are ignored: a terminal's
Ctrl-C reaches the whole process group, and ``ros2 launch`` forwards its own
SIGINT on top, so a node often gets two.  A Python-level handler cannot take
the second one during interpreter finalization (Python then resets its handlers
to the default action, and the process would die of SIGINT, exit code -2),
but an *ignored* SIGINT stays ignored to the end.  A later SIGTERM (the launch
system's escalation) still ends the process.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable

__all__ = ["STOP_SIGNALS", "ignore_repeats", "install_early"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_repeats() -> None:
    """After the first stop signal: ignore SIGINT from now on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def install_early(status: Callable[[int], int] = lambda _signum: 0) -> None:
    """Until the process installs its own: a stop signal ends it at once with
    ``status(signum)`` (nothing to clean up yet; see the module docstring).

    The first thing an executable does (``bin/formation_*``): importing rclpy,
    numpy and scipy takes seconds under load.
    """

    def _stop(signum, _frame):
        ignore_repeats()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(status(signum))

    for sig in STOP_SIGNALS:
        signal.signal(sig, _stop)
