#!/usr/bin/env python3
"""Benchmark: the formation across emulated links, against one-way delay and loss.

Every process in its own network namespace behind the user-space switch
``scripts/linkemu.py`` (``scripts/netfleet.py``; needs root).  For each one-way
delay (default 0, 2, 5, 20 ms) and loss (default 0, 1 %) it prints

* lockstep at the scenario's rate, without the recorder, with each Fast DDS
  profile of ``--profiles`` (the package's default, the real-time one for lossy
  links and the lockstep one for lossy links) and each ``--edge-sensing`` (the
  edge's positive end computes z_l for both controllers, or each end for its own):
  the real-time factor (simulated
  seconds per wall second between the supervisor's "graph complete" and
  "finished") and steps per round trip
  (steps/s × 2 × delay), and
* real time at each ``--rates`` (default 1000 and 200 Hz) and edge sensing: the formation
  error ‖z̃‖ from the bag at a few times (``--times``, default 5 s, 14.9 s
  and the end), next to the sampled reference at the same rate,

with the switch's forwarded/dropped frames and its CPU time (a saturated
switch adds delay of its own).  The first row of each table is the kernel
bridge (no user-space switch, no delay, no loss) for comparison.  The tables
are Markdown, for docs/performance.md.

    source scripts/env.sh
    python bench/bench_links.py [--lockstep-duration 1] [--duration 20] \\
        [--delays 0,2,5,20] [--losses 0,0.01] [--rates 1000,200] [--skip-realtime]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
import netfleet  # noqa: E402

SCENARIO = REPO / "config" / "paper_scenario.yaml"


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def _at(t: np.ndarray, e: np.ndarray, when: float) -> float:
    """``e`` at the last sample at or before ``when`` (nan if the run ended before)."""
    if len(t) == 0 or when > t[-1] + 1e-9:
        return float("nan")
    return float(e[np.searchsorted(t, when + 1e-9) - 1])


def _error_norm(sc, res) -> np.ndarray:
    from formation_control.core.simulation import fleet_norms

    return fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]


def _switch(run) -> str:
    c = run.counters
    return f"{c.get('forwarded', 0)}/{c.get('dropped', 0)}, {c.get('cpu_s', float('nan')):.0f} s"


def _link(delay: float | None, loss: float) -> str:
    return "bridge | -" if delay is None else f"{delay * 1e3:g} | {loss * 100:g} %"


def lockstep_row(
    args,
    delay: float | None,
    loss: float,
    profile: str,
    sensing: str,
    work: Path,
    domain: int,
) -> str:
    """``delay=None``: the kernel bridge."""
    run = netfleet.run_fleet(
        args.scenario, work, mode="lockstep", duration=args.lockstep_duration,
        delay=delay or 0.0, loss=loss, seed=args.seed, domain=domain, record=False,
        timeout=args.timeout, profile=profile, bridge=delay is None, edge_sensing=sensing,
    )  # fmt: skip
    head = f"| {_link(delay, loss)} | {profile} | {sensing}"
    if not run.ok or run.rtf is None:
        return f"{head} | failed {run.returncodes} | | | |"
    steps = run.rtf * args.scenario_rate
    per_rtt = f"{steps * 2 * delay:.2f}" if delay else "-"
    return f"{head} | {run.rtf:.3f} | {steps:.0f} | {per_rtt} | {_switch(run)} |"


def realtime_row(
    args, rate: float, delay: float | None, loss: float, sensing: str, work: Path, domain: int
) -> str:
    from formation_control.tools.analyze import analyze

    run = netfleet.run_fleet(
        args.scenario, work, mode="realtime", rate=rate, duration=args.duration,
        delay=delay or 0.0, loss=loss, seed=args.seed, domain=domain, timeout=args.timeout,
        profile=args.realtime_profile, bridge=delay is None, edge_sensing=sensing,
    )  # fmt: skip
    if not run.ok:
        return f"| {rate:g} | {_link(delay, loss)} | {sensing} | failed {run.returncodes} |"
    res = analyze(work / "bag", work / "analysis", args.sc)
    e = _error_norm(args.sc, res)
    cells = " | ".join(f"{_at(res.t, e, w):.3g}" for w in args.when)
    end = f"{e[-1]:.3g} (t = {res.t[-1]:.2f} s)" if len(e) else "-"
    return f"| {rate:g} | {_link(delay, loss)} | {sensing} | {cells} | {end} | {_switch(run)} |"


def reference_row(args, rate: float) -> str:
    from formation_control.core.simulation import simulate

    ref = simulate(args.sc, time="sampled", rate=rate, duration=args.duration)
    e = _error_norm(args.sc, ref)
    cells = " | ".join(f"{_at(ref.t, e, w):.3g}" for w in args.when)
    return f"| {rate:g} | sampled reference | | | {cells} | {e[-1]:.3g} | |"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", type=Path, default=SCENARIO)
    p.add_argument("--delays", type=_floats, default=[0, 2, 5, 20], help="one-way, ms")
    p.add_argument("--losses", type=_floats, default=[0, 0.01])
    p.add_argument("--rates", type=_floats, default=[1000, 200], help="real-time rates, Hz")
    p.add_argument("--lockstep-duration", type=float, default=1.0, help="simulated s")
    p.add_argument("--duration", type=float, default=20.0, help="real-time runs, s")
    p.add_argument("--times", type=_floats, default=[5.0, 14.9], help="plus the end")
    p.add_argument(
        "--profiles", default="default,links,links-lockstep", help="lockstep Fast DDS profiles"
    )
    p.add_argument("--realtime-profile", default="links", help="real-time Fast DDS profile")
    p.add_argument(
        "--edge-sensing",
        default="positive_end,both_ends",
        help="who computes z_l (every node's parameter edge_sensing), each of these",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=600.0)
    p.add_argument("--skip-lockstep", action="store_true")
    p.add_argument("--skip-realtime", action="store_true")
    args = p.parse_args(argv)
    reason = netfleet.namespaces_available()
    if reason:
        print(f"bench_links: {reason}", file=sys.stderr)
        return 2
    from formation_control.core.scenario import load_scenario

    args.sc = load_scenario(args.scenario)
    args.scenario_rate = float(args.sc.rate)
    args.when = [w for w in args.times if w < args.duration]
    domain = int(os.environ.get("ROS_DOMAIN_ID", "") or 160 + os.getpid() % 40)
    cases = [(None, 0.0)] + [(d * 1e-3, x) for d in args.delays for x in args.losses]
    print(f"# bench_links {time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}, {os.cpu_count()} CPUs")  # fmt: skip
    print(f"# {' '.join(sys.argv)}")
    with tempfile.TemporaryDirectory(prefix="bench_links_") as tmp:
        work = Path(tmp)
        if not args.skip_lockstep:
            print(f"\nLockstep, {args.lockstep_duration:g} s at {args.scenario_rate:g} Hz:\n")
            print("| one-way delay [ms] | loss | Fast DDS profile | edge sensing | RTF | "
                  "steps/s | steps per RTT | switch fwd/drop, CPU |")  # fmt: skip
            print("|---|---|---|---|---|---|---|---|")
            for n, (delay, loss) in enumerate(cases):
                for profile in args.profiles.split(","):
                    if delay is None and profile != "default":
                        continue
                    for sensing in args.edge_sensing.split(","):
                        where = work / f"l{n}{profile}{sensing}"
                        row = lockstep_row(args, delay, loss, profile, sensing, where, domain)
                        print(row, flush=True)
        if not args.skip_realtime:
            heads = " | ".join(f"‖z̃‖ {w:g} s" for w in args.when) + " | ‖z̃‖ end"
            print(f"\nReal time, {args.duration:g} s, profile {args.realtime_profile}:\n")
            print(f"| rate [Hz] | one-way delay [ms] | loss | edge sensing | {heads} | "
                  "switch fwd/drop, CPU |")  # fmt: skip
            print("|---" * (6 + len(args.when)) + "|")
            for rate in args.rates:
                print(reference_row(args, rate), flush=True)
                for n, (delay, loss) in enumerate(cases):
                    for sensing in args.edge_sensing.split(","):
                        where = work / f"rt{rate:g}_{n}{sensing}"
                        row = realtime_row(args, rate, delay, loss, sensing, where, domain)
                        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
