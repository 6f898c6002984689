"""Seeded random scenarios in the scenario schema (docs/scenario.md), for tests and benchmarks.

:func:`generate_scenario` draws, from one integer seed,

* a fleet of ``N ∈ [3, 10]`` robots with heterogeneous nominal masses and
  inertias, front-point distances ``d_ac``, mismatches ``δ`` and inertia
  shares ``κ`` (true ``m = m⁰ + δ``, ``I = I⁰ + κδ`` stay positive);
* a connected graph: a random spanning tree, a ring, a ring with chords, or
  the complete graph, each edge with a random orientation;
* a random formation ``r*`` (points at least 1.5 m apart), ``z* = (Bᵀ ⊗ I₂) r*``
  so that it is reachable (eq. (5));
* ``k ∈ {1, 2, 3}`` harmonics per robot with random, well separated nominal
  frequencies ``f_h`` and mismatches ``σ_h`` (the true frequencies stay
  separated too), a random ``Ψ`` (2 × 2k) whose harmonic blocks are
  nonsingular (so ``(Φ, Ψ)`` is observable and ``T^σ`` of (21) invertible),
  and ``w(0)`` with random amplitudes and phases;
* an internal model ``H`` Hurwitz with real eigenvalues (A0, and A2 since Φ has
  imaginary spectrum) and a random ``N`` with ``(H, N)`` controllable (A1);
  every robot is checked with :func:`~.exosystem.check_assumptions` for the
  nominal and the true frequencies before the scenario is returned;
* ``λ_z`` from the graph and the fleet so that the formation settles before the
  mismatch (:func:`_formation_gain`), ``K_Z = c M⁰`` with ``c ∈ [30, 80]``;
* the paper's schedule (mismatch at 15 s, adaptation at 22 s, 40 s) and no Γ,
  i.e. ``Gamma: auto``.

A drawn fleet is **rejected** (its robots' parameters are drawn again, the graph,
bodies and formation kept) when its loop *without* adaptation is unstable under
the mismatch: the controller (23) with ``ξ̂ = ξ̂(0) = 0`` held, linearized at the
formation at rest with the true masses and inertias (:func:`frozen_loop_growth`),
has an eigenvalue with real part above ``GROWTH_LIMIT``.  Theorem 1 covers the
adaptive loop from the switch on and needs nothing of the kind, but the schedule
does: it holds ``ξ̂`` for 7 s under the mismatch and switches adaptation on from
the state reached, so a fleet that already diverges there (seed 27 before this
check: +190 s⁻¹) never reaches the adaptive loop.  Before the mismatch
``ξ = 0 = ξ̂``, the loop is (28) with ``ξ̃ = 0``, stable by (29)-(30), so only the
mismatch phase is checked.  Every other fleet of seeds 0-29 has its slowest
non-zero mode at -1.3 s⁻¹ or below, so the check removes the explosive case
only; those seeds are unchanged (the redraw draws random numbers only when the
check fails).

The result is a plain YAML-ready ``dict`` (:func:`scenario_yaml` writes it);
``parse_scenario`` accepts it unchanged.  The same seed gives the same
scenario on every platform (``numpy.random.default_rng``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import yaml

from .exosystem import ExosystemError, check_assumptions, phi_matrix

__all__ = [
    "generate_scenario",
    "scenario_yaml",
    "frozen_loop_growth",
    "GRAPH_KINDS",
    "GROWTH_LIMIT",
    "REGRESSION_SEEDS",
]

GRAPH_KINDS = ("tree", "ring", "chords", "complete")

#: 1/s: largest real part allowed for the non-adaptive loop (≤ 0.7 % growth over the 7 s
#: mismatch phase; the zero modes of heading and translation sit at 0)
GROWTH_LIMIT = 1e-3

#: seeds kept as regression cases (tests; bench/bench_adaptation.py --seed 0 --count 30 covers them)
REGRESSION_SEEDS = (0, 3, 7, 12)


def _edges(rng: np.random.Generator, n: int, kind: str) -> list[tuple[int, int]]:
    if kind == "tree":
        order = rng.permutation(n)
        return [(int(order[i]), int(order[rng.integers(i)])) for i in range(1, n)]
    ring = [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(0, 1), (1, 2)]
    if kind == "ring":
        return ring
    if kind == "complete":
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    # ring plus 1 .. N-2 random chords
    present = {frozenset(e) for e in ring}
    candidates = [
        (i, j) for i in range(n) for j in range(i + 1, n) if frozenset((i, j)) not in present
    ]
    n_chords = int(rng.integers(1, max(2, n - 1))) if candidates else 0
    picks = rng.choice(len(candidates), size=min(n_chords, len(candidates)), replace=False)
    return ring + [candidates[int(c)] for c in sorted(picks)]


def _incidence(rng: np.random.Generator, n: int, edges) -> np.ndarray:
    B = np.zeros((n, len(edges)))
    for l, (i, j) in enumerate(edges):
        if rng.random() < 0.5:
            i, j = j, i
        B[i, l], B[j, l] = 1.0, -1.0
    return B


def _formation(rng: np.random.Generator, n: int) -> np.ndarray:
    size = 3.0 + 1.5 * math.sqrt(n)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-size, size, size=2)
        if all(np.linalg.norm(p - x) >= 1.5 for x in pts):
            pts.append(p)
    r = np.array(pts)
    return np.round(r - r.mean(axis=0), 3)


def _frequencies(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Nominal frequencies and mismatches; nominal and true sets each separated by ≥ 1.25×."""
    while True:
        f = np.sort(np.round(rng.uniform(1.5, 14.0, size=k), 2))
        sigma = np.round(f * rng.uniform(-0.4, 1.0, size=k), 2)
        # a mismatch of at least 10 % of the frequency, so there is something to adapt to
        sigma = np.where(np.abs(sigma) < 0.1 * f, 0.1 * f * np.sign(sigma + 1e-9), sigma)
        sigma = np.round(sigma, 2)
        ok = True
        for freqs in (f, np.sort(f + sigma)):
            if freqs.min() < 1.0 or (k > 1 and np.min(freqs[1:] / freqs[:-1]) < 1.25):
                ok = False
        if ok:
            return f, sigma


def _internal_model(rng: np.random.Generator, m: int, f_max: float):
    """``H = V diag(-λ) V⁻¹`` (λ log-uniform in [2, 12]·f_max, well-conditioned V), random N."""
    while True:
        lam = np.sort(f_max * np.exp(rng.uniform(math.log(2.0), math.log(12.0), size=m)))
        V = np.eye(m) + 0.3 * rng.normal(size=(m, m))
        if np.linalg.cond(V) > 10.0:
            continue
        H = np.round(V @ np.diag(-lam) @ np.linalg.inv(V), 3)
        N = np.round(rng.uniform(-1.0, 1.0, size=(m, 2)) * rng.uniform(5.0, 25.0), 3)
        if np.all(np.linalg.eigvals(H).real < -1.0):
            return H, N


def _psi(rng: np.random.Generator, k: int) -> np.ndarray:
    while True:
        Psi = np.round(rng.uniform(-2.0, 2.0, size=(2, 2 * k)), 3)
        blocks = [Psi[:, 2 * h : 2 * h + 2] for h in range(k)]
        if all(abs(np.linalg.det(b)) > 0.3 for b in blocks):
            return Psi


def _robot_body(rng: np.random.Generator) -> tuple[float, float, float]:
    """``(m⁰, I⁰, d_ac)`` with ``d²/I⁰`` within a factor 1.5 of ``1/m⁰`` (comparable
    translational and rotational responses of the front point, eqs. (15)-(16))."""
    mass = round(float(rng.uniform(0.5, 2.0)), 3)
    d_ac = round(float(rng.uniform(0.15, 0.3)), 3)
    inertia = round(float(d_ac**2 * mass * rng.uniform(0.7, 1.5)), 4)
    return mass, inertia, d_ac


#: 1/s: the slowest mode of (19) a drawn fleet gets, and the fastest it may have
SLOWEST_MODE, FASTEST_MODE = 1.5, 60.0
#: 1/s: a fleet larger than the draws' ten (``n_robots``) may settle this slowly instead
SLOWEST_MODE_LARGE = 0.5


def _formation_gain(B: np.ndarray, fleet, slowest_min: float | None = None) -> float | None:
    """``λ_z`` giving the slowest mode of (19), ``λ_z λ₂(L) min_i(1/m_i, d_i²/I_i)``, a rate
    of :data:`SLOWEST_MODE` (the formation settles long before the mismatch at 15 s), or
    ``None`` when the fastest mode ``λ_z λ_max(L) max_i(...)`` would exceed
    :data:`FASTEST_MODE` (then redraw).

    With ``slowest_min``, a fleet whose fastest mode would exceed it gets the ``λ_z`` that
    puts the fastest mode at :data:`FASTEST_MODE` instead, if its slowest mode is then at
    least ``slowest_min`` (the bodies of a large fleet spread over the whole drawn range,
    and ``λ_max/λ₂`` of a ring with chords grows with it, so nearly every draw of 16 or 32
    robots fails the default)."""
    lam = np.linalg.eigvalsh(B @ B.T)
    factors = [x for m, i, d in fleet for x in (1.0 / m, d * d / i)]
    lambda_z = round(float(SLOWEST_MODE / (lam[1] * min(factors))), 2)
    if lambda_z * lam[-1] * max(factors) > FASTEST_MODE:
        if slowest_min is None:
            return None
        lambda_z = math.floor(100.0 * FASTEST_MODE / (lam[-1] * max(factors))) / 100.0
        if lambda_z * lam[1] * min(factors) < slowest_min:
            return None
    return lambda_z


def _initial_offsets(rng: np.random.Generator, B: np.ndarray, fleet, lambda_z: float):
    """Front-point offsets from the formation (up to 1.5 m) and headings, the offsets scaled
    down so that the initial reference ``V = -λ_z (M⁰)⁻¹ G(φ) s`` (15)-(16) stays below
    5 m/s and 20 rad/s: the 1 kHz sampled scheme follows that transient."""
    n = B.shape[0]
    offsets = rng.uniform(-1.5, 1.5, size=(n, 2))
    headings = rng.uniform(-math.pi, math.pi, size=n)
    s = (B @ B.T) @ offsets
    worst = 0.0
    for i, (mass, inertia, d_ac) in enumerate(fleet):
        c, sn = math.cos(headings[i]), math.sin(headings[i])
        v_f = lambda_z / mass * (c * s[i, 0] + sn * s[i, 1])
        v_a = lambda_z * d_ac / inertia * (c * s[i, 1] - sn * s[i, 0])
        worst = max(worst, abs(v_f) / 5.0, abs(v_a) / 20.0)
    return offsets / max(1.0, worst), headings


def generate_scenario(
    seed: int,
    n_robots: int | None = None,
    graph: str | None = None,
    harmonics: int | None = None,
) -> dict[str, Any]:
    """A random valid scenario document (the schema of docs/scenario.md) from ``seed``.

    ``n_robots`` (>= 3), ``graph`` (one of :data:`GRAPH_KINDS`) and ``harmonics`` (``k``,
    1-3) replace the drawn fleet size, graph kind and harmonics (the benches' fleets of a
    given size); the draws still happen, so without them a seed gives the scenario it
    always gave.  A fleet of more than 10 robots may settle more slowly
    (:data:`SLOWEST_MODE_LARGE`, :func:`_formation_gain`).
    """
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 11))
    kind = GRAPH_KINDS[int(rng.integers(len(GRAPH_KINDS)))]
    if n_robots is not None:
        if n_robots < 3:
            raise ValueError(f"a generated fleet has at least 3 robots, not {n_robots}")
        n = int(n_robots)
    if graph is not None:
        if graph not in GRAPH_KINDS:
            raise ValueError(f"graph must be one of {', '.join(GRAPH_KINDS)}, not {graph!r}")
        kind = graph
    if kind == "complete" and n > 6:
        kind = "chords"
    if kind == "chords" and n == 3:  # the ring of three has no chord left
        kind = "ring"
    B = _incidence(rng, n, _edges(rng, n, kind))
    r_star = _formation(rng, n)
    z_star = B.T @ r_star
    k = int(rng.integers(1, 4))
    if harmonics is not None:
        if harmonics not in (1, 2, 3):
            raise ValueError(f"harmonics must be 1, 2 or 3, not {harmonics}")
        k = int(harmonics)
    large = SLOWEST_MODE_LARGE if n > 10 else None
    while True:
        fleet = [_robot_body(rng) for _ in range(n)]
        lambda_z = _formation_gain(B, fleet, large)
        if lambda_z is not None:
            break
    offsets, headings = _initial_offsets(rng, B, fleet, lambda_z)
    while True:  # redraw the robots until the loop without adaptation is stable
        doc = _document(rng, seed, kind, B, z_star, r_star, k, fleet, lambda_z, offsets, headings)
        if frozen_loop_growth(doc) <= GROWTH_LIMIT:
            return doc


def _document(rng, seed, kind, B, z_star, r_star, k, fleet, lambda_z, offsets, headings):
    n = B.shape[0]
    robots = []
    for i, (mass, inertia, d_ac) in enumerate(fleet):
        delta = round(float(mass * rng.uniform(-0.25, 0.5)), 3)
        kappa = round(float(inertia / mass * rng.uniform(0.5, 1.5)), 4)
        f, sigma = _frequencies(rng, k)
        while True:  # redraw until A0-A2 pass the loader's own (numerical) checks
            H, N = _internal_model(rng, 2 * k, float(np.max(f + np.maximum(sigma, 0))))
            try:
                for freqs in (f, f + sigma):
                    check_assumptions(H, N, phi_matrix(freqs), f"generated robot {i + 1}")
            except ExosystemError:
                continue
            break
        amp = rng.uniform(0.5, 1.5, size=k)
        phase = rng.uniform(-math.pi, math.pi, size=k)
        w0 = np.ravel(np.column_stack((amp * np.cos(phase), amp * np.sin(phase))))
        heading = float(headings[i])
        # the front point starts near its place in the formation
        xa = r_star[i] + offsets[i] - d_ac * np.array([math.cos(heading), math.sin(heading)])
        robots.append(
            {
                "name": f"robot_{i + 1}",
                "mass": mass,
                "inertia": inertia,
                "d_ac": d_ac,
                "delta": delta,
                "inertia_ratio": kappa,
                "initial_pose": [round(float(xa[0]), 3), round(float(xa[1]), 3), round(heading, 4)],
                "initial_velocity": [0.0, 0.0],
                "exosystem": {
                    "frequencies": f.tolist(),
                    "sigma": sigma.tolist(),
                    "Psi": _psi(rng, k).tolist(),
                    "w0": np.round(w0, 4).tolist(),
                },
                "internal_model": {"H": H.tolist(), "N": N.tolist()},
                "gains": {"K_Z_nominal_mass_multiple": round(float(rng.uniform(30.0, 80.0)), 1)},
            }
        )
    return {
        "schema": "formation_control/scenario/v1",
        "name": f"generated_{seed}",
        "description": (
            f"generated by formation_control.core.generator, seed {seed}: {n} robots, "
            f"{kind} graph with {B.shape[1]} edges, k = {k} harmonics, Gamma auto"
        ),
        "graph": {"incidence": B.astype(int).tolist(), "z_star": np.round(z_star, 6).tolist()},
        "controller": {
            "lambda_z": lambda_z,
            "parametrization": "general",
            "rate": 1000.0,
        },
        "robots": robots,
        "schedule": {"mismatch_time": 15.0, "adaptation_time": 22.0, "duration": 40.0},
        "simulation": {"log_rate": 100.0, "rtol": 1.0e-8, "atol": 1.0e-10},
    }


def frozen_loop_growth(doc: dict[str, Any]) -> float:
    """Largest real part (1/s) of the closed loop (2), (23) with ``ξ̂`` held at its
    initial value and the true (mismatched) masses and inertias, linearized at the
    formation at rest (``w = 0``, ``ν = 0``, ``η = ζ = 0``, headings of the initial poses).
    The frequencies enter the loop only through the exosystem, i.e. as forcing, which
    leaves the stability of this linear time-invariant loop alone.

    The Jacobian is taken by central differences of the same functions the
    simulation integrates (``Controller.output``, ``.derivative``,
    ``model.plant_derivative``); the modes of heading and common translation are
    zero, so a stable loop returns about 0 (round-off), an unstable one its growth rate.
    """
    from . import model
    from .group import RobotGroup
    from .scenario import parse_scenario

    sc = parse_scenario(doc, str(doc.get("name", "generated")))
    g = RobotGroup(sc, list(range(sc.n_robots)))
    n, m = g.n, g.m
    laplacian = sc.graph.laplacian_op()
    offset = sc.graph.incidence_sum(sc.graph.z_star)
    r_star = np.linalg.lstsq(sc.graph.incidence.T, sc.graph.z_star, rcond=None)[0]
    q_init, _ = g.initial_plant()
    phi = q_init[:, 2]
    heading = np.column_stack((np.cos(phi), np.sin(phi)))
    q0 = np.column_stack((r_star - g.d_ac[:, None] * heading, phi))
    x0 = np.concatenate([q0.ravel(), np.zeros(2 * n + 2 * n * m)])
    st0 = g.initial_controller()

    def rhs(x):
        q = x[: 3 * n].reshape(n, 3)
        nu = x[3 * n : 5 * n].reshape(n, 2)
        st = dataclasses.replace(
            st0,
            eta=x[5 * n : 5 * n + n * m].reshape(n, m),
            zeta=x[5 * n + n * m :].reshape(n, m),
        )
        r = model.front_point(q, g.d_ac)
        rd = model.front_velocity(q, nu, g.d_ac)
        out = g.controller.output(st, nu, q[:, 2], laplacian @ r - offset, laplacian @ rd)
        qd, nud = model.plant_derivative(q, nu, out.u, g.mass[True])
        der = g.controller.derivative(st, out, False)
        return np.concatenate([qd.ravel(), nud.ravel(), der.eta.ravel(), der.zeta.ravel()])

    h = 1e-7
    J = np.empty((x0.size, x0.size))
    for col in range(x0.size):
        dx = np.zeros_like(x0)
        dx[col] = h
        J[:, col] = (rhs(x0 + dx) - rhs(x0 - dx)) / (2.0 * h)
    return float(np.linalg.eigvals(J).real.max())


def scenario_yaml(doc: dict[str, Any]) -> str:
    """The YAML text of a scenario document (lists of numbers on one line)."""

    class _Dumper(yaml.SafeDumper):
        pass

    def _list(dumper, data):
        flow = all(not isinstance(x, (dict, list)) for x in data) or all(
            isinstance(x, list) and all(not isinstance(y, (dict, list)) for y in x) for x in data
        )
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    _Dumper.add_representer(list, _list)
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, width=100)
