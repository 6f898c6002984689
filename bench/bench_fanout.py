#!/usr/bin/env python3
"""What each reader of a topic costs its publisher and itself (per message, by process).

One writer process publishes serialized nav_msgs/Odometry (the size of a robot's
``/robot_i/odom``) at ``--rate`` messages per second for ``--seconds`` to R reader
processes, for each R of ``--readers``: reliable, keep-last 1000, rclpy's
EventsExecutor, raw subscriptions, the package's Fast DDS profile, localhost
discovery, ``SCHED_BATCH`` like ``formation_demo``'s lockstep children.  It prints
the CPU the writer's thread spends inside ``publish()`` (the synchronous write to
every reader's shared-memory port), the writer process's CPU per message (all its
threads, the pacing included) and the readers' CPU per delivery, each measured
over the publishing or receiving window only (start-up excluded), and whether
every reader got every message.  The difference between two R is what one more reader of a per-step
topic, e.g. the recorder, costs.

    source scripts/env.sh
    python bench/bench_fanout.py [--readers 0,1,2,4] [--rate 2000] [--seconds 5] [--domain 175]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, os, resource, sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from formation_control.nodes import conversions as cv

role, readers, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
total = int(rate * seconds)
os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
rclpy.init()
node = rclpy.create_node(f"fanout_{role}_{os.getpid()}")
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
ex = EventsExecutor()
ex.add_node(node)

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

if role == "writer":
    pub = node.create_publisher(Odometry, "/fanout/odom", qos)
    codec = cv.OdomCodec("world", "robot_1/base_link")
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() < readers and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    time.sleep(1.0)  # the readers' side of the match
    c0, t0, in_publish = cpu(), time.monotonic(), 0.0
    for k in range(total):
        data = codec.state(k, 1000.0, (0.1 * k, 0.2, 0.3), (0.4, 0.5))
        p0 = time.thread_time()
        pub.publish(data)
        in_publish += time.thread_time() - p0
        wait = t0 + (k + 1) / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    c1, t1 = cpu(), time.monotonic()
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))  # the readers got it all
    report = {"role": role, "cpu": c1 - c0, "publish": in_publish, "wall": t1 - t0, "sent": total}
    print(json.dumps(report), flush=True)
else:
    got = [0, 0.0, 0.0]
    def on_msg(raw):
        if got[0] == 0:
            got[1] = cpu()
        got[0] += 1
        if got[0] == total:
            got[2] = cpu()
    node.create_subscription(Odometry, "/fanout/odom", on_msg, qos, raw=True)
    deadline = time.monotonic() + 60 + seconds + 20
    while got[0] < total and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.1)
    c = (got[2] or cpu()) - got[1]
    print(json.dumps({"role": role, "cpu": c, "received": got[0]}), flush=True)
node.destroy_node()
rclpy.shutdown()
os._exit(0)
"""


def run(readers: int, rate: float, seconds: float, env: dict) -> dict:
    args = [str(readers), str(rate), str(seconds)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, "reader", *args],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(readers)
    ]
    procs.append(
        subprocess.Popen(
            [sys.executable, "-c", CHILD, "writer", *args],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
    )
    out = []
    for p in procs:
        try:
            stdout, _ = p.communicate(timeout=120 + seconds)
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, _ = p.communicate()
        lines = [json.loads(x) for x in stdout.splitlines() if x.startswith("{")]
        out += lines or [{"role": "stuck"}]
    writer = next((x for x in out if x["role"] == "writer"), None)
    got = [x for x in out if x["role"] == "reader"]
    return {
        "readers": readers,
        "writer": writer,
        "got": got,
        "stuck": sum(x["role"] == "stuck" for x in out),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--readers", default="0,1,2,4", help="reader counts, comma separated")
    ap.add_argument("--rate", type=float, default=2000.0, help="messages per second")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--domain", type=int, default=175)
    args = ap.parse_args()
    try:
        counts = [int(x) for x in args.readers.split(",")]
    except ValueError:
        print(f"bench_fanout: --readers must be integers separated by commas, not {args.readers!r}")
        return 2
    env = dict(
        os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"
    )
    print(
        f"bench_fanout: {args.rate:g} msg/s for {args.seconds:g} s, readers {counts}, "
        f"domain {args.domain}"
    )
    print(
        f"{'readers':>7} {'in publish() µs':>16} {'writer µs/message':>18} "
        f"{'reader µs/delivery':>19} {'all received':>13}"
    )
    for r in counts:
        res = run(r, args.rate, args.seconds, env)
        w = res["writer"]
        if w is None:
            print(f"{r:>7} {'writer stuck':>16}")
            continue
        in_pub = 1e6 * w["publish"] / w["sent"]
        per_pub = 1e6 * w["cpu"] / w["sent"]
        per_del = (
            sum(1e6 * x["cpu"] / max(1, x["received"]) for x in res["got"]) / len(res["got"])
            if res["got"]
            else float("nan")
        )
        complete = all(x["received"] == w["sent"] for x in res["got"]) and not res["stuck"]
        print(f"{r:>7} {in_pub:>16.1f} {per_pub:>18.1f} {per_del:>19.1f} {str(complete):>13}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
