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
    "G_dot",
    "M1",
    "plant_derivative",
    "plant_step",
]


def front_point(q: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """Front point ``r_i = (x_A, y_A) + d_AC (cos φ, sin φ)``, eq. (4). Returns ``(n, 2)``."""
    phi = q[:, 2]
    return q[:, :2] + (d_ac[:, None] * np.stack((np.cos(phi), np.sin(phi)), axis=1))


def G_matrix(phi: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """``G_i(φ_i) = [[cos φ, sin φ], [-d sin φ, d cos φ]]``, eq. (6). Returns ``(n, 2, 2)``."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack((np.stack((c, s), -1), np.stack((-d_ac * s, d_ac * c), -1)), -2)


def G_dot(phi: np.ndarray, omega: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """Time derivative ``Ġ_i = φ̇_i ∂G_i/∂φ`` with ``φ̇_i = v_a,i``. Returns ``(n, 2, 2)``."""
    c, s = omega * np.cos(phi), omega * np.sin(phi)
    return np.stack((np.stack((-s, c), -1), np.stack((-d_ac * c, -d_ac * s), -1)), -2)


def front_velocity(q: np.ndarray, nu: np.ndarray, d_ac: np.ndarray) -> np.ndarray:
    """``ṙ_i = G_i(φ_i)ᵀ ν_i``, eq. (7). Returns ``(n, 2)``."""
    phi = q[:, 2]
    c, s = np.cos(phi), np.sin(phi)
    v, w = nu[:, 0], nu[:, 1] * d_ac
    return np.stack((c * v - s * w, s * v + c * w), axis=1)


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
    phi = q[:, 2]
    qdot = np.stack((nu[:, 0] * np.cos(phi), nu[:, 0] * np.sin(phi), nu[:, 1]), axis=1)
    return qdot, force / mass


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
    f0 = u + d0
    fm = u + 0.5 * (d0 + d1)
    f1 = u + d1
    k1q, k1v = plant_derivative(q, nu, f0, mass)
    k2q, k2v = plant_derivative(q + 0.5 * h * k1q, nu + 0.5 * h * k1v, fm, mass)
    k3q, k3v = plant_derivative(q + 0.5 * h * k2q, nu + 0.5 * h * k2v, fm, mass)
    k4q, k4v = plant_derivative(q + h * k3q, nu + h * k3v, f1, mass)
    q_next = q + (h / 6.0) * (k1q + 2.0 * (k2q + k3q) + k4q)
    nu_next = nu + (h / 6.0) * (k1v + 2.0 * (k2v + k3v) + k4v)
    return q_next, nu_next
