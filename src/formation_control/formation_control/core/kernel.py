"""The step functions of *one* robot on Python floats, bit for bit those of the group code.

A ROS robot process steps one robot: its plant (2) and its controller (23).
With ``n = 1`` the batched numpy functions spend their time in numpy's per-call
overhead on arrays of two to sixteen numbers.  :class:`RobotKernel` performs the
same floating-point operations, in the same order, on Python floats, so that

* ``RobotKernel(group).plant_step(...)`` == ``model.plant_step`` (RK4 of (2)),
* ``front_point`` / ``front_velocity`` == ``model.front_point`` (4) /
  ``model.front_velocity`` (7),
* ``edge_sum`` == the edge sums of :class:`~.simulation.EdgeMeasurements` (``s_i``, ``ṡ_i``),
* ``output`` / ``update`` == :meth:`~.controller.Controller.output` (15)-(17), (23) /
  :meth:`~.controller.Controller.update` (the sampled scheme; with ``Gamma: auto`` its
  composite step calls the group's ``Controller.composite_law`` on this robot's ``(1, …)``
  arrays, the group code's operations on the same numbers),

*exactly* (not to a tolerance): each batched function uses only elementwise
IEEE operations and column-ordered sums (:func:`~.controller._matvec`), and each
function here repeats them one by one.  The formulas are documented once, on the
batched functions; ``test/test_kernel.py`` checks the equality bitwise on random
data for both parametrizations, and the lockstep tests check it end to end
(ROS nodes, which use this kernel, against ``simulate_sampled``, which uses the
batched code).

Two properties of the platform are assumed and tested rather than guaranteed by
numpy's documentation: ``np.cos``/``np.sin`` on float64 arrays give the same
doubles as ``math.cos``/``math.sin`` (true here, checked on 6·10⁶ random
arguments; a numpy build with SIMD trigonometry would break it), and a
reduction over a non-innermost axis adds in index order.  If either fails,
``test/test_kernel.py`` fails first.

Vectors are lists (or tuples) of floats: ``q = (x_A, y_A, φ)``, ``nu = (v_f, v_a)``,
``u, d = (force, torque)``; controller states ``eta, zeta (m,)``, ``xi_hat (p,)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .group import RobotGroup

__all__ = ["RobotKernel", "KernelState", "KernelOutput", "front_point", "front_velocity"]

Vec = Sequence[float]


def _matvec(At: list[list[float]], x: Vec) -> list[float]:
    """``A x`` from the columns ``At = Aᵀ`` (lists), summed in column order like
    :func:`~.controller._matvec`: ``((A₀x₀ + A₁x₁) + A₂x₂) + …``."""
    x0 = x[0]
    out = [a * x0 for a in At[0]]
    for j in range(1, len(At)):
        xj = x[j]
        out = [o + a * xj for o, a in zip(out, At[j])]
    return out


@dataclass
class KernelState:
    """Controller states of one robot: ``eta, zeta (m,)``, ``xi_hat (p,)`` as lists.

    With ``Gamma: auto`` also ``S`` (m lists of m), ``g (p,)``, the composite law's
    filters ``rho_f`` (p pairs), ``Z_f``, ``y_f`` (pairs) and, once frozen, ``gain``,
    ``info`` and ``info0`` (p lists of p); ``None`` otherwise (``ControllerState``'s fields).
    """

    eta: list[float]
    zeta: list[float]
    xi_hat: list[float]
    S: list[list[float]] | None = None
    g: list[float] | None = None
    gain: list[list[float]] | None = None
    rho_f: list[list[float]] | None = None
    Z_f: list[float] | None = None
    y_f: list[float] | None = None
    info: list[list[float]] | None = None
    info0: list[list[float]] | None = None


@dataclass
class KernelOutput:
    """What one evaluation of (23) gives for one robot (see ``ControlOutput``)."""

    u: list[float]
    Z: list[float]
    rho_t: list[list[float]]  # ρᵀ: p rows (ρ[0, j], ρ[1, j])
    eta_input: list[float]
    zeta_input: list[float]
    a: list[float] | None = None
    energy: list[float] | None = None
    rho_xi: list[float] | None = None


class RobotKernel:
    """Plant and controller steps of the single robot of ``group`` (``group.n == 1``)."""

    def __init__(self, group: RobotGroup):
        if group.n != 1:
            raise ValueError(f"RobotKernel steps one robot; the group has {group.n}")
        c = group.controller
        op = c.operators  # the group's public operators, row 0
        self.m, self.p = c.m, c.p
        self.d_ac = float(group.d_ac[0])
        self.mass = {flag: group.mass[flag][0].tolist() for flag in (False, True)}
        self._controller = c
        self._scale = op.scale[0].tolist()
        self._m1 = op.m1[0].tolist()
        self._M0 = op.M0[0].tolist()
        self._cF = op.cF[0].tolist()
        self._WZt = op.WZt[0].tolist()
        self._Wabt = op.Wabt[0].tolist()
        self._Wint = op.Wint[0].tolist()
        self._Gammat = None if op.Gammat is None else op.Gammat[0].tolist()
        self._auto = None if c.auto is None else c.auto[0]
        L = op.layout
        self._a, self._b, self._kz = L.NM0_Z, L.NM1_Z, L.KZ_Z.start
        self._heta, self._hzeta = L.HNM0_Z, L.HNM1_Z
        self._r0a = L.R0_a.start
        self._nu, self._nv = L.N_ubar, L.NM1_Vdot
        self._disc: dict[float, tuple[list, list]] = {}

    # -------------------------------------------------------------- initial data
    @staticmethod
    def state_of(state) -> KernelState:
        """A :class:`KernelState` from a group's ``ControllerState`` (row 0)."""

        def row(x):
            return None if x is None else x[0].tolist()

        return KernelState(
            state.eta[0].tolist(),
            state.zeta[0].tolist(),
            state.xi_hat[0].tolist(),
            row(state.S),
            row(state.g),
            row(state.gain),
            row(state.rho_f),
            row(state.Z_f),
            row(state.y_f),
            row(state.info),
            row(state.info0),
        )

    # --------------------------------------------------------------------- plant
    def front_point(self, q: Vec) -> tuple[float, float]:
        """This robot's front point, eq. (4) (:func:`front_point`)."""
        return front_point(q, self.d_ac)

    def front_velocity(self, q: Vec, nu: Vec) -> tuple[float, float]:
        """This robot's front-point velocity, eq. (7) (:func:`front_velocity`)."""
        return front_velocity(q, nu, self.d_ac)

    def plant_step(
        self, q: Vec, nu: Vec, u: Vec, d0: Vec, d1: Vec, h: float, mismatched: bool
    ) -> tuple[list[float], list[float]]:
        """One RK4 step of (2) with the true masses (:func:`~.model.plant_step`)."""
        mass = self.mass[mismatched]
        a0 = [(u[0] + d0[0]) / mass[0], (u[1] + d0[1]) / mass[1]]
        a1 = [(u[0] + d1[0]) / mass[0], (u[1] + d1[1]) / mass[1]]
        am = [0.5 * (a0[0] + a1[0]), 0.5 * (a0[1] + a1[1])]
        x = [q[0], q[1], q[2], nu[0], nu[1]]
        hh = 0.5 * h
        k1 = _rhs(x, a0)
        k2 = _rhs([xi + hh * ki for xi, ki in zip(x, k1)], am)
        k3 = _rhs([xi + hh * ki for xi, ki in zip(x, k2)], am)
        k4 = _rhs([xi + h * ki for xi, ki in zip(x, k3)], a1)
        h6 = h / 6.0
        x = [xi + h6 * (a + 2.0 * (b + c) + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]
        return x[:3], x[3:]

    # ---------------------------------------------------------------- controller
    @staticmethod
    def edge_sum(signs: Vec, values, offsets=None) -> tuple[float, float]:
        """``Σ_l b_il (x_l - x_l*)`` over the robot's incident edges, in edge order.

        ``values``/``offsets``: one 2-vector per incident edge (``offsets`` e.g.
        ``z_l*``, subtracted first).  This is the only way edge data enter the
        controller; :class:`~.simulation.EdgeMeasurements` does the same
        arithmetic for the whole fleet at once.
        """
        if offsets is not None:
            values = [(v[0] - o[0], v[1] - o[1]) for v, o in zip(values, offsets)]
        b = signs[0]
        v = values[0]
        a0, a1 = b * v[0], b * v[1]
        for e in range(1, len(signs)):
            b = signs[e]
            v = values[e]
            a0 = a0 + b * v[0]
            a1 = a1 + b * v[1]
        return a0, a1

    def output(self, state: KernelState, nu: Vec, phi: float, s: Vec, sdot: Vec) -> KernelOutput:
        """(15)-(17) and (23) for one robot (:meth:`~.controller.Controller.output`)."""
        # Z and V̇ (error_variables)
        c, sn = math.cos(phi), math.sin(phi)
        s1, s2 = s[0], s[1]
        va = nu[1]
        r1 = sdot[0] + va * s2
        r2 = sdot[1] - va * s1
        sc0, sc1 = self._scale
        Z = [nu[0] + sc0 * (c * s1 + sn * s2), nu[1] + sc1 * (c * s2 - sn * s1)]
        Vdot = [-(sc0 * (c * r1 + sn * r2)), -(sc1 * (c * r2 - sn * r1))]
        WZ = _matvec(self._WZt, Z)
        a = [w - e for w, e in zip(WZ[self._a], state.eta)]
        b = [z + w for z, w in zip(state.zeta, WZ[self._b])]
        ab = _matvec(self._Wabt, a + b)
        F0, F1 = Vdot[0] * self._m1[0], Vdot[1] * self._m1[1]
        rho_t = [[ab[2 * j] - cf * F0, ab[2 * j + 1] - cf * F1] for j, cf in enumerate(self._cF)]
        rx = _matvec(rho_t, state.xi_hat)
        r0a, kz = self._r0a, self._kz
        ubar = [-ab[r0a] - WZ[kz] - rx[0], -ab[r0a + 1] - WZ[kz + 1] - rx[1]]
        u = [ubar[0] + self._M0[0] * Vdot[0], ubar[1] + self._M0[1] * Vdot[1]]
        inputs = _matvec(self._Wint, ubar + Vdot)
        eta_input = [x - w for x, w in zip(inputs[self._nu], WZ[self._heta])]
        zeta_input = [w + x for w, x in zip(WZ[self._hzeta], inputs[self._nv])]
        ag = self._auto
        if ag is None:
            return KernelOutput(u, Z, rho_t, eta_input, zeta_input)
        k0, k1, k2 = ag.Kinv
        energy = [(k0 * r0) * r0 + (k1 * r0) * r1 + (k2 * r1) * r1 for r0, r1 in rho_t]
        return KernelOutput(u, Z, rho_t, eta_input, zeta_input, a, energy, rx)

    def update(
        self, state: KernelState, out: KernelOutput, h: float, adaptation: bool
    ) -> KernelState:
        """One sample of the controller states (:meth:`~.controller.Controller.update`)."""
        Adt, Bdt = self._discretization(h)
        eta = [x + y for x, y in zip(_matvec(Adt, state.eta), _matvec(Bdt, out.eta_input))]
        zeta = [x + y for x, y in zip(_matvec(Adt, state.zeta), _matvec(Bdt, out.zeta_input))]
        ag = self._auto
        Z0, Z1 = out.Z
        if ag is None:
            if adaptation:
                grad = [r[0] * Z0 + r[1] * Z1 for r in out.rho_t]
                step = _matvec(self._Gammat, grad)
                xi_hat = [x + h * g for x, g in zip(state.xi_hat, step)]
            else:
                xi_hat = state.xi_hat
            return KernelState(eta, zeta, xi_hat)
        gain, info, info0 = state.gain, state.info, state.info0
        if adaptation:
            if gain is None:
                gain = ag.gain(state.S, state.g)  # frozen from here on
                info0 = ag.information(state.S, state.g)
                info = info0
            xi_hat, info = self._composite_step(state, out, info0, info, h)
        else:
            xi_hat = state.xi_hat
        # running means (Controller._excitation_rate), one explicit Euler step
        mu, a = ag.mu, out.a
        S = [[s + h * (mu * (aq * ar - s)) for ar, s in zip(a, row)] for aq, row in zip(a, state.S)]
        g = [x + h * (mu * (e - x)) for e, x in zip(out.energy, state.g)]
        # the composite law's filters (composite.filters_step)
        al = self._alpha(h)
        rho_f = [
            [f0 + al * (r0 - f0), f1 + al * (r1 - f1)]
            for (r0, r1), (f0, f1) in zip(out.rho_t, state.rho_f)
        ]
        zf, yf, rx = state.Z_f, state.y_f, out.rho_xi
        Z_f = [zf[0] + al * (Z0 - zf[0]), zf[1] + al * (Z1 - zf[1])]
        y_f = [yf[0] + al * (rx[0] - yf[0]), yf[1] + al * (rx[1] - yf[1])]
        return KernelState(eta, zeta, xi_hat, S, g, gain, rho_f, Z_f, y_f, info, info0)

    def _composite_step(self, state: KernelState, out: KernelOutput, info0, info, h: float):
        """The group's :meth:`~.controller.Controller.composite_law` step on this robot's
        ``(1, …)`` arrays: the same operations on the same numbers."""
        Z0, Z1 = out.Z
        xi, info_next = self._controller.composite_law(
            np.array([state.xi_hat]),
            np.array([info]),
            np.array([info0]),
            np.array([state.rho_f]),
            np.array([out.Z]),
            np.array([state.Z_f]),
            np.array([state.y_f]),
            np.array([[r[0] * Z0 + r[1] * Z1 for r in out.rho_t]]),
            h,
            slice(0, 1),
        )
        return xi[0].tolist(), info_next[0].tolist()

    def _alpha(self, h: float) -> float:
        return float(self._controller.filter_alpha(h)[0])

    def _discretization(self, h: float) -> tuple[list, list]:
        if h not in self._disc:
            Adt, Bdt = self._controller.discretization_transposed(h)
            self._disc[h] = (Adt[0].tolist(), Bdt[0].tolist())
        return self._disc[h]


def front_point(q: Vec, d_ac: float) -> tuple[float, float]:
    """``r = (x_A + d cos φ, y_A + d sin φ)``, eq. (4) (:func:`~.model.front_point`)."""
    phi = q[2]
    return q[0] + d_ac * math.cos(phi), q[1] + d_ac * math.sin(phi)


def front_velocity(q: Vec, nu: Vec, d_ac: float) -> tuple[float, float]:
    """``ṙ = G(φ)ᵀ ν``, eq. (7) (:func:`~.model.front_velocity`)."""
    phi = q[2]
    c, s = math.cos(phi), math.sin(phi)
    vf = nu[0]
    dva = d_ac * nu[1]
    return vf * c - dva * s, vf * s + dva * c


def _rhs(x: list[float], acc: list[float]) -> list[float]:
    """``ẋ`` of the stacked state ``(x_A, y_A, φ, v_f, v_a)`` (:func:`~.model._rhs`)."""
    phi = x[2]
    return [x[3] * math.cos(phi), x[3] * math.sin(phi), x[4], acc[0], acc[1]]
