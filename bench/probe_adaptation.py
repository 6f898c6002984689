#!/usr/bin/env python3
"""What a generated scenario's estimator actually averages (issue #12 diagnosis).

    python bench/probe_adaptation.py --seed 14 [--oracle clean|grow] [--mode continuous]

``Gamma: auto`` (core/autogain.py) is built so that, averaged over the disturbance,
``ξ̃̇ ≈ -Γ B ξ̃`` has every a-direction at the rate ``r``, assuming ``B`` is the Gram
``G = E[ρᵀ K_Z⁻¹ ρ]`` that it computes from the running mean ``S = E[a aᵀ]`` of the
mismatch phase. This script measures ``B`` itself. On a shortened schedule (mismatch
at 6 s; the gain frozen at 13 s, as at 22 s after the 7 s of mismatch of the
benchmark), with every robot's ξ̂ held at its true mismatched value and adaptation
off, it displaces the a-block of every robot at once along each column of ``Γa^½``
(one sampled 1 kHz run per column) and averages ``ρᵀ Z`` over [9, 13) s; the
difference to the undisplaced run gives ``M = Γa^½ B Γa^½`` (ideally ``r I``). It
prints per robot the real parts of the eigenvalues of ``Γa Ba`` (the averaged
rates), the same with ``Γ`` recomputed from ``S`` of the converged loop (ξ̂ = ξ, so
``a ≈ -θ``), and the relative size of ``G``'s eigenvalues to its mean (the
``ε = 10⁻¹⁰`` regularization slows the directions below it).

``--oracle`` then runs the benchmark's full schedule with the a-block of each
robot's frozen Γ replaced, a diagnostic only (it uses the true ξ): ``clean``
takes it from ``S`` of the converged loop, ``grow`` takes
``Γ₀^½ max(I, Γ₀^-½ Γ_clean Γ₀^-½) Γ₀^½`` (never below the law's own Γ₀); ``--eps``
sets the oracle's regularization (the law's ε = 10⁻¹⁰ by default). It prints
the benchmark's figures (bench_adaptation.py). This script wraps
``Controller.update`` / ``Controller.frozen`` to read ``ρᵀ Z``, ``a`` and the frozen
gains; the law itself is not changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

from formation_control.core import controller as ctl
from formation_control.core.generator import generate_scenario
from formation_control.core.scenario import parse_scenario
from formation_control.core.simulation import fleet_norms, group_robots, simulate

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_adaptation import phase_metrics

T_MIS, W0, W1 = 6.0, 9.0, 13.0  # shortened schedule and the averaging window [s]
RATE = 1000.0


def _robot_autos(sc):
    """``{S0 bytes: (robot index, AutoGain)}`` (how a wrapped controller's robots are found)."""
    out = {}
    for g in group_robots(sc):
        for a, i in enumerate(g.indices):
            ag = g.controller.auto[a]
            out[ag.S0.tobytes()] = (int(i), ag)
    return out


def _short(sc, xi0=None):
    sched = dataclasses.replace(sc.schedule, mismatch_time=T_MIS, adaptation_time=W1, duration=W1)
    robots = sc.robots
    if xi0 is not None:
        robots = [
            dataclasses.replace(r, xi_hat0=xi0.get(i, r.true_parameters(True)))
            for i, r in enumerate(sc.robots)
        ]
    return dataclasses.replace(sc, schedule=sched, robots=robots)


def frozen_gains(sc) -> dict[int, np.ndarray]:
    """The gains ``Gamma: auto`` freezes at 13 s on the shortened schedule, per robot."""
    autos = _robot_autos(sc)
    gains: dict[int, np.ndarray] = {}
    orig = ctl.Controller.frozen

    def frozen(self, state):
        new = orig(self, state)
        for a, ag in enumerate(self.auto):
            gains[autos[ag.S0.tobytes()][0]] = new.gain[a].copy()
        return new

    ctl.Controller.frozen = frozen
    try:
        simulate(_short(sc), time="sampled", rate=RATE, duration=W1 + 2.0 / RATE)
    finally:
        ctl.Controller.frozen = orig
    return gains


def averaged_run(sc, xi0) -> dict[int, tuple]:
    """Adaptation off, ξ̂(0) = ``xi0`` (true values elsewhere): per robot the means of
    ``ρᵀ Z``, ``a aᵀ`` and ``ρ_jᵀ K_Z⁻¹ ρ_j`` over [W0, W1)."""
    acc: dict[int, dict] = {}
    orig = ctl.Controller.update
    k0, k1 = int(round(W0 * RATE)), int(round(W1 * RATE))

    def update(self, state, out, h, adaptation):
        s = acc.setdefault(id(self), {"k": 0, "n": 0, "gr": 0.0, "S": 0.0, "g": 0.0})
        if k0 <= s["k"] < k1:
            s["gr"] = s["gr"] + ctl._gradient(out)
            s["S"] = s["S"] + out.a[:, :, None] * out.a[:, None, :]
            s["g"] = s["g"] + out.energy
            s["n"] += 1
        s["k"] += 1
        return orig(self, state, out, h, adaptation)

    sc2 = _short(sc, xi0)
    ctl.Controller.update = update
    try:
        simulate(sc2, time="sampled", rate=RATE, adaptation=False)
    finally:
        ctl.Controller.update = orig
    res = {}
    for s, g in zip(acc.values(), group_robots(sc2), strict=True):
        for a, i in enumerate(g.indices):
            n = s["n"]
            res[int(i)] = (s["gr"][a] / n, s["S"][a] / n, s["g"][a] / n)
    return res


def _sqrtm(A):
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(w)) @ V.T


def probe(sc, amp: float = 1e-3):
    """Per robot: ``(AutoGain, a_cols, Γ, M = Γa^½ B Γa^½, S of the converged loop, g)``."""
    autos = {i: ag for i, ag in _robot_autos(sc).values()}
    gains = frozen_gains(sc)
    base = averaged_run(sc, {})
    out = {}
    for i, ag in autos.items():
        ac = list(ag.a_cols)
        out[i] = [ag, ac, gains[i], np.zeros((len(ac), len(ac))), base[i][1], base[i][2]]
    for j in range(max(len(v[1]) for v in out.values())):
        xi0, scale = {}, {}
        for i, (ag, ac, gam, _, _, _) in out.items():
            if j < len(ac):
                xi = sc.robots[i].true_parameters(True).copy()
                s = amp / np.sqrt(ag.rate)  # so that ‖ρ ξ̃‖ ≈ amp for every column
                xi[ac] += s * _sqrtm(gam[np.ix_(ac, ac)])[:, j]
                xi0[i], scale[i] = xi, s
        run = averaged_run(sc, xi0)
        for i, s in scale.items():
            ag, ac, gam, M, _, _ = out[i]
            M[:, j] = -(_sqrtm(gam[np.ix_(ac, ac)]) @ (run[i][0] - base[i][0])[ac]) / s
    return out


def oracle_run(sc, clean: dict[int, np.ndarray], how: str, mode: str, eps: float | None) -> dict:
    """The full schedule with each robot's a-block of Γ replaced at the freeze
    (``eps``: the oracle's own regularization instead of the law's ε)."""
    autos = _robot_autos(sc)
    orig = ctl.Controller.frozen

    def frozen(self, state):
        if state.gain is not None:
            return state
        new = orig(self, state)
        for a, ag in enumerate(self.auto):
            i = autos[ag.S0.tobytes()][0]
            ac = np.ix_(list(ag.a_cols), list(ag.a_cols))
            agx = ag if eps is None else dataclasses.replace(ag, eps=eps)
            gx = np.array(agx.gain(clean[i].tolist(), state.g[a].tolist()))[ac]
            if how == "grow":
                L = np.linalg.cholesky(new.gain[a][ac])
                Li = np.linalg.inv(L)
                w, V = np.linalg.eigh(Li @ gx @ Li.T)
                gx = L @ ((V * np.maximum(w, 1.0)) @ V.T) @ L.T
            new.gain[a][ac] = gx
        return new

    ctl.Controller.frozen = frozen
    try:
        res = simulate(sc, time=mode, rate=RATE if mode == "sampled" else None)
    finally:
        ctl.Controller.frozen = orig
    e = fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]
    m = phase_metrics(res.t, e)
    m["wall"] = res.wall_time
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True, help="generated scenario")
    ap.add_argument("--oracle", choices=("clean", "grow"), help="then run with this Γ")
    ap.add_argument("--mode", default="continuous", choices=("continuous", "sampled"))
    ap.add_argument("--eps", type=float, help="the oracle's ε (default: the law's)")
    ap.add_argument("--amp", type=float, default=1e-3, help="size of ρ ξ̃ in a probe")
    args = ap.parse_args(argv)
    sc = parse_scenario(generate_scenario(args.seed), f"generated_{args.seed}")
    clean = {}
    for i, (ag, ac, gam, M, S, g) in sorted(probe(sc, args.amp).items()):
        Gh = _sqrtm(gam[np.ix_(ac, ac)])
        Ba = np.linalg.solve(Gh, np.linalg.solve(Gh, M).T).T  # Gh⁻¹ M Gh⁻¹
        gx = np.array(ag.gain(S.tolist(), g.tolist()))[np.ix_(ac, ac)]
        G = np.einsum("jkqr,qr->jk", np.array(ag.W), S)
        rel = np.linalg.eigvalsh(G) / (np.trace(G) / len(ac))
        ev = np.sort(np.linalg.eigvals(M).real)
        ev2 = np.sort(np.linalg.eigvals(gx @ Ba).real)
        f = sc.robots[i].true_frequencies(True)
        print(
            f"robot {i}: p_a {len(ac)}, r {ag.rate:.3f}/s, true ω {np.round(f, 2).tolist()}\n"
            f"  eig(Γ B) re, frozen Γ:         {_few(ev)}\n"
            f"  eig(Γ B) re, Γ from clean S:   {_few(ev2)}\n"
            f"  eig(G)/mean of the clean S:    {' '.join(f'{x:.0e}' for x in rel[:4])} ..."
        )
        clean[i] = S
    if args.oracle:
        m = oracle_run(sc, clean, args.oracle, args.mode, args.eps)
        t1 = "—" if m["t1"] is None else f"{m['t1']:.2f}"
        print(
            f"oracle {args.oracle}, {args.mode}: ‖z̃‖ 21.9 s {m['pre']:.2e}, to 1 % {t1} s, "
            f"40 s / 21.9 s {m['e40'] / m['pre']:.1e}, wall {m['wall']:.1f} s"
        )
    return 0


def _few(ev) -> str:
    return " ".join(f"{x:.3f}" for x in ev[:3]) + f" ... {ev[-1]:.3f}"


if __name__ == "__main__":
    sys.exit(main())
