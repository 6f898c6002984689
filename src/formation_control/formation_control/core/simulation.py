"""Reference simulation of the closed loop, continuous-time and sampled.

* ``continuous``: plant (2), exosystem (3) and controller (23) integrated
  together by an adaptive ODE solver (DOP853), with the phases split at the
  mismatch and adaptation times.
* ``sampled``: the discrete-time scheme the ROS nodes run (docs/design.md):
  controller at ``rate`` with zero-order hold on ``u``, one RK4 step of the
  plant per sample with the disturbance interpolated between the exosystem's
  samples, exact exosystem transition.  The step functions are those of
  :class:`~.group.RobotGroup`, which the ROS nodes instantiate for one robot, so
  both call the same code.

One cohesive thing, the reference simulation (both time modes, the measurements
they form and what they log), hence one module.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import composite, model
from .controller import ControllerState, error_variables
from .group import RobotGroup, group_robots
from .sampling import log_every, step_index
from .scenario import Scenario

_METHOD = "DOP853"  # adaptive Runge-Kutta 8(5,3); fewest right-hand sides here

__all__ = [
    "RobotGroup",
    "Result",
    "simulate",
    "simulate_sampled",
    "simulate_continuous",
    "fleet_norms",
    "phase_flags",
    "step_index",
    "EdgeMeasurements",
    "odometry_yaw",
]

_groups = group_robots  # the reference's grouping of the fleet (test_kernel.py uses it)


def phase_flags(k: int, scenario: Scenario, rate: float) -> tuple[bool, bool]:
    """``(mismatched, adaptation)`` in force during sample interval ``k``."""
    sch = scenario.schedule
    return k >= step_index(sch.mismatch_time, rate), k >= step_index(sch.adaptation_time, rate)


# --------------------------------------------------------------------- results
@dataclass
class Result:
    """Logged samples of a run (from a simulation or a bag).

    ``t (K,)``, ``q (K, N, 3)``, ``nu (K, N, 2)``, ``u, d (K, N, 2)``,
    ``xi_hat`` list of ``(K, p_i)`` per robot, ``frequency (K, N, k)`` true
    frequencies, ``xi_true`` like ``xi_hat``.
    """

    scenario: Scenario
    t: np.ndarray
    q: np.ndarray
    nu: np.ndarray
    u: np.ndarray
    d: np.ndarray
    xi_hat: list[np.ndarray]
    frequency: list[np.ndarray]
    xi_true: list[np.ndarray] | None = None
    mode: str = ""
    rate: float | None = None
    adaptation: bool = True
    wall_time: float = 0.0
    meta: dict = field(default_factory=dict)


def fleet_norms(scenario: Scenario, q, nu, u, d) -> dict[str, np.ndarray]:
    """``‖z̃‖``, ``‖Z‖`` and ``‖u + d‖`` over the whole fleet for each sample.

    ``q (K, N, 3)``, ``nu, u, d (K, N, 2)``.  Also returns ``z_tilde (K, M, 2)``.
    """
    K, n_rob = q.shape[:2]
    graph = scenario.graph
    d_ac = np.array([r.d_ac for r in scenario.robots])
    M0 = np.stack([r.M0 for r in scenario.robots])
    qf = q.reshape(K * n_rob, 3)
    r = model.front_point(qf, np.tile(d_ac, K)).reshape(K, n_rob, 2)
    z_tilde = r[:, graph.positive] - r[:, graph.negative] - graph.z_star
    s = np.einsum("nl,klc->knc", graph.incidence, z_tilde)
    Z, _ = error_variables(
        nu.reshape(-1, 2),
        qf[:, 2],
        s.reshape(-1, 2),
        np.zeros((K * n_rob, 2)),
        np.tile(M0, (K, 1)),
        np.tile(d_ac, K),
        scenario.lambda_z,
    )
    Z = Z.reshape(K, n_rob, 2)
    return {
        "formation_error": np.linalg.norm(z_tilde.reshape(K, -1), axis=1),
        "Z_norm": np.linalg.norm(Z.reshape(K, -1), axis=1),
        "net_input_norm": np.linalg.norm((u + d).reshape(K, -1), axis=1),
        "z_tilde": z_tilde,
        "Z": Z,
    }


# -------------------------------------------------------------------- helpers
# -------------------------------------------------------------------- sampled
def odometry_yaw(phi: float) -> float:
    """``φ`` as a receiver of the robot's odometry reads it (quaternion round trip).

    The odometry carries ``(sin φ/2, cos φ/2)``; ``2·atan2`` gives φ back to an ulp.
    The sampled scheme measures headings this way, exactly as the ROS nodes do.
    """
    half = 0.5 * float(phi)
    return 2.0 * math.atan2(math.sin(half), math.cos(half))


class EdgeMeasurements:
    """What the controllers measure at a sample, formed exactly as in the ROS graph.

    Edge ``l = (i, j)`` is measured by robot i's plant: ``z_l = r_i - r_j`` from
    its own state and robot j's odometry (heading through :func:`odometry_yaw`);
    each controller reads its own odometry and sums its incident edges with the
    arithmetic of :meth:`kernel.RobotKernel.edge_sum` (the ROS controller's), in
    the order of ``graph.incident_edges``.
    """

    def __init__(self, graph, d_ac: np.ndarray):
        self.graph, self.d_ac = graph, d_ac
        inc = [graph.incident_edges(i) for i in range(graph.n_nodes)]
        width = max(len(x) for x in inc)
        # incident edges padded to a common width with sign 0 (adds exact zeros)
        self.edge = np.zeros((graph.n_nodes, width), dtype=int)
        self.sign = np.zeros((graph.n_nodes, width, 1))
        for i, edges in enumerate(inc):
            for c, (l, b) in enumerate(edges):
                self.edge[i, c], self.sign[i, c, 0] = l, b

    def _sum(self, values: np.ndarray) -> np.ndarray:
        # the arithmetic of RobotKernel.edge_sum, for every robot at once
        acc = self.sign[:, 0] * values[self.edge[:, 0]]
        for c in range(1, self.edge.shape[1]):
            acc = acc + self.sign[:, c] * values[self.edge[:, c]]
        return acc

    def __call__(self, q: np.ndarray, nu: np.ndarray):
        """``(φ measured (N,), s (N, 2), ṡ (N, 2))`` for states ``q (N, 3)``, ``nu (N, 2)``."""
        g, d_ac = self.graph, self.d_ac
        phi = np.array([odometry_yaw(x) for x in q[:, 2]])
        q_odom = q.copy()
        q_odom[:, 2] = phi
        r = model.front_point(q, d_ac)
        rd = model.front_velocity(q, nu, d_ac)
        r_odom = model.front_point(q_odom, d_ac)
        rd_odom = model.front_velocity(q_odom, nu, d_ac)
        z = r[g.positive] - r_odom[g.negative]
        zd = rd[g.positive] - rd_odom[g.negative]
        return phi, self._sum(z - g.z_star), self._sum(zd)


def simulate_sampled(
    scenario: Scenario,
    rate: float | None = None,
    duration: float | None = None,
    adaptation: bool = True,
    progress: Callable[[float], None] | None = None,
) -> Result:
    """Run the sampled-data scheme (the ROS nodes' scheme) and log at ``log_rate``."""
    rate = float(rate or scenario.rate)
    T = float(duration if duration is not None else scenario.schedule.duration)
    h = 1.0 / rate
    every = log_every(rate, scenario.log_rate)
    n_steps = int(round(T * rate))
    graph = scenario.graph
    groups = group_robots(scenario)
    single = len(groups) == 1
    n_rob = scenario.n_robots
    q = np.zeros((n_rob, 3))
    nu = np.zeros((n_rob, 2))
    w = []
    states = []
    for g in groups:
        q[g.indices], nu[g.indices] = g.initial_plant()
        w.append(g.initial_exosystem())
        states.append(g.initial_controller())
    d_ac = np.array([r.d_ac for r in scenario.robots])
    measure = EdgeMeasurements(graph, d_ac)
    u = np.zeros((n_rob, 2))
    d0 = np.zeros((n_rob, 2))
    d1 = np.zeros((n_rob, 2))
    logs: dict[str, list] = {"t": [], "q": [], "nu": [], "u": [], "d": [], "xi": [], "f": []}
    k_mis = step_index(scenario.schedule.mismatch_time, rate)
    k_ada = step_index(scenario.schedule.adaptation_time, rate)
    for g in groups:  # one-time set-up (matrix exponentials) outside the timed loop
        g.prepare(h)
    t0 = _time.perf_counter()
    for k in range(n_steps + 1):
        mism, adapt = k >= k_mis, (k >= k_ada) and adaptation
        phi, s, sd = measure(q, nu)
        for g, wg in zip(groups, w, strict=True):
            d0[g.indices] = g.disturbance(wg)
        for j, g in enumerate(groups):
            idx = slice(None) if single else g.indices
            out = g.controller.output(states[j], nu[idx], phi[idx], s[idx], sd[idx])
            u[idx] = out.u
            if k % every == 0 and j == 0:
                logs["t"].append(k * h)
                logs["q"].append(q.copy())
                logs["nu"].append(nu.copy())
                logs["f"].append([g2.frequency[mism] for g2 in groups])
                logs["xi"].append([st.xi_hat.copy() for st in states])
            if k < n_steps:
                states[j] = g.controller.update(states[j], out, h, adapt)
        if k % every == 0:
            logs["u"].append(u.copy())
            logs["d"].append(d0.copy())
            if progress is not None:
                progress(k * h)
        if k == n_steps:
            break
        for j, g in enumerate(groups):
            w[j] = g.exosystem_step(w[j], h, mism)
            d1[g.indices] = g.disturbance(w[j])
        q_new = np.empty_like(q)
        nu_new = np.empty_like(nu)
        for g in groups:
            idx = slice(None) if single else g.indices
            q_new[idx], nu_new[idx] = g.plant_step(
                q[idx], nu[idx], u[idx], d0[idx], d1[idx], h, mism
            )
        q, nu = q_new, nu_new
    wall = _time.perf_counter() - t0
    return _make_result(scenario, groups, logs, "sampled", rate, adaptation, wall)


def _make_result(scenario, groups, logs, mode, rate, adaptation, wall) -> Result:
    n_rob = scenario.n_robots
    K = len(logs["t"])
    xi_hat: list = [None] * n_rob
    freq: list = [None] * n_rob
    xi_true: list = [None] * n_rob
    t = np.array(logs["t"])
    for j, g in enumerate(groups):
        xs = np.array([entry[j] for entry in logs["xi"]])  # (K, n, p)
        fs = np.array([entry[j] for entry in logs["f"]])  # (K, n, k)
        for a, i in enumerate(g.indices):
            xi_hat[i] = xs[:, a, :]
            freq[i] = fs[:, a, :]
    mis = t >= scenario.schedule.mismatch_time - 1e-12
    for g in groups:
        tp = {flag: g.true_parameters(flag) for flag in (False, True)}
        for a, i in enumerate(g.indices):
            xi_true[i] = np.where(mis[:, None], tp[True][a], tp[False][a])
    return Result(
        scenario=scenario,
        t=t,
        q=np.array(logs["q"]).reshape(K, n_rob, 3),
        nu=np.array(logs["nu"]).reshape(K, n_rob, 2),
        u=np.array(logs["u"]).reshape(K, n_rob, 2),
        d=np.array(logs["d"]).reshape(K, n_rob, 2),
        xi_hat=xi_hat,
        frequency=freq,
        xi_true=xi_true,
        mode=mode,
        rate=rate,
        adaptation=adaptation,
        wall_time=wall,
    )


# ----------------------------------------------------------------- continuous
def simulate_continuous(
    scenario: Scenario,
    duration: float | None = None,
    adaptation: bool = True,
    progress: Callable[[float], None] | None = None,
) -> Result:
    """Integrate the continuous-time closed loop (2), (3), (23) with DOP853."""
    T = float(duration if duration is not None else scenario.schedule.duration)
    graph = scenario.graph
    groups = group_robots(scenario)
    n_rob = scenario.n_robots
    d_ac = np.array([r.d_ac for r in scenario.robots])
    # state layout: q (N*3) | nu (N*2) | per group: w, eta, zeta, xi, S, g, rho_f, Z_f,
    # y_f, info (n*m, n*m, n*m, n*p, and with Gamma auto n*m*m, n*p, n*p*2, n*2, n*2, n*p*p;
    # else empty); info (Λ) is zero until adaptation starts, then Λ₀ (the frozen gain's inverse)
    W = 10  # slots per group
    sizes = [3 * n_rob, 2 * n_rob]
    for g in groups:
        n, p = g.n, g.p
        extra = [n * g.m * g.m, n * p, n * p * 2, n * 2, n * 2, n * p * p] if g.auto else [0] * 6
        sizes += [n * g.m, n * g.m, n * g.m, n * p] + extra
    offs = np.concatenate([[0], np.cumsum(sizes)])
    sl = [slice(int(offs[i]), int(offs[i + 1])) for i in range(len(sizes))]

    y0 = np.zeros(offs[-1])
    q0 = np.zeros((n_rob, 3))
    nu0 = np.zeros((n_rob, 2))
    for j, g in enumerate(groups):
        q0[g.indices], nu0[g.indices] = g.initial_plant()
        st = g.initial_controller()
        base = 2 + W * j
        y0[sl[base]] = g.initial_exosystem().ravel()
        y0[sl[base + 1]] = st.eta.ravel()
        y0[sl[base + 2]] = st.zeta.ravel()
        y0[sl[base + 3]] = st.xi_hat.ravel()
        if g.auto:
            y0[sl[base + 4]] = st.S.ravel()
            y0[sl[base + 5]] = st.g.ravel()
            y0[sl[base + 6]] = st.rho_f.ravel()
            y0[sl[base + 7]] = st.Z_f.ravel()
            y0[sl[base + 8]] = st.y_f.ravel()
    gains: list[np.ndarray | None] = [None] * len(groups)  # frozen Gamma auto, per group
    # from the freeze on, an auto group's xi and info slots hold χ = T⁻ᵀ ξ̂ and
    # Λ̃ = T Λ Tᵀ with Λ₀ = T⁻¹ T⁻ᵀ (composite.whitening): the same law, conditioned
    whiten: list[np.ndarray | None] = [None] * len(groups)  # T per group
    infos0: list[np.ndarray | None] = [None] * len(groups)  # and Λ̃₀ (≈ I)
    y0[sl[0]] = q0.ravel()
    y0[sl[1]] = nu0.ravel()

    def unpack(y):
        q = y[sl[0]].reshape(n_rob, 3)
        nu = y[sl[1]].reshape(n_rob, 2)
        parts = []
        for j, g in enumerate(groups):
            b = 2 + W * j
            n, m, p = g.n, g.m, g.p
            xi = y[sl[b + 3]].reshape(n, p)
            if whiten[j] is not None:
                xi = (xi[:, None, :] @ whiten[j])[:, 0]  # ξ̂ = Tᵀ χ
            st = ControllerState(y[sl[b + 1]].reshape(n, m), y[sl[b + 2]].reshape(n, m), xi)
            if g.auto:
                st.S, st.g = y[sl[b + 4]].reshape(n, m, m), y[sl[b + 5]].reshape(n, p)
                st.gain, st.info0 = gains[j], infos0[j]
                st.rho_f, st.Z_f = y[sl[b + 6]].reshape(n, p, 2), y[sl[b + 7]].reshape(n, 2)
                st.y_f, st.info = y[sl[b + 8]].reshape(n, 2), y[sl[b + 9]].reshape(n, p, p)
            parts.append((y[sl[b]].reshape(n, m), st))
        return q, nu, parts

    single = len(groups) == 1
    # (B ⊗ I₂) z̃ = L r - B z* with the Laplacian L = B Bᵀ (same sums, fewer operations)
    laplacian = graph.laplacian_op()
    offset = graph.incidence_sum(graph.z_star)
    mass_of = {}
    for flag in (False, True):
        mass_of[flag] = np.zeros((n_rob, 2))
        for g in groups:
            mass_of[flag][g.indices] = g.mass[flag]

    def evaluate(y, mism, adapt):
        q, nu, parts = unpack(y)
        r = model.front_point(q, d_ac)
        rd = model.front_velocity(q, nu, d_ac)
        s = laplacian @ r - offset
        sd = laplacian @ rd
        if single:
            g = groups[0]
            w, st = parts[0]
            out = g.controller.output(st, nu, q[:, 2], s, sd)
            return q, nu, parts, out.u, g.disturbance(w), [out]
        u = np.zeros((n_rob, 2))
        d = np.zeros((n_rob, 2))
        outs = []
        for g, (w, st) in zip(groups, parts, strict=True):
            i = g.indices
            out = g.controller.output(st, nu[i], q[i, 2], s[i], sd[i])
            u[i] = out.u
            d[i] = g.disturbance(w)
            outs.append(out)
        return q, nu, parts, u, d, outs

    def rhs_factory(mism, adapt):
        def rhs(t, y):
            q, nu, parts, u, d, outs = evaluate(y, mism, adapt)
            dy = np.empty_like(y)
            qd, nud = model.plant_derivative(q, nu, u + d, mass_of[mism])
            dy[sl[0]] = qd.ravel()
            dy[sl[1]] = nud.ravel()
            for j, (g, (w, st), out) in enumerate(zip(groups, parts, outs, strict=True)):
                b = 2 + W * j
                dy[sl[b]] = (g.Phi[mism] @ w[:, :, None]).ravel()
                der = g.controller.derivative(st, out, adapt, whitening=whiten[j])
                dy[sl[b + 1]] = der.eta.ravel()
                dy[sl[b + 2]] = der.zeta.ravel()
                dy[sl[b + 3]] = der.xi_hat.ravel()
                if g.auto:
                    dy[sl[b + 4]] = der.S.ravel()
                    dy[sl[b + 5]] = der.g.ravel()
                    dy[sl[b + 6]] = der.rho_f.ravel()
                    dy[sl[b + 7]] = der.Z_f.ravel()
                    dy[sl[b + 8]] = der.y_f.ravel()
                    dy[sl[b + 9]] = 0.0 if der.info is None else der.info.ravel()
            if progress is not None:
                progress(t)
            return dy

        return rhs

    sch = scenario.schedule
    cuts = sorted({0.0, T} | {x for x in (sch.mismatch_time, sch.adaptation_time) if 0 < x < T})
    n_log = int(round(T * scenario.log_rate))
    t_log = np.arange(n_log + 1) / scenario.log_rate
    logs: dict[str, list] = {"t": [], "q": [], "nu": [], "u": [], "d": [], "xi": [], "f": []}
    y = y0
    # absolute tolerances per state; entry (i, j) of the whitened information Λ̃ is
    # judged against √(Λ̃₀ᵢᵢ Λ̃₀ⱼⱼ) ≈ 1 (Λ̃ only grows from Λ̃₀)
    atol = np.full(y0.size, scenario.atol)
    t0 = _time.perf_counter()
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        mism = a >= sch.mismatch_time
        adapt = adaptation and a >= sch.adaptation_time
        last = b == cuts[-1]
        mask = (t_log >= a - 1e-12) & ((t_log < b - 1e-12) | (last & (t_log <= b + 1e-12)))
        te = t_log[mask]
        if te.size == 0 or te[-1] < b - 1e-12:
            te = np.append(te, b)
        if adapt:  # Gamma auto: the gain is fixed from S, g when adaptation starts
            y = y.copy()
            for j, (_, st) in enumerate(unpack(y)[2]):
                if groups[j].auto and gains[j] is None:
                    fz = groups[j].controller.frozen(st)
                    gains[j] = fz.gain
                    whiten[j], infos0[j] = composite.whitening(fz.info0)
                    chi = np.linalg.solve(np.swapaxes(whiten[j], 1, 2), st.xi_hat[:, :, None])
                    y[sl[2 + W * j + 3]] = chi.ravel()  # χ = T⁻ᵀ ξ̂
                    y[sl[2 + W * j + 9]] = infos0[j].ravel()  # the composite law's Λ̃ = Λ̃₀
                    diag = np.sqrt(np.diagonal(infos0[j], axis1=1, axis2=2))  # (n, p)
                    scale = scenario.rtol * diag[:, :, None] * diag[:, None, :]
                    atol[sl[2 + W * j + 9]] = np.maximum(scenario.atol, scale).ravel()
        sol = solve_ivp(
            rhs_factory(mism, adapt),
            (a, b),
            y,
            method=_METHOD,
            t_eval=te,
            rtol=scenario.rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"ODE solver failed on [{a}, {b}]: {sol.message}")
        for jj, tk in enumerate(sol.t):
            if not last and tk > b - 1e-12:
                continue
            q, nu, parts, u, d, _ = evaluate(sol.y[:, jj], mism, adapt)
            logs["t"].append(tk)
            logs["q"].append(q.copy())
            logs["nu"].append(nu.copy())
            logs["u"].append(u)
            logs["d"].append(d)
            logs["xi"].append([st.xi_hat.copy() for _, st in parts])
            logs["f"].append([g.frequency[mism] for g in groups])
        y = sol.y[:, -1]
    wall = _time.perf_counter() - t0
    return _make_result(scenario, groups, logs, "continuous", None, adaptation, wall)


def simulate(
    scenario: Scenario,
    time: str = "continuous",
    rate: float | None = None,
    duration: float | None = None,
    adaptation: bool = True,
    progress: Callable[[float], None] | None = None,
) -> Result:
    """Run the reference simulation in ``time`` = ``continuous`` or ``sampled``."""
    if time == "continuous":
        return simulate_continuous(scenario, duration, adaptation, progress)
    if time == "sampled":
        return simulate_sampled(scenario, rate, duration, adaptation, progress)
    raise ValueError(f"unknown time mode {time!r} (expected 'continuous' or 'sampled')")
