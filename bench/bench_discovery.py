#!/usr/bin/env python3
"""How many participants a fleet of bare rclpy processes on this host discovers.

Starts ``--processes`` processes at once (one node each, localhost discovery,
its own ``ROS_DOMAIN_ID``), lets every one spin until ``--seconds`` after the
launch and prints how many nodes each saw then (``get_node_names``), and when,
after the launch, the last of them first saw all.  A process that does not
finish within 30 s after that is killed and counted as stuck.  Before the launch
the shared-memory files of dead participants are removed (``tools/fastdds_shm.py``).
``--profile package`` gives every process the package's Fast DDS profile;
``--profile fleet`` the copy that ``formation_demo`` hands a fleet of that size
(``contract/discovery.py``: the announcements also reach the participant indices
from 32 on).  With more than 32 processes and the package
profile, the processes that took the indices from 32 on see only the first 32
and themselves.

    source scripts/env.sh
    python bench/bench_discovery.py --processes 36 --profile package
    python bench/bench_discovery.py --processes 36 --profile fleet
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections import Counter

from formation_control.contract.discovery import FASTDDS_PROFILE, fleet_profile_environment
from formation_control.tools.fastdds_shm import clean_zombie_shm

_CHILD = """
import os, sys, time
import rclpy
n, launch, end = int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
rclpy.init()
node = rclpy.create_node("discovery_probe_" + sys.argv[1])
full = None
while time.time() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
    if full is None and len(node.get_node_names()) >= n:
        full = time.time() - launch
print(len(node.get_node_names()), -1.0 if full is None else full, flush=True)
os._exit(0)  # not rclpy's shutdown: a participant of many may hang in it (Fast-DDS#6513)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--processes", type=int, default=36)
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="wall seconds from the launch to the count"
    )
    ap.add_argument("--profile", choices=("package", "fleet"), default="fleet")
    ap.add_argument("--domain", type=int, default=170)
    args = ap.parse_args(argv)
    if not 2 <= args.processes <= 200 or args.seconds <= 0:
        ap.error("--processes must be 2-200 and --seconds positive")
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if args.profile == "fleet":
        env.update(fleet_profile_environment(args.processes, env)[0])
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    print(
        f"bench_discovery: {args.processes} processes, {args.seconds:g} s, domain {args.domain}, "
        f"profile {env['FASTRTPS_DEFAULT_PROFILES_FILE']}"
    )
    clean_zombie_shm()
    cmd = [sys.executable, "-c", _CHILD]
    launch = time.time()
    end = launch + args.seconds
    procs = [
        subprocess.Popen(
            cmd + [str(i), str(args.processes), repr(launch), repr(end)],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(args.processes)
    ]
    seen, full, stuck = [], [], 0
    for p in procs:
        try:
            out = p.communicate(timeout=max(1.0, end + 30.0 - time.time()))[0].split()
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            stuck += 1
            continue
        if len(out) == 2:
            seen.append(int(out[0]))
            full.append(float(out[1]))
    counts = Counter(seen)
    print("nodes seen at the end: " + ", ".join(f"{k} by {v}" for k, v in sorted(counts.items())))
    done = sorted(t for t in full if t >= 0)
    print(
        f"saw all {args.processes}: {len(done)} of {len(procs)} processes"
        + (f", the last {done[-1]:.2f} s after the launch" if done else "")
        + (f"; {stuck} stuck (killed)" if stuck else "")
    )
    return 0 if len(done) == len(procs) else 1


if __name__ == "__main__":
    sys.exit(main())
