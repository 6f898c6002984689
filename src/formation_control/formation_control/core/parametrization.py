"""Linear parametrizations (22) of the controller's unknown term.

With ``R(σ) := Ψ (T^σ)⁻¹`` (``T^σ`` from (21)), ``a := N M⁰ Z - η``,
``b := ζ + N M¹(Z)`` and ``F₁(V̇) := -M¹(V̇)``, the part of the ideal control
that depends on the unknowns ``(δ, σ)`` is (docs/derivation.md)::

    ρ ξ = F₁(V̇) δ + R(σ) b δ + (R(σ) - R(0)) a.                       (P)

Both parametrizations below write (P) as ``ρ(a, b, F₁) ξ`` with a regressor
that is linear in ``(a, b, F₁)``: column ``j`` of ``ρ`` is
``Cₐ[j] a + C_b[j] b + c_F[j] F₁``.  They differ in the unknown vector ``ξ``.

* :class:`PaperParametrization` — the paper's seven parameters
  ``ξ = l(σ) (δ, σ, δσ, σ², δσ², σ³, δσ³)`` for one harmonic per robot.
  ``R(σ) = P(σ) / q(σ)`` with a quadratic ``q`` and a cubic matrix polynomial
  ``P``, both *computed* from ``H, N, Ψ, f₀`` (exact rational reconstruction,
  see :func:`rational_form`).  Normalization: ``q(0) = 1``, so
  ``l(σ) = 1/q(σ)`` equals 1 at the nominal frequency; the paper's
  ``l(σ)`` is ours divided by ``q``'s constant term in the paper's scaling
  (203283290940 for Section 5).
* :class:`GeneralParametrization` — any number of harmonics (and a bias
  block): ``ξ = (δ, vec(R(σ) δ), vec(R(σ) - R(0)))`` with ``1 + 4m``
  entries (``m`` the exosystem dimension), row-major ``vec``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .exosystem import phi_matrix, sylvester_T

__all__ = [
    "Parametrization",
    "PaperParametrization",
    "GeneralParametrization",
    "rational_form",
    "make_parametrization",
]


def R_of(H, N, Psi, frequencies, bias) -> np.ndarray:
    """``R = Ψ (T)⁻¹`` for the exosystem with the given (true) frequencies. ``(2, m)``."""
    T = sylvester_T(H, N, Psi, phi_matrix(frequencies, bias))
    return Psi @ np.linalg.inv(T)


@dataclass(frozen=True)
class Parametrization:
    """Regressor tensors of ``ρ``: ``Ca, Cb (p, 2, m)``, ``cF (p,)`` and ``R0 = R(0)``."""

    Ca: np.ndarray
    Cb: np.ndarray
    cF: np.ndarray
    R0: np.ndarray
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        return int(self.cF.shape[0])

    def regressor(self, a: np.ndarray, b: np.ndarray, F1: np.ndarray) -> np.ndarray:
        """``ρ`` ``(n, 2, p)`` for ``a, b (n, m)`` and ``F₁ (n, 2)``."""
        return (
            np.einsum("jpq,nq->npj", self.Ca, a)
            + np.einsum("jpq,nq->npj", self.Cb, b)
            + F1[:, :, None] * self.cF
        )

    def true_parameters(self, delta: float, sigma: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


def rational_form(
    H: np.ndarray, N: np.ndarray, Psi: np.ndarray, f0: float, bias: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Exact rational form ``R(σ) = P(σ) / q(σ)`` for one harmonic of nominal frequency ``f0``.

    Finds the lowest-degree denominator ``q`` (then the lowest-degree numerator
    ``P``) that reproduce ``R(σ)`` at Chebyshev points of ``σ/f0 ∈ [-0.8, 1.6]``
    to round-off, normalized to ``q(0) = 1``.  Returns ``(q_coeffs (dq+1,),
    P_coeffs (dp+1, 2, m))`` in increasing powers of σ.
    """
    m = H.shape[0]
    n_pts = 4 * m + 12
    s = 0.4 + 1.2 * np.cos(np.pi * (np.arange(n_pts) + 0.5) / n_pts)
    Rs = np.array([R_of(H, N, Psi, [f0 * (1.0 + sj)], bias) for sj in s])  # (n_pts, 2, m)
    scale = np.abs(Rs).max()
    Rs = Rs / scale
    for dq in range(0, 2 * m + 1):
        for dp in range(0, 2 * m + 2):
            Vq = s[:, None] ** np.arange(dq + 1)  # (n_pts, dq+1)
            Vp = s[:, None] ** np.arange(dp + 1)
            rows = []
            for p in range(2):
                for q in range(m):
                    blk_q = Rs[:, p, q][:, None] * Vq
                    blk_p = np.zeros((n_pts, 2 * m * (dp + 1)))
                    idx = (p * m + q) * (dp + 1)
                    blk_p[:, idx : idx + dp + 1] = -Vp
                    rows.append(np.hstack([blk_q, blk_p]))
            A = np.vstack(rows)
            if A.shape[0] <= A.shape[1]:
                continue
            _, sv, vt = np.linalg.svd(A)
            if sv[-1] < 1e-11 * sv[0]:
                c = vt[-1]
                qc = c[: dq + 1]
                pc = c[dq + 1 :].reshape(2, m, dp + 1)
                if abs(qc[0]) < 1e-12:
                    continue
                pc = pc / qc[0] * scale
                qc = qc / qc[0]
                powers = f0 ** -np.arange(max(dq, dp) + 1)
                q_sigma = qc * powers[: dq + 1]
                p_sigma = np.moveaxis(pc, -1, 0) * powers[: dp + 1, None, None]
                return q_sigma, p_sigma
    raise ValueError("could not find an exact rational form for R(σ)")


class PaperParametrization(Parametrization):
    """The paper's ``ξ = l(σ)(δ, σ, δσ, σ², δσ², σ³, δσ³)`` (Section 5), one harmonic.

    From ``R(σ) q(σ) = P₀ + P₁σ + P₂σ² + P₃σ³`` and ``q = 1 + q₁σ + q₂σ²``
    (so ``R(0) = P₀``), (P) times ``q(σ) l(σ) = 1`` gives the columns

    ====  ==========  ==========================
    j     ξ_j / l     column of ρ
    ====  ==========  ==========================
    0     δ           P₀ b + F₁
    1     σ           (P₁ - q₁P₀) a
    2     δσ          P₁ b + q₁ F₁
    3     σ²          (P₂ - q₂P₀) a
    4     δσ²         P₂ b + q₂ F₁
    5     σ³          P₃ a
    6     δσ³         P₃ b
    ====  ==========  ==========================
    """

    def __init__(self, H, N, Psi, f0: float, bias: bool = False):
        q_c, P_c = rational_form(H, N, Psi, f0, bias)
        if len(q_c) > 3 or len(P_c) > 4:
            raise ValueError(
                "the paper's seven-parameter form needs deg q ≤ 2 and deg P ≤ 3 "
                f"(got {len(q_c) - 1} and {len(P_c) - 1}); use parametrization: general"
            )
        q_c = np.concatenate([q_c, np.zeros(3 - len(q_c))])
        P_c = np.concatenate([P_c, np.zeros((4 - len(P_c),) + P_c.shape[1:])])
        m = H.shape[0]
        P0, P1, P2, P3 = P_c
        _, q1, q2 = q_c
        Z = np.zeros((2, m))
        Ca = np.array([Z, P1 - q1 * P0, Z, P2 - q2 * P0, Z, P3, Z])
        Cb = np.array([P0, Z, P1, Z, P2, Z, P3])
        cF = np.array([1.0, 0.0, q1, 0.0, q2, 0.0, 0.0])
        super().__init__(
            Ca=Ca,
            Cb=Cb,
            cF=cF,
            R0=P0.copy(),
            names=("l·δ", "l·σ", "l·δσ", "l·σ²", "l·δσ²", "l·σ³", "l·δσ³"),
        )
        object.__setattr__(self, "denominator", q_c)
        object.__setattr__(self, "numerator", P_c)

    def l(self, sigma: float) -> float:
        """``l(σ) = 1 / q(σ)`` with ``q(0) = 1``."""
        q = self.denominator
        return 1.0 / (q[0] + q[1] * sigma + q[2] * sigma**2)

    def true_parameters(self, delta: float, sigma) -> np.ndarray:
        s = float(np.atleast_1d(sigma)[0])
        dl = float(delta)
        return self.l(s) * np.array([dl, s, dl * s, s**2, dl * s**2, s**3, dl * s**3])


class GeneralParametrization(Parametrization):
    """``ξ = (δ, vec(R(σ) δ), vec(R(σ) - R(0)))``, any number of harmonics.

    Columns: ``F₁`` for ``δ``; ``e_p b_q`` for ``(R(σ)δ)_{pq}``; ``e_p a_q`` for
    ``(R(σ) - R(0))_{pq}``; ``p = 1 + 4m`` parameters.
    """

    def __init__(self, H, N, Psi, frequencies, bias: bool = False):
        m = H.shape[0]
        E = np.zeros((2 * m, 2, m))
        for p in range(2):
            for q in range(m):
                E[p * m + q, p, q] = 1.0
        zero = np.zeros((1, 2, m))
        zeros_e = np.zeros_like(E)
        Ca = np.concatenate([zero, zeros_e, E])
        Cb = np.concatenate([zero, E, zeros_e])
        cF = np.zeros(1 + 4 * m)
        cF[0] = 1.0
        names = (
            ("δ",)
            + tuple(f"(Rδ)[{p},{q}]" for p in range(2) for q in range(m))
            + tuple(f"(R-R0)[{p},{q}]" for p in range(2) for q in range(m))
        )
        R0 = R_of(H, N, Psi, frequencies, bias)
        super().__init__(Ca=Ca, Cb=Cb, cF=cF, R0=R0, names=names)
        object.__setattr__(self, "_model", (H, N, Psi, np.asarray(frequencies, float), bias))

    def true_parameters(self, delta: float, sigma) -> np.ndarray:
        H, N, Psi, f, bias = self._model
        R = R_of(H, N, Psi, f + np.asarray(sigma, float), bias)
        return np.concatenate([[float(delta)], (R * delta).ravel(), (R - self.R0).ravel()])


def make_parametrization(kind: str, H, N, Psi, frequencies, bias: bool) -> Parametrization:
    """Build the parametrization named ``kind`` (``"paper"`` or ``"general"``)."""
    frequencies = np.atleast_1d(np.asarray(frequencies, float))
    if kind == "paper":
        if len(frequencies) != 1:
            raise ValueError(
                "parametrization 'paper' needs exactly one harmonic per robot "
                f"(got {len(frequencies)}); use 'general'"
            )
        return PaperParametrization(H, N, Psi, float(frequencies[0]), bias)
    if kind == "general":
        return GeneralParametrization(H, N, Psi, frequencies, bias)
    raise ValueError(f"unknown parametrization {kind!r} (expected 'paper' or 'general')")
