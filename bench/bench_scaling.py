#!/usr/bin/env python3
"""Benchmark of the lockstep ROS run against the fleet size N (ring + chords, generated).

For each N of ``--robots`` (default 4, 8, 16, 32) writes the scenario
``core.generator.generate_scenario(seed, N, "chords", harmonics)`` (what
``scripts/generate_scenario.py --seed S --robots N --graph chords --harmonics K``
writes), runs ``formation_demo --mode lockstep`` on it (one process per robot, the
exosystem, the visualizer, the supervisor and, recorded, the recorder) with and
without the recorder, and prints per run: completed or not, simulated and wall time,
RTF, start-up (processes launched to the first ``/clock``), the children's CPU time
and the CPU per robot-step of the run (the children's CPU after the first
``/clock``, which leaves start-up out, over N × steps).

``--robots-per-process 1,4`` runs each size with each grouping
(``formation_demo --robots-per-process K``: K robots' node pairs per process, the
same topics and bag); the CPU per robot-step then shows where grouping wins.

Each run gets ``--timeout`` s; then the demo gets SIGINT (it stops its children),
and the line says how far the run got.  Recorded runs end with the analysis of the
bag (``formation_analyze``'s), which is timed apart (``total``).

    source scripts/env.sh
    python bench/bench_scaling.py [--robots 4,8,16,32] [--duration 3] [--seed 14]
                                  [--harmonics 1] [--only record|no-record] [--timeout 600]
                                  [--robots-per-process 1[,4,...]] [--exec]

Each run gets its own ``ROS_DOMAIN_ID`` (``--domain`` and up, default 180) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FINISHED = re.compile(r"run finished: ([0-9.]+) s simulated in ([0-9.]+) s wall")
STARTUP = re.compile(
    r"startup ([0-9.]+) s before the first /clock(?:, the children's CPU by then ([0-9.]+) s)?"
)
CPU = re.compile(r"CPU of the children: ([0-9.]+) s")
PROGRESS = re.compile(r"\[demo\] t=([0-9.]+)/")


def _demo() -> list[str]:
    exe = shutil.which("formation_demo")
    if exe:
        return [exe]
    return [sys.executable, "-m", "formation_control.tools.demo"]


def write_scenario(path: Path, seed: int, n: int, graph: str, harmonics: int) -> str:
    """The generated scenario of ``n`` robots in ``path``; returns its description."""
    from formation_control.core.generator import generate_scenario, scenario_yaml

    doc = generate_scenario(seed, n, graph, harmonics)
    path.write_text(scenario_yaml(doc))
    return str(doc["description"])


def run(
    args, n: int, scenario: Path, out: Path, record: bool, domain: int, per_process: int = 1
) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    cmd = _demo() + [
        "--scenario",
        str(scenario),
        "--mode",
        "lockstep",
        "--duration",
        str(args.duration),
        "--out",
        str(out),
        "--robots-per-process",
        str(per_process),
    ]
    if not record:
        cmd.append("--no-record")
    if args.exec:
        cmd.append("--exec")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    timed_out = False
    try:
        stdout, stderr = proc.communicate(timeout=args.timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        proc.send_signal(signal.SIGINT)  # the demo stops its children and exits
        try:
            stdout, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
    total = time.monotonic() - t0
    row = {"n": n, "record": record, "k": per_process, "ok": False, "total": total}
    m = FINISHED.search(stdout)
    if proc.returncode != 0 or not m:
        got = PROGRESS.findall(stdout)
        why = (
            f"timeout after {args.timeout:g} s"
            if timed_out
            else f"rc={proc.returncode}: {(stderr.strip().splitlines() or ['?'])[-1]}"
        )
        row["why"] = why + (f" (sim time reached {float(got[-1]):.3f} s)" if got else "")
        return row
    sim, wall = float(m.group(1)), float(m.group(2))
    s = STARTUP.search(stdout)
    c = CPU.search(stdout)
    cpu = float(c.group(1)) if c else float("nan")
    startup = float(s.group(1)) if s else float("nan")
    startup_cpu = float(s.group(2)) if s and s.group(2) else float("nan")
    steps = sim * args.rate
    row.update(
        ok=True,
        sim=sim,
        wall=wall,
        rtf=sim / wall,
        startup=startup,
        cpu=cpu,
        startup_cpu=startup_cpu,
        # the run's own CPU: all of it minus what start-up had used by the first /clock
        ms_per_robot_step=1e3 * (cpu - startup_cpu) / (n * steps),
    )
    return row


def _line(row: dict) -> str:
    kind = "recorded" if row["record"] else "not recorded"
    head = f"N={row['n']:<3d} K={row['k']:<2d} {kind:<13s}"
    if not row["ok"]:
        return f"{head} NOT COMPLETED: {row['why']} (total {row['total']:.1f} s)"
    return (
        f"{head} completed  sim {row['sim']:5.2f} s  wall {row['wall']:7.2f} s  "
        f"RTF {row['rtf']:6.3f}  start-up {row['startup']:5.2f} s  "
        f"CPU {row['cpu']:6.1f} s (start-up {row['startup_cpu']:5.1f} s)  "
        f"{row['ms_per_robot_step']:6.3f} ms CPU/robot-step  (total {row['total']:.1f} s)"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="4,8,16,32", help="fleet sizes, comma-separated")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--graph", default="chords", help="graph kind of the generated fleets")
    ap.add_argument("--harmonics", type=int, default=1)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--only", choices=("record", "no-record"), default=None)
    ap.add_argument("--timeout", type=float, default=600.0, help="wall seconds per run")
    ap.add_argument("--domain", type=int, default=180, help="first ROS_DOMAIN_ID")
    ap.add_argument("--keep", action="store_true", help="keep the run directories")
    ap.add_argument(
        "--exec", action="store_true", help="formation_demo --exec (children exec'd, not forked)"
    )
    ap.add_argument(
        "--robots-per-process",
        default="1",
        metavar="K[,K...]",
        help="robots per robot process, comma-separated groupings to compare (default 1)",
    )
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--robots: expected numbers separated by commas, not {args.robots!r}")
    try:
        groupings = [int(x) for x in args.robots_per_process.split(",") if x.strip()]
    except ValueError:
        groupings = []
    if not groupings or min(groupings) < 1:
        ap.error(
            "--robots-per-process: expected integers >= 1 separated by commas, "
            f"not {args.robots_per_process!r}"
        )
    args.rate = 1000.0  # the generated scenarios' controller.rate
    base = Path(tempfile.mkdtemp(prefix="bench_scaling_"))
    variants = [v for v in (True, False) if args.only != ("no-record" if v else "record")]
    print(
        f"bench_scaling: lockstep, {args.duration:g} s simulated at {args.rate:g} Hz, "
        f"seed {args.seed}, {args.graph}, k = {args.harmonics}, {os.cpu_count()} CPUs, "
        f"timeout {args.timeout:g} s per run, runs in {base}"
    )
    print(f"load average at the start: {os.getloadavg()[0]:.2f}")
    rows = []
    domain = args.domain
    try:
        for n in sizes:
            scenario = base / f"scaling_{n}.yaml"
            try:
                what = write_scenario(scenario, args.seed, n, args.graph, args.harmonics)
            except ValueError as exc:
                print(f"N={n}: no scenario: {exc}")
                continue
            print(f"# {what}")
            for k in groupings:
                for record in variants:
                    out = base / f"n{n}_k{k}_{'rec' if record else 'norec'}"
                    row = run(args, n, scenario, out, record, domain, k)
                    domain += 1
                    print(_line(row) + f"  [load {os.getloadavg()[0]:.1f}]", flush=True)
                    rows.append(row)
                    if not args.keep:
                        shutil.rmtree(out, ignore_errors=True)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    done = [r for r in rows if r["ok"]]
    if done:
        print("\nN    K   recorded  RTF     start-up [s]  ms CPU/robot-step")
        for r in done:
            print(
                f"{r['n']:<4d} {r['k']:<3d} {'yes' if r['record'] else 'no':<9s} {r['rtf']:6.3f}  "
                f"{r['startup']:12.2f}  {r['ms_per_robot_step']:8.3f}"
            )
    return 0 if rows and all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
