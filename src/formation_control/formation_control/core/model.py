"""Dynamic unicycle of the paper, eqs. (1)-(2), (4), (6)-(7) and (11).

Every function works on a *group* of ``n`` robots at once: the leading axis of
each array is the robot.  Shapes:

* ``q``  ``(n, 3)`` — pose ``(x_A, y_A, φ)`` of the wheel-axle centre A,
* ``nu`` ``(n, 2)`` — ``(v_f, v_a)``, forward and angular velocity,
* ``u``, ``d`` ``(n, 2)`` — generalized forces ``(force, torque)``,
* ``d_ac`` ``(n,)`` — distance between A and the front point C.

The plant is ``q̇ = S(q) ν``, ``M ν̇ = u + d`` with ``M = diag(m, I)`` (2).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "front_point",
    "front_velocity",
    "G_matrix",
    "M1",
    "plant_derivative",
    "plant_step",
]


def front_point(q: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """Front point ``r_i = (x_A, y_A) + d_AC (cos φ, sin φ)``, eq. (4). Returns ``(n, 2)``."""
    phi = q[:, 2]
    r = np.empty((q.shape[0], 2))
    r[:, 0] = q[:, 0] + d_ac * np.cos(phi)
    r[:, 1] = q[:, 1] + d_ac * np.sin(phi)
    return r


def G_matrix(phi: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """``G_i(φ_i) = [[cos φ, sin φ], [-d sin φ, d cos φ]]``, eq. (6). Returns ``(n, 2, 2)``."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack((np.stack((c, s), -1), np.stack((-d_ac * s, d_ac * c), -1)), -2)


def front_velocity(q: np.ndarray, nu: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """``ṙ_i = G_i(φ_i)ᵀ ν_i``, eq. (7). Returns ``(n, 2)``.

    ``ṙ = (v_f cos φ - d v_a sin φ, v_f sin φ + d v_a cos φ)``; every operation is
    elementwise (the scalar kernel, :mod:`.kernel`, repeats them bit for bit).
    """
    phi = q[:, 2]
    c, s = np.cos(phi), np.sin(phi)
    vf = nu[:, 0]
    dva = d_ac * nu[:, 1]
    rd = np.empty((q.shape[0], 2))
    rd[:, 0] = vf * c - dva * s
    rd[:, 1] = vf * s + dva * c
    return rd


def M1(s: np.ndarray, inertia_ratio: np.ndarray) -> np.ndarray:
    """Mismatch map of eq. (11): ``M_i s = M_i⁰ s + M_i¹(s) δ_i`` with scalar ``δ_i``.

    With ``m_i = m_i⁰ + δ_i`` and ``I_i = I_i⁰ + κ_i δ_i`` (the paper: κ = 1/2),
    ``M_i¹(s) = (s_1, κ_i s_2)ᵀ``.  ``s`` is ``(n, 2)``; returns ``(n, 2)``.
    """
    return s * np.stack((np.ones_like(inertia_ratio), inertia_ratio), axis=1)


def plant_derivative(
    q: np.ndarray, nu: np.ndarray, force: np.ndarray, mass: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand side of (2): ``q̇ = S(q) ν``, ``ν̇ = M⁻¹ (u + d)``.

    ``force`` is ``u + d`` ``(n, 2)``; ``mass`` is ``(n, 2)`` = ``(m_i, I_i)``.
    """
    x = np.concatenate((q, nu), axis=1)
    dx = _rhs(x, force / mass)
    return dx[:, :3], dx[:, 3:]


def _rhs(x: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """``ẋ`` for the stacked state ``x = (x_A, y_A, φ, v_f, v_a)`` ``(n, 5)``."""
    dx = np.empty_like(x)
    phi = x[:, 2]
    dx[:, 0] = x[:, 3] * np.cos(phi)
    dx[:, 1] = x[:, 3] * np.sin(phi)
    dx[:, 2] = x[:, 4]
    dx[:, 3:] = acc
    return dx


def plant_step(
    q: np.ndarray,
    nu: np.ndarray,
    u: np.ndarray,
    d0: np.ndarray,
    d1: np.ndarray,
    mass: np.ndarray,
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of (2) over ``[t_k, t_k + h]``.

    ``u`` is held constant (zero-order hold), the disturbance is interpolated
    linearly between ``d0 = d(t_k)`` and ``d1 = d(t_k + h)`` (the exosystem's
    samples), so the midpoint stages see ``(d0 + d1) / 2``.  ``mass`` is
    ``(n, 2)`` = ``(m_i, I_i)``, the *true* values.  Returns ``(q, nu)`` at
    ``t_k + h``.
    """
    a0 = (u + d0) / mass
    a1 = (u + d1) / mass
    am = 0.5 * (a0 + a1)
    x = np.concatenate((q, nu), axis=1)
    k1 = _rhs(x, a0)
    k2 = _rhs(x + (0.5 * h) * k1, am)
    k3 = _rhs(x + (0.5 * h) * k2, am)
    k4 = _rhs(x + h * k3, a1)
    x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return x[:, :3], x[:, 3:]
