#!/usr/bin/env python3
"""Wall-time benchmark of the core simulation.

1. Paper scenario: continuous 40 s and sampled 1 kHz 40 s runs (best of 3).
2. Per-step cost of the sampled loop (µs/step over ~200 steps, best of 3) for
   N = 4 … 256 robots on a ring and on a random connected graph (ring + random
   chords, M ≈ 1.5 N), scenarios generated programmatically from the paper's
   robot parameters (parse_scenario).

Usage: PYTHONPATH=src/formation_control python bench/bench_core.py [--quick]
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numpy as np
import yaml

from formation_control.core.scenario import load_scenario, parse_scenario
from formation_control.core.simulation import simulate, simulate_sampled

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_scenario.yaml"


def best_of(fn, reps=3):
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def ring_edges(n):
    return [(i, (i + 1) % n) for i in range(n)]


def random_edges(n, rng):
    edges = ring_edges(n)
    have = {frozenset(e) for e in edges}
    target = int(round(1.5 * n))
    max_edges = n * (n - 1) // 2
    while len(edges) < min(target, max_edges):
        i, j = rng.choice(n, 2, replace=False)
        if frozenset((i, j)) not in have:
            have.add(frozenset((i, j)))
            edges.append((int(i), int(j)))
    return edges


def scenario_doc(base: dict, n: int, edges) -> dict:
    """Paper robots (robot_defaults) on a circle of radius ~ n, the given edges."""
    doc = copy.deepcopy(base)
    ang = 2 * np.pi * np.arange(n) / n
    rad = 2.0 * n / np.pi
    P = rad * np.column_stack((np.cos(ang), np.sin(ang)))
    B = np.zeros((n, len(edges)))
    for l, (i, j) in enumerate(edges):
        B[i, l], B[j, l] = 1.0, -1.0
    doc["graph"] = {
        "incidence": B.astype(int).tolist(),
        "z_star": [(P[i] - P[j]).tolist() for i, j in edges],
    }
    rng = np.random.default_rng(n)
    doc["robots"] = [
        {
            "name": f"robot_{i + 1}",
            "initial_pose": (P[i] + rng.normal(scale=0.5, size=2)).tolist()
            + [float(rng.uniform(-np.pi, np.pi))],
        }
        for i in range(n)
    ]
    doc["name"] = f"bench_{n}"
    return doc


def per_step_us(sc, steps=200, reps=3):
    """µs per step of a ``steps``-step sampled run (best of ``reps``).

    ``Result.wall_time`` times the step loop only (the one-time matrix
    exponentials are computed before it).
    """
    rate = 1000.0
    best = min(
        simulate_sampled(sc, rate=rate, duration=steps / rate).wall_time for _ in range(reps)
    )
    return 1e6 * best / (steps + 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="1 repetition, N up to 64")
    args = ap.parse_args()
    reps = 1 if args.quick else 3
    sizes = [4, 8, 16, 32, 64] + ([] if args.quick else [128, 256])

    sc = load_scenario(PAPER)
    tc = best_of(lambda: simulate(sc, "continuous"), reps)
    ts = best_of(lambda: simulate(sc, "sampled", rate=1000.0), reps)
    print(f"paper scenario, 40 s simulated (best of {reps}):")
    print(f"  continuous (DOP853)   {tc:7.2f} s wall")
    print(f"  sampled 1 kHz         {ts:7.2f} s wall  ({1e6 * ts / 40001:.1f} µs/step)")
    print()

    base = yaml.safe_load(PAPER.read_text())
    rng = np.random.default_rng(0)
    print(f"sampled loop, 200 steps at 1 kHz, best of {reps}")
    print(f"{'graph':>7} {'N':>5} {'M':>5} {'µs/step':>10} {'µs/(N+M)':>10}")
    for kind in ("ring", "random"):
        for n in sizes:
            edges = ring_edges(n) if kind == "ring" else random_edges(n, rng)
            s = parse_scenario(scenario_doc(base, n, edges), f"bench_{kind}_{n}")
            us = per_step_us(s, 200, reps)
            m = len(edges)
            print(f"{kind:>7} {n:5d} {m:5d} {us:10.1f} {us / (n + m):10.2f}", flush=True)


if __name__ == "__main__":
    main()
