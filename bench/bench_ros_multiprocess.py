#!/usr/bin/env python3
"""Benchmark of the multi-process ROS run (the ``formation_demo`` layout).

Runs ``formation_demo`` (one process per robot, the exosystem, the supervisor and,
unless ``--no-record``, the recorder) for the paper scenario in lockstep, with and
without the recorder, and prints simulated time, wall time of the run (start of
the children to the supervisor/recorder exit, i.e. without the analysis),
real-time factor and control steps per second, and the start-up (the children
launched to the first ``/clock``) with the children's CPU time by then.

``--per-process`` also prints each child's CPU time (utime + stime from
``/proc/PID/stat``, polled every 0.2 s, start-up included), e.g. the recorder's
share of a recorded run.

``--robots-per-process K`` passes ``formation_demo --robots-per-process K`` (K
robots' node pairs in one process each, the same topics and bag).

``--exec`` passes ``formation_demo --exec`` (each child an exec of its executable, as
``ros2 run`` starts it, instead of a fork of the demo with the node modules loaded).

``--profile robot_1`` also runs that child under cProfile
(``FORMATION_DEMO_PROFILE``, see ``tools/demo.py``) and prints its top functions.

    source scripts/env.sh
    ROS_DOMAIN_ID=140 python bench/bench_ros_multiprocess.py [--duration 40] [--per-process]
        [--profile robot_1] [--robots-per-process K] [--exec]

Each variant gets its own ``ROS_DOMAIN_ID`` (100..149) unless one is set, and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FINISHED = re.compile(r"run finished: ([0-9.]+) s simulated in ([0-9.]+) s wall")
CPU = re.compile(r"CPU of the children: ([0-9.]+) s")
STARTUP = re.compile(
    r"startup ([0-9.]+) s before the first /clock(?:, the children's CPU by then ([0-9.]+) s)?"
)


def _demo() -> list[str]:
    exe = shutil.which("formation_demo")
    if exe:
        return [exe]
    return [
        sys.executable,
        "-c",
        "import sys; from formation_control.tools.demo import main; sys.exit(main())",
    ]


def run_variant(
    label: str, args, out: Path, extra: list[str], env_extra: dict, domain: int
) -> dict:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(domain))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.update(env_extra)
    cmd = _demo() + [
        "--mode",
        args.mode,
        "--duration",
        str(args.duration),
        "--out",
        str(out),
        "--quiet",
    ]
    if args.scenario:
        cmd += ["--scenario", args.scenario]
    if args.rate:
        cmd += ["--rate", str(args.rate)]
    if args.robots_per_process != 1:
        cmd += ["--robots-per-process", str(args.robots_per_process)]
    if args.exec:
        cmd += ["--exec"]
    cmd += extra
    t0 = time.monotonic()
    if args.per_process:
        proc, per_child = _run_polled(cmd, env, args.timeout, out / "pids.json")
    else:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
        per_child = {}
    total = time.monotonic() - t0
    m = FINISHED.search(proc.stdout)
    if proc.returncode != 0 or not m:
        print(
            f"{label}: FAILED rc={proc.returncode}: "
            f"{(proc.stderr.strip().splitlines() or ['?'])[-1]}"
        )
        return {}
    sim, wall = float(m.group(1)), float(m.group(2))
    rate = args.rate or _scenario_rate(args.scenario)
    steps = sim * rate
    cpu_m = CPU.search(proc.stdout)
    cpu = float(cpu_m.group(1)) if cpu_m else float("nan")
    st_m = STARTUP.search(proc.stdout)
    startup = float(st_m.group(1)) if st_m else float("nan")
    startup_cpu = float(st_m.group(2)) if st_m and st_m.group(2) else float("nan")
    row = {
        "label": label,
        "sim": sim,
        "wall": wall,
        "total": total,
        "rtf": sim / wall,
        "steps_s": steps / wall,
        "cpu": cpu,
        "startup": startup,
        "startup_cpu": startup_cpu,
    }
    print(
        f"{label:<22s} sim {sim:7.2f} s  wall {wall:8.2f} s  RTF {sim / wall:6.3f}  "
        f"{steps / wall:8.1f} steps/s  CPU {cpu:6.1f} s = {1e3 * cpu / steps:5.2f} ms/step "
        f"(start-up included; total incl. start-up+analysis {total:.1f} s)"
    )
    print(
        f"{'':<22s} start-up (launch to the first /clock) {startup:.2f} s, "
        f"the children's CPU by then {startup_cpu:.2f} s"
    )
    for name, seconds in sorted(per_child.items(), key=lambda kv: -kv[1]):
        print(f"    {name:<20s} CPU {seconds:6.2f} s = {1e3 * seconds / steps:5.3f} ms/step")
    return row


def _proc_table() -> dict[int, tuple[int, float]]:
    """pid -> (parent pid, CPU seconds) of every process."""
    from formation_control.tools.process_group import process_stat

    tick = os.sysconf("SC_CLK_TCK")
    table = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = process_stat(int(entry))
            except OSError:
                continue
            table[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    return table


def _child_name(pid: int) -> str:
    """The demo's name of a child: the robot's namespace, or its robots joined as the demo
    names a process of several (``robot_1+robot_2``), else the executable."""
    from formation_control.contract.processes import GROUP_SEPARATOR

    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = [a.decode() for a in f.read().split(b"\0") if a]
    except OSError:
        return "?"
    for a in argv:
        if a.startswith("__ns:="):
            return a[6:].strip("/")
        if a.startswith("robots:="):
            return GROUP_SEPARATOR.join(n.strip() for n in a[8:].split(",") if n.strip())
    exe = next((Path(a).name for a in argv if "formation_" in a), None)
    return exe.replace("formation_", "") if exe else Path(argv[0]).name if argv else "?"


def _demo_names(pids_file: Path) -> dict[int, str]:
    """The demo's names of its children, by pid (its ``pids.json``, once written): a
    child forked from the demo has the demo's command line."""
    try:
        table = json.loads(pids_file.read_text())
    except (OSError, ValueError):
        return {}
    return {int(pid): name for name, pid in table.items() if name not in ("demo", "pgid")}


def _run_polled(cmd: list[str], env: dict, timeout: float, pids_file: Path):
    """Run ``cmd`` like ``subprocess.run`` while polling its descendants' CPU time; the
    last figure seen of each (a child's CPU up to its last poll before it exits)."""
    import threading

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[int, tuple[str, float]] = {}
    done = threading.Event()

    def poll() -> None:
        while not done.is_set():
            table = _proc_table()
            family = {proc.pid}
            for pid, (ppid, _) in sorted(table.items()):
                if ppid in family:
                    family.add(pid)
            names = _demo_names(pids_file)
            for pid in family - {proc.pid}:
                if pid in table:
                    name = names.get(pid) or _child_name(pid)  # "?" once it exited: keep it
                    if name == "?" and pid in seen:
                        name = seen[pid][0]
                    seen[pid] = (name, table[pid][1])
            done.wait(0.2)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        done.set()
        poller.join()
    per_child: dict[str, float] = {}
    for name, seconds in seen.values():
        per_child[name] = per_child.get(name, 0.0) + seconds
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), per_child


def _scenario_rate(path: str | None) -> float:
    from formation_control.core.scenario import load_scenario
    from formation_control.tools.demo import default_scenario

    return float(load_scenario(path or default_scenario()).rate)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=None)
    ap.add_argument("--mode", default="lockstep")
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--only", choices=("record", "no-record"), default=None)
    ap.add_argument("--per-process", action="store_true", help="print each child's CPU time")
    ap.add_argument(
        "--profile",
        default=os.environ.get("FORMATION_DEMO_PROFILE", ""),
        help="child name(s) to run under cProfile, e.g. robot_1",
    )
    ap.add_argument(
        "--robots-per-process", type=int, default=1, metavar="K", help="robots per process"
    )
    ap.add_argument(
        "--exec", action="store_true", help="formation_demo --exec (children exec'd, not forked)"
    )
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--timeout", type=float, default=3600.0)
    ap.add_argument("--keep", action="store_true", help="keep the run directories")
    args = ap.parse_args(argv)

    base = Path(tempfile.mkdtemp(prefix="bench_ros_mp_"))
    domain = 100 + os.getpid() % 50
    print(
        f"bench: {args.mode}, {args.duration:g} s simulated, {os.cpu_count()} CPUs, "
        f"{args.robots_per_process} robot(s) per process, runs in {base}"
    )
    variants = [("with recorder", [], "record"), ("without recorder", ["--no-record"], "no-record")]
    rows = []
    for i, (label, extra, key) in enumerate(variants):
        if args.only and args.only != key:
            continue
        env_extra = {"FORMATION_DEMO_PROFILE": args.profile} if args.profile else {}
        rows.append(run_variant(label, args, base / key, extra, env_extra, 100 + (domain + i) % 50))
    if args.profile:
        for key in ("record", "no-record"):
            for name in args.profile.split(","):
                prof = base / key / "logs" / f"{name}.prof"
                if prof.exists():
                    print(f"\n--- cProfile of {name} ({key}), top {args.top} by cumulative time")
                    pstats.Stats(str(prof)).strip_dirs().sort_stats("cumulative").print_stats(
                        args.top
                    )
                    print(f"--- top {args.top} by own time")
                    pstats.Stats(str(prof)).strip_dirs().sort_stats("tottime").print_stats(args.top)
                    break
            else:
                continue
            break
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0 if all(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
