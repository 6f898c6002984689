"""Steps and stamps: every per-step message carries its step ``k`` in its stamp.

``stamp = k / rate`` with the nanoseconds computed as ``round(k · 10⁹ / rate)``
(exact for any k, no accumulated drift) and back ``k = round(t · rate)``
(:func:`formation_control.core.sampling.step_index`).  Defined here once for the
nodes, the bag reader and the analysis.
"""

from __future__ import annotations

import numpy as np

from formation_control.core.sampling import log_every, step_index

__all__ = ["step_stamp", "stamp_step", "stamp_seconds", "step_indices", "step_index", "log_every"]

_NS = 1_000_000_000


def step_stamp(k: int, rate: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of step ``k`` at ``rate`` Hz."""
    return divmod(int(round(int(k) * 1e9 / rate)), _NS)


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A stamp as seconds: ``sec + 10⁻⁹ nanosec``."""
    return sec + nanosec * 1e-9


def stamp_step(sec: int, nanosec: int, rate: float) -> int:
    """Step index of a stamp: ``round(t · rate)``."""
    return step_index(sec + nanosec * 1e-9, rate)


def step_indices(t, rate: float) -> np.ndarray:
    """:func:`stamp_step` for an array of stamp times ``t`` [s] (int64)."""
    return np.rint(np.asarray(t) * rate).astype(np.int64)
