"""How every process of a run takes a stop signal (SIGINT/SIGTERM), rclpy-free.

The first stop signal stops the process cleanly (status 0 for the nodes; the
demo's documented ``128 + signal``).  Further SIGINTs are ignored: a terminal's
Ctrl-C reaches the whole process group, and ``ros2 launch`` forwards its own
SIGINT on top, so a node often gets two.  A Python-level handler cannot take
the second one during interpreter finalization (Python then resets its handlers
to the default action, and the process would die of SIGINT, exit code -2),
but an *ignored* SIGINT stays ignored to the end.  A later SIGTERM (the launch
system's escalation) still ends the process.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

__all__ = ["STOP_SIGNALS", "ignore_repeats", "install_early"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_repeats() -> None:
    """After the first stop signal: ignore SIGINT from now on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def install_early(status: Callable[[int], int] = lambda _signum: 0) -> None:
    """Until the process installs its own: a stop signal ends it with ``status(signum)``
    (``SystemExit``: no traceback, ``finally`` blocks run), repeats ignored.

    The first thing an executable does (``bin/formation_*``): importing rclpy,
    numpy and scipy takes seconds under load.
    """

    def _stop(signum, _frame):
        ignore_repeats()
        raise SystemExit(status(signum))

    for sig in STOP_SIGNALS:
        signal.signal(sig, _stop)
