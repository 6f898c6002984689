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

``--exosystem`` adds the disturbance traffic that a run cannot do without: one
process that publishes each robot's serialized WrenchStamped per step, at most
``window`` (200) steps ahead of robot 0, which reports its step every 50 steps
(like the supervisor's ``/clock``); a robot takes step k only once it holds
its sample k.  ``--write`` makes every process append each message it
publishes (robots: odometry and edges; the exosystem: its samples) to a file
of its own, a 16-byte record header and the CDR bytes: a lower bound of what
recording in the publishing processes costs them, without the recorder's
deliveries.  ``--exosystem --write`` is thus the floor of a recorded run of
the same topics with every message recorded where it is published.
``--kernel`` adds each robot's control law and plant step of that step
(``RobotKernel.output``, ``update`` with adaptation on, ``plant_step``, on the
robot's own scenario; its inputs are fixed, not the messages'): the floor of a
run that computes what the nodes must compute, without the rest of a node.

    source scripts/env.sh
    python bench/bench_lockstep_floor.py [--steps 10000] [--scenario FILE] [--listener]
                                         [--exosystem] [--write] [--kernel]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: what every child shares: ``handshake`` (once ``matched()``, or after 30 s, and a
#: settling second, it says READY and waits for the parent's go on stdin),
#: ``stamped`` (a serialized message with step k's stamp) and ``record`` (the
#: ``--write`` file's record: a 16-byte header and the CDR bytes)
HANDSHAKE = r"""
import struct, sys, time
def stamped(template, k):
    b = bytearray(template); struct.pack_into("<iI", b, 4, k // 1000, (k % 1000) * 1000000)
    return bytes(b)
_header = struct.Struct("<HxxIQ")
def record(out, topic, b, k):
    out.write(_header.pack(topic, len(b), k)); out.write(b)
def handshake(ex, matched):
    t0 = time.monotonic()
    while not matched() and time.monotonic() - t0 < 30:
        ex.spin_once(timeout_sec=0.01)
    time.sleep(1.0)
    for _ in range(50): ex.spin_once(timeout_sec=0.005)
    print("READY", flush=True)
    sys.stdin.readline()
"""

CHILD = r"""
import os, struct, sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import UInt32
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from formation_control.core.scenario import load_scenario

sc = load_scenario(sys.argv[1]); i = int(sys.argv[2]); K = int(sys.argv[3])
exo = sys.argv[4] == "1"; out = open(sys.argv[5], "wb") if sys.argv[5] != "-" else None
g = sc.graph
compute = None
if sys.argv[6] == "1":
    from formation_control.core.group import RobotGroup
    from formation_control.core.kernel import RobotKernel
    group = RobotGroup(sc, [i]); kernel = RobotKernel(group)
    law = {"state": RobotKernel.state_of(group.initial_controller())}
    def compute():
        st = law["state"]
        o = kernel.output(st, (0.1, 0.05), 0.3, (0.01, 0.02), (0.001, 0.002))
        law["state"] = kernel.update(st, o, 1e-3, True)
        kernel.plant_step((0.1, 0.2, 0.3), (0.1, 0.05), o.u, (0.1, 0.1), (0.1, 0.1), 1e-3, False)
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
    return stamped(template, k)
def step_of(b):
    s, n = struct.unpack_from("<iI", b, 4); return s * 1000 + n // 1000000
def publish(pub, topic, b, k):
    pub.publish(b)
    if out is not None:
        record(out, topic, b, k)
pub_odom = node.create_publisher(Odometry, f"/floor/odom_{i}", qos)
pub_edge = {l: node.create_publisher(Odometry, f"/floor/edge_{l}", qos) for l, _ in owned}
pub_progress = node.create_publisher(UInt32, "/floor/progress", qos) if exo and i == 0 else None
nbr = {j: set() for _, j in owned}
edges = {l: set() for l in foreign}
wrench = set()
state = {"k": 0, "edges_done": False}
done = [False]
def progress():
    while not done[0]:
        k = state["k"]
        if not state["edges_done"]:
            if all(k in nbr[j] for _, j in owned):
                for l, _ in owned:
                    publish(pub_edge[l], 100 + l, msg(k), k)
                for j in nbr: nbr[j].discard(k)
                state["edges_done"] = True
            else:
                return
        if all(k in edges[l] for l in foreign) and (not exo or k in wrench):
            for l in foreign: edges[l].discard(k)
            wrench.discard(k)
            if k == K:
                done[0] = True; return
            if compute is not None:
                compute()
            state["k"] = k + 1; state["edges_done"] = False
            publish(pub_odom, i, msg(k + 1), k + 1)
            if pub_progress is not None and (k + 1) % 50 == 0:
                pub_progress.publish(UInt32(data=k + 1))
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
if exo:
    node.create_subscription(
        WrenchStamped, f"/floor/wrench_{i}", lambda b: got(wrench, b), qos, raw=True
    )
ex = EventsExecutor(); ex.add_node(node)
need = [(pub_odom, len(readers_of_mine))] + [(p, 1) for p in pub_edge.values()]
if pub_progress is not None:
    need.append((pub_progress, 1))
handshake(ex, lambda: all(p.get_subscription_count() >= n for p, n in need))
t0 = time.perf_counter(); c0 = time.process_time()
pub_odom.publish(msg(0))
while not done[0]:
    ex.spin_once(timeout_sec=1.0)
if out is not None:
    out.close()
print(f"DONE {time.perf_counter() - t0:.4f} {time.process_time() - c0:.4f}", flush=True)
time.sleep(1.0)
"""

EXOSYSTEM = r"""
import sys, time
from formation_control.nodes.common import use_fastdds_profile
use_fastdds_profile()
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import UInt32

n = int(sys.argv[1]); K = int(sys.argv[2]); window = int(sys.argv[3])
out = open(sys.argv[4], "wb") if sys.argv[4] != "-" else None
rclpy.init()
node = rclpy.create_node("floor_exosystem")
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
template = serialize_message(WrenchStamped())
pubs = [node.create_publisher(WrenchStamped, f"/floor/wrench_{i}", qos) for i in range(n)]
state = {"next": 0, "robot": 0}
def ahead():
    last = min(K, state["robot"] + window)
    while state["next"] <= last:
        k = state["next"]
        b = stamped(template, k)
        for i, p in enumerate(pubs):
            p.publish(b)
            if out is not None:
                record(out, 200 + i, b, k)
        state["next"] = k + 1
def on_progress(m):
    state["robot"] = m.data
    ahead()
node.create_subscription(UInt32, "/floor/progress", on_progress, qos)
ex = EventsExecutor(); ex.add_node(node)
handshake(ex, lambda: all(p.get_subscription_count() >= 1 for p in pubs))
c0 = time.process_time()
ahead()
while state["next"] <= K:
    ex.spin_once(timeout_sec=1.0)
if out is not None:
    out.close()
print(f"DONE {K + 1} {time.process_time() - c0:.4f}", flush=True)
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

sc = load_scenario(sys.argv[1]); K = int(sys.argv[2]); exo = sys.argv[3] == "1"
rclpy.init()
node = rclpy.create_node("floor_listener")
qos = QoSProfile(
    depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
topics = [(Odometry, f"/floor/odom_{i}") for i in range(sc.n_robots)]
topics += [(Odometry, f"/floor/edge_{l}") for l in range(sc.graph.n_edges)]
if exo:
    from geometry_msgs.msg import WrenchStamped
    topics += [(WrenchStamped, f"/floor/wrench_{i}") for i in range(sc.n_robots)]
count = [0]
def got(b):
    count[0] += 1
subs = [node.create_subscription(t, name, got, qos, raw=True) for t, name in topics]
ex = EventsExecutor(); ex.add_node(node)
handshake(ex, lambda: all(s.get_publisher_count() for s in subs))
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
    ap.add_argument(
        "--exosystem", action="store_true", help="one more process: each robot's disturbance"
    )
    ap.add_argument(
        "--write", action="store_true", help="each process writes what it publishes to a file"
    )
    ap.add_argument(
        "--kernel", action="store_true", help="each robot computes its control law and plant"
    )
    args = ap.parse_args(argv)
    if args.steps < 1:
        print("bench_lockstep_floor: --steps must be at least 1", file=sys.stderr)
        return 2
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(args.scenario)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    def batch():
        if not args.no_batch:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))

    tmp = tempfile.TemporaryDirectory(prefix="floor_")

    def out(name: str) -> str:
        return str(Path(tmp.name) / f"{name}.bin") if args.write else "-"

    kids = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                HANDSHAKE + CHILD,
                args.scenario,
                str(i),
                str(args.steps),
                "1" if args.exosystem else "0",
                out(f"robot_{i}"),
                "1" if args.kernel else "0",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            preexec_fn=batch,
        )
        for i in range(sc.n_robots)
    ]
    if args.exosystem:
        exo_args = [str(sc.n_robots), str(args.steps), "200", out("exosystem")]
        kids.append(
            subprocess.Popen(
                [sys.executable, "-c", HANDSHAKE + EXOSYSTEM, *exo_args],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                env=env,
                preexec_fn=batch,
            )
        )
    if args.listener:
        kids.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    HANDSHAKE + LISTENER,
                    args.scenario,
                    str(args.steps),
                    "1" if args.exosystem else "0",
                ],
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
        if any(len(d) != 3 or d[0] != "DONE" for d in done):
            print("bench_lockstep_floor: a child died during the run", file=sys.stderr)
            return 1
        for p in kids:
            p.wait(timeout=30)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    except subprocess.TimeoutExpired:
        print("bench_lockstep_floor: a child did not exit within 30 s", file=sys.stderr)
        return 1
    finally:
        for p in kids:
            if p.poll() is None:
                p.kill()
        written = sum(f.stat().st_size for f in Path(tmp.name).iterdir())
        tmp.cleanup()
    robots = done[: sc.n_robots]
    wall = max(float(d[1]) for d in robots)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    robots_cpu = sum(float(d[2]) for d in robots)  # each robot's own, from go to its end
    g = sc.graph
    n_msgs = sc.n_robots + g.n_edges  # writes per step
    deliveries = 2 * g.n_edges  # odom to the owning plant + edge to the other end
    if args.exosystem:  # each robot's disturbance sample
        n_msgs += sc.n_robots
        deliveries += sc.n_robots
    extras = [n for n, on in (("exosystem", args.exosystem), ("listener", args.listener)) if on]
    print(
        f"lockstep floor: {sc.n_robots} robot processes"
        + "".join(f" + {name}" for name in extras)
        + f", {g.n_edges} edges, "
        f"{n_msgs} writes / {deliveries} deliveries per step, {os.cpu_count()} CPUs, "
        f"{'SCHED_BATCH' if not args.no_batch else 'default policy'}"
        + (", every publish also written to a file" if args.write else "")
        + (", each robot's control law and plant computed" if args.kernel else "")
    )
    print(
        f"  {args.steps} steps in {wall:.2f} s: {args.steps / wall:.0f} steps/s "
        f"(RTF {args.steps / wall / sc.rate:.2f} at {sc.rate:g} Hz), "
        f"CPU {1e6 * cpu / args.steps:.0f} us per step (whole fleet, incl. shutdown)"
    )
    print(f"  the robot processes: {1e6 * robots_cpu / args.steps:.0f} us per step")
    if args.exosystem:
        exo_cpu = float(done[sc.n_robots][2])
        print(f"  the exosystem: {1e6 * exo_cpu / args.steps:.0f} us per step")
    if args.write:
        print(f"  written: {written / 1e6:.1f} MB ({written / args.steps:.0f} bytes per step)")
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
