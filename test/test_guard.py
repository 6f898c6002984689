"""Issue #11 item 2: plausibility bounds and foreign publishers (docs/threat_model.md).

* The bounds (core/plausibility.py) leave every sample of a legitimate run far
  inside: the paper's scenario and generated ones, at 1 kHz over the t = 0
  transient, and the paper's 40 s with the mismatch.
* A rogue publisher of absurd values (1e6) on ``/formation/edge_1`` and
  ``/robot_1/disturbance`` during a lockstep run: every rogue message is
  dropped and the run is bitwise equal to an undisturbed one; the guards name it.
* A rogue of plausible values next to real ``formation_robot`` and
  ``formation_supervisor`` processes is named in their log within 1 s of its
  first publish (its messages are not refused: no per-message identity).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "formation_control"
SCENARIO = ROOT / "config" / "paper_scenario.yaml"
RUN_S = 1.0  # simulated seconds of the in-process runs


# ----------------------------------------------------------------------- bounds
def _maxima(sc, duration: float, full_rate: bool) -> dict[str, float]:
    from formation_control.core.simulation import simulate_sampled

    if full_rate:
        sc.log_rate = sc.rate  # every step: the t = 0 peaks are single steps
    r = simulate_sampled(sc, duration=duration)
    d_ac = np.array([rb.d_ac for rb in sc.robots])
    phi = r.q[..., 2]
    front = r.q[..., :2] + d_ac[None, :, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    z = np.einsum("jl,tjk->tlk", np.asarray(sc.graph.incidence), front)
    return {
        "position": max(float(np.abs(r.q[..., :2]).max()), float(np.abs(z).max())),
        "speed": float(np.abs(r.nu).max()),
        "wrench": max(float(np.abs(r.u).max()), float(np.abs(r.d).max())),
    }


def test_paper_bounds_and_margin():
    from formation_control.core.plausibility import bounds, length_scale
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    b = bounds(sc)
    assert length_scale(sc) == pytest.approx(1 + 8 + np.hypot(5, 5) + 5)
    assert (b.position, b.speed) == (100 * length_scale(sc), 1000 * length_scale(sc))
    assert b.wrench == pytest.approx(100 * 50 * length_scale(sc))
    assert max(b.position, b.speed, b.wrench) < 1e6  # the rogue value is refused
    for key, peak in _maxima(sc, 40.0, full_rate=False).items():  # the mismatch included
        assert peak < getattr(b, key) / 10, (key, peak)
    for key, peak in _maxima(load_scenario(SCENARIO), 2.0, full_rate=True).items():
        assert peak < getattr(b, key) / 10, (key, peak)


@pytest.mark.parametrize("seed", [0, 9, 20, 27])  # the tightest of seeds 0-29 in speed/wrench
def test_generated_scenarios_stay_inside(seed):
    from formation_control.core.generator import generate_scenario
    from formation_control.core.plausibility import bounds
    from formation_control.core.scenario import parse_scenario

    sc = parse_scenario(generate_scenario(seed))
    b = bounds(sc)
    for key, peak in _maxima(sc, 2.0, full_rate=True).items():
        assert peak < getattr(b, key) / 10, (seed, key, peak, b)


def test_implausible_names_the_bound():
    from formation_control.core.plausibility import Bounds
    from formation_control.nodes import conversions as cv

    b = Bounds(position=100.0, speed=10.0, wrench=50.0)
    assert cv.implausible(cv.EdgeSample(0, (99.0, -99.0), (9.0, -9.0)), b) is None
    assert cv.implausible(cv.OdomSample(0, (1.0, 2.0, 1e9), (0.0, 0.0)), b) is None  # any yaw
    why = cv.implausible(cv.EdgeSample(0, (1e6, 0.0), (0.0, 0.0)), b)
    assert why == "relative position 1e+06 beyond the plausibility bound 100 m"
    assert "speed -11" in cv.implausible(cv.OdomSample(0, (0.0, 0.0, 0.0), (0.0, -11.0)), b)
    assert "force/torque" in cv.implausible(cv.WrenchSample(0, (0.0, 51.0)), b)
    assert cv.implausible(cv.WrenchSample(0, (-50.0, 50.0)), b) is None


def test_publisher_node_from_the_contract():
    from formation_control.contract.topics import node_path, publisher_node
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    assert publisher_node(sc, "/formation/edge_1") == "/robot_2/plant"  # B[1, 0] = +1
    assert publisher_node(sc, "/robot_3/odom") == "/robot_3/plant"
    assert publisher_node(sc, "/robot_3/control") == "/robot_3/controller"
    assert publisher_node(sc, "/robot_3/estimates") == "/robot_3/controller"
    assert publisher_node(sc, "/robot_3/disturbance") == "/formation_exosystem"
    assert publisher_node(sc, "/formation/phase") == "/formation_supervisor"
    assert publisher_node(sc, "/formation/edge_7") is None
    assert publisher_node(sc, "/formation/markers") is None  # nobody in the run reads it
    assert node_path("x", "/") == node_path("x", "") == "/x"


def test_the_timer_reads_endpoints_when_a_count_changes_and_all_of_them_every_full_sweep():
    """The guard's timer (no DDS: a stand-in node with a graph of its own) reads a
    topic's endpoints when its publisher count changes; a publisher replaced by a
    rogue within one tick keeps the count and is named at the next full sweep."""
    from types import SimpleNamespace

    from formation_control.core.scenario import load_scenario
    from formation_control.nodes.guard import FULL_EVERY, PublisherGuard

    def endpoint(name, ns, gid):
        return SimpleNamespace(node_name=name, node_namespace=ns, endpoint_gid=[gid])

    class Graph:
        def __init__(self):
            self.publishers = {"/robot_1/control": [endpoint("controller", "/robot_1", 1)]}
            self.reads, self.warnings = [], []

        def create_timer(self, *args, **kwargs):
            return SimpleNamespace(cancel=lambda: None, is_canceled=lambda: True, reset=None)

        def count_publishers(self, topic):
            return len(self.publishers.get(topic, []))

        def get_publishers_info_by_topic(self, topic):
            self.reads.append(topic)
            return list(self.publishers.get(topic, []))

        def get_logger(self):
            return SimpleNamespace(warning=self.warnings.append)

    graph = Graph()
    guard = PublisherGuard(graph, load_scenario(SCENARIO))
    guard.watch(["/robot_1/control"])
    guard._tick()  # first look: endpoints read, the owner known
    assert graph.reads == ["/robot_1/control"] and guard.foreign == 0
    guard._tick()  # nothing changed: the count only
    assert len(graph.reads) == 1
    graph.publishers["/robot_1/control"].append(endpoint("rogue", "/", 2))
    guard._tick()  # one more publisher: named at once
    assert guard.foreign == 1 and "node /rogue" in graph.warnings[-1]
    # the owner replaced by another rogue (the count stays): named at the full sweep
    graph.publishers["/robot_1/control"][0] = endpoint("rogue2", "/", 3)
    while guard._ticks % FULL_EVERY != FULL_EVERY - 1:
        guard._tick()
        assert guard.foreign == 1
    guard._tick()
    assert guard.foreign == 2 and "node /rogue2" in graph.warnings[-1]
    # a subscribed topic is checked by its matched event, not polled
    graph.reads.clear()
    graph.counted = []
    graph.count_publishers = lambda topic: graph.counted.append(topic) or 1
    assert guard.subscription_events("/robot_1/odom") is not None
    for _ in range(FULL_EVERY):
        guard._tick()
    assert set(graph.counted) | set(graph.reads) == {"/robot_1/control"}


def test_an_unnamed_endpoint_that_leaves_ends_the_retries():
    """An endpoint seen without its node name is re-read every RETRY_PERIOD until it
    has one (or leaves the graph first); then the retries stop (they would otherwise
    read the topic every RETRY_PERIOD for the rest of the run)."""
    from types import SimpleNamespace

    from formation_control.core.scenario import load_scenario
    from formation_control.nodes.guard import PublisherGuard

    endpoints = {
        "/robot_1/control": [
            SimpleNamespace(node_name="_NODE_NAME_UNKNOWN_", node_namespace="", endpoint_gid=[7])
        ]
    }
    timers = []

    class Timer:
        def __init__(self):
            self.canceled = False
            timers.append(self)

        def cancel(self):
            self.canceled = True

        def is_canceled(self):
            return self.canceled

        def reset(self):
            self.canceled = False

    node = SimpleNamespace(
        create_timer=lambda *a, **k: Timer(),
        count_publishers=lambda topic: len(endpoints.get(topic, [])),
        get_publishers_info_by_topic=lambda topic: list(endpoints.get(topic, [])),
        get_logger=lambda: SimpleNamespace(warning=lambda *a: None),
    )
    guard = PublisherGuard(node, load_scenario(SCENARIO))
    retry = timers[-1]
    guard.watch(["/robot_1/control"])
    guard.check()
    assert guard.unnamed and not retry.is_canceled()
    guard._retry()  # still there, still unnamed: keep trying
    assert guard.unnamed and not retry.is_canceled()
    endpoints["/robot_1/control"] = []  # it left before its name came
    guard._retry()
    assert not guard.unnamed and retry.is_canceled() and guard.foreign == 0
    # an owner whose name arrives late: known as the owner, and the retries stop
    late = SimpleNamespace(node_name="_NODE_NAME_UNKNOWN_", node_namespace="", endpoint_gid=[8])
    endpoints["/robot_1/control"] = [late]
    guard.check()
    assert guard.unnamed and not retry.is_canceled()
    late.node_name, late.node_namespace = "controller", "/robot_1"
    guard._retry()
    assert not guard.unnamed and retry.is_canceled() and guard.foreign == 0


def test_a_nameless_report_is_withdrawn_when_the_owners_name_comes_late(monkeypatch):
    """On a loaded machine a node's name can come after ``UNNAMED_GRACE``: the endpoint
    is reported, its topic read at every tick, and the report withdrawn (logged, the
    callback told) once the name is the owner's; a late name of another node, or an
    endpoint that leaves without one, leaves the report standing."""
    from types import SimpleNamespace

    from formation_control.core.scenario import load_scenario
    from formation_control.nodes import guard as guard_mod

    monkeypatch.setattr(guard_mod, "UNNAMED_GRACE", 0.0)

    def nameless(gid):
        return SimpleNamespace(
            node_name="_NODE_NAME_UNKNOWN_", node_namespace="", endpoint_gid=[gid]
        )

    endpoints = {
        "/robot_1/control": [nameless(1)],
        "/robot_1/odom": [nameless(2)],
        "/formation/phase": [nameless(3)],
    }
    logs = {"warning": [], "info": []}
    withdrawn = []
    node = SimpleNamespace(
        create_timer=lambda *a, **k: SimpleNamespace(
            cancel=lambda: None, is_canceled=lambda: True, reset=lambda: None
        ),
        count_publishers=lambda topic: len(endpoints.get(topic, [])),
        get_publishers_info_by_topic=lambda topic: list(endpoints.get(topic, [])),
        get_logger=lambda: SimpleNamespace(
            warning=logs["warning"].append, info=logs["info"].append
        ),
    )
    guard = guard_mod.PublisherGuard(node, load_scenario(SCENARIO), on_withdrawn=withdrawn.append)
    guard.watch(endpoints)
    guard.check()
    assert guard.foreign == 3 and len(guard.nameless) == 3
    assert all("no node name" in w for w in logs["warning"])
    late = endpoints["/robot_1/control"][0]
    late.node_name, late.node_namespace = "controller", "/robot_1"  # the owner, late
    other = endpoints["/robot_1/odom"][0]
    other.node_name, other.node_namespace = "rogue", "/"  # another node
    endpoints["/formation/phase"] = []  # gone without a name
    guard._tick()
    assert guard.foreign == 2 and not guard.nameless
    assert [f.topic for f in withdrawn] == ["/robot_1/control"]
    assert {f.topic for f in guard.found} == {"/robot_1/odom", "/formation/phase"}
    assert len(logs["info"]) == 1 and "is /robot_1/controller" in logs["info"][0]
    assert "not foreign" in logs["info"][0]
    guard._tick()  # the owner is known now: nothing more
    assert guard.foreign == 2 and len(withdrawn) == 1 and len(logs["warning"]) == 3


def test_the_timer_looks_at_a_budget_of_topics_per_tick_in_turn(monkeypatch):
    from types import SimpleNamespace

    import formation_control.nodes.guard as guard_module
    from formation_control.core.scenario import load_scenario

    monkeypatch.setattr(guard_module, "BUDGET", 5)
    looked = []
    node = SimpleNamespace(
        create_timer=lambda *a, **k: SimpleNamespace(cancel=lambda: None),
        count_publishers=lambda topic: looked.append(topic) or 0,
        get_publishers_info_by_topic=lambda topic: [],
    )
    guard = guard_module.PublisherGuard(node, load_scenario(SCENARIO))
    topics = [f"/robot_{i}/{t}" for i in range(1, 5) for t in ("odom", "control", "disturbance")]
    topics += [f"/formation/edge_{l}" for l in range(1, 7)]  # 18 topics
    guard.watch(topics)
    guard._tick()
    assert looked == topics[:5]  # the budget, in order
    for _ in range(3):
        guard._tick()
    assert looked == topics + topics[:2]  # in turn: every topic once in 4 ticks, then again


# ------------------------------------------------------------ rogue: in process
class Rogue:
    """An rclpy node publishing one value on an edge and a disturbance topic, sweeping
    the step stamps 0..K so that every step of the run gets rogue samples."""

    def __init__(self, sc, value: float, edge: str, disturbance: str, control: str | None = None):
        import rclpy
        from geometry_msgs.msg import WrenchStamped
        from nav_msgs.msg import Odometry

        from formation_control.contract.topics import QOS_DATA
        from formation_control.nodes import conversions as cv
        from formation_control.nodes.common import qos_profile

        self.node = rclpy.create_node("rogue", namespace="/intruder")
        qos = qos_profile(QOS_DATA)
        self.rate, self.K = sc.rate, int(round(RUN_S * sc.rate))
        self.value = value
        self.pubs = [
            (self.node.create_publisher(Odometry, edge, qos), "edge"),
            (self.node.create_publisher(WrenchStamped, disturbance, qos), "wrench"),
        ]
        if control:
            self.pubs.append((self.node.create_publisher(WrenchStamped, control, qos), "wrench"))
        self.edge = cv.OdomCodec("robot_1/front", "robot_2/front")
        self.wrench = cv.WrenchCodec("robot_1/base_link")
        self.sent = {topic: 0 for topic in (p.topic_name for p, _ in self.pubs)}
        self.first_publish: float | None = None
        self.k = 0
        self.timer = None

    def matched(self) -> bool:
        """The edge and the disturbance reach a subscriber (a control, only a recorder)."""
        return all(p.get_subscription_count() >= 1 for p, _ in self.pubs[:2])

    def start(self, period: float = 0.005, burst: int = 5) -> None:
        from rclpy.clock import Clock, ClockType

        def tick():
            if not self.matched():
                return
            for _ in range(burst):
                k = self.k % (self.K + 1)
                v = self.value
                for p, kind in self.pubs:
                    if kind == "edge":
                        p.publish(self.edge.edge(k, self.rate, (v, 0.5 * v), (0.01, 0.0)))
                    else:
                        p.publish(self.wrench.encode(k, self.rate, (v, 0.1 * v)))
                    self.sent[p.topic_name] += 1
                if self.first_publish is None:
                    self.first_publish = time.monotonic()
                self.k += 1

        self.timer = self.node.create_timer(
            period, tick, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )


def _logs(nodes) -> dict[str, bytes]:
    """Every logged sample of every robot node, as the bytes of its float64 array."""
    return {
        f"{name}:{key}": np.asarray(values, dtype=float).tobytes()
        for name, n in nodes.items()
        for key, values in getattr(n, "log", {}).items()
    }


@pytest.fixture(scope="module")
def rclpy_ctx(ros_env, rclpy_module):
    """conftest.rclpy_module: one context for the module's in-process nodes."""
    return rclpy_module


def test_absurd_rogue_is_dropped_and_the_run_unchanged(rclpy_ctx):
    from formation_control.core.scenario import load_scenario
    from formation_control.nodes.common import make_executor
    from formation_control.nodes.inprocess import destroy, run_inprocess

    sc0, clean, _, ok = run_inprocess(str(SCENARIO), duration=RUN_S, timeout=120)
    assert ok
    reference = _logs(clean)
    assert all(n.dropped == 0 and n.guard.foreign == 0 for n in clean.values())
    destroy(clean)

    rogue = Rogue(load_scenario(SCENARIO), 1e6, "/formation/edge_1", "/robot_1/disturbance")
    rogue.start()
    nodes = {}
    try:
        _, nodes, _, ok = run_inprocess(
            str(SCENARIO), duration=RUN_S, timeout=120, extra_nodes=[rogue.node]
        )
        assert ok
        got = _logs(nodes)
        ctrl, plant, sup = (nodes[k] for k in ("robot_1/controller", "robot_1/plant", "supervisor"))
        # the rogue stops; what it sent last is still in flight: let it arrive
        rogue.timer.cancel()
        ex = make_executor()
        for n in (ctrl, plant, rogue.node):
            ex.add_node(n)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (
            ctrl.dropped < rogue.sent["/formation/edge_1"]
            or plant.dropped < rogue.sent["/robot_1/disturbance"]
        ):
            ex.spin_once(timeout_sec=0.05)
        for n in (ctrl, plant, rogue.node):
            ex.remove_node(n)
        sent = dict(rogue.sent)
        print(
            f"\nrogue messages sent {sent}; dropped: controller {ctrl.dropped}, "
            f"plant {plant.dropped}"
        )
        assert sent["/formation/edge_1"] > 100 and sent["/robot_1/disturbance"] > 100
        # edge_1's negative end is robot_1: its controller reads the edge over DDS
        assert ctrl.dropped == sent["/formation/edge_1"]
        assert plant.dropped == sent["/robot_1/disturbance"]
        others = [n for k, n in nodes.items() if k not in ("robot_1/controller", "robot_1/plant")]
        assert all(n.dropped == 0 for n in others)
        assert len(got) == len(reference) > 0
        assert got == reference  # bitwise: every logged q, nu, u, d, xi of every node
        for node, topics in (
            (ctrl, {"/formation/edge_1"}),
            (plant, {"/robot_1/disturbance"}),
            (sup, {"/formation/edge_1", "/robot_1/disturbance"}),
        ):
            assert {f.topic for f in node.guard.found} == topics
            assert {f.node for f in node.guard.found} == {"/intruder/rogue"}
        assert all(n.guard.foreign == 0 for n in others if n is not sup)
    finally:
        destroy(nodes)
        rogue.node.destroy_node()


# ------------------------------------------------------- rogue: other processes
def _start(exe_module: str, ros_args: list[str], env) -> tuple[subprocess.Popen, list]:
    proc = subprocess.Popen(
        [sys.executable, "-m", exe_module, "--ros-args", *ros_args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[tuple[float, str]] = []

    def read():
        for line in proc.stderr:
            lines.append((time.monotonic(), line.rstrip()))

    threading.Thread(target=read, daemon=True).start()
    return proc, lines


def _wait_line(lines, pattern: str, timeout: float) -> tuple[float, str] | None:
    rx = re.compile(pattern)
    deadline = time.monotonic() + timeout
    while True:
        for t, line in list(lines):
            if rx.search(line):
                return t, line
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.01)


def _wait_for_subscribers(
    executor, wanted: dict[str, set[str]], nodes: set[str], timeout: float
) -> None:
    """Spin until each topic has subscriptions from (at least) the given nodes, and the
    ``nodes`` are in the graph (their names come from their own participant, too)."""
    import rclpy

    observer = rclpy.create_node("observer", namespace="/test")  # no publishers
    executor.add_node(observer)
    try:
        deadline = time.monotonic() + timeout
        while True:
            missing = {
                topic: nodes
                - {
                    (i.node_namespace.rstrip("/") + "/" + i.node_name)
                    for i in observer.get_subscriptions_info_by_topic(topic)
                }
                for topic, nodes in wanted.items()
            }
            missing = {t: n for t, n in missing.items() if n}
            names = {ns.rstrip("/") + "/" + n for n, ns in observer.get_node_names_and_namespaces()}
            if nodes - names:
                missing["nodes"] = nodes - names
            if not missing:
                return
            assert time.monotonic() < deadline, f"not in the graph after {timeout} s: {missing}"
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(observer)
        observer.destroy_node()


def test_plausible_rogue_is_named_within_one_second(rclpy_ctx, ros_env):
    from formation_control.core.scenario import load_scenario
    from formation_control.nodes.common import make_executor

    env = ros_env.env(PYTHONPATH=str(PKG) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    scen = f"scenario:={SCENARIO}"
    robot, robot_log = _start(
        "formation_control.nodes.robot", ["-r", "__ns:=/robot_1", "-p", scen], env
    )
    sup, sup_log = _start("formation_control.nodes.supervisor", ["-p", scen], env)
    sc = load_scenario(SCENARIO)
    ex = make_executor()
    rogue = None
    try:
        # both processes up: the robot waits for the schedule, the supervisor for the graph
        for log in (robot_log, sup_log):
            assert _wait_line(log, r"waiting for", 60.0), log
        # and in the graph this process sees: the rogue appears in a running graph, not
        # in one still being discovered.  Seeing a process's subscriptions means its
        # participant has discovered this one (it sent them here), so from now on the
        # rogue's publishers are announced to it at once
        _wait_for_subscribers(
            ex,
            {
                "/formation/edge_1": {"/robot_1/controller"},
                "/robot_1/disturbance": {"/robot_1/plant"},
            },
            {"/formation_supervisor"},  # it watches the topics through the graph
            60.0,
        )
        # plausible values: what a robot near the formation would report
        rogue = Rogue(sc, 8.1, "/formation/edge_1", "/robot_1/disturbance", "/robot_1/control")
        appeared = time.monotonic()  # its publishers exist from here on
        ex.add_node(rogue.node)
        rogue.start(period=0.05, burst=1)
        deadline = time.monotonic() + 20.0
        while rogue.first_publish is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        t0 = rogue.first_publish
        assert t0 is not None, "the robot's subscriptions never matched the rogue"
        found = {}
        for name, log, topic in (
            ("controller", robot_log, "/formation/edge_1"),
            ("plant", robot_log, "/robot_1/disturbance"),
            ("supervisor", sup_log, "/formation/edge_1"),
            ("supervisor", sup_log, "/robot_1/control"),  # read by nobody but the recorder
        ):
            end = time.monotonic() + 5.0
            hit = None
            while hit is None and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
                hit = _wait_line(
                    log, rf"foreign publisher on {re.escape(topic)}: node /intruder/rogue", 0.0
                )
            assert hit is not None, (name, topic, [line for _, line in log][-10:])
            found[(name, topic)] = hit[0]
        print(
            f"\nrogue appeared -> first publish {t0 - appeared:.3f} s; -> log line [s]: "
            + ", ".join(f"{n} {t}: {h - appeared:.3f}" for (n, t), h in found.items())
        )
        # within 1 s of its appearance in the graph (so of its first publish, too)
        assert max(found.values()) - appeared < 1.0, found
    finally:
        if rogue is not None:
            ex.remove_node(rogue.node)
            rogue.node.destroy_node()
        for proc in (robot, sup):
            proc.send_signal(signal.SIGINT)
        hung = []
        for proc, log in ((robot, robot_log), (sup, sup_log)):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                hung.append([line for _, line in log][-6:])
        assert not hung, hung
    # the shutdown lines count the rogue's endpoints
    assert _wait_line(robot_log, r"\[robot_1\.controller\]: shutdown at step .* foreign=1", 5)
    assert _wait_line(robot_log, r"\[robot_1\.plant\]: shutdown: dropped=0 foreign=1", 5)
    assert _wait_line(sup_log, r"shutdown: dropped=0 foreign=3", 5), sup_log[-5:]
