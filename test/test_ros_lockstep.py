"""ROS 2 nodes in lockstep: equality with simulate_sampled, graph contract, drops, CLI errors.

The full paper run (40 s, 40 000 steps) takes ~35 s here in one process, so the
default duration ``FORMATION_TEST_DURATION`` is the full 40 s (Figure 2's shape
is checked only for runs of 40 s).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "formation_control"
SCENARIO = ROOT / "config" / "paper_scenario.yaml"
DURATION = float(os.environ.get("FORMATION_TEST_DURATION", "40"))


@pytest.fixture(scope="module")
def run(ros_env):
    import rclpy

    from formation_control.nodes.common import use_fastdds_profile
    from formation_control.nodes.inprocess import destroy, run_inprocess

    use_fastdds_profile()  # as every formation executable does
    rclpy.init()
    sc, nodes, wall, ok = run_inprocess(
        str(SCENARIO), duration=DURATION, timeout=max(120.0, 10 * DURATION)
    )
    yield sc, nodes, wall, ok
    destroy(nodes)
    rclpy.try_shutdown()


# ------------------------------------------------------------------ conversions
def test_conversions_roundtrip():
    from formation_control.nodes import conversions as cv

    for k in (0, 1, 999, 1000, 40000, 123457):
        for rate in (1000.0, 300.0, 250.0):
            t = cv.step_to_time(k, rate)
            assert t.nanosec < 1_000_000_000
            assert t.sec * 10**9 + t.nanosec == round(k * 1e9 / rate)
            assert cv.time_to_step(t, rate) == k
    for phi in np.linspace(-2 * math.pi + 1e-9, 2 * math.pi, 1001):
        m = cv.odom_to_msg("robot_1", 7, 1000.0, (1.5, -2.0, phi), (0.3, -0.4))
        k, q, nu = cv.odom_from_msg(m, 1000.0)
        assert k == 7 and abs(q[2] - phi) < 4e-16 * max(1.0, abs(phi))
        assert tuple(nu) == (0.3, -0.4) and tuple(q[:2]) == (1.5, -2.0)
    m = cv.odom_to_msg("robot_1", 0, 1000.0, (1.0, 2.0, 0.5), (0.0, 0.0))
    assert m.header.frame_id == "world" and m.child_frame_id == "robot_1/base_link"
    m.twist.twist.linear.x = float("nan")
    assert cv.odom_from_msg(m, 1000.0) is None
    e = cv.edge_to_msg("robot_2", "robot_1", 3, 1000.0, (1.0, 2.0), (3.0, 4.0))
    assert e.header.frame_id == "robot_1/front" and e.child_frame_id == "robot_2/front"
    k, z, zd = cv.edge_from_msg(e, 1000.0)
    assert k == 3 and tuple(z) == (1.0, 2.0) and tuple(zd) == (3.0, 4.0)
    w = cv.wrench_to_msg("f", 5, 1000.0, (1.25, float("inf")))
    assert cv.wrench_from_msg(w, 1000.0) is None
    k, xi = cv.estimates_from_msg(cv.estimates_to_msg(40, [1.0, 2.0]))
    assert k == 40 and list(xi) == [1.0, 2.0]


# ------------------------------------------------------------------- (a) equality
def test_lockstep_equals_simulate_sampled(run):
    from formation_control.core.simulation import fleet_norms, simulate_sampled

    sc, nodes, wall, ok = run
    assert ok, "the run did not finish"
    K = int(round(DURATION * sc.rate))
    print(f"\n{DURATION:g} s simulated in {wall:.1f} s wall: {K / wall:.0f} steps/s")
    ref = simulate_sampled(sc, sc.rate, DURATION)
    n_log = len(ref.t)
    err = err_xi = 0.0
    xi_ros = []
    for i, rb in enumerate(sc.robots):
        c = nodes[f"{rb.name}/controller"].log
        p = nodes[f"{rb.name}/plant"].log
        assert len(c["k"]) == n_log and len(p["k"]) == n_log
        assert c["k"] == p["k"] == [int(round(t * sc.rate)) for t in ref.t]
        pairs = [
            (c["q"], ref.q[:, i]),
            (c["nu"], ref.nu[:, i]),
            (c["u"], ref.u[:, i]),
            (p["q"], ref.q[:, i]),
            (p["nu"], ref.nu[:, i]),
            (p["d"], ref.d[:, i]),
        ]
        for got, want in pairs:
            err = max(err, float(np.abs(np.asarray(got) - want).max()))
        xi_ros.append(np.asarray(c["xi"]))
    for i in range(sc.n_robots):
        scale = np.maximum(1.0, np.abs(ref.xi_hat[i]))
        err_xi = max(err_xi, float((np.abs(xi_ros[i] - ref.xi_hat[i]) / scale).max()))
    print(f"max |ROS - simulate_sampled| = {err:.3e} (q, nu, u, d), {err_xi:.3e} (xi_hat, rel.)")
    assert err < 1e-9
    assert err_xi < 1e-9
    for n in nodes.values():
        assert n.dropped == 0
    if DURATION >= 40.0:
        q = np.stack([np.array(nodes[f"{r.name}/plant"].log["q"]) for r in sc.robots], axis=1)
        nu = np.stack([np.array(nodes[f"{r.name}/plant"].log["nu"]) for r in sc.robots], axis=1)
        u = np.stack([np.array(nodes[f"{r.name}/controller"].log["u"]) for r in sc.robots], axis=1)
        d = np.stack([np.array(nodes[f"{r.name}/plant"].log["d"]) for r in sc.robots], axis=1)
        fe = fleet_norms(sc, q, nu, u, d)["formation_error"]
        t = ref.t
        # the sampled scheme's thresholds (test_core.py): floor <= 1e-4 before the
        # mismatch, far higher during it, recovery to 1 % by 32 s and <= 1e-5 at 40 s
        at = lambda x: fe[int(np.argmin(np.abs(t - x)))]  # noqa: E731
        before = fe[(t > 14.5) & (t < 15.0)].max()
        during = fe[(t > 15.0) & (t < 22.0)].max()
        assert before <= 1e-4
        assert during >= 10 * before and at(21.9) > 5e-4
        assert fe[(t >= 32.0)].max() < 0.01 * at(21.9)
        assert fe[-1] <= 1e-5


# ---------------------------------------------------------------- (b) graph check
def test_the_nodes_of_one_process_share_the_start_instant(run):
    """Every node of a process times its steps from the start's first arrival in the
    process (a plant whose start callback ran after its controller's would see the
    controller's data that much older in real time)."""
    _, nodes, _, ok = run
    assert ok
    started = [n for n in nodes.values() if getattr(n, "_started", False)]
    assert len(started) >= 9, sorted(nodes)  # 4 plants, 4 controllers, the exosystem
    assert len({n._start_mono for n in started}) == 1


def test_controller_subscriptions_from_live_graph(run):
    import rclpy

    sc, nodes, _, _ = run
    probe = rclpy.create_node("graph_probe")
    try:
        common = {"/formation/schedule", "/formation/phase", "/clock", "/parameter_events"}
        for i, rb in enumerate(sc.robots):
            incident = {f"/formation/edge_{l + 1}" for l, _ in sc.graph.incident_edges(i)}
            # with intra_process (the default) the robot's own odom and the edges it
            # owns (positive end) reach the controller in-process from its plant
            foreign = {
                f"/formation/edge_{l + 1}" for l, sign in sc.graph.incident_edges(i) if sign < 0
            }
            ctrl = nodes[f"{rb.name}/controller"]
            assert ctrl.intra_process and ctrl.link.plant is nodes[f"{rb.name}/plant"]
            need = foreign
            allowed = {f"/{rb.name}/odom"} | incident
            deadline = time.monotonic() + 5.0
            while True:
                subs = {
                    t
                    for t, _ in probe.get_subscriber_names_and_types_by_node(
                        "controller", f"/{rb.name}"
                    )
                }
                if need <= subs or time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            assert need <= subs, (rb.name, subs)
            assert subs <= allowed | common, (rb.name, subs - allowed - common)
    finally:
        probe.destroy_node()


def test_the_visualizer_reads_the_log_rate_view_of_the_odometry(run):
    """A viewer takes ``/robot_i/odom/view`` (one message per log period), never the
    per-step odometry, and only a run with a viewer waits for it there."""
    from formation_control.contract.topics import expected_subscribers, topic_odom_view
    from formation_control.nodes.visualizer import VisualizerNode

    sc, _, _, _ = run
    views = {topic_odom_view(r.name) for r in sc.robots}
    viewer = VisualizerNode(scenario=sc)
    try:
        topics = {s.topic_name for s in viewer.subscriptions}
    finally:
        viewer.destroy_node()
    assert views <= topics and not [t for t in topics if t.endswith("/odom")], topics
    with_view = expected_subscribers(sc, recorder=True, visualizer=True)
    without = expected_subscribers(sc, recorder=True)
    assert {t: with_view[t] for t in views} == dict.fromkeys(views, 1)
    assert not views & set(without)
    assert {t: n for t, n in with_view.items() if t not in views} == without


# ------------------------------------------------------------- (c) malformed data
def test_malformed_messages_dropped(run):
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry

    from formation_control.contract.topics import QOS_DATA
    from formation_control.nodes import conversions as cv
    from formation_control.nodes.common import make_executor, qos_profile

    sc, nodes, _, _ = run
    plant, ctrl = nodes["robot_1/plant"], nodes["robot_1/controller"]
    nbr_plant = next(
        n for n in nodes.values() if getattr(n, "neighbours", None) and 0 in n.neighbours
    )
    before = (plant.dropped, ctrl.dropped, nbr_plant.dropped)
    probe = rclpy.create_node("nan_probe")
    ex = make_executor()
    for n in (plant, ctrl, nbr_plant, probe):
        ex.add_node(n)
    try:
        # an edge whose negative end is robot_1 reaches its controller over DDS
        l_in = next(l for l, sign in sc.graph.incident_edges(0) if sign < 0)
        qos = qos_profile(QOS_DATA)
        p_odom = probe.create_publisher(Odometry, "/robot_1/odom", qos)
        p_edge = probe.create_publisher(Odometry, f"/formation/edge_{l_in + 1}", qos)
        p_d = probe.create_publisher(WrenchStamped, "/robot_1/disturbance", qos)
        pubs = (p_odom, p_edge, p_d)
        deadline = time.monotonic() + 5.0
        while min(p.get_subscription_count() for p in pubs) < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        bad = cv.odom_to_msg("robot_1", 3, sc.rate, (0.0, 0.0, 0.0), (0.0, 0.0))
        bad.pose.pose.position.x = float("nan")
        p_odom.publish(bad)
        p_edge.publish(
            cv.edge_to_msg("robot_2", "robot_1", 3, sc.rate, (float("nan"), 0.0), (0.0, 0.0))
        )
        p_d.publish(cv.wrench_to_msg("robot_1/base_link", 3, sc.rate, (0.0, float("inf"))))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (
            ctrl.dropped < before[1] + 1
            or plant.dropped < before[0] + 1
            or nbr_plant.dropped < before[2] + 1
        ):
            ex.spin_once(timeout_sec=0.05)
    finally:
        for n in (plant, ctrl, nbr_plant, probe):
            ex.remove_node(n)
        probe.destroy_node()
    assert ctrl.dropped == before[1] + 1  # NaN edge
    assert plant.dropped == before[0] + 1  # inf disturbance
    assert nbr_plant.dropped == before[2] + 1  # the neighbour that reads robot_1's odom
    assert np.all(np.isfinite(plant.q)) and np.all(np.isfinite(plant.nu))
    st = ctrl.state
    assert all(np.all(np.isfinite(a)) for a in (st.eta, st.zeta, st.xi_hat))
    assert all(np.all(np.isfinite(v)) for v in plant.stepping.u.values())


# ------------------------------------------------------------------ (d) bad input
@pytest.mark.parametrize(
    "args, words",
    [
        (["-p", "robot_id:=robot_9", "-p", "scenario:=config/paper_scenario.yaml"], "robot_9"),
        (
            ["-p", "robot_id:=robot_1", "-p", "scenario:=config/no_such_scenario.yaml"],
            "no_such_scenario",
        ),
        (
            [
                "-p",
                "robot_id:=robot_1",
                "-p",
                "scenario:=config/paper_scenario.yaml",
                "-p",
                "mode:=warp",
            ],
            "mode",
        ),
        (
            ["-r", "__ns:=/robot_1", "-p", "robots:=robot_1,robot_2"],
            "namespace '/robot_1'",
        ),
        (["-p", "robots:=robot_1,robot_1"], "'robot_1' twice"),
        (
            [
                "-p",
                "robot_id:=robot_1",
                "-p",
                "scenario:=config/paper_scenario.yaml",
                "-p",
                "edge_sensing:=sideways",
            ],
            "edge_sensing",
        ),
        (
            [
                "-p",
                "robot_id:=robot_1",
                "-p",
                "scenario:=config/paper_scenario.yaml",
                "-p",
                "edge_sensing:=both_ends",
                "-p",
                "intra_process:=false",
            ],
            "needs intra_process",
        ),
        (
            ["-p", "robots:=robot_1,robot_9", "-p", "scenario:=config/paper_scenario.yaml"],
            "robot_9",
        ),
    ],
)
def test_bad_input_one_line_error(ros_env, args, words):
    env = ros_env.env(PYTHONPATH=str(PKG))
    proc = subprocess.run(
        [sys.executable, "-m", "formation_control.nodes.robot", "--ros-args", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert len(err) == 1, proc.stderr
    assert err[0].startswith("formation_robot: error:") and words in err[0], err[0]
