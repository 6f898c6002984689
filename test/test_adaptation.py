"""Issue #12: generated scenarios (core/generator.py) and ``Gamma: auto`` (docs/derivation.md).

The generator's output is valid in the scenario schema for every seed tried, the
same seed gives the same document, and the YAML it writes loads back to it; a
draw whose loop without adaptation is unstable (it diverges in the mismatch
phase, before the switch) is rejected.
``Gamma`` absent means ``auto``; the frozen gain is symmetric positive definite.
The composite law's prediction error is the regression error of (28): with the
true parameters it is ``W ξ̃`` up to terms that decay.  On the regression seeds
(one to three harmonics, including the k = 3 fleet of seed 14, which the gradient
alone took 17.7 s on, and seeds 18 and 26, which the law with κ = 100 did not bring
10³ below their 21.9 s error by 40 s) the continuous closed loop recovers as the issue asks (below
1 % of the 21.9 s error within 10 s of the switch, 10³ below it at 40 s, no
growth after 30 s) and the 1 kHz sampled loop returns to within twice its
pre-mismatch floor (seed 0 too, which the gradient alone left at a tenth of its
21.9 s error), with its information never below the frozen one.  The continuous run's
whitened coordinates are the same law, and they keep the solver's steps from being
cut to the information's conditioning.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import yaml

from formation_control.core import composite
from formation_control.core.controller import Controller
from formation_control.core.generator import (
    GRAPH_KINDS,
    GROWTH_LIMIT,
    frozen_loop_growth,
    generate_scenario,
    scenario_yaml,
)
from formation_control.core.group import RobotGroup, group_robots
from formation_control.core.scenario import ScenarioError, parse_scenario
from formation_control.core.simulation import fleet_norms, simulate

SEEDS = range(30)


def test_generated_scenarios_are_valid_deterministic_and_round_trip():
    kinds = set()
    ks = set()
    for seed in SEEDS:
        doc = generate_scenario(seed)
        assert doc == generate_scenario(seed)
        assert yaml.safe_load(scenario_yaml(doc)) == doc
        sc = parse_scenario(doc, f"generated_{seed}")  # A0-A2, reachable z*, ... checked
        assert 3 <= sc.n_robots <= 10
        assert all(r.Gamma is None for r in sc.robots)  # Gamma auto
        masses = {r.mass for r in sc.robots}
        assert len(masses) > sc.n_robots // 2  # heterogeneous
        kinds.add(doc["description"].split(" graph")[0].split()[-1])
        ks.add(len(sc.robots[0].frequencies))
    assert kinds == set(GRAPH_KINDS)
    assert ks == {1, 2, 3}


@pytest.mark.parametrize("n", [4, 16, 32])
def test_generated_fleet_of_a_given_size(n):
    """``n_robots``/``graph``/``harmonics`` (bench/bench_scaling.py): a valid ring with
    chords of that size, its loop without adaptation stable, the modes of (19) within the
    generator's bounds; and the other seeds' draws are not disturbed (the default path)."""
    from formation_control.core.generator import FASTEST_MODE, SLOWEST_MODE_LARGE

    doc = generate_scenario(14, n, "chords", 1)
    assert doc == generate_scenario(14, n, "chords", 1)
    sc = parse_scenario(doc)
    assert sc.n_robots == n and sc.graph.n_edges > n  # the ring and at least one chord
    assert all(len(r.frequencies) == 1 for r in sc.robots)
    assert frozen_loop_growth(doc) <= GROWTH_LIMIT
    B = sc.graph.incidence
    lam = np.linalg.eigvalsh(B @ B.T)
    factors = [x for r in sc.robots for x in (1.0 / r.mass, r.d_ac**2 / r.inertia)]
    assert sc.lambda_z * lam[-1] * max(factors) <= FASTEST_MODE + 1e-9
    assert sc.lambda_z * lam[1] * min(factors) >= SLOWEST_MODE_LARGE - 1e-9
    with pytest.raises(ValueError, match="at least 3"):
        generate_scenario(14, 2)
    with pytest.raises(ValueError, match="graph must be one of"):
        generate_scenario(14, 5, "star")


# robot 2 of the fleet seed 27 drew before the check: its true inertia is 24 % below nominal
_UNSTABLE_ROBOT_2 = {
    "delta": -0.198,
    "inertia_ratio": 0.0616,
    "internal_model": {
        "H": [[-56.286, 13.817], [-7.514, -133.082]],
        "N": [[-1.306, 2.227], [-2.52, -0.546]],
    },
    "exosystem": {
        "frequencies": [13.0],
        "sigma": [-4.83],
        "Psi": [[-0.349, -1.46], [0.49, 1.042]],
        "w0": [0.0868, 1.1077],
    },
}


def test_generator_rejects_a_fleet_whose_loop_without_adaptation_diverges():
    """The check predicts what the simulation does: the rejected draw grows at ~10² s⁻¹
    and the sampled loop with ξ̂ held blows up within 1 s of the mismatch; the fleet
    seed 27 gives now is stable there (and recovers: test_auto_recovers_continuous)."""
    doc = generate_scenario(27)
    assert frozen_loop_growth(doc) <= GROWTH_LIMIT
    bad = copy.deepcopy(doc)
    bad["robots"][1].update(copy.deepcopy(_UNSTABLE_ROBOT_2))
    assert frozen_loop_growth(bad) > 100.0
    for d in (doc, bad):
        d["schedule"] = {"mismatch_time": 0.5, "adaptation_time": 5.0, "duration": 1.5}
    _, e_good, _, _ = _figures(parse_scenario(doc), "sampled")
    assert np.all(np.isfinite(e_good)) and e_good.max() < 10.0
    with np.errstate(all="ignore"):
        _, e_bad, _, _ = _figures(parse_scenario(bad), "sampled")
    assert not (np.all(np.isfinite(e_bad)) and e_bad.max() < 10.0)


def test_gamma_absent_or_auto_and_bad_value():
    doc = generate_scenario(11)
    explicit = copy.deepcopy(doc)
    explicit["robots"][0]["gains"]["Gamma"] = [1.0] * 9
    sc = parse_scenario(explicit)
    assert sc.robots[0].Gamma is not None and sc.robots[1].Gamma is None
    auto = copy.deepcopy(doc)
    auto["robots"][0]["gains"]["Gamma"] = "auto"
    assert parse_scenario(auto).robots[0].Gamma is None
    bad = copy.deepcopy(doc)
    bad["robots"][0]["gains"]["Gamma"] = "automatic"
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.gains\.Gamma") as err:
        parse_scenario(bad)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("seed", [14, 23])
def test_frozen_gain_is_symmetric_positive_definite(seed):
    sc = parse_scenario(generate_scenario(seed))
    group = RobotGroup(sc, list(range(sc.n_robots)))
    c = group.controller
    state = c.initial_state()
    rng = np.random.default_rng(seed)
    state.g = 10.0 ** rng.uniform(-9, 0, size=state.g.shape)
    gain = c.frozen(state).gain
    assert np.array_equal(gain, np.swapaxes(gain, 1, 2))
    assert np.linalg.eigvalsh(gain).min() > 0
    # never excited (g = 0, as at t = 0): still positive definite
    assert np.linalg.eigvalsh(c.frozen(c.initial_state()).gain).min() > 0


def _figures(sc, mode):
    res = simulate(sc, time=mode)
    e = fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]
    t = res.t

    def at(x):
        return e[int(np.argmin(np.abs(t - x)))]

    def peak(a, b):
        return e[(t >= a - 1e-9) & (t <= b + 1e-9)].max()

    return t, e, at, peak


def test_rate_is_capped_by_the_lowest_nominal_frequency():
    """r = min(c/√p_a, κ_ω ω_min) (derivation.md "Γ auto"): seed 24's last robot has
    f = 1.69 rad/s, so its a-block rate is 0.845 s⁻¹; seed 1's first (11.56 rad/s)
    keeps c/√p_a."""
    sc = parse_scenario(generate_scenario(24))
    group = RobotGroup(sc, list(range(sc.n_robots)))
    ags = group.controller.auto
    slow = ags[-1]
    assert slow.omega_min == pytest.approx(sc.robots[-1].frequencies.min())
    assert slow.rate == pytest.approx(0.5 * 1.69)
    assert slow.rate < slow.c / np.sqrt(len(slow.a_cols))
    fast = RobotGroup(parse_scenario(generate_scenario(1)), [0]).controller.auto[0]
    assert fast.rate == fast.c / np.sqrt(len(fast.a_cols))
    # the frozen a-block is r (G + reg)⁻¹: twice the rate, twice the gain, to the rounding
    state = group.controller.initial_state()
    double = dataclasses.replace(slow, c=2.0 * slow.c, kappa_omega=2.0 * slow.kappa_omega)
    g1 = np.array(slow.gain(state.S[-1].tolist(), state.g[-1].tolist()))
    g2 = np.array(double.gain(state.S[-1].tolist(), state.g[-1].tolist()))
    a = list(slow.a_cols)
    np.testing.assert_allclose(g2[np.ix_(a, a)], 2.0 * g1[np.ix_(a, a)], rtol=1e-12)


def test_prediction_error_is_the_regression_error_of_the_closed_loop(monkeypatch):
    """``e = W ξ̂ - y`` equals ``W (ξ̂ - ξ)`` for the true (mismatched) ξ once the
    filters and ``η̂`` have settled: between the mismatch (15 s) and the switch (22 s),
    where ``ξ̂ = 0``, in continuous time.  A wrong sign or term in ``W`` or ``y``
    (core/composite.py) leaves a residual of the size of ``W ξ̃`` itself."""
    sc = parse_scenario(generate_scenario(11))
    (g,) = group_robots(sc)
    xi_true = g.true_parameters(True)
    seen = []
    derivative = Controller.derivative

    def spy(self, state, out, adaptation, **kw):
        W, e = self._prediction(state, out)
        xt = state.xi_hat - xi_true
        seen.append((np.abs(e - np.add.reduce(W * xt[:, :, None], axis=1)), np.abs(e)))
        return derivative(self, state, out, adaptation, **kw)

    monkeypatch.setattr(Controller, "derivative", spy)
    simulate(sc, time="continuous", duration=21.0)
    n = len(seen)
    resid = np.array([r for r, _ in seen[-n // 8 :]])  # the last ~1/8 of the calls (≈ 18.4-21 s)
    size = np.array([a for _, a in seen[-n // 8 :]])
    assert size.max() > 1e-3  # there is something to predict
    assert resid.max() < 1e-3 * size.max()


def test_sampled_information_stays_above_the_frozen_one(monkeypatch):
    """``Λ ⪰ Λ₀`` (docs/derivation.md, "Composite adaptation"): the gain never exceeds
    the frozen one, along the 1 kHz steps of a k = 3 fleet after the switch (a
    shortened schedule)."""
    doc = generate_scenario(23)
    doc["schedule"].update(mismatch_time=1.0, adaptation_time=2.0, duration=4.0)
    sc = parse_scenario(doc)
    margins, growth = [], []
    update = Controller.update

    def spy(self, state, out, h, adaptation):
        new = update(self, state, out, h, adaptation)
        if new.info is not None:
            d = np.linalg.eigvalsh(new.info - new.info0)  # (n, p), ascending
            size = np.abs(new.info0).max(axis=(1, 2))
            margins.append((d[:, 0] / size).min())
            growth.append((d[:, -1] / size).min())
        return new

    monkeypatch.setattr(Controller, "update", spy)
    res = simulate(sc, time="sampled", rate=1000.0)
    assert len(margins) == 2000
    assert min(margins) > -1e-12  # round-off of Λ₀'s own size
    assert growth[-1] > 1e-6  # and every robot's information did grow
    assert np.all(np.isfinite(res.q))


# k = 1, 1, 1, 2, 3, 3; 18 and 26 (k = 3) are fleets the law with κ = 100 left above the
# 40 s figure (26: 17 s to 1 %), 21 (k = 3) one whose continuous run took 215 s then
@pytest.mark.parametrize("seed", [11, 25, 27, 19, 23, 14, 18, 26, 21])
def test_auto_recovers_continuous(seed):
    sc = parse_scenario(generate_scenario(seed))
    t, e, at, peak = _figures(sc, "continuous")
    pre = at(21.9)
    assert np.all(np.isfinite(e))
    late = t >= 32.0 - 1e-9
    assert e[late].max() < 0.01 * pre  # below 1 % within 10 s of the switch, for good
    assert at(40.0) < 1e-3 * pre
    assert peak(35.0, 40.0) <= max(2.0 * peak(30.0, 35.0), 1e-12)


@pytest.mark.parametrize("seed", [11, 0])  # k = 1; k = 3, which the gradient alone left at 0.5x
def test_auto_recovers_sampled_1khz(seed):
    sc = parse_scenario(generate_scenario(seed))
    t, e, at, peak = _figures(sc, "sampled")
    assert np.all(np.isfinite(e))
    assert peak(39.0, 40.0) <= 2.0 * peak(13.9, 14.9)


def test_whitened_law_is_the_same_law():
    """The continuous run's coordinates ``χ = T⁻ᵀ ξ̂``, ``Λ̃ = T Λ Tᵀ`` (composite.whitening)
    give the same ``ξ̂̇ = Tᵀ χ̇`` and ``Λ̇ = T⁻¹ Λ̃̇ T⁻ᵀ`` as the law in ``ξ̂``, ``Λ``
    (well-conditioned random operands, so the comparison is to the rounding)."""
    rng = np.random.default_rng(5)
    n, p = 3, 7
    A = rng.standard_normal((n, p, p))
    L0 = A @ A.swapaxes(1, 2) + p * np.eye(p)
    B = rng.standard_normal((n, p, 2))
    L = L0 + 3.0 * B @ B.swapaxes(1, 2)
    W, grad, e = (
        rng.standard_normal((n, p, 2)),
        rng.standard_normal((n, p)),
        rng.standard_normal((n, 2)),
    )
    K = rng.standard_normal((n, 2, 2))
    Kinv = np.linalg.inv(K @ K.swapaxes(1, 2) + np.eye(2))
    const = (np.full(n, 40.0), np.full(n, 1.0), np.full(n, 50.0))
    xi_dot, L_dot = composite.composite_rate(L, L0, W, e, grad, Kinv, *const)
    T, Lt0 = composite.whitening(L0)
    np.testing.assert_allclose(Lt0, np.broadcast_to(np.eye(p), Lt0.shape), atol=1e-12)
    Lt = T @ L @ T.swapaxes(1, 2)
    Wt, gt = composite.whitened(T, W, grad)
    chi_dot, Lt_dot = composite.composite_rate(Lt, Lt0, Wt, e, gt, Kinv, *const)
    np.testing.assert_allclose((chi_dot[:, None, :] @ T)[:, 0], xi_dot, rtol=1e-10, atol=1e-12)
    Ti = np.linalg.inv(T)
    np.testing.assert_allclose(Ti @ Lt_dot @ Ti.swapaxes(1, 2), L_dot, rtol=1e-10, atol=1e-10)
    # and a wrong transform (T in place of Tᵀ for the gradient) is not
    bad = composite.composite_rate(
        Lt, Lt0, Wt, e, (T.swapaxes(1, 2) @ grad[:, :, None])[:, :, 0], Kinv, *const
    )
    assert not np.allclose((bad[0][:, None, :] @ T)[:, 0], xi_dot, rtol=1e-6)


def test_continuous_solver_steps_are_not_cut_by_the_information(monkeypatch):
    """Seed 26 (nine robots, k = 3): its frozen information has scaled condition numbers
    up to 10¹¹, and in those coordinates ``Λ⁻¹ v`` jumps with ``Λ``'s rounding.  In the
    whitened ones (composite.whitening) the first half second after the switch takes a
    few hundred right-hand sides, where ``Λ``'s own took tens of thousands for the same
    ‖z̃‖, and fewer than twice those of the same fleet with adaptation off: the solver's
    steps there are the loop's, not the law's (the counts: docs/performance.md)."""
    sc = parse_scenario(generate_scenario(26))
    calls = []
    derivative = Controller.derivative

    def spy(self, state, out, adaptation, **kw):
        calls.append(adaptation)
        return derivative(self, state, out, adaptation, **kw)

    monkeypatch.setattr(Controller, "derivative", spy)
    times = {True: [], False: []}  # one progress call per right-hand side, both runs alike
    simulate(sc, time="continuous", duration=22.5, progress=times[True].append)
    assert 0 < sum(calls) < 3000
    simulate(sc, time="continuous", duration=22.5, adaptation=False, progress=times[False].append)
    adaptive, fixed = (sum(1 for t in times[a] if t >= 22.0) for a in (True, False))
    assert adaptive < 2 * fixed
