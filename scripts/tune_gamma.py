#!/usr/bin/env python3
"""Choose the adaptation gain Γ of a scenario by regularized whitening of the regressor.

The estimation-error dynamics of (28) are, to first order and averaged over
the disturbance period, ``ξ̃̇ ≈ -Γ E[ρᵀ K_Z⁻¹ ρ] ξ̃``.  With
``R = E[ρᵀ K_Z⁻¹ ρ]`` measured in the mismatch phase *without* adaptation
(the excitation the estimator will see when it is switched on), the gain

    Γ = c (R + ε diag(R))⁻¹

makes every direction of ``ξ̃`` converge at a rate close to ``c`` (1/s) while
``ε`` caps the gain of the directions the regressor barely excites (the
paper's seven columns span 12 orders of magnitude and are strongly
correlated; ``ε = 0`` makes the sampled loop diverge).  ``c = 10``,
``ε = 0.1`` are the values in ``config/paper_scenario.yaml``
(docs/reproduction.md lists the sweep).

Usage: python scripts/tune_gamma.py SCENARIO [--rate HZ] [--c C] [--eps EPS]
Prints the Γ matrix as YAML (the same Γ for every robot, R averaged over robots).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def regressor_gram(scenario, rate: float, t_from: float, t_to: float) -> np.ndarray:
    """``E[ρᵀ K_Z⁻¹ ρ]`` over ``[t_from, t_to]`` of a sampled run without adaptation."""
    from formation_control.core import model
    from formation_control.core.group import RobotGroup

    graph = scenario.graph
    group = RobotGroup(scenario, list(range(scenario.n_robots)))
    h = 1.0 / rate
    q, nu = group.initial_plant()
    w = group.initial_exosystem()
    state = group.initial_controller()
    k_mis = int(round(scenario.schedule.mismatch_time * rate))
    Kinv = np.linalg.inv(group.controller.K_Z)
    acc = np.zeros((group.p, group.p))
    count = 0
    for k in range(int(round(t_to * rate))):
        mism = k >= k_mis
        r = model.front_point(q, group.d_ac)
        rd = model.front_velocity(q, nu, group.d_ac)
        s = graph.incidence_sum(graph.relative(r) - graph.z_star)
        sd = graph.incidence_sum(graph.relative(rd))
        out = group.controller.output(state, nu, q[:, 2], s, sd)
        if k * h >= t_from:
            acc += np.einsum("npj,npq,nqk->jk", out.rho, Kinv, out.rho)
            count += group.n
        state = group.controller.update(state, out, h, False)
        d0 = group.disturbance(w)
        w = group.exosystem_step(w, h, mism)
        q, nu = group.plant_step(q, nu, out.u, d0, group.disturbance(w), h, mism)
    return acc / count


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--rate", type=float, default=None, help="control rate (Hz)")
    ap.add_argument("--c", type=float, default=10.0, help="target convergence rate (1/s)")
    ap.add_argument("--eps", type=float, default=0.1, help="regularization ε")
    args = ap.parse_args(argv)
    from formation_control.core.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    rate = args.rate or sc.rate
    t_mis = sc.schedule.mismatch_time
    R = regressor_gram(sc, rate, t_mis + 1.0, sc.schedule.adaptation_time)
    G = args.c * np.linalg.inv(R + args.eps * np.diag(np.diag(R)))
    G = 0.5 * (G + G.T)
    print(
        f"# Gamma = {args.c:g} (R + {args.eps:g} diag R)^-1, R = E[rho^T K_Z^-1 rho] "
        f"over [{t_mis + 1:g}, {sc.schedule.adaptation_time:g}] s at {rate:g} Hz"
    )
    print("Gamma:")
    for row in G:
        print("  - [" + ", ".join(f"{x:.10e}" for x in row) + "]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
