"""The fleet as a user starts it by hand, one process each (issue #13 items 2, 3, 5).

* The records: the scenario digest is the same for two files that describe
  the same run and the differing keys are named otherwise; status, checkpoint
  and rejoin records survive their JSON; the schedule carries the start.

* One configuration: a robot started on a scenario whose K_Z differs from the
  supervisor's is refused with one line naming the node and the key, and the
  run does not start; a robot started without a scenario file runs from the
  supervisor's schedule and the lockstep bag still equals ``formation_sim
  --time sampled`` to 1e-9.
* Faults: the supervisor's watchdog names a killed robot within 2 s — in
  lockstep the run ends (exit 1, the recorder closes the bag, the analysis
  reports the early end), in real time the others go on, and a restarted
  robot process rejoins from its checkpoint and the formation error returns
  to its floor.

The processes are the installed executables with the parameters of
``contract/processes.py`` (what ``formation_demo`` starts), on this host.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from formation_control.contract.processes import ros_arguments, run_processes

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "paper_scenario.yaml"
ROBOTS = ["robot_1", "robot_2", "robot_3", "robot_4"]
LOG_TIME = re.compile(r"\[(\d+\.\d+)\] \[formation_supervisor\]: (.*)")

pytestmark = pytest.mark.skipif(
    shutil.which("formation_robot") is None, reason="not installed (source scripts/env.sh)"
)


class Fleet:
    """The processes of a run, started one by one, each with its own log file."""

    def __init__(self, tmp: Path, env: dict, **run) -> None:
        self.tmp, self.env = tmp, env
        self.procs: dict[str, subprocess.Popen] = {}
        self.spec = {p.name: p for p in run_processes(robot_names=ROBOTS, visualize=False, **run)}

    def start(self, name: str, **override) -> subprocess.Popen:
        p = self.spec[name]
        params = {k: v for k, v in {**p.parameters, **override}.items() if v is not None}
        proc = type(p)(p.name, p.executable, params, p.namespace, p.required)
        log = open(self.tmp / f"{name}.log", "ab")
        self.procs[name] = subprocess.Popen(
            [shutil.which(p.executable), *ros_arguments(proc)],
            stdout=log, stderr=subprocess.STDOUT, env=self.env, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        return self.procs[name]

    def start_all(self, **overrides) -> None:
        for name in self.spec:
            self.start(name, **overrides.get(name, {}))

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def supervisor_line(self, pattern: str, timeout: float) -> tuple[float, str] | None:
        """``(log time, text)`` of the supervisor's first line matching ``pattern``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in LOG_TIME.finditer(self.log("supervisor")):
                if re.search(pattern, m.group(2)):
                    return float(m.group(1)), m.group(2)
            time.sleep(0.05)
        return None

    def wait(self, name: str, timeout: float) -> int:
        return self.procs[name].wait(timeout=timeout)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        end = time.monotonic() + 5
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def fleet(ros_env, tmp_path):
    made = []

    def make(**run) -> Fleet:
        f = Fleet(tmp_path, ros_env.env(), scenario_path=SCENARIO, **run)
        made.append(f)
        return f

    yield make
    for f in made:
        f.stop()


def _error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ": error: " in ln]


def _tool(*argv) -> subprocess.CompletedProcess:
    return subprocess.run(
        [shutil.which(argv[0]), *map(str, argv[1:])], capture_output=True, text=True, timeout=300
    )


# ------------------------------------------------------------ the fleet's records
def test_digest_ignores_the_form_and_names_the_differing_keys():
    import math

    from formation_control.core.scenario import (
        parse_scenario_text,
        scenario_differences,
        scenario_digest,
    )

    text = SCENARIO.read_text()
    paper = parse_scenario_text(text)
    # a comment, an evaluated expression, an int for a float: the same run
    same = "# another host's copy\n" + text.replace("[5, 5, pi/3]", f"[5.0, 5, {math.pi / 3!r}]")
    assert scenario_digest(parse_scenario_text(same)) == scenario_digest(paper)
    k40 = text.replace(
        "  - name: robot_2\n", "  - name: robot_2\n    gains: {K_Z_nominal_mass_multiple: 40}\n"
    )
    other = parse_scenario_text(k40)
    assert scenario_digest(other) != scenario_digest(paper)
    assert scenario_differences(paper, other) == ["robots.robot_2.gains.K_Z"]
    auto = parse_scenario_text(re.sub(r"    Gamma:\n(      .*\n)+", "    Gamma: auto\n", text))
    assert auto.robots[0].Gamma is None  # Γ auto has a canonical form too
    assert scenario_differences(paper, auto) == [f"robots.{r}.gains.Gamma" for r in ROBOTS]


def test_fleet_records_round_trip():
    from dataclasses import asdict

    from formation_control.contract.fleet import Checkpoint, Rejoin, Status, fleet_nodes
    from formation_control.contract.schedule import Schedule
    from formation_control.core.group import RobotGroup
    from formation_control.core.kernel import KernelState, RobotKernel
    from formation_control.core.scenario import load_scenario, scenario_digest

    sc = load_scenario(SCENARIO)
    assert fleet_nodes(sc) == {
        "/formation_exosystem": "exosystem",
        **{f"/{r}/{n}": r for r in ROBOTS for n in ("plant", "controller")},
    }
    st = Status("/robot_2/plant", "robot_2", "ready", 7)
    assert Status.from_json(st.to_json()) == st
    assert Status.from_json('{"node": "/x", "process": "x", "state": "dancing"}') is None
    assert Status.from_json("not json") is None and Rejoin.from_json("[1]") is None
    state = RobotKernel.state_of(RobotGroup(sc, [1]).initial_controller())
    ckpt = Checkpoint(10, [1.0, 2.0, 0.5], [0.1, 0.0], asdict(state))
    back = Checkpoint.from_json(Rejoin("robot_2", 3.5, ckpt.to_json(), "a1").checkpoint)
    assert KernelState(**back.controller) == state and back.q == ckpt.q
    sch = Schedule.from_scenario(sc, "lockstep", 1000.0, 2.0)
    assert sch.start_time == 0.0 and sch.scenario_digest == scenario_digest(sc)  # not started
    sch.start_time = 1.5e9
    assert Schedule.from_json(sch.to_json()) == sch


# ------------------------------------------------------------------ one config
def test_the_watchdog_names_the_longest_silent_node_first_while_it_hears_the_others():
    from formation_control.contract.fleet import HEARD, overdue

    proc = {"/robot_1/plant": "robot_1", "/robot_2/plant": "robot_2", "/robot_3/plant": "robot_3"}
    seen = {"/robot_3/plant": 8.9, "/robot_2/plant": 8.4, "/robot_1/plant": 9.9}
    assert overdue(seen, 10.0, 1.0, (), proc) == ["/robot_2/plant", "/robot_3/plant"]
    assert overdue(seen, 10.0, 1.0, {"/robot_2/plant"}, proc) == ["/robot_3/plant"]
    assert overdue(seen, 9.5, 1.5, (), proc) == []
    assert overdue(seen, 9.9, 1.5, (), proc) == ["/robot_2/plant"]  # exactly the timeout counts
    # nobody heard lately: the watcher's reception stands still, nobody is named yet ...
    quiet = 9.9 + HEARD + 0.01
    assert overdue(seen, quiet, 1.0, (), proc) == []
    # ... until nobody has been heard for twice the timeout
    everyone = ["/robot_2/plant", "/robot_3/plant", "/robot_1/plant"]
    assert overdue(seen, 9.9 + 2.0, 1.0, (), proc) == everyone
    # the nodes of one process do not vouch for each other: robot_2's controller is heard,
    # so robot_1 is silent, but robot_2's plant is not while only robot_1 could vouch
    both = {"/robot_2/plant": 8.0, "/robot_2/controller": 9.9, "/robot_1/plant": 8.2}
    two = {
        "/robot_2/plant": "robot_2",
        "/robot_2/controller": "robot_2",
        "/robot_1/plant": "robot_1",
    }
    assert overdue(both, 10.0, 1.5, (), two) == ["/robot_1/plant"]


def test_a_node_is_seen_while_any_node_of_its_process_is():
    from formation_control.contract.fleet import overdue, process_last_seen

    reports = {
        # robot_1 and robot_2 in one process (instance "a"): robot_1's plant reported late
        "/robot_1/plant": ("a", 7.0),
        "/robot_1/controller": ("a", 9.8),
        "/robot_2/plant": ("a", 9.6),
        # robot_3 alone (instance "b"), killed: nothing since 8.0
        "/robot_3/plant": ("b", 8.0),
        "/robot_3/controller": ("b", 7.9),
        "/exosystem": ("", 9.9),  # no instance: on its own
    }
    seen = process_last_seen(reports)
    assert seen == {
        "/robot_1/plant": 9.8,
        "/robot_1/controller": 9.8,
        "/robot_2/plant": 9.8,
        "/robot_3/plant": 8.0,
        "/robot_3/controller": 8.0,
        "/exosystem": 9.9,
    }
    instance = {n: i or n for n, (i, _) in reports.items()}
    # only the killed process is named; the late heartbeat of a living one is not
    assert overdue(seen, 10.0, 1.5, (), instance) == ["/robot_3/controller", "/robot_3/plant"]
    # without the process rule the living robot_1 would be named first
    own = {n: t for n, (_, t) in reports.items()}
    assert overdue(own, 10.0, 1.5, (), instance)[0] == "/robot_1/plant"


def test_an_exited_process_is_named_first_and_one_held_up_later():
    from formation_control.contract.fleet import HEARD, STALL_GRACE, overdue

    proc = {"/robot_1/plant": "robot_1", "/robot_2/plant": "robot_2", "/exo": "exo"}
    # robot_1 stopped reporting first (held up by robot_2's loss); robot_2 was killed
    seen = {"/robot_1/plant": 8.3, "/robot_2/plant": 8.5, "/exo": 9.9}
    assert overdue(seen, 9.8, 1.5, (), proc) == ["/robot_1/plant"]  # silence alone
    held = {"/robot_1/plant": True, "/robot_2/plant": False}
    # seen from this machine: the exited process is named at HEARD s of silence ...
    assert overdue(seen, 8.5 + HEARD, 1.5, (), proc, held) == ["/robot_2/plant"]
    assert overdue(seen, 8.5 + HEARD - 0.01, 1.5, (), proc, held) == []
    # ... first, and the living one only STALL_GRACE s after the timeout
    assert overdue(seen, 9.8, 1.5, (), proc, held) == ["/robot_2/plant"]
    late = 8.3 + 1.5 + STALL_GRACE
    assert overdue(seen, late, 1.5, (), proc, held) == ["/robot_2/plant", "/robot_1/plant"]
    assert overdue(seen, late, 1.5, {"/robot_2/plant"}, proc, held) == ["/robot_1/plant"]
    # an exited process is named even while nobody else is heard; unknown: as before
    assert overdue(seen, 12.0, 5.0, (), proc, held) == ["/robot_2/plant"]
    assert overdue(seen, 9.8, 1.5, (), proc, {"/robot_2/plant": None}) == ["/robot_1/plant"]


def test_process_alive_tells_an_exited_process_from_a_running_one():
    from formation_control.contract import fleet

    host, pid, start = fleet.this_process()
    assert host and pid > 0 and start > 0
    assert fleet.process_alive(host, pid, start) is True
    child = subprocess.Popen(["sleep", "60"])
    try:
        state = fleet._pid_state(child.pid)
        assert state is not None
        where = (host, child.pid, state[1])
        assert fleet.process_alive(*where) is True
        child.send_signal(signal.SIGSTOP)  # stopped: held up, not gone
        assert fleet.process_alive(*where) is True
        child.kill()
        end = time.monotonic() + 5
        while fleet.process_alive(*where) and time.monotonic() < end:
            time.sleep(0.01)
        assert fleet.process_alive(*where) is False  # a zombie, not reaped yet
        assert child.poll() is not None
        assert fleet.process_alive(*where) is False  # reaped
    finally:
        child.kill()
        child.wait()
    assert fleet.process_alive(host, pid, start + 1) is False  # the pid, a later process
    assert fleet.process_alive("another-boot/pid:[1]", pid, start) is None  # not seen here
    assert fleet.process_alive("", 0, 0) is None  # a status without it


def test_robot_with_another_K_Z_is_refused_with_one_line(fleet, tmp_path):
    text = SCENARIO.read_text()
    other = tmp_path / "k40.yaml"
    k40 = "  - name: robot_2\n    gains: {K_Z_nominal_mass_multiple: 40}\n"
    other.write_text(text.replace("  - name: robot_2\n", k40))
    f = fleet(mode="lockstep", duration=2.0)
    f.start_all(robot_2={"scenario": str(other)})
    assert f.wait("robot_2", 60) == 2
    lines = _error_lines(f.log("robot_2"))
    assert len(lines) == 1, f.log("robot_2")
    assert "/robot_2/" in lines[0] and "robots.robot_2.gains.K_Z" in lines[0], lines
    assert "Traceback" not in f.log("robot_2")
    # the supervisor names it and the run never starts; the others stop too
    assert f.wait("supervisor", 30) == 2
    sup = _error_lines(f.log("supervisor"))
    assert len(sup) == 1 and "robots.robot_2.gains.K_Z" in sup[0], f.log("supervisor")[-2000:]
    assert "graph complete" not in f.log("supervisor")
    for name in ("robot_1", "robot_3", "exosystem"):
        assert f.wait(name, 30) != 0, name


def test_robot_with_another_edge_sensing_is_refused_with_one_line(fleet):
    f = fleet(mode="lockstep", duration=2.0, edge_sensing="both_ends")
    f.start_all(robot_2={"edge_sensing": None})  # the parameter's default, positive_end
    assert f.wait("robot_2", 60) == 2
    lines = _error_lines(f.log("robot_2"))
    assert len(lines) == 1, f.log("robot_2")
    assert "/robot_2/" in lines[0] and "edge_sensing 'positive_end'" in lines[0], lines
    assert "'both_ends'" in lines[0] and "Traceback" not in f.log("robot_2")
    assert f.wait("supervisor", 30) == 2
    sup = _error_lines(f.log("supervisor"))
    assert len(sup) == 1 and "edge_sensing" in sup[0], f.log("supervisor")[-2000:]
    assert "graph complete" not in f.log("supervisor")


def test_robot_without_a_file_runs_from_the_schedule(fleet, tmp_path):
    from test_demo import assert_csv_close

    bag = tmp_path / "bag"
    f = fleet(mode="lockstep", duration=1.0, bag=bag)
    f.start_all(robot_3={"scenario": None})  # no file: the parameter's default, empty
    assert f.wait("supervisor", 240) == 0, f.log("supervisor")[-2000:]
    assert f.wait("recorder", 60) == 0
    assert "no scenario file; waiting for the supervisor's schedule" in f.log("robot_3")
    ref = tmp_path / "ref"
    got = _tool("formation_sim", "--scenario", SCENARIO, "--out", ref, "--time", "sampled",
                "--duration", 1.0, "--quiet")  # fmt: skip
    assert got.returncode == 0, got.stderr
    got = _tool("formation_analyze", bag, "--out", tmp_path / "analysis")
    assert got.returncode == 0, got.stderr
    assert_csv_close(tmp_path / "analysis" / "timeseries.csv", ref / "timeseries.csv")


MUTE_SCHEDULE = """
import json, sys, time, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('mute_supervisor')
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(String, '/formation/schedule', qos)
seen, at_once = set(), 0
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
    infos = node.get_subscriptions_info_by_topic('/formation/schedule')
    now = [bytes(i.endpoint_gid) for i in infos if i.node_namespace == '/robot_1']
    seen.update(now)
    at_once = max(at_once, len(now))
print(json.dumps({'distinct': len(seen), 'at_once': at_once}), flush=True)
"""


def test_a_schedule_publisher_that_delivers_nothing_is_subscribed_to_again(fleet, ros_env):
    """A matched schedule publisher that sent nothing for 2 s: the robot's nodes make
    new readers (a new match gets the writer's history again), one warning each."""
    import json
    import sys

    mute = subprocess.Popen(
        [sys.executable, "-c", MUTE_SCHEDULE, "9"],
        env=ros_env.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    f = fleet(mode="lockstep", duration=1.0)
    f.start("robot_1")
    out, _ = mute.communicate(timeout=60)
    seen = json.loads(out.strip().splitlines()[-1])
    f.stop()
    log = f.log("robot_1")
    again = [ln for ln in log.splitlines() if "subscribing again" in ln]
    assert again and all("WARN" in ln and "/formation/schedule" in ln for ln in again), log
    # the same number of readers at any time, new ones over time
    assert seen["at_once"] >= 1 and seen["distinct"] > seen["at_once"], (seen, log)


# ---------------------------------------------------------------------- faults
def _started(f: Fleet) -> float:
    got = f.supervisor_line(r"^graph complete", 120)
    assert got is not None, f.log("supervisor")[-3000:]
    return got[0]


@pytest.mark.parametrize(
    "per_process, killed, others",
    [
        (1, "robot_2", ("robot_1", "robot_3", "robot_4")),
        (2, "robot_1+robot_2", ("robot_3+robot_4",)),
    ],
    ids=["one-robot-per-process", "two-robots-per-process"],
)
def test_watchdog_ends_a_lockstep_run_naming_the_killed_robot(
    fleet, tmp_path, per_process, killed, others
):
    import json

    bag = tmp_path / "bag"
    f = fleet(mode="lockstep", duration=30.0, bag=bag, robots_per_process=per_process)
    f.start_all()
    _started(f)
    time.sleep(2.0)
    f.procs[killed].kill()
    killed_at = time.time()
    # a process of several robots is named with all of them
    named = f.supervisor_line(rf"watchdog: {re.escape(killed)} stopped", 10)
    assert named is not None, f.log("supervisor")[-3000:]
    assert named[0] - killed_at < 2.0, (named, killed_at)
    assert f.wait("supervisor", 30) == 1
    sup = _error_lines(f.log("supervisor"))
    assert len(sup) == 1 and killed in sup[0], sup
    # the recorder closed the bag; the analysis reads it up to the last step and says so
    assert f.wait("recorder", 30) == 0, f.log("recorder")[-2000:]
    assert (bag / "metadata.yaml").is_file()
    got = _tool("formation_analyze", bag, "--out", tmp_path / "analysis")
    assert got.returncode == 0, got.stderr
    cov = json.loads((tmp_path / "analysis" / "metrics.json").read_text())["coverage"]
    assert cov["ended_early"] and cov["last_phase"] == "aborted", cov
    assert 0.0 < cov["analysed_until"] < 30.0, cov
    # the others stop on the aborted phase
    for name in (*others, "exosystem"):
        assert f.wait(name, 30) == 1, name


def test_watchdog_names_the_killed_robot_not_a_neighbour_held_up_at_its_loss(fleet, tmp_path):
    """A neighbour of the killed robot stops reporting just before it (once seen in CI
    for 3 s, inside the transport): emulated by SIGSTOP 0.3 s before the SIGKILL."""
    f = fleet(mode="lockstep", duration=30.0, bag=tmp_path / "bag")
    f.start_all()
    _started(f)
    time.sleep(2.0)
    f.procs["robot_1"].send_signal(signal.SIGSTOP)
    try:
        time.sleep(0.3)
        f.procs["robot_2"].kill()
        killed_at = time.time()
        named = f.supervisor_line(r"watchdog: robot_\d stopped", 10)
        assert named is not None, f.log("supervisor")[-3000:]
        assert named[1].startswith("watchdog: robot_2 stopped"), named
        assert "its process has exited" in named[1], named
        assert named[0] - killed_at < 2.0, (named, killed_at)
    finally:
        f.procs["robot_1"].send_signal(signal.SIGCONT)
    assert f.wait("supervisor", 30) == 1
    sup = _error_lines(f.log("supervisor"))
    assert len(sup) == 1 and "robot_2" in sup[0] and "robot_1" not in sup[0], sup
    for name in ("robot_1", "robot_3", "robot_4", "exosystem"):
        assert f.wait(name, 30) == 1, name


REAL_TIME_RUN = (14.0, 200.0)  # duration [s], rate [Hz] of the real-time restart tests


def _killed_in_real_time(fleet, bag: Path, process: str, node: str, after: float):
    """A real-time run of :data:`REAL_TIME_RUN` recorded into ``bag`` whose ``process`` is
    SIGKILLed ``after`` s into it, named by the watchdog (node pattern ``node``) within
    2 s; returns the fleet, the start's log time and the kill's time."""
    duration, rate = REAL_TIME_RUN
    f = fleet(mode="realtime", duration=duration, rate=rate, bag=bag)
    f.start_all()
    t0 = _started(f)
    time.sleep(max(0.0, t0 + after - time.time()))
    f.procs[process].kill()
    killed = time.time()
    named = f.supervisor_line(rf"watchdog: {node} \({process}\)", 10)
    assert named is not None, f.log("supervisor")[-3000:]
    assert named[0] - killed < 2.0, (named, killed)
    assert "the others go on" in named[1]
    return f, t0, killed


def test_watchdog_in_real_time_and_a_restarted_robot_rejoins(fleet, tmp_path):
    from formation_control.bag.reader import read_run  # noqa: F401  (the bag is readable)
    from formation_control.core.scenario import load_scenario
    from formation_control.core.simulation import fleet_norms, simulate
    from formation_control.tools.analyze import analyze

    bag = tmp_path / "bag"
    duration, rate = REAL_TIME_RUN
    f, t0, killed = _killed_in_real_time(fleet, bag, "robot_2", r"/robot_2/\w+", after=5.0)
    time.sleep(max(0.0, killed + 2.0 - time.time()))
    f.start("robot_2")
    assert f.supervisor_line(r"robot_2 rejoins at t = ", 30) is not None, f.log("supervisor")
    assert f.wait("supervisor", 60) == 0, f.log("supervisor")[-3000:]
    assert f.wait("recorder", 60) == 0
    assert "rejoining at t = " in f.log("robot_2") and "from the checkpoint of step" in f.log(
        "robot_2"
    )

    sc = load_scenario(SCENARIO)
    res = analyze(bag, tmp_path / "analysis", sc)
    e = fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]
    ref = simulate(sc, time="sampled", rate=rate, duration=duration)
    e_ref = fleet_norms(sc, ref.q, ref.nu, ref.u, ref.d)["formation_error"]
    # it went on from its checkpoint: no jump back to its initial pose (that gave
    # |z~| = 2.25 in issue #13), and no step where the formation came apart
    after = res.t > killed - t0
    assert after.any() and e[after].max() < 0.1, e[after].max()
    # and it is back at the floor of the undisturbed run before the mismatch
    late = (res.t > duration - 1.0) & (res.t < duration - 0.1)
    floor = e_ref[(ref.t > duration - 1.0) & (ref.t < duration - 0.1)].max()
    assert late.any() and e[late].max() < 3 * floor, (e[late].max(), floor)
    assert np.isfinite(e).all()


def test_a_restarted_exosystem_rejoins_a_real_time_run_on_the_run_time(fleet, tmp_path):
    from formation_control.bag.reader import read_run
    from formation_control.core.scenario import load_scenario
    from formation_control.core.simulation import simulate

    bag = tmp_path / "bag"
    duration, rate = REAL_TIME_RUN
    f, _, _ = _killed_in_real_time(fleet, bag, "exosystem", "/formation_exosystem", after=2.0)
    f.start("exosystem")
    got = f.supervisor_line(r"exosystem rejoins at t = ", 30)
    assert got is not None, f.log("supervisor")[-3000:]
    assert "follows from the schedule" in got[1]
    assert f.wait("supervisor", 60) == 0, f.log("supervisor")[-3000:]
    assert f.wait("recorder", 60) == 0
    assert "rejoining at t = " in f.log("exosystem"), f.log("exosystem")[-2000:]

    # the restarted process published d(t_k) of the run's own steps: every disturbance
    # stamped after the restart equals the reference's at its step
    sc = load_scenario(SCENARIO)
    ref = simulate(sc, time="sampled", rate=rate, duration=duration)
    run = read_run(bag)
    rejoined = float(re.search(r"rejoins at t = ([0-9.]+)", got[1]).group(1))
    every = int(round(rate / sc.log_rate))  # the reference holds the logged steps
    for i, name in enumerate(ROBOTS):
        r = run["robot"][name]
        k = np.rint(r["t_d"] * rate).astype(int)
        after = (r["t_d"] > rejoined + 0.05) & (k % every == 0) & (k // every < ref.t.size)
        assert after.sum() > 100, (name, after.sum())
        np.testing.assert_allclose(r["d"][after], ref.d[k[after] // every, i], rtol=0, atol=1e-9)
