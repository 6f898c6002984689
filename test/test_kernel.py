"""The per-robot float kernel (core/kernel.py) equals the batched group code *bitwise*.

The ROS robot nodes step with :class:`RobotKernel`; ``simulate_sampled`` with the
batched :class:`RobotGroup` functions.  Lockstep equality (test_ros_lockstep.py)
rests on these being the same floating-point operations; here every step function
is compared with ``np.array_equal`` on random data, for the paper's seven-parameter
form (p = 7) and the general one with two harmonics (p = 17), and along a short
closed-loop run where the states feed back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_control.core import model
from formation_control.core.controller import ControllerState
from formation_control.core.generator import generate_scenario
from formation_control.core.group import RobotGroup, group_robots
from formation_control.core.kernel import KernelState, RobotKernel
from formation_control.core.scenario import load_scenario, parse_scenario
from formation_control.core.simulation import (
    EdgeMeasurements,
    odometry_yaw,
    simulate_sampled,
    step_index,
)

REPO = Path(__file__).resolve().parents[1]
# the two configs (explicit Γ) and a generated fleet with Gamma auto (k = 3, p = 25) on a
# schedule short enough for the closed-loop test to freeze the gain and adapt
SCENARIOS = ["paper_scenario.yaml", "six_robots_two_harmonics.yaml", "generated:14"]


def _scenario(name):
    if name.startswith("generated:"):
        doc = generate_scenario(int(name.split(":")[1]))
        doc["schedule"] = {"mismatch_time": 0.3, "adaptation_time": 0.6, "duration": 1.0}
        return parse_scenario(doc, name)
    return load_scenario(REPO / "config" / name)


H = 1e-3


@pytest.fixture(scope="module", params=SCENARIOS)
def fleet(request):
    sc = _scenario(request.param)
    groups = group_robots(sc)  # the batching simulate_sampled uses
    kernels = {int(i): RobotKernel(RobotGroup(sc, [int(i)])) for g in groups for i in g.indices}
    return sc, groups, kernels


def _random_inputs(rng, n, m, p, auto=False):
    scale = 10.0 ** rng.uniform(-3, 2, size=(n, 1))
    extra = {}
    if auto:
        A = rng.normal(size=(n, m, m)) * scale[:, :, None]
        # half of the draws with the gain already frozen: the composite law's step
        # from a running information Λ ⪰ Λ₀ (core/composite.py), the others freeze it now
        gain = info = info0 = None
        if rng.integers(2):
            B = rng.normal(size=(n, p, p)) * 10.0 ** rng.uniform(-2, 3, size=(n, 1, 1))
            info0 = B @ np.swapaxes(B, 1, 2) + 1e-2 * np.eye(p)
            gain = np.linalg.inv(info0)
            C = rng.normal(size=(n, p, p))
            info = info0 + C @ np.swapaxes(C, 1, 2)
        extra = dict(
            S=A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(m),
            g=10.0 ** rng.uniform(-8, 2, size=(n, p)),
            gain=gain,
            rho_f=rng.normal(size=(n, p, 2)) * scale[:, :, None],
            Z_f=rng.normal(size=(n, 2)) * scale,
            y_f=rng.normal(size=(n, 2)) * scale,
            info=info,
            info0=info0,
        )
    return dict(
        nu=rng.normal(size=(n, 2)) * scale,
        phi=rng.uniform(-20, 20, size=n),
        s=rng.normal(size=(n, 2)) * scale * 10,
        sdot=rng.normal(size=(n, 2)) * scale,
        state=ControllerState(
            eta=rng.normal(size=(n, m)) * scale,
            zeta=rng.normal(size=(n, m)) * scale,
            xi_hat=rng.normal(size=(n, p)) * 10.0 ** rng.uniform(-6, 1, size=(n, p)),
            **extra,
        ),
    )


def _kstate(state, a):
    def row(x):
        return None if x is None else x[a].tolist()

    return KernelState(
        state.eta[a].tolist(),
        state.zeta[a].tolist(),
        state.xi_hat[a].tolist(),
        row(state.S),
        row(state.g),
        row(state.gain),
        row(state.rho_f),
        row(state.Z_f),
        row(state.y_f),
        row(state.info),
        row(state.info0),
    )


def test_controller_output_and_update_bitwise(fleet):
    sc, groups, kernels = fleet
    rng = np.random.default_rng(11)
    for g in groups:
        c = g.controller
        for _ in range(200):
            x = _random_inputs(rng, g.n, c.m, c.p, auto=g.auto)
            out = c.output(x["state"], x["nu"], x["phi"], x["s"], x["sdot"])
            # Gamma auto: (False) S, g advance; (True) the gain is frozen from them
            for adaptation in (False, True):
                new = c.update(x["state"], out, H, adaptation)
                for a, i in enumerate(g.indices):
                    k = kernels[int(i)]
                    ks = _kstate(x["state"], a)
                    ko = k.output(ks, x["nu"][a], float(x["phi"][a]), x["s"][a], x["sdot"][a])
                    assert np.array_equal(ko.u, out.u[a])
                    assert np.array_equal(ko.Z, out.Z[a])
                    assert np.array_equal(np.transpose(ko.rho_t), out.rho[a])
                    assert np.array_equal(ko.eta_input, out.eta_input[a])
                    assert np.array_equal(ko.zeta_input, out.zeta_input[a])
                    kn = k.update(ks, ko, H, adaptation)
                    assert np.array_equal(kn.eta, new.eta[a])
                    assert np.array_equal(kn.zeta, new.zeta[a])
                    assert np.array_equal(kn.xi_hat, new.xi_hat[a])
                    if g.auto:
                        assert np.array_equal(kn.S, new.S[a])
                        assert np.array_equal(kn.g, new.g[a])
                        assert (kn.gain is None) == (new.gain is None)
                        for f in ("rho_f", "Z_f", "y_f"):
                            assert np.array_equal(getattr(kn, f), getattr(new, f)[a])
                        if adaptation:
                            assert np.array_equal(kn.gain, new.gain[a])
                            assert np.array_equal(kn.info, new.info[a])
                            assert np.array_equal(kn.info0, new.info0[a])


def test_plant_step_and_front_point_bitwise(fleet):
    sc, groups, kernels = fleet
    rng = np.random.default_rng(12)
    for g in groups:
        for _ in range(300):
            q = rng.normal(size=(g.n, 3)) * 10.0 ** rng.uniform(-2, 2, size=(g.n, 1))
            nu = rng.normal(size=(g.n, 2)) * 10.0 ** rng.uniform(-3, 1, size=(g.n, 1))
            u, d0, d1 = (rng.normal(size=(g.n, 2)) * 10 for _ in range(3))
            mism = bool(rng.integers(2))
            qn, nun = g.plant_step(q, nu, u, d0, d1, H, mism)
            r = model.front_point(q, g.d_ac)
            rd = model.front_velocity(q, nu, g.d_ac)
            for a, i in enumerate(g.indices):
                k = kernels[int(i)]
                kq, knu = k.plant_step(q[a], nu[a], u[a], d0[a], d1[a], H, mism)
                assert np.array_equal(kq, qn[a]) and np.array_equal(knu, nun[a])
                assert np.array_equal(k.front_point(q[a]), r[a])
                assert np.array_equal(k.front_velocity(q[a], nu[a]), rd[a])


def test_edge_sum_equals_edge_measurements_bitwise(fleet):
    """The controller's edge sums equal the reference's (EdgeMeasurements), per robot."""
    sc, _, _ = fleet
    g = sc.graph
    measure = EdgeMeasurements(g, np.array([r.d_ac for r in sc.robots]))
    z_star = np.asarray(g.z_star, float)
    rng = np.random.default_rng(13)
    for _ in range(200):
        z = rng.normal(size=(g.n_edges, 2)) * 10.0 ** rng.uniform(-3, 3, size=(g.n_edges, 1))
        s_ref, sd_ref = measure._sum(z - z_star), measure._sum(z)
        for i in range(sc.n_robots):
            inc = g.incident_edges(i)
            signs = [float(b) for _, b in inc]
            edges = [l for l, _ in inc]
            s = RobotKernel.edge_sum(signs, z[edges].tolist(), z_star[edges].tolist())
            assert np.array_equal(s, s_ref[i])
            assert np.array_equal(RobotKernel.edge_sum(signs, z[edges].tolist()), sd_ref[i])


def test_kernel_fleet_equals_simulate_sampled_bitwise(fleet):
    """The fleet stepped robot by robot with kernels, measuring as the ROS graph does
    (own odometry, edges at the positive end), equals ``simulate_sampled`` bitwise."""
    sc, _, kernels = fleet
    T = 1.0
    ref = simulate_sampled(sc, sc.rate, T)
    h = 1.0 / sc.rate
    K = int(round(T * sc.rate))
    every = int(round(sc.rate / sc.log_rate))
    g = sc.graph
    exo = [RobotGroup(sc, [i]) for i in range(sc.n_robots)]  # as the exosystem node
    w = [e.initial_exosystem() for e in exo]
    inc = [g.incident_edges(i) for i in range(sc.n_robots)]
    z_star = np.asarray(g.z_star).tolist()
    q, nu, st = [], [], []
    for i in range(sc.n_robots):
        grp = RobotGroup(sc, [i])
        q0, nu0 = grp.initial_plant()
        q.append(q0[0].tolist())
        nu.append(nu0[0].tolist())
        st.append(RobotKernel.state_of(grp.initial_controller()))
    k_mis = step_index(sc.schedule.mismatch_time, sc.rate)
    k_ada = step_index(sc.schedule.adaptation_time, sc.rate)
    logs = {"q": [], "u": [], "xi": [[] for _ in range(sc.n_robots)]}
    for k in range(K + 1):
        d0 = [e.disturbance(wi)[0] for e, wi in zip(exo, w)]
        odom = [(x[0], x[1], odometry_yaw(x[2])) for x in q]  # what receivers decode
        r = [kernels[i].front_point(q[i]) for i in range(sc.n_robots)]
        rd = [kernels[i].front_velocity(q[i], nu[i]) for i in range(sc.n_robots)]
        z, zd = [], []
        for l in range(g.n_edges):
            i, j = int(g.positive[l]), int(g.negative[l])
            rj = kernels[j].front_point(odom[j])
            rdj = kernels[j].front_velocity(odom[j], nu[j])
            z.append((r[i][0] - rj[0], r[i][1] - rj[1]))
            zd.append((rd[i][0] - rdj[0], rd[i][1] - rdj[1]))
        u = []
        for i, kern in enumerate(kernels[i] for i in range(sc.n_robots)):
            signs = [float(b) for _, b in inc[i]]
            edges = [l for l, _ in inc[i]]
            s = kern.edge_sum(signs, [z[l] for l in edges], [z_star[l] for l in edges])
            sd = kern.edge_sum(signs, [zd[l] for l in edges])
            out = kern.output(st[i], nu[i], odom[i][2], s, sd)
            u.append(out.u)
            if k % every == 0:
                logs["xi"][i].append(list(st[i].xi_hat))
            if k < K:
                st[i] = kern.update(st[i], out, h, k >= k_ada)
        if k % every == 0:
            logs["q"].append([list(x) for x in q])
            logs["u"].append(u)
        if k == K:
            break
        mism = k >= k_mis
        w = [e.exosystem_step(wi, h, mism) for e, wi in zip(exo, w)]
        d1 = [e.disturbance(wi)[0] for e, wi in zip(exo, w)]
        for i in range(sc.n_robots):
            q[i], nu[i] = kernels[i].plant_step(q[i], nu[i], u[i], d0[i], d1[i], h, mism)
    assert np.array_equal(np.array(logs["q"]), ref.q)
    assert np.array_equal(np.array(logs["u"]), ref.u)
    for i in range(sc.n_robots):
        assert np.array_equal(np.array(logs["xi"][i]), ref.xi_hat[i])


def test_kernel_rejects_a_group_of_several():
    sc = load_scenario(REPO / "config" / "paper_scenario.yaml")
    with pytest.raises(ValueError, match="one robot"):
        RobotKernel(RobotGroup(sc, [0, 1]))
