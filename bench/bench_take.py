#!/usr/bin/env python3
"""What a reader pays per delivery: rclpy's EventsExecutor callback vs draining by timer.

One publisher process writes ``--topics`` serialized nav_msgs/Odometry topics at
``--rate`` Hz each (reliable, keep-last 1000, like the per-step topics); one reader
process takes them either as the recorder does (``events``: a ``raw=True``
subscription per topic, a callback per message from the EventsExecutor) or
(``drain``) from subscriptions the executor does not see, emptied every
``--period`` s by a timer (``take_message`` until none is left).  It prints the
reader's CPU (utime + stime of the whole process, DDS threads included) per
message over ``--duration`` s of publishing.  The two variants alternate.

    source scripts/env.sh
    python bench/bench_take.py [--topics 18] [--rate 1000] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = r"""
import os, sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
role, n_topics = sys.argv[1], int(sys.argv[2])
rate, duration, period = (float(a) for a in sys.argv[3:6])
rclpy.init()
node = rclpy.create_node("take_" + role)
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
topics = [f"/take/t{i}" for i in range(n_topics)]
def cpu():
    f = open(f"/proc/{os.getpid()}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
if role == "pub":
    from rclpy.serialization import serialize_message
    pubs = [node.create_publisher(Odometry, t, qos) for t in topics]
    raw = serialize_message(Odometry())
    while not all(p.get_subscription_count() for p in pubs):
        time.sleep(0.01)
    time.sleep(1.0)
    print("START", flush=True)
    t0, k = time.monotonic(), 0
    while time.monotonic() - t0 < duration:
        due = t0 + k / rate
        if due > time.monotonic():
            time.sleep(max(0.0, due - time.monotonic()))
        for p in pubs:
            p.publish(raw)
        k += 1
    print(f"END {k}", flush=True)
    sys.stdin.readline()
    sys.exit(0)
got = [0]
def on_msg(raw):
    got[0] += 1
if role == "events":
    subs = [node.create_subscription(Odometry, t, on_msg, qos, raw=True) for t in topics]
    matched = lambda: all(s.get_publisher_count() for s in subs)
else:
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.type_support import check_is_valid_msg_type
    check_is_valid_msg_type(Odometry)
    handles = []
    for t in topics:
        with node.handle:
            handles.append(_rclpy.Subscription(node.handle, Odometry, t, qos.get_c_qos_profile()))
    def drain():
        for h in handles:
            while (m := h.take_message(Odometry, True)) is not None:
                on_msg(m[0])
    node.create_timer(period, drain)
    matched = lambda: node.count_publishers(topics[-1]) > 0
ex = EventsExecutor()
ex.add_node(node)
while not matched():
    ex.spin_once(timeout_sec=0.05)
print("READY", flush=True)
sys.stdin.readline()
c0 = cpu()
t0 = time.monotonic()  # the publishing window and 1 s to take the last messages
while time.monotonic() - t0 < duration + 1.0:
    ex.spin_once(timeout_sec=0.05)
print(f"RESULT {got[0]} {cpu() - c0:.3f}", flush=True)
"""


def run(variant: str, args, env: dict) -> tuple[int, float, int]:
    common = [str(args.topics), str(args.rate), str(args.duration), str(args.period)]
    reader = subprocess.Popen(
        [sys.executable, "-c", CHILD, variant, *common],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    pub = subprocess.Popen(
        [sys.executable, "-c", CHILD, "pub", *common],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert reader.stdout.readline().strip() == "READY"
        assert pub.stdout.readline().strip() == "START"
        # the reader's CPU counts from the start of publishing
        reader.stdin.write("GO\n")
        reader.stdin.flush()
        rounds = int(pub.stdout.readline().split()[1])
        pub.stdin.write("\n")
        pub.stdin.flush()
        out = reader.communicate(timeout=args.duration + 30)[0].split()
        i = out.index("RESULT")
        return int(out[i + 1]), float(out[i + 2]), rounds * args.topics
    finally:
        for p in (reader, pub):
            if p.poll() is None:
                p.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--topics", type=int, default=18)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--period", type=float, default=0.01, help="drain timer period [s]")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"{args.topics} topics at {args.rate:g} Hz, {args.duration:g} s, {os.cpu_count()} CPUs")
    for _ in range(args.rounds):
        for variant in ("events", "drain"):
            got, cpu, sent = run(variant, args, env)
            print(
                f"  {variant:<6s} {got}/{sent} messages, reader CPU {cpu:.2f} s = "
                f"{1e6 * cpu / max(got, 1):.1f} us per message", flush=True
            )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
