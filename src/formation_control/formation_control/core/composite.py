"""Composite adaptation of ``Gamma: auto``: (23)'s gradient plus a least-squares term.

The closed loop (28) gives, for constant true parameters ``ξ`` (t ≥ the mismatch),
``M Ż = R(σ) η̂ - K_Z Z - ρ (ξ̂ - ξ)`` with ``η̂̇ = H η̂``.  With ``M = M⁰ + δ M¹`` and
``δ = Σ_j c_F[j] ξ_j`` (the ``F₁`` columns of the parametrization), filtering both
sides with ``F = λ_f/(s + λ_f)`` gives a regression that each robot can form from
its own signals, without ``Ż`` or ``θ`` (docs/derivation.md, "Composite adaptation"):

    W ξ = y - F[R(σ) η̂],   W = F[ρ] - M¹(F[Ż]) c_Fᵀ,
    y = M⁰ F[Ż] + K_Z F[Z] + F[ρ ξ̂],   F[Ż] = λ_f (Z - F[Z]),

so the prediction error ``e = W ξ̂ - y = W ξ̃`` up to terms that decay with ``η̂``.
For constant ``ξ̂`` it is ``e = -F[M̂ Ż + K_Z Z]`` (``M̂`` the mass that ``ξ̂`` implies),
a filtered residual of the error dynamics, which is what keeps its target and the
gradient's (``Z → 0``) the same in the sampled loop too (docs/derivation.md).

The estimate and its information ``Λ`` (``Γ⁻¹`` of (23); ``Λ₀ = Γ_auto⁻¹`` the frozen
one) follow

    ξ̂̇ = Λ⁻¹ (ρᵀ Z - κ n Wᵀ K_Z⁻¹ e),
    Λ̇  = κ n Wᵀ K_Z⁻¹ W - λ (Λ - Λ₀),     n = 1 / (1 + κ tr(K_Z⁻¹ W Λ⁻¹ Wᵀ) / λ_s),

and ``V = ε η̂ᵀQη̂ + ½ ZᵀMZ + ½ ξ̃ᵀ Λ ξ̃`` decreases along (28) as in (30), with
the extra terms ``-½ κ n ‖W ξ̃‖²_{K_Z⁻¹} - ½ λ ξ̃ᵀ (Λ - Λ₀) ξ̃ ≤ 0`` (``Λ ⪰ Λ₀`` is
invariant, so the gain ``Λ⁻¹`` never exceeds the frozen one; ``n ∈ (0, 1]`` bounds
the least-squares term's instantaneous rate by ``λ_s``).

Every function takes the group's batched arrays (leading axis ``n``) and uses only
elementwise IEEE operations and sums in index order, so that
:class:`~.kernel.RobotKernel`, which calls them with ``n = 1``, gets the group
code's bits (``test/test_kernel.py``).  Shapes: ``rho_f, W (n, p, 2)`` in the
``ρᵀ`` layout, ``Z, Z_f, y_f, e (n, 2)``, ``L, L0 (n, p, p)`` (``Λ``, ``Λ₀``),
``xi_hat, grad (n, p)``; ``K, Kinv (n, 2, 2)``; constants ``(n,)``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "filters_rate",
    "filters_step",
    "prediction_error",
    "composite_rate",
    "composite_step",
    "spd_solve",
    "whitening",
    "whitened",
]


def _sum_p(x: np.ndarray) -> np.ndarray:
    """``Σ_j x[:, j, ...]`` in index order (a reduction over a non-innermost axis)."""
    return np.add.reduce(x[:, :, None], axis=1)[:, 0]


def _mat2(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A x`` for ``A (n, 2, 2)`` and ``x (n, …, 2)`` (the last axis), elementwise."""
    x0, x1 = x[..., 0], x[..., 1]
    s = (slice(None),) + (None,) * (x.ndim - 2)
    out = np.empty_like(x)
    out[..., 0] = A[:, 0, 0][s] * x0 + A[:, 0, 1][s] * x1
    out[..., 1] = A[:, 1, 0][s] * x0 + A[:, 1, 1][s] * x1
    return out


def filters_rate(rho_t, Z, rho_xi, rho_f, Z_f, y_f, lam_f):
    """Right-hand sides of ``F[ρ]``, ``F[Z]``, ``F[ρ ξ̂]`` (``lam_f (n,)``)."""
    lf = lam_f[:, None]
    return lf[:, :, None] * (rho_t - rho_f), lf * (Z - Z_f), lf * (rho_xi - y_f)


def filters_step(rho_t, Z, rho_xi, rho_f, Z_f, y_f, alpha):
    """One sample of the filters ``F[ρ]``, ``F[Z]``, ``F[ρ ξ̂]``, exact for inputs held
    over it: ``x + α (v - x)``, ``α = 1 - e^{-λ_f h}`` ``(n,)``."""
    al = alpha[:, None]
    return (
        rho_f + al[:, :, None] * (rho_t - rho_f),
        Z_f + al * (Z - Z_f),
        y_f + al * (rho_xi - y_f),
    )


def prediction_error(xi_hat, rho_f, Z, Z_f, y_f, M0, m1, cF, K, lam_f):
    """``W (n, p, 2)`` and ``e = W ξ̂ - y (n, 2)`` (module docstring)."""
    Fd = lam_f[:, None] * (Z - Z_f)  # F[Ż]
    W = rho_f - cF[:, :, None] * (m1 * Fd)[:, None, :]
    y = M0 * Fd + _mat2(K, Z_f) + y_f
    e = _sum_p(W * xi_hat[:, :, None]) - y
    return W, e


def _information_rate(W, Kinv, kn):
    """``κ n Wᵀ K⁻¹ W (n, p, p)`` for ``kn = κ n (n,)``."""
    KW = _mat2(Kinv, W)  # row j: K⁻¹ W_j
    WKW = W[:, :, None, 0] * KW[:, None, :, 0] + W[:, :, None, 1] * KW[:, None, :, 1]
    return kn[:, None, None] * WKW


def _solved(solve, L, W, e, grad, Kinv, kappa, cap):
    """``X = L⁻¹ Wᵀ (n, p, 2)``, ``κ n`` and ``L⁻¹ (ρᵀ Z - κ n Wᵀ K⁻¹ e) (n, p)`` from one
    ``solve(L, [Wᵀ, ρᵀ Z])``: ``n`` needs ``X``, and the second is ``L⁻¹ ρᵀ Z - κ n X K⁻¹ e``."""
    sol = solve(L, np.concatenate((W, grad[:, :, None]), axis=2))
    X = sol[:, :, :2]
    kn = _normalized(kappa, cap, W, X, Kinv)
    Ke = _mat2(Kinv, e)
    return (
        X,
        kn,
        sol[:, :, 2] - kn[:, None] * (X[:, :, 0] * Ke[:, None, 0] + X[:, :, 1] * Ke[:, None, 1]),
    )


def spd_solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A⁻¹ B`` for symmetric positive definite ``A (n, p, p)`` and ``B (n, p, k)``:
    Gauss-Jordan without pivoting, elementwise, so every robot's bits are those of
    ``n = 1``."""
    p = A.shape[1]
    M = np.concatenate((A, B), axis=2)
    for c in range(p):
        row = M[:, c, :] / M[:, c, c][:, None]
        M = M - M[:, :, c][:, :, None] * row[:, None, :]
        M[:, c, :] = row
    return M[:, :, p:]


def whitening(L0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T = C⁻¹ (n, p, p)`` of the Cholesky factor ``Λ₀ = C Cᵀ`` and ``Λ̃₀ = T Λ₀ Tᵀ``
    (``≈ I``, symmetrized): coordinates in which the continuous law is well conditioned.

    ``Λ₀`` reaches scaled condition numbers near 10¹¹ (its a-block is regularized only
    by ``ε`` of :class:`~.autogain.AutoGain`), so ``Λ⁻¹ v`` is known to about 10⁻⁵ and
    moves by as much for a relative change of ``Λ`` far below any tolerance; an adaptive
    solver reads that as local error of ``ξ̂`` and shortens its steps to it.  With
    ``χ = T⁻ᵀ ξ̂`` and ``Λ̃ = T Λ Tᵀ ⪰ Λ̃₀`` the law keeps its form (:func:`whitened`),
    ``Λ̃⁻¹`` is bounded by one, and an error in ``χ`` is one in the metric ``Λ₀`` of (29).
    """
    T = np.linalg.inv(np.linalg.cholesky(L0))
    Lt = T @ L0 @ np.swapaxes(T, 1, 2)
    return T, 0.5 * (Lt + np.swapaxes(Lt, 1, 2))


def whitened(T: np.ndarray, W: np.ndarray, grad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T W, T grad)``: the regressor and gradient of :func:`composite_rate` in the
    coordinates of :func:`whitening`, where ``e = W ξ̂ - y = (T W)ᵀ χ - y`` and
    ``χ̇ = T⁻ᵀ ξ̂̇ = Λ̃⁻¹ T (ρᵀ Z - κ n Wᵀ K⁻¹ e)``; ``n`` is unchanged
    (``tr(K⁻¹ W Λ⁻¹ Wᵀ)`` is invariant)."""
    return T @ W, (T @ grad[:, :, None])[:, :, 0]


def _normalized(kappa, cap, W, X, Kinv):
    """``κ n``, ``n = 1/(1 + κ q/λ_s)``, ``q = tr(K⁻¹ W Λ⁻¹ Wᵀ)`` from ``X = Λ⁻¹ Wᵀ (n, p, 2)``."""
    KW = _mat2(Kinv, W)
    q = _sum_p(KW[:, :, 0] * X[:, :, 0] + KW[:, :, 1] * X[:, :, 1])
    return kappa / (1.0 + (kappa * q) / cap)


def composite_rate(L, L0, W, e, grad, Kinv, kappa, forget, cap):
    """``(ξ̂̇, Λ̇)`` of the continuous law; ``grad = ρᵀ Z``."""
    _, kn, xi_dot = _solved(np.linalg.solve, L, W, e, grad, Kinv, kappa, cap)
    return xi_dot, _information_rate(W, Kinv, kn) - forget[:, None, None] * (L - L0)


def composite_step(xi_hat, L, L0, W, e, grad, Kinv, h, kappa, forget, cap):
    """One sample ``h`` of the law: ``(ξ̂⁺, Λ⁺)``.

    ``Λ' = Λ - h λ (Λ - Λ₀)``, ``n`` from ``Λ'``, ``Λ⁺ = Λ' + h κ n Wᵀ K⁻¹ W``
    (symmetrized to the bit) and ``ξ̂⁺ = ξ̂ + h (Λ⁺)⁻¹ (ρᵀ Z - κ n Wᵀ K⁻¹ e)``: with
    the new information the least-squares part contracts ``ξ̃`` as ``(Λ⁺)⁻¹ Λ'`` for
    any step, where an explicit step of a gain this large would not.

    One solve with ``Λ'`` gives ``X = Λ'⁻¹ Wᵀ`` (for ``n``) and ``Λ'⁻¹ ρᵀ Z``;
    ``(Λ⁺)⁻¹`` follows from them by the Woodbury identity for the rank-2 update,
    ``(Λ' + Wᵀ C W)⁻¹ u = Λ'⁻¹ u - X C (I + W X C)⁻¹ W Λ'⁻¹ u``, ``C = h κ n K⁻¹``,
    with a 2 × 2 inverse.
    """
    Lp = L - (h * forget)[:, None, None] * (L - L0)
    X, kn, u0 = _solved(spd_solve, Lp, W, e, grad, Kinv, kappa, cap)
    Ln = Lp + h * _information_rate(W, Kinv, kn)
    Ln = 0.5 * (Ln + Ln.swapaxes(1, 2))
    C = (h * kn)[:, None, None] * Kinv  # (n, 2, 2)
    XC = _mat2(np.ascontiguousarray(C.swapaxes(1, 2)), X)  # rows: X_j C
    G = _sum_p(W[:, :, :, None] * XC[:, :, None, :])  # W X C (n, 2, 2)
    G[:, 0, 0] += 1.0
    G[:, 1, 1] += 1.0
    Wu = _sum_p(W * u0[:, :, None])  # W Λ'⁻¹ u (n, 2)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    c0 = (G[:, 1, 1] * Wu[:, 0] - G[:, 0, 1] * Wu[:, 1]) / det  # (I + W X C)⁻¹ W Λ'⁻¹ u
    c1 = (G[:, 0, 0] * Wu[:, 1] - G[:, 1, 0] * Wu[:, 0]) / det
    step = u0 - (XC[:, :, 0] * c0[:, None] + XC[:, :, 1] * c1[:, None])
    return xi_hat + h * step, Ln
