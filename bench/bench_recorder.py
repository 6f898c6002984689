#!/usr/bin/env python3
"""Benchmark of ``formation_recorder``: messages/s it sustains and CPU per message.

One publisher process publishes ``--topics`` contract topics (robot_i
odom/control/disturbance/estimates, reliable) at ``--rate`` Hz each (0 = as fast
as it can) for ``--duration`` s; the recorder runs as ``python -m
formation_control.nodes.recorder`` in its own process.  The recorder's CPU time
is read from /proc before and after the publishing window (its idle cost is
measured first and subtracted).  After SIGINT the bag's message counts are
compared with what was published.

Also times the per-message work of the recorder callback in isolation
(BagRecorder direct write vs appending to a list) and of one checkpoint.

    PYTHONPATH=src/formation_control python bench/bench_recorder.py [--rate 1000] [--duration 5]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "formation_control"

PUBLISHER = r"""
import sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from nav_msgs.msg import Odometry
from geometry_msgs.msg import WrenchStamped
from std_msgs.msg import Float64MultiArray
topics, rate, duration = sys.argv[1].split(','), float(sys.argv[2]), float(sys.argv[3])
types = {'odom': (Odometry, 100), 'control': (WrenchStamped, 100),
         'disturbance': (WrenchStamped, 1000),
         'estimates': (Float64MultiArray, 100)}
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node('bench_publisher')
pubs, msgs = [], []
for t in topics:
    cls, depth = types[t.rsplit('/', 1)[1]]
    qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
    pubs.append(node.create_publisher(cls, t, qos))
    m = cls()
    if cls is Float64MultiArray:
        m.data = [0.0] * 8
    msgs.append(m)
t0 = time.monotonic()
while any(p.get_subscription_count() == 0 for p in pubs):
    if time.monotonic() - t0 > 30:
        sys.exit('recorder did not subscribe')
    time.sleep(0.01)
time.sleep(0.5)
print('START', flush=True)
start = time.monotonic()
k = 0
pairs = list(zip(pubs, msgs))
while True:
    now = time.monotonic()
    if now - start >= duration:
        break
    if rate > 0:
        due = start + k / rate
        if due > now:
            time.sleep(due - now)
    for p, m in pairs:
        if hasattr(m, 'header'):
            m.header.stamp.sec = k
        p.publish(m)
    k += 1
end = time.monotonic()
print('END', k, end - start, flush=True)
time.sleep(1.0)
"""


def cpu_seconds(pid: int) -> float:
    from formation_control.tools.process_group import process_cpu_seconds

    return process_cpu_seconds(pid)


def contract_topics(n: int) -> list[str]:
    kinds = ["odom", "control", "disturbance", "estimates"]
    return [f"/robot_{i // 4 + 1}/{kinds[i % 4]}" for i in range(n)]


def run_once(topics: list[str], rate: float, duration: float, executor: str, domain: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    tmp = Path(tempfile.mkdtemp(prefix="bench_rec_"))
    out = tmp / "bag"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "formation_control.nodes.recorder",
            "--ros-args",
            "-p",
            f"output:={out}",
            "-p",
            f"topics:=[{','.join(topics)}]",
            "-p",
            f"executor:={executor}",
            "--log-level",
            "warn",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(1.5)  # start-up
        c0, w0 = cpu_seconds(rec.pid), time.monotonic()
        time.sleep(1.0)
        idle = (cpu_seconds(rec.pid) - c0) / (time.monotonic() - w0)  # idle CPU fraction
        pub = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, ",".join(topics), str(rate), str(duration)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = pub.stdout.readline()
        if not line.startswith("START"):
            raise RuntimeError(f"publisher failed: {line}{pub.stderr.read()}")
        c_start, w_start = cpu_seconds(rec.pid), time.monotonic()
        end = pub.stdout.readline().split()
        rounds, pub_wall = int(end[1]), float(end[2])
        time.sleep(0.5)  # drain
        c_end, w_end = cpu_seconds(rec.pid), time.monotonic()
        pub.wait(timeout=30)
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=30)
        from rosbags.rosbag2 import Reader

        with Reader(out) as reader:
            received = sum(c.msgcount for c in reader.connections)
        published = rounds * len(topics)
        cpu = (c_end - c_start) - idle * (w_end - w_start)
        return {
            "published": published,
            "received": received,
            "pub_rate": published / pub_wall,
            "recv_rate": received / pub_wall,
            "cpu_s": cpu,
            "cpu_frac": cpu / pub_wall,
            "us_per_msg": 1e6 * cpu / max(received, 1),
            "idle_frac": idle,
        }
    finally:
        if rec.poll() is None:
            rec.kill()
        shutil.rmtree(tmp, ignore_errors=True)


def callback_costs(n: int = 100_000) -> dict:
    """Per-message cost of the recorder's callback work, outside DDS."""
    from rosbags.typesys import Stores, get_typestore

    sys.path.insert(0, str(SRC))
    from formation_control.bag.topics import contract_topic
    from formation_control.bag.writer import BagRecorder

    raw = b"\x00\x01\x00\x00" + bytes(728)  # an Odometry-sized CDR payload
    tmp = Path(tempfile.mkdtemp(prefix="bench_cb_"))
    try:
        bag = BagRecorder(tmp / "bag", typestore=get_typestore(Stores.ROS2_JAZZY))
        for t in contract_topics(20):
            bag.add_topic(t, *contract_topic(t))
        write = bag.writer_for("/robot_5/estimates")
        t0 = time.perf_counter()
        for _ in range(n):
            write(time.time_ns(), raw)
        direct = (time.perf_counter() - t0) / n
        buf: list = []
        t0 = time.perf_counter()
        for _ in range(n):
            buf.append((time.time_ns(), raw))
        append = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for ts_, r in buf:
            write(ts_, r)
        flush = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(20):
            bag.checkpoint()
        checkpoint = (time.perf_counter() - t0) / 20
        t0 = time.perf_counter()
        bag.close()
        close = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "direct_us": direct * 1e6,
        "append_us": append * 1e6,
        "flush_us": flush * 1e6,
        "checkpoint_s": checkpoint,
        "close_s": close,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--topics", type=int, default=20)
    ap.add_argument(
        "--rate", type=float, nargs="*", default=[1000.0, 0.0], help="Hz per topic; 0 = flat out"
    )
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--executor", nargs="*", default=["events", "single"])
    ap.add_argument("--domain", type=int, default=150 + os.getpid() % 50)
    args = ap.parse_args()

    cb = callback_costs()
    print(
        f"callback work (no DDS): direct BagRecorder write {cb['direct_us']:.2f} us/msg; "
        f"list append {cb['append_us']:.2f} us/msg + later flush {cb['flush_us']:.2f} us/msg; "
        f"checkpoint (flush + metadata.yaml, 20 topics) {cb['checkpoint_s'] * 1e3:.1f} ms; "
        f"close {cb['close_s'] * 1e3:.0f} ms for {100_000} msgs"
    )
    topics = contract_topics(args.topics)
    print(f"{len(topics)} topics, {os.cpu_count()} cores, {args.duration:.0f} s per run")
    print(
        f"{'executor':>8} {'rate/topic':>10} {'published':>9} {'recorded':>9} {'pub msg/s':>10} "
        f"{'rec msg/s':>10} {'rec CPU':>8} {'us/msg':>7} {'lost':>6}"
    )
    for executor in args.executor:
        for rate in args.rate:
            r = run_once(topics, rate, args.duration, executor, args.domain)
            rate_s = "max" if rate == 0 else f"{rate:.0f} Hz"
            lost = r["published"] - r["received"]
            print(
                f"{executor:>8} {rate_s:>10} {r['published']:>9} "
                f"{r['received']:>9} {r['pub_rate']:>10.0f} {r['recv_rate']:>10.0f} "
                f"{100 * r['cpu_frac']:>7.0f}% {r['us_per_msg']:>7.1f} {lost:>6}",
                flush=True,
            )


if __name__ == "__main__":
    main()
