"""Core math of formation_control against the paper (Halivor 2023) and shared/paper/NOTES.md.

Expensive simulations run once per module (fixtures ``paper_cont``, ``paper_cont_noadapt``,
``paper_sampled``, ``six_cont``); everything else is cheap linear algebra.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from formation_control.core import model
from formation_control.core.controller import ControllerState
from formation_control.core.exosystem import (
    ExosystemError,
    J,
    check_assumptions,
    phi_matrix,
    sylvester_T,
)
from formation_control.core.graph import Graph, GraphError
from formation_control.core.parametrization import (
    GeneralParametrization,
    PaperParametrization,
    R_of,
)
from formation_control.core.scenario import load_scenario, parse_scenario
from formation_control.core.simulation import RobotGroup, fleet_norms, simulate

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_scenario.yaml"
SIX = REPO / "config" / "six_robots_two_harmonics.yaml"

# Section 5 of the paper
H_P = np.array([[-80.0, 10.0], [20.0, -100.0]])
N_P = np.array([[20.0, 8.0], [10.0, 15.0]])
PSI_P = np.array([[2.0, 1.0], [0.0, 1.0]])
F0 = 6.0
B_P = np.array(
    [
        [-1, 0, 0, 1, 0, 1],
        [1, -1, 0, 0, 1, 0],
        [0, 1, -1, 0, 0, -1],
        [0, 0, 1, -1, -1, 0],
    ],
    dtype=float,
)
ZSTAR_P = np.array([[8, 0], [-4, 8], [0, -4], [-4, -4], [4, -4], [-4, -8]], dtype=float)


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def paper():
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def paper_doc():
    return yaml.safe_load(PAPER.read_text())


@pytest.fixture(scope="module")
def paper_general(paper_doc):
    doc = copy.deepcopy(paper_doc)
    doc["controller"]["parametrization"] = "general"
    doc["robot_defaults"]["gains"]["Gamma"] = [1.0] * 9
    doc["robot_defaults"]["initial_state"]["xi_hat"] = [0.0] * 9
    return parse_scenario(doc, "paper_general")


def _norms(scenario, res):
    n = fleet_norms(scenario, res.q, res.nu, res.u, res.d)
    return res.t, n["formation_error"]


def _at(t, y, when):
    return float(y[np.argmin(np.abs(t - when))])


@pytest.fixture(scope="module")
def paper_cont(paper):
    return _norms(paper, simulate(paper, "continuous"))


@pytest.fixture(scope="module")
def paper_cont_noadapt(paper):
    return _norms(paper, simulate(paper, "continuous", adaptation=False))


@pytest.fixture(scope="module")
def paper_sampled(paper):
    return _norms(paper, simulate(paper, "sampled", rate=1000.0))


@pytest.fixture(scope="module")
def six():
    return load_scenario(SIX)


@pytest.fixture(scope="module")
def six_cont(six):
    return _norms(six, simulate(six, "continuous"))


# -------------------------------------------------------------------- model
def test_front_point_eq4():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(7, 3)) * [3, 3, 2]
    d = rng.uniform(0.1, 0.5, 7)
    r = model.front_point(q, d)
    want = np.column_stack((q[:, 0] + d * np.cos(q[:, 2]), q[:, 1] + d * np.sin(q[:, 2])))
    np.testing.assert_allclose(r, want, rtol=0, atol=1e-15)


def test_front_velocity_eq7_matches_finite_difference():
    """ṙ = G(φ)ᵀ ν (7) along a nonholonomic trajectory vs a central difference of r(t)."""
    d_ac = np.array([0.2])

    def nu_of(t):
        return np.array([1.0 + 0.5 * np.cos(t), 0.7 + 0.4 * np.sin(2 * t)])

    def rhs(t, y):
        v, w = nu_of(t)
        return [v * np.cos(y[2]), v * np.sin(y[2]), w]

    sol = solve_ivp(
        rhs, (0, 3), [0.5, -1.0, 0.3], method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True
    )
    h = 1e-4
    for t in (0.5, 1.3, 2.2):
        r_p = model.front_point(sol.sol(t + h)[None, :], d_ac)
        r_m = model.front_point(sol.sol(t - h)[None, :], d_ac)
        fd = (r_p - r_m) / (2 * h)
        q = sol.sol(t)[None, :]
        nu = nu_of(t)[None, :]
        rd = model.front_velocity(q, nu, d_ac)
        np.testing.assert_allclose(rd, fd, atol=1e-7)
        G = model.G_matrix(q[:, 2], d_ac)
        np.testing.assert_allclose(rd[0], G[0].T @ nu[0], atol=1e-14)


def test_M1_eq11():
    rng = np.random.default_rng(2)
    s = rng.normal(size=(5, 2))
    m0, i0 = rng.uniform(0.5, 2, 5), rng.uniform(0.05, 0.3, 5)
    delta, kappa = rng.uniform(-0.2, 0.3, 5), rng.uniform(0.2, 1.0, 5)
    Ms = s * np.column_stack((m0 + delta, i0 + kappa * delta))
    M0s = s * np.column_stack((m0, i0))
    np.testing.assert_allclose(Ms, M0s + model.M1(s, kappa) * delta[:, None], atol=1e-14)


# -------------------------------------------------------------------- graph
def test_relative_is_kron_incidence():
    g = Graph(B_P, ZSTAR_P)
    r = np.random.default_rng(3).normal(size=(4, 2))
    z = np.kron(B_P.T, np.eye(2)) @ r.ravel()
    np.testing.assert_allclose(g.relative(r).ravel(), z, atol=1e-14)
    # incidence_sum is (B ⊗ I2) x
    x = np.random.default_rng(4).normal(size=(6, 2))
    np.testing.assert_allclose(
        g.incidence_sum(x).ravel(), np.kron(B_P, np.eye(2)) @ x.ravel(), atol=1e-14
    )


def test_paper_zstar_with_erratum_is_consistent():
    g = Graph(B_P, ZSTAR_P)
    assert g.formation_residual() < 1e-12
    np.testing.assert_allclose(g.relative(g.desired_positions()), ZSTAR_P, atol=1e-12)
    # NOTES.md pin 1: desired shape (0,0), (8,0), (4,8), (4,4) up to translation
    shape = np.array([[0, 0], [8, 0], [4, 8], [4, 4]], float)
    np.testing.assert_allclose(g.desired_positions(), shape - shape.mean(0), atol=1e-12)


def test_paper_printed_zstar_rejected():
    printed = ZSTAR_P.copy()
    printed[5] = [4, -4]  # z6* printed equal to z5*
    with pytest.raises(GraphError, match="not consistent"):
        Graph(B_P, printed)


def test_disconnected_graph_rejected():
    B = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float)
    with pytest.raises(GraphError, match="not connected"):
        Graph(B, np.zeros((2, 2)))


def test_column_with_two_plus_ones_rejected():
    B = B_P.copy()
    B[:, 0] = [1, 1, 0, 0]
    with pytest.raises(GraphError, match="column 1"):
        Graph(B, ZSTAR_P)


# ---------------------------------------------------------------- exosystem
@pytest.mark.parametrize("freqs", [[6.0], [12.0], [3.0, 7.0]])
def test_sylvester_eq21(freqs):
    if len(freqs) == 1:
        H, N, Psi = H_P, N_P, PSI_P
    else:
        H = np.array([[-60, 10, 0, 0], [5, -70, 10, 0], [0, 5, -80, 10], [0, 0, 5, -90]], float)
        N = np.array([[20, 8], [10, 15], [12, 6], [5, 14]], float)
        Psi = np.array([[2, 1, 0.5, 0.3], [0, 1, 0.4, 0.8]])
    Phi = phi_matrix(freqs)
    T = sylvester_T(H, N, Psi, Phi)
    res = T @ Phi - H @ T - N @ Psi
    assert np.abs(res).max() <= 1e-12 * max(1.0, np.abs(N @ Psi).max())


def test_linalg_agrees_with_scipy():
    """core.linalg's expm, Sylvester solve and block diagonal against scipy.linalg's."""
    import scipy.linalg

    from formation_control.core import linalg

    rng = np.random.default_rng(14)
    for n in (1, 2, 4, 7, 12):
        for scale in (1e-4, 1e-2, 0.2, 1.0, 3.0, 20.0):  # every Padé degree, and squaring
            A = scale * rng.standard_normal((n, n))
            ref = scipy.linalg.expm(A)
            assert np.abs(linalg.expm(A) - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
    # the matrices the model exponentiates: Φh (3), a rotation per harmonic, exactly known
    Phi = phi_matrix([3.0, 7.0], bias=True)
    for h in (1e-3, 0.1, 2.0):
        exact = np.eye(5)
        for b, w in ((1, 3.0), (3, 7.0)):
            c, s = np.cos(w * h), np.sin(w * h)
            exact[b : b + 2, b : b + 2] = [[c, -s], [s, c]]
        assert np.abs(linalg.expm(Phi * h) - exact).max() <= 1e-14
        # and the controller's ZOH block
        blk = np.block([[H_P * h, np.eye(2) * h], [np.zeros((2, 4))]])
        ref = scipy.linalg.expm(blk)
        assert np.abs(linalg.expm(blk) - ref).max() <= 1e-14 * max(1.0, np.abs(ref).max())
    for m in (2, 3, 5, 9):
        A = rng.standard_normal((m, m)) - 4 * np.eye(m)
        B = rng.standard_normal((m, m)) - 4 * np.eye(m)
        Q = rng.standard_normal((m, m))
        ref = scipy.linalg.solve_sylvester(A, B, Q)
        assert np.abs(linalg.solve_sylvester(A, B, Q) - ref).max() <= 1e-12 * np.abs(ref).max()
    blocks = [np.array([[2.0]]), np.arange(6.0).reshape(2, 3), np.zeros((1, 1))]
    assert np.array_equal(linalg.block_diag(*blocks), scipy.linalg.block_diag(*blocks))
    with pytest.raises(ValueError, match="square"):
        linalg.expm(np.ones((2, 3)))


def test_node_processes_do_not_import_scipy():
    """A node process's imports (its start-up) stay off scipy: core.linalg covers the model."""
    code = (
        "import sys\n"
        "import formation_control.nodes.robot, formation_control.nodes.supervisor\n"
        "import formation_control.nodes.exosystem, formation_control.tools.demo\n"
        "from formation_control.core.group import RobotGroup\n"
        "from formation_control.core.scenario import load_scenario\n"
        f"sc = load_scenario({str(PAPER)!r})\n"
        "RobotGroup(sc, [0]).prepare(1e-3)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_check_assumptions_names_A0_A1_A2():
    Phi = phi_matrix([F0])
    check_assumptions(H_P, N_P, Phi)  # the paper's values pass
    with pytest.raises(ExosystemError, match="A0"):
        check_assumptions(np.array([[1.0, 0], [0, -1]]), N_P, Phi)
    with pytest.raises(ExosystemError, match="A1"):
        check_assumptions(-np.eye(2), np.ones((2, 2)), Phi)
    # H with eigenvalues ±i f: spec(H) = spec(Φ).  Such an H is never Hurwitz, so the
    # A0 check (which runs first) is the one that fires.
    with pytest.raises(ExosystemError, match="A0"):
        check_assumptions(F0 * J, N_P, Phi)
    # A2 proper: a Hurwitz H sharing an eigenvalue with a (non-harmonic) Φ.
    with pytest.raises(ExosystemError, match="A2"):
        check_assumptions(np.diag([-1.0, -2.0]), N_P, np.diag([-2.0, 0.0]))


# ---------------------------------------------------------- parametrization
def test_paper_denominator_l_sigma():
    p = PaperParametrization(H_P, N_P, PSI_P, F0)
    q = np.asarray(p.denominator)
    assert q[0] == pytest.approx(1.0, rel=1e-12)
    want = np.array([203283290940.0, 739810970.0, 25611080.0])
    np.testing.assert_allclose(q * 203283290940.0, want, rtol=1e-9)


def _cubic_residual(Rs, sig, q):
    """Relative residual of fitting R(σ)·q(σ) by a cubic matrix polynomial in σ."""
    qs = q[0] + q[1] * sig + q[2] * sig**2
    Y = (Rs * qs[:, None, None]).reshape(len(sig), -1)
    V = (sig / F0)[:, None] ** np.arange(4)
    coef, *_ = np.linalg.lstsq(V, Y, rcond=None)
    return np.linalg.norm(V @ coef - Y) / np.linalg.norm(Y)


def test_paper_denominator_requires_sign_convention():
    q = np.asarray(PaperParametrization(H_P, N_P, PSI_P, F0).denominator)
    sig = np.linspace(-4.0, 9.0, 25)
    Rs = np.array([R_of(H_P, N_P, PSI_P, [F0 + s], False) for s in sig])
    # by hand: the opposite convention Φ = (f0 + σ) Jᵀ
    Rt = np.array(
        [PSI_P @ np.linalg.inv(sylvester_T(H_P, N_P, PSI_P, phi_matrix([F0 + s]).T)) for s in sig]
    )
    assert _cubic_residual(Rs, sig, q) < 1e-10
    assert _cubic_residual(Rt, sig, q) > 1e-8  # measured ~1e-6 (correct: ~1e-13)
    # the flipped convention's own quadratic denominator differs from l(σ)⁻¹
    n_e = Rt.shape[1] * Rt.shape[2]
    rows, rhs = [], []
    for j, s in enumerate(sig):
        for e in range(n_e):
            row = np.zeros(2 + 4 * n_e)
            row[0], row[1] = Rt[j].ravel()[e] * s, Rt[j].ravel()[e] * s**2
            row[2 + 4 * e : 6 + 4 * e] = -((s / F0) ** np.arange(4))
            rows.append(row)
            rhs.append(-Rt[j].ravel()[e])
    x, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    q_flip = np.array([1.0, x[0], x[1]])
    assert np.abs(q_flip - q).max() / np.abs(q).max() > 1e-3


@pytest.mark.parametrize("kind", ["paper", "general", "general_k2"])
def test_regressor_reproduces_unknown_term(kind):
    rng = np.random.default_rng(5)
    if kind == "general_k2":
        H = np.array([[-60, 10, 0, 0], [5, -70, 10, 0], [0, 5, -80, 10], [0, 0, 5, -90]], float)
        N = np.array([[20, 8], [10, 15], [12, 6], [5, 14]], float)
        Psi = np.array([[2, 1, 0.5, 0.3], [0, 1, 0.4, 0.8]])
        f, sigma = np.array([3.0, 7.0]), np.array([1.0, 2.0])
        par = GeneralParametrization(H, N, Psi, f)
    else:
        H, N, Psi, f, sigma = H_P, N_P, PSI_P, np.array([F0]), np.array([6.0])
        par = (
            PaperParametrization(H, N, Psi, F0)
            if kind == "paper"
            else GeneralParametrization(H, N, Psi, f)
        )
    m = H.shape[0]
    delta = 0.2
    R = R_of(H, N, Psi, f + sigma, False)
    R0 = R_of(H, N, Psi, f, False)
    np.testing.assert_allclose(par.R0, R0, rtol=1e-12, atol=1e-15)
    xi = par.true_parameters(delta, sigma)
    a, b, F1 = rng.normal(size=(6, m)), rng.normal(size=(6, m)), rng.normal(size=(6, 2))
    lhs = np.einsum("npj,j->np", par.regressor(a, b, F1), xi)
    rhs = F1 * delta + (b @ R.T) * delta + a @ (R - R0).T
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-10 * np.abs(rhs).max())


# -------------------------------------------------------- closed loop (28)
@pytest.mark.parametrize("which", ["paper", "general"])
def test_closed_loop_with_true_parameters_is_eq28(which, paper, paper_general):
    sc = paper if which == "paper" else paper_general
    g = RobotGroup(sc, [0, 1, 2, 3])
    ctrl = g.controller
    rng = np.random.default_rng(6)
    n, m = g.n, g.m
    q = rng.normal(size=(n, 3))
    nu = rng.normal(size=(n, 2))
    s, sdot = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    eta, zeta, w = rng.normal(size=(n, m)), rng.normal(size=(n, m)), rng.normal(size=(n, m))
    xi = g.true_parameters(True)
    assert np.abs(xi).max() > 0
    state = ControllerState(eta, zeta, xi)
    out = ctrl.output(state, nu, q[:, 2], s, sdot)
    Z, Vdot = ctrl.error_variables(nu, q[:, 2], s, sdot)
    M = g.mass[True]
    d = g.disturbance(w)
    nudot = (out.u + d) / M
    lhs = M * (nudot - Vdot)  # M Ż
    rhs = np.empty_like(lhs)
    for i, spec in enumerate(g.specs):
        f_true = spec.true_frequencies(True)
        T = sylvester_T(spec.H, spec.N, spec.Psi, phi_matrix(f_true))
        R = spec.Psi @ np.linalg.inv(T)
        theta = T @ w[i]
        eta_hat = eta[i] - theta - spec.N @ (M[i] * Z[i]) - zeta[i] * spec.delta
        rhs[i] = R @ eta_hat - spec.K_Z @ Z[i]
    np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9 * np.abs(lhs).max())


# ------------------------------------------------------- Figure 2, continuous
def test_fig2_continuous_nominal_and_mismatch(paper_cont):
    t, e = paper_cont
    e149 = _at(t, e, 14.9)
    assert e149 < 1e-6, e149
    mis = e[(t >= 15.5) & (t < 22.0)]
    assert mis.min() > 100 * e149, (mis.min(), e149)


def test_fig2_continuous_without_adaptation_stays_high(paper_cont_noadapt):
    t, e = paper_cont_noadapt
    e149 = _at(t, e, 14.9)
    tail = e[(t >= 22.0) & (t <= 40.0)]
    assert tail.min() > 100 * e149, (tail.min(), e149)


def test_fig2_continuous_adaptation_restores(paper_cont):
    t, e = paper_cont
    e219 = _at(t, e, 21.9)
    after = e[t >= 32.0]
    assert after.max() < 0.01 * e219, (after.max(), e219)
    assert _at(t, e, 40.0) < 1e-6


# ---------------------------------------------------------- Figure 2, sampled
def test_fig2_sampled_1khz(paper_sampled):
    t, e = paper_sampled
    e149, e219 = _at(t, e, 14.9), _at(t, e, 21.9)
    assert e149 <= 1e-4, e149
    assert e[(t >= 15.0) & (t < 22.0)].max() > 10 * e149
    assert e219 > 5e-4, e219
    assert _at(t, e, 40.0) <= 1e-5
    assert e[t >= 32.0].max() < 0.01 * e219, (e[t >= 32.0].max(), e219)


# ------------------------------------------------------- six robots, k = 2
def test_six_robot_scenario_shape(six):
    assert six.n_robots == 6 and six.graph.n_edges == 8
    assert six.graph.n_edges < 6 * 5 // 2  # not complete
    assert six.parametrization == "general"
    assert all(r.frequencies.size == 2 and r.parametrization.size == 17 for r in six.robots)
    assert len({r.mass for r in six.robots}) == 6
    np.testing.assert_allclose(
        np.linalg.norm(six.graph.desired_positions(), axis=1), 4.0, atol=1e-9
    )


def test_six_robot_general_parametrization_restores_formation(six_cont):
    t, e = six_cont
    e149, e219 = _at(t, e, 14.9), _at(t, e, 21.9)
    assert e[(t >= 15.5) & (t < 22.0)].min() > 100 * e149
    assert _at(t, e, 40.0) < 0.01 * e219, (_at(t, e, 40.0), e219)


# ---------------------------------------------------------------------- CLI
def _cli(*args):
    env = dict(os.environ)
    env["PYTHONPATH"] = (
        str(REPO / "src" / "formation_control") + os.pathsep + env.get("PYTHONPATH", "")
    )
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(
        [sys.executable, "-m", "formation_control.tools.sim", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def test_cli_writes_outputs(tmp_path):
    out = tmp_path / "out"
    p = _cli(
        "--scenario",
        str(PAPER),
        "--out",
        str(out),
        "--time",
        "sampled",
        "--duration",
        "2",
        "--quiet",
    )
    assert p.returncode == 0, p.stderr
    header = (out / "timeseries.csv").read_text().splitlines()[0]
    assert header.startswith("t,formation_error,Z_norm,net_input_norm")
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    assert "phases" in metrics
    assert (out / "figure2.png").stat().st_size > 1000


def _set(doc, path, value):
    cur = doc
    for k in path[:-1]:
        cur = cur[k]
    if value is _DELETE:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value


_DELETE = object()

BAD = {
    "missing_file": (None, "nonexistent"),
    "broken_yaml": ("graph: [unclosed\n  : :\n", "YAML"),
    "unknown_top_key": ([(("bogus_top",), 1)], "bogus_top"),
    "unknown_nested_key": ([(("robot_defaults", "exosystem", "bogus_nested"), 1)], "bogus_nested"),
    "Psi_3x2": ([(("robot_defaults", "exosystem", "Psi"), [[1, 0], [0, 1], [1, 1]])], "Psi"),
    "mass_nan": ([(("robot_defaults", "mass"), float("nan"))], "mass"),
    "d_ac_inf": ([(("robot_defaults", "d_ac"), float("inf"))], "d_ac"),
    "mass_zero": ([(("robot_defaults", "mass"), 0.0)], "mass"),
    "mass_negative": ([(("robot_defaults", "mass"), -1.0)], "mass"),
    "inertia_zero": ([(("robot_defaults", "inertia"), 0.0)], "inertia"),
    "d_ac_negative": ([(("robot_defaults", "d_ac"), -0.2)], "d_ac"),
    "K_Z_not_pd": (
        [
            (("robot_defaults", "gains", "K_Z_nominal_mass_multiple"), _DELETE),
            (("robot_defaults", "gains", "K_Z"), [[1.0, 0.0], [0.0, -1.0]]),
        ],
        "K_Z",
    ),
    "Gamma_not_pd": ([(("robot_defaults", "gains", "Gamma"), [1, 1, 1, -1, 1, 1, 1])], "Gamma"),
    "z_star_inconsistent": (
        [(("graph", "z_star"), [[8, 0], [-4, 8], [0, -4], [-4, -4], [4, -4], [4, -4]])],
        "z_star",
    ),
    "H_not_hurwitz": ([(("robot_defaults", "internal_model", "H"), [[1, 0], [0, -1]])], "H"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_cli_rejects_bad_scenario(case, tmp_path, paper_doc):
    edits, needle = BAD[case]
    path = tmp_path / f"{case}.yaml"
    if edits is None:
        pass  # the file is never written
    elif isinstance(edits, str):
        path.write_text(edits)
    else:
        doc = copy.deepcopy(paper_doc)
        for keys, value in edits:
            _set(doc, keys, value)
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
    if case == "missing_file":
        path = tmp_path / "nonexistent.yaml"
    p = _cli("--scenario", str(path), "--out", str(tmp_path / "out"), "--quiet")
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip("\n").splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert needle in lines[0], lines[0]
    if case == "H_not_hurwitz":
        assert "internal_model" in lines[0] and "Hurwitz" in lines[0]
    assert not (tmp_path / "out").exists()
