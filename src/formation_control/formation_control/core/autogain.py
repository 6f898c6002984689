"""Automatic adaptation gain ``Gamma: auto`` of (23) (docs/derivation.md, "Γ auto").

Each robot keeps, from its own regressor, the running means ``S = E_μ[a aᵀ]``
and ``g_j = E_μ[ρ_jᵀ K_Z⁻¹ ρ_j]``; :meth:`AutoGain.gain` computes ``Γ`` from
them, on Python floats, once, at the first instant adaptation is on, so the
batched :class:`~.controller.Controller` and :class:`~.kernel.RobotKernel`
freeze the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AutoGain"]


@dataclass(frozen=True)
class AutoGain:
    """Constants of the automatic gain of one robot (docs/derivation.md, "Γ auto").

    ``a_cols``: the parameters whose regressor columns are ``Cₐ[j] a`` only (the
    ``R(σ) - R(0)`` part of (P)); ``b_cols``: the others (``δ``, ``R(σ)δ``), whose
    columns ``C_b[j] b + c_F[j] F₁`` vanish with ``Z`` and ``V̇``.
    ``W[j][k][q][r] = (Cₐ[j]ᵀ K_Z⁻¹ Cₐ[k])_{qr}`` so that
    ``E[ρ_jᵀ K_Z⁻¹ ρ_k] = Σ_qr W[j][k][q][r] S_qr`` on the a-block.
    ``S0 = ½ T⁰ T⁰ᵀ``: ``E[a aᵀ]`` of the nominal model for unit amplitudes, the
    prior of ``S`` (``a ≈ -θ = -T w``).
    """

    a_cols: tuple[int, ...]
    b_cols: tuple[int, ...]
    W: list  # (p_a, p_a, m, m) nested lists
    Kinv: tuple[float, float, float]  # (K⁻¹₀₀, K⁻¹₀₁ + K⁻¹₁₀, K⁻¹₁₁)
    S0: np.ndarray  # (m, m)
    omega_min: float = math.inf  # rad/s: the lowest nominal frequency of the robot's exosystem
    c: float = 10.0  # 1/s: a-block rate scale; each of the p_a directions gets at most c/√p_a
    kappa_omega: float = 0.5  # the per-direction rate is at most kappa_omega * omega_min
    eps: float = 1e-10  # relative regularization of the a-block Gram
    c_b: float = 0.1  # 1/s: b-block rate relative to its energy at the switch
    mu: float = 2.0  # 1/s: forgetting rate of S and g
    # composite adaptation (core/composite.py) from the freeze on
    kappa_pe: float = 1.0e4  # weight of the prediction-error term, in the K_Z⁻¹ metric
    lambda_f: float = 20.0  # 1/s: bandwidth of the regressor filter F = λ_f/(s + λ_f)
    forget: float = 1.0  # 1/s: rate at which the information Γ⁻¹ relaxes to the frozen one
    rate_pe: float = 50.0  # 1/s: bound of the prediction-error term's instantaneous rate

    @staticmethod
    def build(Ca, Cb, cF, K_Z, T0, frequencies=()) -> AutoGain:
        """From the regressor tensors ``Ca, Cb (p, 2, m)``, ``cF (p,)``, ``K_Z``, ``T⁰``
        and the robot's nominal exosystem frequencies (rad/s; a bias block's 0 is ignored)."""
        Ca, Cb, cF = np.asarray(Ca), np.asarray(Cb), np.asarray(cF)
        p = cF.shape[0]
        a_cols = tuple(j for j in range(p) if not Cb[j].any() and cF[j] == 0.0)
        b_cols = tuple(j for j in range(p) if j not in a_cols)
        if any(Ca[j].any() for j in b_cols):
            raise ValueError("Gamma auto needs each regressor column to use a or (b, F1) only")
        Kinv = np.linalg.inv(K_Z)
        W = [[(Ca[j].T @ Kinv @ Ca[k]).tolist() for k in a_cols] for j in a_cols]
        return AutoGain(
            a_cols=a_cols,
            b_cols=b_cols,
            W=W,
            Kinv=(float(Kinv[0, 0]), float(Kinv[0, 1] + Kinv[1, 0]), float(Kinv[1, 1])),
            S0=0.5 * (T0 @ T0.T),
            omega_min=min((float(f) for f in frequencies if f > 0.0), default=math.inf),
        )

    @property
    def rate(self) -> float:
        """Per-direction rate of the a-block: ``min(c/√p_a, κ_ω ω_min)`` (1/s)."""
        return min(self.c / math.sqrt(len(self.a_cols)), self.kappa_omega * self.omega_min)

    def gain(self, S, g) -> list[list[float]]:
        """``Γ`` (p × p, nested lists) from ``S`` (m × m) and ``g`` (p,), on Python floats.

        a-block: ``r (G + ε tr(G)/p_a I)⁻¹``, ``r`` = :attr:`rate`, with ``G_jk = Σ W_jkqr S_qr``;
        b-block: ``c_b / g_j`` on the diagonal; zero coupling between the blocks.
        The result is symmetric to the bit and positive definite (``S ≻ 0``, ``g_j > 0``).
        Both the batched code and :class:`~.kernel.RobotKernel` call this, so the
        frozen gain is the same bits in every mode.
        """
        G, reg = self._gram(S)
        Ginv = _spd_inverse(G)
        a, b = self.a_cols, self.b_cols
        out = [[0.0] * (len(a) + len(b)) for _ in range(len(a) + len(b))]
        scale = self.rate
        for x, j in enumerate(a):
            for y, k in enumerate(a):
                out[j][k] = scale * (0.5 * (Ginv[x][y] + Ginv[y][x]))
        for j in b:
            # g_j = 0 only if column j was never excited; fall back to the a-block scale
            out[j][j] = self.c_b / (g[j] if g[j] > 0.0 else reg)
        return out

    def information(self, S, g) -> list[list[float]]:
        """``Γ⁻¹`` of :meth:`gain` without inverting it: ``(G + ε tr(G)/p_a I) / r`` and
        ``g_j / c_b``; the level to which the composite law's information relaxes
        (:mod:`.composite`)."""
        G, reg = self._gram(S)
        a, b = self.a_cols, self.b_cols
        out = [[0.0] * (len(a) + len(b)) for _ in range(len(a) + len(b))]
        scale = self.rate
        for x, j in enumerate(a):
            for y, k in enumerate(a):
                out[j][k] = (0.5 * (G[x][y] + G[y][x])) / scale
        for j in b:
            out[j][j] = (g[j] if g[j] > 0.0 else reg) / self.c_b
        return out

    def _gram(self, S) -> tuple[list[list[float]], float]:
        """The regularized a-block Gram ``G + ε tr(G)/p_a I`` and ``ε tr(G)/p_a``."""
        pa, m = len(self.a_cols), len(S)
        G = []
        for j in range(pa):
            row = []
            for k in range(pa):
                Wjk = self.W[j][k]
                acc = 0.0
                for q in range(m):
                    for r in range(m):
                        acc = acc + Wjk[q][r] * S[q][r]
                row.append(acc)
            G.append(row)
        reg = self.eps * sum(G[j][j] for j in range(pa)) / pa
        for j in range(pa):
            G[j][j] = G[j][j] + reg
        return G, reg


def _spd_inverse(A: list[list[float]]) -> list[list[float]]:
    """Inverse of a symmetric positive definite matrix by Gauss-Jordan (no pivoting)."""
    n = len(A)
    M = [list(row) + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(A)]
    for c in range(n):
        piv = M[c][c]
        if not piv > 0.0:
            raise ValueError("Gamma auto: the excitation Gram is not positive definite")
        M[c] = [x / piv for x in M[c]]
        for r in range(n):
            if r != c:
                f = M[r][c]
                if f != 0.0:
                    M[r] = [x - f * y for x, y in zip(M[r], M[c])]
    return [row[n:] for row in M]
