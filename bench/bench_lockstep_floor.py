#!/usr/bin/env python3
"""The floor of the lockstep message pattern: the robots' graph traffic with no math.

Starts one process per robot of a scenario (default: the paper's four) that
exchange exactly the lockstep messages of ``formation_robot`` per step — its
odometry to the plants that own an edge with it, each owned edge to the other
end — as serialized nav_msgs/Odometry over reliable DDS, with rclpy's
EventsExecutor, the package's Fast DDS profile and, like ``formation_demo``'s
lockstep children, ``SCHED_BATCH``; nothing is computed.  It prints steps per
second, i.e. the real-time factor at 1 kHz that the ROS plumbing alone allows
on this machine, and the CPU it costs per step.

``--listener`` adds one process that subscribes to every one of those topics
like the recorder (raw, reliable, EventsExecutor) and does nothing with the
messages: the robots' CPU with and without it is what one more reader of
every per-step topic costs the publishers, and the listener's own CPU what
taking the deliveries costs a reader.

    source scripts/env.sh
    python bench/bench_lockstep_floor.py [--steps 10000] [--scenario FILE] [--listener]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import os, struct, sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from formation_control.core.scenario import load_scenario

sc = load_scenario(sys.argv[1]); i = int(sys.argv[2]); K = int(sys.argv[3])
g = sc.graph
owned = [(l, int(g.negative[l])) for l in range(g.n_edges) if int(g.positive[l]) == i]
foreign = [l for l in range(g.n_edges) if int(g.negative[l]) == i]
readers_of_mine = sorted({int(g.positive[l]) for l in foreign})
rclpy.init()
node = rclpy.create_node(f"floor_{i}")
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
template = bytearray(serialize_message(Odometry()))
def msg(k):
    b = bytearray(template); struct.pack_into("<iI", b, 4, k // 1000, (k % 1000) * 1000000)
    return bytes(b)
def step_of(b):
    s, n = struct.unpack_from("<iI", b, 4); return s * 1000 + n // 1000000
pub_odom = node.create_publisher(Odometry, f"/floor/odom_{i}", qos)
pub_edge = {l: node.create_publisher(Odometry, f"/floor/edge_{l}", qos) for l, _ in owned}
nbr = {j: set() for _, j in owned}
edges = {l: set() for l in foreign}
state = {"k": 0, "edges_done": False}
done = [False]
def progress():
    while not done[0]:
        k = state["k"]
        if not state["edges_done"]:
            if all(k in nbr[j] for _, j in owned):
                for l, _ in owned:
                    pub_edge[l].publish(msg(k))
                for j in nbr: nbr[j].discard(k)
                state["edges_done"] = True
            else:
                return
        if all(k in edges[l] for l in foreign):
            for l in foreign: edges[l].discard(k)
            if k == K:
                done[0] = True; return
            state["k"] = k + 1; state["edges_done"] = False
            pub_odom.publish(msg(k + 1))
        else:
            return
def got(buf, b):
    buf.add(step_of(b))
    progress()
for _, j in owned:
    node.create_subscription(
        Odometry, f"/floor/odom_{j}", lambda b, j=j: got(nbr[j], b), qos, raw=True
    )
for l in foreign:
    node.create_subscription(
        Odometry, f"/floor/edge_{l}", lambda b, l=l: got(edges[l], b), qos, raw=True
    )
ex = EventsExecutor(); ex.add_node(node)
need = [(pub_odom, len(readers_of_mine))] + [(p, 1) for p in pub_edge.values()]
t0 = time.monotonic()
while not all(p.get_subscription_count() >= n for p, n in need) and time.monotonic() - t0 < 30:
    ex.spin_once(timeout_sec=0.01)
time.sleep(1.0)
for _ in range(50): ex.spin_once(timeout_sec=0.005)
print("READY", flush=True)
sys.stdin.readline()
t0 = time.perf_counter(); c0 = time.process_time()
pub_odom.publish(msg(0))
while not done[0]:
    ex.spin_once(timeout_sec=1.0)
print(f"DONE {time.perf_counter() - t0:.4f} {time.process_time() - c0:.4f}", flush=True)
time.sleep(1.0)
"""

LISTENER = r"""
import sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from formation_control.core.scenario import load_scenario

sc = load_scenario(sys.argv[1]); K = int(sys.argv[2])
rclpy.init()
node = rclpy.create_node("floor_listener")
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
topics = [f"/floor/odom_{i}" for i in range(sc.n_robots)]
topics += [f"/floor/edge_{l}" for l in range(sc.graph.n_edges)]
count = [0]
def got(b):
    count[0] += 1
subs = [node.create_subscription(Odometry, t, got, qos, raw=True) for t in topics]
ex = EventsExecutor(); ex.add_node(node)
t0 = time.monotonic()
while not all(s.get_publisher_count() for s in subs) and time.monotonic() - t0 < 30:
    ex.spin_once(timeout_sec=0.01)
time.sleep(1.0)
for _ in range(50): ex.spin_once(timeout_sec=0.005)
print("READY", flush=True)
sys.stdin.readline()
c0 = time.process_time()
expected = len(topics) * (K + 1)
while count[0] < expected:
    ex.spin_once(timeout_sec=1.0)
print(f"DONE {count[0]} {time.process_time() - c0:.4f}", flush=True)
time.sleep(1.0)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(REPO / "config" / "paper_scenario.yaml"))
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--no-batch", action="store_true", help="default scheduling policy")
    ap.add_argument("--listener", action="store_true", help="one more reader of every topic")
    args = ap.parse_args(argv)
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(args.scenario)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    def batch():
        if not args.no_batch:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))

    kids = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, args.scenario, str(i), str(args.steps)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            preexec_fn=batch,
        )
        for i in range(sc.n_robots)
    ]
    if args.listener:
        kids.append(
            subprocess.Popen(
                [sys.executable, "-c", LISTENER, args.scenario, str(args.steps)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                env=env,
                preexec_fn=batch,
            )
        )
    try:
        for p in kids:
            if p.stdout.readline().strip() != "READY":
                print("bench_lockstep_floor: a child failed to start", file=sys.stderr)
                return 1
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        for p in kids:
            p.stdin.write("go\n")
            p.stdin.flush()
        done = [p.stdout.readline().split() for p in kids]
        for p in kids:
            p.wait(timeout=30)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        for p in kids:
            if p.poll() is None:
                p.kill()
    robots = done[: sc.n_robots]
    wall = max(float(d[1]) for d in robots)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    robots_cpu = sum(float(d[2]) for d in robots)  # each robot's own, from go to its end
    g = sc.graph
    n_msgs = sc.n_robots + g.n_edges  # writes per step
    deliveries = 2 * g.n_edges  # odom to the owning plant + edge to the other end
    print(
        f"lockstep floor: {sc.n_robots} robot processes, {g.n_edges} edges, "
        f"{n_msgs} writes / {deliveries} deliveries per step, {os.cpu_count()} CPUs, "
        f"{'SCHED_BATCH' if not args.no_batch else 'default policy'}"
    )
    print(
        f"  {args.steps} steps in {wall:.2f} s: {args.steps / wall:.0f} steps/s "
        f"(RTF {args.steps / wall / sc.rate:.2f} at {sc.rate:g} Hz), "
        f"CPU {1e6 * cpu / args.steps:.0f} us per step (whole fleet, incl. shutdown)"
    )
    print(f"  the robot processes: {1e6 * robots_cpu / args.steps:.0f} us per step")
    if args.listener:
        got, listener_cpu = int(done[-1][1]), float(done[-1][2])
        per = got / args.steps
        print(
            f"  the listener: {got} messages ({per:.0f} per step), "
            f"{1e6 * listener_cpu / args.steps:.0f} us per step = "
            f"{1e6 * listener_cpu / max(got, 1):.1f} us per message"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
