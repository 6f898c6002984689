"""Plausibility bounds of the per-step messages, derived from a scenario (numpy only).

A message whose values are finite but physically absurd for the scenario (a
rogue publisher's ``1e6``) is dropped by the nodes exactly like a NaN one.
The bounds are deliberately generous — orders of magnitude above anything a
legitimate run of the scenario produces, the t = 0 transient, the t = 15 s
mismatch and a run without adaptation included — because a legitimate message
that is dropped stalls a lockstep run: they refuse absurd input, not unusual
input.  A plausible foreign message is not caught by them (docs/threat_model.md).

With the formation's length scale

    L = 1 m + max_l ‖z*_l‖∞ + max_{i,j} ‖r_i(0) − r_j(0)‖ + max_i ‖(x_i(0), y_i(0))‖∞

(desired relative positions (31), initial spread and initial distance from the
origin), the bounds are, per component:

* ``position = 100 L``: ``x_A, y_A`` of an odometry and ``z_l`` of an edge
  (eq. (4)-(5));
* ``speed = 1000 L / (1 s)``: ``v_f, v_a`` of an odometry (ν of eq. (2)) and
  ``ż_l`` of an edge (eq. (7));
* ``wrench = 100 k L / (1 m)`` with ``k`` the largest entry of the robots'
  ``K_Z``: force and torque of a control ``u_i`` (eq. (23)) or a disturbance
  ``d_i`` (eq. (3)).

For the paper's scenario (L = 21.1 m, k = 50): 2110 m, 2.1e4 m/s, 1.06e5 N.
Measured maxima of its 1 kHz run: |z| 8 m, |ν| 85 (the t = 0 transient), |u|
5300 N at t = 0 and 2.4 N after 1 s, |d| 2.2 N; the generated scenarios
(core/generator.py) stay further inside (test/test_guard.py checks them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .scenario import Scenario

__all__ = ["Bounds", "bounds", "length_scale", "POSITION_MARGIN", "SPEED_MARGIN", "WRENCH_MARGIN"]

POSITION_MARGIN = 100.0  # × L
SPEED_MARGIN = 1000.0  # × L per second
WRENCH_MARGIN = 100.0  # × k L


@dataclass(frozen=True)
class Bounds:
    """Largest plausible magnitude of one component: position [m], speed [m/s or rad/s],
    wrench [N or N·m]."""

    position: float
    speed: float
    wrench: float


def length_scale(sc: Scenario) -> float:
    """``L`` [m] of the module doc: formation size, initial spread and offset, + 1 m."""
    z_star = float(np.abs(np.asarray(sc.graph.z_star, dtype=float)).max(initial=0.0))
    xy = np.array([np.asarray(r.initial_pose, dtype=float)[:2] for r in sc.robots])
    spread = float(np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1).max(initial=0.0))
    return 1.0 + z_star + spread + float(np.abs(xy).max(initial=0.0))


def bounds(sc: Scenario) -> Bounds:
    """The plausibility :class:`Bounds` of scenario ``sc`` (module doc)."""
    L = length_scale(sc)
    k = max(float(np.abs(np.asarray(r.K_Z, dtype=float)).max()) for r in sc.robots)
    return Bounds(POSITION_MARGIN * L, SPEED_MARGIN * L, WRENCH_MARGIN * max(k, 1.0) * L)
