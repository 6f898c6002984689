#!/usr/bin/env python3
"""Adaptation on generated scenarios nobody tuned (issue #12): per scenario and as a distribution.

    python bench/bench_adaptation.py --count 30 --seed 0 [--modes continuous,sampled,fixed]

Runs the scenarios of seeds ``S .. S+count-1`` (:mod:`formation_control.core.generator`,
``Gamma: auto``) in continuous time and sampled at 1 kHz (the ROS scheme) and prints,
for each, the pre-mismatch floor (max ‖z̃‖ over [13.9, 14.9] s), ‖z̃‖ at 21.9 s, the
time after the 22 s switch from which ‖z̃‖ stays below 1 % of that, ‖z̃‖ at 40 s (and
the max over [39, 40] s), and the wall time, then min / median / max and the checks
of issue #12:

* continuous: back below 1 % within 10 s of the switch; at 40 s at least 10³ below
  the 21.9 s value; no growth after 30 s (max over [35, 40] s ≤ 2× max over
  [30, 35] s, or both at round-off, < 1e-12 m);
* sampled 1 kHz: max over [39, 40] s within 2× the pre-mismatch floor.

Mode ``fixed`` is the continuous run of the same scenario with adaptation off (``ξ̂``
held from the switch on): a baseline with no checks.  With it and ``continuous``, a
last table gives per scenario the two walls, their ratio and the right-hand sides
each solve took: how much of a run's cost the adaptation adds to the loop's own.

``--scenario FILE`` adds scenario files (e.g. the paper scenario).  Wall times are
indicative only when other work shares the machine.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

T_FLOOR = (13.9, 14.9)
T_PRE = 21.9
T_SWITCH = 22.0
MODES = ("continuous", "sampled", "fixed")


def phase_metrics(t: np.ndarray, e: np.ndarray) -> dict:
    """The benchmark's figures from a run's ``t`` and ``‖z̃‖(t)`` (100 Hz log)."""

    def at(x):
        return float(e[int(np.argmin(np.abs(t - x)))])

    def peak(a, b):
        sel = (t >= a - 1e-9) & (t <= b + 1e-9)
        return float(e[sel].max())

    pre = at(T_PRE)
    after = np.where(t > T_SWITCH)[0]
    bad = after[e[after] >= 0.01 * pre]
    if bad.size == 0:
        t1 = float(t[after[0]] - T_SWITCH)
    elif bad[-1] + 1 < len(t):
        t1 = float(t[bad[-1] + 1] - T_SWITCH)
    else:
        t1 = None
    return {
        "floor": peak(*T_FLOOR),
        "pre": pre,
        "t1": t1,
        "e40": float(e[-1]),
        "peak_end": peak(39.0, 40.0),
        "p30": peak(30.0, 35.0),
        "p35": peak(35.0, 40.0),
    }


class _TimeoutError(Exception):
    pass


def _alarm(signum, frame):
    raise _TimeoutError


def run_one(job: tuple[str, str, float]) -> dict:
    """Simulate one (scenario, mode, time limit); ``scenario`` is ``seed:N`` or a file path.

    A run that has not finished within the limit is reported as timed out, not as
    diverged: an adaptive solver creeping along a diverging solution and a run slowed
    down by a loaded machine look the same from here (rerun it alone to tell)."""
    from formation_control.core.generator import generate_scenario
    from formation_control.core.scenario import load_scenario, parse_scenario
    from formation_control.core.simulation import fleet_norms, simulate

    label, mode, limit = job
    rhs = [0]

    def count(_t: float) -> None:
        rhs[0] += 1

    if label.startswith("seed:"):
        seed = int(label[5:])
        sc = parse_scenario(generate_scenario(seed), f"generated_{seed}")
    else:
        sc = load_scenario(label)
    t0 = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(limit))
    try:
        res = simulate(
            sc,
            time="sampled" if mode == "sampled" else "continuous",
            rate=1000.0 if mode == "sampled" else None,
            adaptation=mode != "fixed",
            progress=None if mode == "sampled" else count,
        )
        e = fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]
        if not np.all(np.isfinite(e)):
            raise FloatingPointError("non-finite ‖z̃‖")
        out = phase_metrics(res.t, e)
    except (RuntimeError, FloatingPointError, ValueError) as err:
        out = {"error": str(err).splitlines()[0]}
    except _TimeoutError:
        out = {"error": f"no result within {limit:g} s", "timed_out": True}
    finally:
        signal.alarm(0)
    out.update(
        label=label,
        mode=mode,
        wall=time.perf_counter() - t0,
        rhs=rhs[0] if mode != "sampled" else None,
        N=sc.n_robots,
        k=len(sc.robots[0].frequencies),
        p=sc.robots[0].parametrization.size,
    )
    return out


def checks(r: dict) -> list[str]:
    """The issue's failed checks for one row (empty: all pass)."""
    if "error" in r:
        return ["timed out"] if r.get("timed_out") else ["diverged"]
    fails = []
    if r["mode"] == "fixed":
        return fails
    if r["mode"] == "continuous":
        if r["t1"] is None or r["t1"] > 10.0:
            fails.append("1%>10s")
        if not r["e40"] <= 1e-3 * r["pre"]:
            fails.append("40s<1e3")
        if r["p35"] > 2.0 * r["p30"] and r["p35"] > 1e-12:
            fails.append("grows")
    else:
        if not r["peak_end"] <= 2.0 * r["floor"]:
            fails.append(">2x floor")
    return fails


def _fmt(x, spec=".2e"):
    return "—" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--modes", default="continuous,sampled")
    ap.add_argument("--scenario", action="append", default=[], help="extra scenario file")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--limit", type=float, default=300.0, help="wall s per run, then: timed out")
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    if not modes or any(m not in MODES for m in modes) or args.count < 0:
        print(
            f"bench_adaptation: error: --modes is a comma-separated subset of {','.join(MODES)}",
            file=sys.stderr,
        )
        return 2
    labels = [f"seed:{s}" for s in range(args.seed, args.seed + args.count)] + args.scenario
    jobs = [(lab, m, args.limit) for lab in labels for m in modes]
    print(
        "| scenario | N | k | p | mode | floor | ‖z̃‖ 21.9 s | to 1 % (s) | ‖z̃‖ 40 s "
        "| 40 s / 21.9 s | wall (s) | checks |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = pool.map(run_one, jobs)
            for r in results:
                rows.append(r)
                _print_row(r)
    else:
        for job in jobs:
            r = run_one(job)
            rows.append(r)
            _print_row(r)
    print()
    print("| mode | figure | min | median | max |")
    print("|---|---|---|---|---|")
    for mode in modes:
        ok = [r for r in rows if r["mode"] == mode and "error" not in r]
        for key, name in (
            ("floor", "floor"),
            ("pre", "‖z̃‖ 21.9 s"),
            ("t1", "to 1 % (s)"),
            ("e40", "‖z̃‖ 40 s"),
            ("ratio", "40 s / 21.9 s"),
            ("wall", "wall (s)"),
        ):
            vals = [
                (r["e40"] / r["pre"]) if key == "ratio" else r[key]
                for r in ok
                if key == "ratio" or r[key] is not None
            ]
            if vals:
                q = np.percentile(vals, [0, 50, 100])
                spec = ".2f" if key in ("t1", "wall") else ".2e"
                print(f"| {mode} | {name} | {q[0]:{spec}} | {q[1]:{spec}} | {q[2]:{spec}} |")
    if "continuous" in modes and "fixed" in modes:
        _print_costs(rows)
    n_fail = 0
    for mode in modes:
        if mode == "fixed":
            continue
        mine = [r for r in rows if r["mode"] == mode]
        failed = [r for r in mine if checks(r)]
        n_fail += len(failed)
        print(f"\n{mode}: {len(mine) - len(failed)}/{len(mine)} pass the issue #12 checks")
        for r in failed:
            print(f"  {r['label']}: {', '.join(checks(r))}")
    return 1 if n_fail else 0


def _print_row(r: dict) -> None:
    if "error" in r:
        print(
            f"| {r['label']} | {r['N']} | {r['k']} | {r['p']} | {r['mode']} "
            f"| error: {r['error']} | | | | | {r['wall']:.1f} | {checks(r)[0]} |",
            flush=True,
        )
        return
    fails = checks(r)
    verdict = "baseline" if r["mode"] == "fixed" else "ok" if not fails else ", ".join(fails)
    print(
        f"| {r['label']} | {r['N']} | {r['k']} | {r['p']} | {r['mode']} | {_fmt(r['floor'])} "
        f"| {_fmt(r['pre'])} | {_fmt(r['t1'], '.2f')} | {_fmt(r['e40'])} "
        f"| {r['e40'] / r['pre']:.1e} | {r['wall']:.1f} | {verdict} |",
        flush=True,
    )


def _print_costs(rows: list[dict]) -> None:
    """Per scenario: the adaptive and the fixed run's walls and right-hand sides."""
    by = {(r["label"], r["mode"]): r for r in rows if "error" not in r}
    print(
        "\n| scenario | N | k | p | wall adaptive (s) | wall fixed (s) | ratio "
        "| rhs adaptive | rhs fixed |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    ratios = []
    for (label, mode), a in by.items():
        f = by.get((label, "fixed"))
        if mode != "continuous" or f is None:
            continue
        ratios.append(a["wall"] / f["wall"])
        print(
            f"| {label} | {a['N']} | {a['k']} | {a['p']} | {a['wall']:.1f} | {f['wall']:.1f} "
            f"| {ratios[-1]:.2f} | {a['rhs']} | {f['rhs']} |"
        )
    if ratios:
        q = np.percentile(ratios, [0, 50, 100])
        print(f"\nwall adaptive / fixed: min {q[0]:.2f}, median {q[1]:.2f}, max {q[2]:.2f}")


if __name__ == "__main__":
    sys.exit(main())
