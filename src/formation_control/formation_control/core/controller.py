"""Distributed adaptive internal-model controller (23) with error variables (15)-(17).

A :class:`Controller` holds the constant data of a *group* of ``n`` robots
with identical shapes (exosystem dimension ``m``, parameter count ``p``) and
evaluates, for all of them at once,

* the error variables ``Z = ν + A(φ) z̃``, ``V = -A(φ) z̃`` (15)-(16) with
  ``A_i(φ_i) z̃ = λ_z (M_i⁰)⁻¹ G_i(φ_i) Σ_l b_il z̃_l``;
* ``V̇`` analytically from measured quantities: ``V̇_i = -λ_z (M_i⁰)⁻¹
  (Ġ_i s_i + G_i ṡ_i)`` with ``s_i = Σ_l b_il z̃_l``, ``ṡ_i = Σ_l b_il ż_l`` and
  ``Ġ_i = v_a,i ∂G_i/∂φ``;
* ``ū = Ψ(T⁰)⁻¹ η - l₂₃(Z) - K_Z Z - ρ ξ̂ = -R₀ a - K_Z Z - ρ ξ̂`` (23) with
  ``a = N M⁰ Z - η`` (so ``l₂₃(Z) = R₀ N M⁰ Z``), and ``u = ū + M⁰ V̇`` (17);
* ``η̇ = H η + N ū + P₀(Z)``, ``P₀ = -H N M⁰ Z``;
  ``ζ̇ = H ζ + P₁(V̇, Z)``, ``P₁ = H N M¹(Z) - N F₁(V̇)``;
  ``ξ̂̇ = Γ ρᵀ Z`` while adaptation is on (23).

With ``Gamma: auto`` (:class:`AutoGain`, docs/derivation.md "Γ auto") each robot
also keeps, from its own regressor, the running means ``S = E_μ[a aᵀ]`` and
``g_j = E_μ[ρ_jᵀ K_Z⁻¹ ρ_j]`` (forgetting rate ``μ``); its ``Γ`` is computed
from them at the first instant adaptation is on, and from there the update is
the composite law of :mod:`.composite` (docs/derivation.md "Composite
adaptation"): (23)'s gradient plus a least-squares term on a filtered form of
(28), with the information ``Λ = Γ⁻¹`` growing from the frozen one, under which
the paper's (29) with ``Λ`` for ``Γ⁻¹`` still decreases.

Robot ``i``'s inputs are its own ``ν_i``, ``φ_i`` and the relative positions
and velocities of its incident edges (through ``s_i``, ``ṡ_i``), nothing else.
The gain itself is :mod:`.autogain` (re-exported here). One cohesive thing, the
control law (15)-(17), (23) of a group with its state, operators and update,
hence one module.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import composite
from .autogain import AutoGain
from .linalg import expm

__all__ = [
    "AutoGain",
    "Controller",
    "ControllerOperators",
    "ControllerState",
    "ControlOutput",
    "FusedLayout",
    "error_scale",
    "error_variables",
]


def _matvec(At: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched ``A x`` for ``At = Aᵀ`` ``(n, b, a)`` and ``x (n, b)``; returns ``(n, a)``.

    The sum over ``b`` runs in column order, one rounded product and one rounded
    addition at a time (a reduction over a non-innermost axis of a contiguous
    array): ``((A₀x₀ + A₁x₁) + A₂x₂) + …``.  BLAS (``@``) may fuse and reorder
    these operations; this order is the one :class:`~.kernel.RobotKernel` repeats
    with Python floats, so the per-robot kernel and this batched code agree bit
    for bit (``test/test_kernel.py``).
    """
    return np.add.reduce(At * x[:, :, None], axis=1)


def _transposed(A: np.ndarray) -> np.ndarray:
    """``(n, a, b) -> (n, b, a)`` contiguous, the operand layout of :func:`_matvec`."""
    return np.ascontiguousarray(np.swapaxes(A, 1, 2))


def error_variables(nu, phi, s, sdot, M0, d_ac, lambda_z) -> tuple[np.ndarray, np.ndarray]:
    """``Z`` (15) and ``V̇`` for ``nu (n,2)``, ``phi (n,)``, ``s, sdot (n,2)``.

    ``V = -A(φ) z̃ = -λ_z (M⁰)⁻¹ G(φ) s`` and
    ``V̇ = -λ_z (M⁰)⁻¹ (Ġ(φ) s + G(φ) ṡ)`` with ``Ġ = v_a ∂G/∂φ``; ``M0 (n, 2)``.

    With complex numbers ``s = s₁ + i s₂``: ``G s = (Re, d·Im)(e^{-iφ} s)`` and
    ``Ġ s + G ṡ = (Re, d·Im)(e^{-iφ}(ṡ - i v_a s))``, which is how it is computed.
    """
    return _error_variables(nu, phi, s, sdot, error_scale(M0, d_ac, lambda_z), nu.shape[0])


def error_scale(M0, d_ac, lambda_z) -> np.ndarray:
    """``λ_z (M⁰)⁻¹ diag(1, d_ac)`` as ``(n, 2)``: ``A(φ) z̃ = scale ⊙ G(φ) s`` in (15)."""
    d_ac = np.asarray(d_ac, float)
    return (lambda_z / np.asarray(M0, float)) * np.stack((np.ones_like(d_ac), d_ac), axis=1)


def _error_variables(nu, phi, s, sdot, scale, n):
    # e^{-iφ} s and e^{-iφ}(ṡ - i v_a s) in real arithmetic, elementwise only
    c, sn = np.cos(phi), np.sin(phi)
    s1, s2 = s[:, 0], s[:, 1]
    va = nu[:, 1]
    r1 = sdot[:, 0] + va * s2
    r2 = sdot[:, 1] - va * s1
    Gs = np.empty((n, 2))
    Gs[:, 0] = c * s1 + sn * s2
    Gs[:, 1] = c * s2 - sn * s1
    rate = np.empty((n, 2))
    rate[:, 0] = c * r1 + sn * r2
    rate[:, 1] = c * r2 - sn * r1
    return nu + scale * Gs, -(scale * rate)


def _gradient(out: ControlOutput) -> np.ndarray:
    """``ρᵀ Z`` ``(n, p)``: ``Z₁ ρ[0, j] + Z₂ ρ[1, j]``."""
    return out.rho[:, 0, :] * out.Z[:, 0:1] + out.rho[:, 1, :] * out.Z[:, 1:2]


@dataclass(frozen=True)
class FusedLayout:
    """Where each product sits in the fused vectors of :meth:`Controller.output`.

    ``W_Z Z`` = ``(N M⁰ Z | N M¹(Z) | K_Z Z | H N M⁰ Z | H N M¹(Z))``;
    ``W_ab (a; b)`` = ``(vec ρ without the F₁ part | R₀ a)`` with row ``2j + r``
    of the first block ``ρ[r, j]``; ``W_in (ū; V̇)`` = ``(N ū | N M¹(V̇))``.
    """

    NM0_Z: slice
    NM1_Z: slice
    KZ_Z: slice
    HNM0_Z: slice
    HNM1_Z: slice
    rho: slice
    R0_a: slice
    N_ubar: slice
    NM1_Vdot: slice

    @classmethod
    def of(cls, m: int, p: int) -> FusedLayout:
        """The layout for exosystem dimension ``m`` and ``p`` parameters."""
        cuts = np.cumsum([0, m, m, 2, m, m])  # the blocks of W_Z Z
        wz = [slice(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:])]
        return cls(
            *wz,
            rho=slice(0, 2 * p),
            R0_a=slice(2 * p, 2 * p + 2),
            N_ubar=slice(0, m),
            NM1_Vdot=slice(m, 2 * m),
        )


@dataclass(frozen=True)
class ControllerOperators:
    """The constant operators of (15)-(17), (23) for a group, as the step functions use them.

    ``scale (n, 2)`` (:func:`error_scale`), ``m1 (n, 2)`` (``M¹(s) = s ⊙ m1``),
    ``M0 (n, 2)``, ``cF (n, p)``; the fused matrices transposed and contiguous, the
    operand layout of the column-ordered products (``_matvec``): ``WZt (n, 2, 4m+2)``,
    ``Wabt (n, 2m, 2p+2)``, ``Wint (n, 4, 2m)``, ``Gammat (n, p, p)`` (``None`` with
    ``Gamma: auto``: the gain is then in the state); ``layout``
    names the slices of the products.  :class:`~.kernel.RobotKernel` is built from
    row 0 of these arrays.
    """

    scale: np.ndarray
    m1: np.ndarray
    M0: np.ndarray
    cF: np.ndarray
    WZt: np.ndarray
    Wabt: np.ndarray
    Wint: np.ndarray
    Gammat: np.ndarray
    layout: FusedLayout


@dataclass
class ControllerState:
    """Dynamic states of the controller of a group: ``η, ζ (n, m)``, ``ξ̂ (n, p)``.

    With ``Gamma: auto`` also ``S (n, m, m)`` (running mean of ``a aᵀ``),
    ``g (n, p)`` (running mean of ``ρ_jᵀ K_Z⁻¹ ρ_j``), the filtered signals of the
    composite law ``rho_f (n, p, 2)`` (``F[ρ]ᵀ``), ``Z_f (n, 2)``, ``y_f (n, 2)``
    (``F[ρ ξ̂]``) and, once adaptation has been switched on, the frozen gain
    ``gain (n, p, p)``, its inverse ``info0`` (``Λ₀``, computed without inverting)
    and the running information ``info (n, p, p)`` (``Λ``, the inverse gain) of the
    composite law (:mod:`.composite`); all ``None`` otherwise.
    """

    eta: np.ndarray
    zeta: np.ndarray
    xi_hat: np.ndarray
    S: np.ndarray | None = None
    g: np.ndarray | None = None
    gain: np.ndarray | None = None
    rho_f: np.ndarray | None = None
    Z_f: np.ndarray | None = None
    y_f: np.ndarray | None = None
    info: np.ndarray | None = None
    info0: np.ndarray | None = None

    def copy(self) -> ControllerState:
        def cp(x):
            return None if x is None else x.copy()

        return ControllerState(
            self.eta.copy(),
            self.zeta.copy(),
            self.xi_hat.copy(),
            cp(self.S),
            cp(self.g),
            cp(self.gain),
            cp(self.rho_f),
            cp(self.Z_f),
            cp(self.y_f),
            cp(self.info),
            cp(self.info0),
        )


@dataclass
class ControlOutput:
    """What one evaluation of (23) produces for a group (all ``(n, ·)``)."""

    u: np.ndarray
    ubar: np.ndarray
    Z: np.ndarray
    Vdot: np.ndarray
    rho: np.ndarray  # (n, 2, p), a view of the (n, p, 2) array that is computed
    eta_input: np.ndarray  # N ū + P₀(Z)
    zeta_input: np.ndarray  # P₁(V̇, Z)
    a: np.ndarray | None = None  # N M⁰ Z - η (n, m), kept for Gamma auto
    energy: np.ndarray | None = None  # ρ_jᵀ K_Z⁻¹ ρ_j (n, p), Gamma auto only
    rho_xi: np.ndarray | None = None  # ρ ξ̂ (n, 2), Gamma auto only


class Controller:
    """Controller (23) for a group of ``n`` robots.

    Parameters (leading axis ``n`` everywhere)
    ------------------------------------------
    M0 : ``(n, 2)`` nominal ``(m_i⁰, I_i⁰)``.
    kappa : ``(n,)`` inertia share of the mismatch, ``I_i = I_i⁰ + κ_i δ_i``.
    d_ac : ``(n,)`` front-point distance.
    lambda_z : scalar gain ``λ_z > 0`` of ``A(φ)``.
    H, N : ``(n, m, m)``, ``(n, m, 2)`` internal model (A0-A2).
    K_Z : ``(n, 2, 2)`` positive definite.
    Gamma : ``(n, p, p)`` positive definite adaptation gain, or ``None`` with ``auto``.
    auto : one :class:`AutoGain` per robot (``Gamma: auto``), or ``None``.
    R0 : ``(n, 2, m)`` ``Ψ_i (T_i⁰)⁻¹``.
    Ca, Cb : ``(n, p, 2, m)``, cF : ``(n, p)`` regressor tensors of the
    parametrization (:mod:`.parametrization`).
    """

    def __init__(self, *, M0, kappa, d_ac, lambda_z, H, N, K_Z, Gamma, R0, Ca, Cb, cF, auto=None):
        self.M0 = np.asarray(M0, float)
        self.kappa = np.asarray(kappa, float)
        self.d_ac = np.asarray(d_ac, float)
        self.lambda_z = float(lambda_z)
        self.H = np.asarray(H, float)
        self.N = np.asarray(N, float)
        self.K_Z = np.asarray(K_Z, float)
        self.R0 = np.asarray(R0, float)
        n, m = self.H.shape[:2]
        p = np.asarray(cF).shape[1]
        self.n, self.m, self.p = n, m, p
        self.auto: list[AutoGain] | None = None if auto is None else list(auto)
        if self.auto is not None:
            self.Gamma = None
            # (n, p, 3) factors of ρ_jᵀ K⁻¹ ρ_j = k₀ r₀² + k₁ r₀ r₁ + k₂ r₁²
            self._Kinv = np.array([ag.Kinv for ag in self.auto])[:, None, :]
            self._S0 = np.stack([ag.S0 for ag in self.auto])
            self._mu = np.array([ag.mu for ag in self.auto])
            self._Kz_inv = np.linalg.inv(np.asarray(K_Z, float))
            self._kappa_pe = np.array([ag.kappa_pe for ag in self.auto])
            self._lam_f = np.array([ag.lambda_f for ag in self.auto])
            self._forget = np.array([ag.forget for ag in self.auto])
            self._rate_pe = np.array([ag.rate_pe for ag in self.auto])
        else:
            self.Gamma = np.asarray(Gamma, float)
        self.m1 = np.stack((np.ones(n), self.kappa), axis=1)  # M¹(s) = s * m1
        self.NM0 = self.N * self.M0[:, None, :]
        self.HN = self.H @ self.N
        self.HNM0 = self.HN * self.M0[:, None, :]
        # ρ = Ca·a + Cb·b + cF F₁: the a, b part as one product (n, 2p, 2m) @ (n, 2m);
        # row 2j + r is ρ[r, j], so the product is ρᵀ (n, p, 2), contiguous
        Ca = np.asarray(Ca, float).reshape(n, 2 * p, m)
        Cb = np.asarray(Cb, float).reshape(n, 2 * p, m)
        # fused operators (fewer, larger products per evaluation; same math):
        # W_Z Z = (N M⁰ Z, N M¹(Z), K_Z Z, H N M⁰ Z, H N M¹(Z))
        Nm1 = self.N * self.m1[:, None, :]
        WZ = np.concatenate(
            [self.NM0, Nm1, self.K_Z, self.HNM0, self.HN * self.m1[:, None, :]], axis=1
        )
        # W_ab (a; b) = (vec ρ without the F₁ part; R₀ a)
        zeros = np.zeros((n, 2, m))
        Wab = np.concatenate(
            [
                np.concatenate([Ca, Cb], axis=2),
                np.concatenate([self.R0, zeros], axis=2),
            ],
            axis=1,
        )
        # W_in (ū; V̇) = (N ū, N M¹(V̇))
        Win = np.zeros((n, 2 * m, 4))
        Win[:, :m, :2] = self.N
        Win[:, m:, 2:] = Nm1
        self.operators = ControllerOperators(
            scale=error_scale(self.M0, self.d_ac, self.lambda_z),
            m1=self.m1,
            M0=self.M0,
            cF=np.asarray(cF, float),
            WZt=_transposed(WZ),  # operands of _matvec (transposed, contiguous)
            Wabt=_transposed(Wab),
            Wint=_transposed(Win),
            Gammat=None if self.Gamma is None else _transposed(self.Gamma),
            layout=FusedLayout.of(m, p),
        )
        self._disc: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._disc_t: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._alpha: dict[float, np.ndarray] = {}

    # ------------------------------------------------------------------ state
    def initial_state(self, eta=None, zeta=None, xi_hat=None) -> ControllerState:
        z = np.zeros((self.n, self.m))
        auto = self.auto is not None
        return ControllerState(
            eta=z.copy() if eta is None else np.array(eta, float).reshape(self.n, self.m),
            zeta=z.copy() if zeta is None else np.array(zeta, float).reshape(self.n, self.m),
            xi_hat=np.zeros((self.n, self.p))
            if xi_hat is None
            else np.array(xi_hat, float).reshape(self.n, self.p),
            # the prior of S; g starts at zero (its first samples set the scale)
            S=self._S0.copy() if auto else None,
            g=np.zeros((self.n, self.p)) if auto else None,
            rho_f=np.zeros((self.n, self.p, 2)) if auto else None,
            Z_f=np.zeros((self.n, 2)) if auto else None,
            y_f=np.zeros((self.n, 2)) if auto else None,
        )

    # ----------------------------------------------------------------- output
    def error_variables(self, nu, phi, s, sdot) -> tuple[np.ndarray, np.ndarray]:
        """``Z`` (15) and ``V̇`` of the group (see :func:`error_variables`)."""
        return _error_variables(nu, phi, s, sdot, self.operators.scale, self.n)

    def output(self, state: ControllerState, nu, phi, s, sdot) -> ControlOutput:
        """Evaluate (23) for the group; see the module docstring for the formulas."""
        n, p = self.n, self.p
        op = self.operators
        L = op.layout
        Z, Vdot = self.error_variables(nu, phi, s, sdot)
        WZ = _matvec(op.WZt, Z)
        a = WZ[:, L.NM0_Z] - state.eta
        b = state.zeta + WZ[:, L.NM1_Z]
        ab = _matvec(op.Wabt, np.concatenate((a, b), axis=1))
        # ρ = Cₐ a + C_b b + c_F F₁ with F₁ = -M¹(V̇), computed as ρᵀ (n, p, 2)
        rho_t = ab[:, L.rho].reshape(n, p, 2) - op.cF[:, :, None] * (Vdot * self.m1)[:, None, :]
        rho_xi = _matvec(rho_t, state.xi_hat)
        ubar = -ab[:, L.R0_a] - WZ[:, L.KZ_Z] - rho_xi
        u = ubar + self.M0 * Vdot
        inputs = _matvec(op.Wint, np.concatenate((ubar, Vdot), axis=1))
        eta_input = inputs[:, L.N_ubar] - WZ[:, L.HNM0_Z]
        zeta_input = WZ[:, L.HNM1_Z] + inputs[:, L.NM1_Vdot]
        rho = np.swapaxes(rho_t, 1, 2)
        if self.auto is None:
            return ControlOutput(u, ubar, Z, Vdot, rho, eta_input, zeta_input)
        r0, r1 = rho_t[:, :, 0], rho_t[:, :, 1]
        k = self._Kinv
        energy = (k[:, :, 0] * r0) * r0 + (k[:, :, 1] * r0) * r1 + (k[:, :, 2] * r1) * r1
        return ControlOutput(u, ubar, Z, Vdot, rho, eta_input, zeta_input, a, energy, rho_xi)

    # ----------------------------------------------------------- Gamma auto
    def frozen(self, state: ControllerState) -> ControllerState:
        """``state`` with its gain fixed from ``S``, ``g`` (:meth:`AutoGain.gain`), once;
        the composite law's information starts at its inverse (``info = info0 = Λ₀``)."""
        if self.auto is None or state.gain is not None:
            return state
        gain = np.array(
            [ag.gain(state.S[i].tolist(), state.g[i].tolist()) for i, ag in enumerate(self.auto)]
        )
        info0 = np.array(
            [
                ag.information(state.S[i].tolist(), state.g[i].tolist())
                for i, ag in enumerate(self.auto)
            ]
        )
        new = state.copy()
        new.gain, new.info0 = gain, info0
        new.info = info0.copy()
        return new

    def filter_alpha(self, h: float) -> np.ndarray:
        """``α = 1 - e^{-λ_f h}`` ``(n,)``: one sample of the composite law's filters."""
        if h not in self._alpha:
            self._alpha[h] = -np.expm1(-self._lam_f * h)
        return self._alpha[h]

    def composite_law(
        self, xi_hat, info, info0, rho_f, Z, Z_f, y_f, grad, h=None, rows=None, whitening=None
    ):
        """The composite law of robots ``rows`` (all by default) with their constants:
        ``(ξ̂̇, Λ̇)`` (:func:`.composite.composite_rate`) or, with a step ``h``,
        ``(ξ̂⁺, Λ⁺)`` (:func:`.composite.composite_step`); ``grad = ρᵀ Z``.  The group
        code passes its arrays, :class:`~.kernel.RobotKernel` one robot's ``(1, …)``
        arrays and ``rows = slice(0, 1)``, so both run the same operations.

        ``whitening`` ``T (n, p, p)`` (rates only): the same law in the coordinates
        ``χ = T⁻ᵀ ξ̂``, ``Λ̃ = T Λ Tᵀ`` (:func:`.composite.whitened`); ``info``,
        ``info0`` are then ``Λ̃``, ``Λ̃₀`` and the result is ``(χ̇, Λ̃̇)``."""
        r = slice(None) if rows is None else rows
        W, e = self._predict(xi_hat, rho_f, Z, Z_f, y_f, r)
        const = (self._kappa_pe[r], self._forget[r], self._rate_pe[r])
        if h is None:
            if whitening is not None:
                W, grad = composite.whitened(whitening, W, grad)
            return composite.composite_rate(info, info0, W, e, grad, self._Kz_inv[r], *const)
        return composite.composite_step(xi_hat, info, info0, W, e, grad, self._Kz_inv[r], h, *const)

    def _state_law(self, state: ControllerState, out: ControlOutput, h=None, whitening=None):
        """:meth:`composite_law` of the group from its state and output."""
        return self.composite_law(
            state.xi_hat,
            state.info,
            state.info0,
            state.rho_f,
            out.Z,
            state.Z_f,
            state.y_f,
            _gradient(out),
            h,
            whitening=whitening,
        )

    @staticmethod
    def _filter_operands(state: ControllerState, out: ControlOutput) -> tuple:
        """``(ρᵀ, Z, ρ ξ̂, F[ρ]ᵀ, F[Z], F[ρ ξ̂])``: what the composite law's filters take."""
        return np.swapaxes(out.rho, 1, 2), out.Z, out.rho_xi, state.rho_f, state.Z_f, state.y_f

    def _prediction(self, state: ControllerState, out: ControlOutput):
        """``W``, ``e`` of the composite law from the filters' state (:mod:`.composite`)."""
        return self._predict(state.xi_hat, state.rho_f, out.Z, state.Z_f, state.y_f, slice(None))

    def _predict(self, xi_hat, rho_f, Z, Z_f, y_f, r: slice):
        return composite.prediction_error(
            xi_hat,
            rho_f,
            Z,
            Z_f,
            y_f,
            self.M0[r],
            self.m1[r],
            self.operators.cF[r],
            self.K_Z[r],
            self._lam_f[r],
        )

    def _gain_t(self, state: ControllerState) -> np.ndarray:
        if self.auto is None:
            return self.operators.Gammat
        return _transposed(state.gain)

    def _excitation_rate(self, state: ControllerState, out: ControlOutput):
        """``μ (a aᵀ - S)``, ``μ (ρ_jᵀK⁻¹ρ_j - g)`` (the running means' right-hand sides)."""
        a = out.a
        mu = self._mu
        dS = mu[:, None, None] * (a[:, :, None] * a[:, None, :] - state.S)
        dg = mu[:, None] * (out.energy - state.g)
        return dS, dg

    # -------------------------------------------------------------- dynamics
    def derivative(
        self,
        state: ControllerState,
        out: ControlOutput,
        adaptation: bool,
        whitening: np.ndarray | None = None,
    ) -> ControllerState:
        """Continuous-time right-hand side of (23) (with ``Gamma: auto``: of the composite law).

        ``whitening``: see :meth:`composite_law`; the returned ``xi_hat`` and ``info``
        are then ``χ̇`` and ``Λ̃̇``."""
        Hx = self.H @ np.stack((state.eta, state.zeta), axis=2)
        eta_dot = Hx[:, :, 0] + out.eta_input
        zeta_dot = Hx[:, :, 1] + out.zeta_input
        if self.auto is None:
            if adaptation:
                xi_dot = _matvec(self._gain_t(state), _gradient(out))
            else:
                xi_dot = np.zeros_like(state.xi_hat)
            return ControllerState(eta_dot, zeta_dot, xi_dot)
        if adaptation:
            xi_dot, info_dot = self._state_law(state, out, whitening=whitening)
        else:
            xi_dot = np.zeros_like(state.xi_hat)
            info_dot = None
        dS, dg = self._excitation_rate(state, out)
        rf, zf, yf = composite.filters_rate(*self._filter_operands(state, out), self._lam_f)
        return ControllerState(eta_dot, zeta_dot, xi_dot, dS, dg, None, rf, zf, yf, info_dot)

    def discretization(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """ZOH-exact ``(Ad, Bd)`` with ``Ad = e^{Hh}``, ``Bd = ∫₀ʰ e^{Hs} ds``."""
        if h not in self._disc:
            m = self.m
            Ad = np.empty_like(self.H)
            Bd = np.empty_like(self.H)
            for i in range(self.n):
                blk = np.zeros((2 * m, 2 * m))
                blk[:m, :m] = self.H[i] * h
                blk[:m, m:] = np.eye(m) * h
                E = expm(blk)
                Ad[i], Bd[i] = E[:m, :m], E[:m, m:]
            self._disc[h] = (Ad, Bd)
        return self._disc[h]

    def discretization_transposed(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Adᵀ, Bdᵀ)`` of :meth:`discretization`, contiguous (the ``_matvec`` operands)."""
        if h not in self._disc_t:
            Ad, Bd = self.discretization(h)
            self._disc_t[h] = (_transposed(Ad), _transposed(Bd))
        return self._disc_t[h]

    def update(
        self, state: ControllerState, out: ControlOutput, h: float, adaptation: bool
    ) -> ControllerState:
        """Advance the controller states by one sample ``h`` (the sampled scheme).

        ``η`` and ``ζ`` use the exact zero-order-hold discretization of their
        linear dynamics with the inputs held over the sample; ``ξ̂`` an explicit
        Euler step of ``ξ̂̇ = Γ ρᵀ Z`` (only while adaptation is on).  With
        ``Gamma: auto`` the gain is frozen at the first sample with adaptation on
        and ``ξ̂``, ``Λ`` then take :func:`.composite.composite_step`; ``S``, ``g``
        advance by explicit Euler steps of their running means (after the gain has
        been taken from them) and the composite law's filters exactly for inputs
        held over the sample.
        """
        Adt, Bdt = self.discretization_transposed(h)
        eta = _matvec(Adt, state.eta) + _matvec(Bdt, out.eta_input)
        zeta = _matvec(Adt, state.zeta) + _matvec(Bdt, out.zeta_input)
        if self.auto is None:
            if adaptation:
                xi_hat = state.xi_hat + h * _matvec(self._gain_t(state), _gradient(out))
            else:
                xi_hat = state.xi_hat
            return ControllerState(eta, zeta, xi_hat)
        info = state.info
        if adaptation:
            state = self.frozen(state)
            xi_hat, info = self._state_law(state, out, h)
        else:
            xi_hat = state.xi_hat
        dS, dg = self._excitation_rate(state, out)
        rf, zf, yf = composite.filters_step(
            *self._filter_operands(state, out), self.filter_alpha(h)
        )
        return ControllerState(
            eta,
            zeta,
            xi_hat,
            state.S + h * dS,
            state.g + h * dg,
            state.gain,
            rf,
            zf,
            yf,
            info,
            state.info0,
        )
