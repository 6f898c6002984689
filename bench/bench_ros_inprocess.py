"""In-process 4-agent lockstep run: every robot's plant+controller, the exosystem
and the supervisor in one process, one EventsExecutor.

    PYTHONPATH=src/formation_control ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    ROS_DOMAIN_ID=177 python bench/bench_ros_inprocess.py [--duration 5] [--check]

Prints simulated seconds, wall seconds, real-time factor, steps/s and the
per-step message count; ``--check`` also compares with ``simulate_sampled``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src" / "formation_control"))


def compare(sc, nodes, ref) -> dict[str, float]:
    """Max abs difference per quantity, node logs vs simulate_sampled (xi_hat also relative)."""
    err: dict[str, float] = {}
    every = int(round(ref.rate / sc.log_rate))
    for i, rb in enumerate(sc.robots):
        c = nodes[f"{rb.name}/controller"].log
        p = nodes[f"{rb.name}/plant"].log
        kc = np.array(c["k"]) // every
        kp = np.array(p["k"]) // every
        if len(kc) != len(ref.t) or len(kp) != len(ref.t):
            return {"missing samples": float("inf")}
        for key, arr, refarr in (
            ("q", c["q"], ref.q[kc, i]),
            ("nu", c["nu"], ref.nu[kc, i]),
            ("u", c["u"], ref.u[kc, i]),
            ("xi_hat", c["xi"], ref.xi_hat[i][kc]),
            ("q(plant)", p["q"], ref.q[kp, i]),
            ("nu(plant)", p["nu"], ref.nu[kp, i]),
            ("d", p["d"], ref.d[kp, i]),
        ):
            dif = np.abs(np.asarray(arr) - refarr)
            err[key] = max(err.get(key, 0.0), float(dif.max()))
            if key == "xi_hat":
                rel = float((dif / np.maximum(1.0, np.abs(refarr))).max())
                err["xi_hat rel"] = max(err.get("xi_hat rel", 0.0), rel)
    return err


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "config" / "paper_scenario.yaml"))
    ap.add_argument(
        "--duration", type=float, default=5.0, help="simulated seconds (0 = scenario's)"
    )
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--check", action="store_true", help="compare with simulate_sampled")
    a = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy

    from formation_control.core.simulation import simulate_sampled
    from formation_control.nodes.common import use_fastdds_profile
    from formation_control.nodes.inprocess import destroy, run_inprocess

    use_fastdds_profile()  # as every formation executable does
    rclpy.init()
    try:
        sc, nodes, wall, ok = run_inprocess(a.scenario, a.duration, a.rate, timeout=3600)
        sim = a.duration or sc.schedule.duration
        rate = a.rate or sc.rate
        steps = int(round(sim * rate))
        n_rob, n_edge = sc.n_robots, sc.graph.n_edges
        # odom + control + disturbance per robot, one message per edge (+ log-rate extras)
        per_step = 3 * n_rob + n_edge
        extra = (n_rob + 1) / int(round(rate / sc.log_rate))  # estimates + clock
        print(f"finished: {ok}")
        print(f"simulated seconds: {sim:g}  ({steps} steps at {rate:g} Hz)")
        print(f"wall seconds (schedule -> finished incl. startup): {wall:.2f}")
        print(f"real-time factor: {sim / wall:.3f}   steps/s: {steps / wall:.0f}")
        print(
            f"messages per step: {per_step} (+{extra:.1f} estimates/clock at the log rate)"
            f" -> {per_step * steps / wall:.0f} msg/s"
        )
        if a.check:
            ref = simulate_sampled(sc, rate, sim)
            for key, e in compare(sc, nodes, ref).items():
                print(f"max |ROS - simulate_sampled| {key}: {e:.3e}")
        destroy(nodes)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
