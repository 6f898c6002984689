"""The run schedule the supervisor announces on ``/formation/schedule`` (JSON).

Everything a node needs to step: mode, rate, the step indices of the mismatch and
adaptation switches (:func:`~formation_control.core.sampling.step_index`), the
number of steps ``K`` and the log grid (:func:`~formation_control.core.sampling.log_every`),
the scenario file's text so that a bag is self-contained (and a node started
without a file runs from it), and the digest of the canonical scenario
(:func:`~formation_control.core.scenario.scenario_digest`) every node compares
with its own.  It is published when the supervisor starts, before the fleet is
ready, and again with ``start_time`` set when the run starts (:mod:`.fleet`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from formation_control.core.sampling import log_every, step_index
from formation_control.core.scenario import Scenario, scenario_digest

__all__ = ["Schedule"]


def _read_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except OSError:
        return ""


@dataclass
class Schedule:
    """What the supervisor announces on /formation/schedule (JSON)."""

    mode: str
    rate: float
    log_rate: float
    duration: float
    mismatch_time: float
    adaptation_time: float
    n_steps: int  # K = round(duration * rate)
    k_mismatch: int
    k_adaptation: int
    log_every: int
    adaptation: bool = True
    start_time: float = 0.0  # the supervisor's system time at the start [s]; 0: not yet
    scenario_path: str = ""
    scenario_yaml: str = ""  # the scenario file's text, so a bag is self-contained
    scenario_digest: str = ""  # scenario_digest of the supervisor's scenario
    edge_sensing: str = "positive_end"  # the fleet's (contract.topics.EDGE_SENSING)

    @classmethod
    def from_scenario(cls, sc: Scenario, mode: str, rate: float, duration: float) -> Schedule:
        """The schedule of a run of ``sc``; ``ValueError`` if ``rate`` is off the log grid."""
        return cls(
            mode=mode,
            rate=float(rate),
            log_rate=float(sc.log_rate),
            duration=float(duration),
            mismatch_time=float(sc.schedule.mismatch_time),
            adaptation_time=float(sc.schedule.adaptation_time),
            n_steps=step_index(duration, rate),
            k_mismatch=step_index(sc.schedule.mismatch_time, rate),
            k_adaptation=step_index(sc.schedule.adaptation_time, rate),
            log_every=log_every(rate, sc.log_rate),
            scenario_path=str(sc.path),
            scenario_yaml=_read_text(sc.path),
            scenario_digest=scenario_digest(sc),
        )

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Schedule | None:
        """The schedule in ``text``, or ``None`` if it is not a schedule's JSON."""
        try:
            d = json.loads(text)
            return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})
        except (ValueError, TypeError, KeyError):
            return None
