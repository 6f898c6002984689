"""Edge sensing at both ends (parameter ``edge_sensing``, issue #13 item 4): in lockstep
a step then waits for one network hop instead of two; the run stays the reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "paper_scenario.yaml"


def test_both_ends_sensing_equals_simulate_sampled(ros_env):
    """With ``edge_sensing`` ``both_ends`` each plant computes its incident edges for its
    own controller from the neighbours' odometry: the run is still the sampled
    reference to 1e-9, no controller reads an edge topic, each plant reads every
    neighbour's odometry, and the positive ends still publish every edge."""
    import rclpy

    from formation_control.core.simulation import simulate_sampled
    from formation_control.nodes.common import use_fastdds_profile
    from formation_control.nodes.inprocess import destroy, run_inprocess

    use_fastdds_profile()
    rclpy.init()
    duration = 1.0
    sc, nodes, _, ok = run_inprocess(
        str(SCENARIO), duration=duration, timeout=120.0, edge_sensing="both_ends"
    )
    probe = rclpy.create_node("graph_probe_both")
    try:
        assert ok, "the run did not finish"
        ref = simulate_sampled(sc, sc.rate, duration)
        err = 0.0
        for i, rb in enumerate(sc.robots):
            c = nodes[f"{rb.name}/controller"].log
            assert c["k"] == [int(round(t * sc.rate)) for t in ref.t]
            for got, want in ((c["q"], ref.q[:, i]), (c["u"], ref.u[:, i])):
                err = max(err, float(np.abs(np.asarray(got) - want).max()))
            subs = {
                t
                for t, _ in probe.get_subscriber_names_and_types_by_node(
                    "controller", f"/{rb.name}"
                )
            }
            assert not [t for t in subs if t.startswith("/formation/edge_")], (rb.name, subs)
            plant_subs = {
                t for t, _ in probe.get_subscriber_names_and_types_by_node("plant", f"/{rb.name}")
            }
            neighbours = {
                sc.robots[int(j)].name
                for l, _ in sc.graph.incident_edges(i)
                for j in (sc.graph.positive[l], sc.graph.negative[l])
                if int(j) != i
            }
            assert {f"/{n}/odom" for n in neighbours} <= plant_subs, (rb.name, plant_subs)
        print(f"max |ROS (both_ends) - simulate_sampled| = {err:.3e} (q, u)")
        assert err < 1e-9
        published = {
            t for t, _ in probe.get_topic_names_and_types() if t.startswith("/formation/edge_")
        }
        assert published == {f"/formation/edge_{l + 1}" for l in range(sc.graph.n_edges)}
        assert all(n.dropped == 0 for n in nodes.values())

        # an edge for the own controller only carries the older end's step, so real
        # time counts it stale when the neighbour's odometry is; a published one its own
        from formation_control.nodes import conversions as cv

        class Tap:
            def __init__(self):
                self.edges = []

            def edge(self, l, data):
                self.edges.append((l, cv.edge_from_cdr(data, sc.rate)))

        plant = next(n for n in nodes.values() if getattr(n, "sensed", None)
                     and any(l not in n.pub_edge for l, _ in n.sensed))  # fmt: skip
        mirrored = next(l for l, _ in plant.sensed if l not in plant.pub_edge)
        plant.link, plant.k = Tap(), 50
        r, rd = plant.front()
        plant.send_edge(mirrored, r, rd, cv.OdomSample(40, (1.0, 2.0, 0.3), (0.1, 0.0)))
        ((l, got),) = plant.link.edges
        assert l == mirrored and got.k == 40
    finally:
        probe.destroy_node()
        destroy(nodes)
        rclpy.try_shutdown()
