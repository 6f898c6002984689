"""The sample grid of the discrete-time scheme (docs/design.md, "Discrete-time scheme").

With ``h = 1/rate`` and ``t_k = k h``, an event at time ``t`` takes effect at
sample ``k = round(t · rate)``; the logged samples are every ``rate/log_rate``-th
sample, so the control rate must be an integer multiple of the log rate.  Both
rules are defined here only; the scenario loader, the reference simulation, the
announced run schedule and the message stamps use them.
"""

from __future__ import annotations

__all__ = ["step_index", "log_every"]


def step_index(t: float, rate: float) -> int:
    """The sample ``k`` at which an event at time ``t`` takes effect: ``round(t·rate)``."""
    return int(round(t * rate))


def log_every(rate: float, log_rate: float) -> int:
    """``rate / log_rate`` as an integer ``≥ 1``; ``ValueError`` (one line) otherwise."""
    ratio = rate / log_rate
    every = int(round(ratio))
    if every < 1 or abs(ratio - every) > 1e-9:
        raise ValueError(
            f"rate {rate:g} Hz must be an integer multiple of the log rate {log_rate:g} Hz"
        )
    return every
