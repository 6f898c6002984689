"""Progress displays of the command-line tools (terminal output only, no math)."""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar"]


class ProgressBar:
    """A one-line progress bar on a terminal (nothing when not a TTY)."""

    def __init__(self, total: float, label: str, stream=None, enabled: bool | None = None):
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = -1

    def __call__(self, t: float) -> None:
        """Show simulated time ``t`` (the ``progress`` callback of ``simulate``)."""
        if not self.enabled:
            return
        pct = int(100 * min(t / self.total, 1.0)) if self.total > 0 else 100
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        el = time.perf_counter() - self.start
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}%  t={t:6.2f}s  {el:5.1f}s wall")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
