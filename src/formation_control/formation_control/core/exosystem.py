"""Multi-sinusoidal exosystem (3), its internal model and Sylvester equation (21).

Conventions (``shared/paper/NOTES.md``, pins 2-3):

* ``Φ^σ = diag{Φ_0, (f_1 + σ_1) J, …, (f_k + σ_k) J}`` with
  ``J = [[0, -1], [1, 0]]`` and the optional bias block ``Φ_0 = 0`` (1×1);
* the physical exosystem state is ``w`` with ``ẇ = Φ^σ w`` and
  ``d = -Ψ w``; the paper's state is ``θ = T^σ w`` so that (3) holds:
  ``θ̇ = T^σ Φ^σ (T^σ)⁻¹ θ``, ``d = -Ψ (T^σ)⁻¹ θ``.
* ``T^σ`` solves ``T^σ Φ^σ - H T^σ = N Ψ`` (21).
"""

from __future__ import annotations

import numpy as np

from .linalg import block_diag, expm, solve_sylvester

__all__ = [
    "ExosystemError",
    "J",
    "phi_matrix",
    "sylvester_T",
    "check_assumptions",
    "transition",
]

J = np.array([[0.0, -1.0], [1.0, 0.0]])


class ExosystemError(ValueError):
    """An assumption (A0)-(A2) fails, or the exosystem is malformed."""


def phi_matrix(frequencies: np.ndarray, bias: bool = False) -> np.ndarray:
    """``Φ = diag{[0], ω_1 J, …, ω_k J}`` for frequencies ``ω_h`` (rad/s).

    Returns ``(m, m)`` with ``m = 2k + bias``.
    """
    frequencies = np.atleast_1d(np.asarray(frequencies, dtype=float))
    blocks = [np.zeros((1, 1))] if bias else []
    blocks += [w * J for w in frequencies]
    return block_diag(*blocks)


def sylvester_T(H: np.ndarray, N: np.ndarray, Psi: np.ndarray, Phi: np.ndarray) -> np.ndarray:
    """Solve (21) ``T Φ - H T = N Ψ`` for ``T`` (``(m, m)``)."""
    return solve_sylvester(-H, Phi, N @ Psi)


def check_assumptions(H: np.ndarray, N: np.ndarray, Phi: np.ndarray, what: str = "") -> None:
    """Check (A0) H Hurwitz, (A1) (H, N) controllable, (A2) spec(H) ∩ spec(Φ) = ∅.

    Raises :class:`ExosystemError` naming the assumption that fails.
    """
    prefix = f"{what}: " if what else ""
    m = H.shape[0]
    eig_h = np.linalg.eigvals(H)
    if not np.all(eig_h.real < 0):
        raise ExosystemError(
            f"{prefix}assumption A0 fails: H is not Hurwitz (eigenvalues {np.round(eig_h, 6)})"
        )
    ctrb = np.hstack([np.linalg.matrix_power(H, j) @ N for j in range(m)])
    if np.linalg.matrix_rank(ctrb, tol=1e-9 * max(1.0, np.abs(ctrb).max())) < m:
        raise ExosystemError(f"{prefix}assumption A1 fails: (H, N) is not controllable")
    eig_phi = np.linalg.eigvals(Phi)
    gap = np.min(np.abs(eig_h[:, None] - eig_phi[None, :]))
    if gap < 1e-9:
        raise ExosystemError(
            f"{prefix}assumption A2 fails: H and Φ share an eigenvalue (spectra not disjoint)"
        )


def transition(Phi: np.ndarray, h: float) -> np.ndarray:
    """Exact transition matrix ``exp(Φ h)`` of the exosystem over ``h`` seconds."""
    return expm(Phi * h)
