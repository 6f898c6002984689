"""End-to-end tests of ``formation_demo``: one process per robot, the exosystem, the
supervisor and the recorder, started by the demo exactly as ``ros2 run`` would.

The demos run in this module's own DDS domain with localhost-only discovery
(``conftest.ros_env``, used by every test here).  Tests that need the ROS nodes or the
analysis skip (with the reason) while those modules are missing.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from queue import Empty, Queue

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "paper_scenario.yaml"
pytestmark = pytest.mark.usefixtures("ros_env")

SHORT = 3.0  # s simulated in the lockstep comparison run
FULL_BUDGET = 400.0  # s wall: the full 40 s variant runs only if predicted below this

NODE_MODULES = ("robot", "exosystem", "supervisor", "recorder")


def _have(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


_missing = [m for m in NODE_MODULES if not _have(f"formation_control.nodes.{m}")]
_missing += [m for m in ("tools.analyze", "core.outputs") if not _have(f"formation_control.{m}")]
needs_nodes = pytest.mark.skipif(
    bool(_missing), reason=f"not written yet: formation_control.{{{', '.join(_missing)}}}"
)


def _demo_cmd() -> list[str]:
    exe = shutil.which("formation_demo")
    if exe:
        return [exe]
    return [
        sys.executable,
        "-c",
        "import sys; from formation_control.tools.demo import main; sys.exit(main())",
    ]


def _env(**extra) -> dict:
    """A demo's environment: the module's DDS domain (conftest.ros_env, used by every test)."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def run_demo(*args, timeout=600, **env):
    t0 = time.monotonic()
    proc = subprocess.run(
        _demo_cmd() + [str(a) for a in args],
        env=_env(**env),
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    proc.wall = time.monotonic() - t0
    return proc


def _fail_msg(proc, out: Path | None = None) -> str:
    text = f"rc={proc.returncode}\n--- stdout\n{proc.stdout[-3000:]}"
    text += f"\n--- stderr\n{proc.stderr[-3000:]}"
    if out is not None and (out / "logs").is_dir():
        for f in sorted((out / "logs").glob("*.err")):
            tail = f.read_text(errors="replace")[-800:]
            if tail.strip():
                text += f"\n--- {f.name}\n{tail}"
    return text


# --------------------------------------------------------------------------- CSV compare
def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    return rows[0], rows[1:]


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def assert_csv_close(got: Path, ref: Path, tol: float = 1e-9) -> None:
    """Every column within ``tol`` (relative to max(1, |ref|))."""
    gh, grows = _read_csv(got)
    rh, rrows = _read_csv(ref)
    assert gh == rh, f"columns differ: {sorted(set(gh) ^ set(rh))}"
    assert len(grows) == len(rrows), f"{len(grows)} rows vs {len(rrows)} in the reference"
    worst = (0.0, None, None)
    for j, name in enumerate(gh):
        g = [r[j] for r in grows]
        r = [r[j] for r in rrows]
        try:
            ga = np.array(g, dtype=float)
            ra = np.array(r, dtype=float)
        except ValueError:
            assert g == r, f"column {name} differs"
            continue
        diff = ga - ra
        if name.endswith("_phi"):  # headings from a bag are yaw of a quaternion: compare mod 2π
            diff = _wrap(diff)
        err = np.abs(diff) / np.maximum(1.0, np.abs(ra))
        err = np.where(np.isnan(ga) & np.isnan(ra), 0.0, err)
        k = int(np.nanargmax(err)) if err.size else 0
        if err.size and err[k] > worst[0]:
            worst = (float(err[k]), name, k)
    assert worst[0] <= tol, f"column {worst[1]} row {worst[2]}: error {worst[0]:.3g} > {tol:g}"


def _reference(duration: float, out: Path):
    from formation_control.core.outputs import write_outputs
    from formation_control.core.scenario import load_scenario
    from formation_control.core.simulation import simulate

    sc = load_scenario(SCENARIO)
    res = simulate(sc, time="sampled", rate=sc.rate, duration=duration)
    out.mkdir(parents=True, exist_ok=True)
    write_outputs(res, out)
    return sc, res


def _recorder_counts(out: Path) -> dict[str, int]:
    """Counts of the recorder's closing log line ``bag ... closed: N messages ... (t=n, ...)``."""
    text = (out / "logs" / "recorder.err").read_text(errors="replace")
    text += (out / "logs" / "recorder.out").read_text(errors="replace")
    m = re.findall(r"closed: \d+ messages[^(]*\(([^)]*)\)", text)
    assert m, "the recorder did not log its closing counts"
    return {k.strip(): int(v) for k, v in (kv.split("=") for kv in m[-1].split(","))}


def test_the_start_up_cpu_is_read_between_the_samples_around_the_start():
    """The demo samples the children's CPU between waits that can last a second while
    they start; its start-up line reads the CPU at the start between the samples around
    it (it printed the first sample, 0.00 s, when the next came after the start)."""
    from formation_control.tools.progress import value_at

    samples = [(10.0, 0.0), (12.0, 4.0), (12.5, 4.5)]
    assert value_at(samples, 11.0) == pytest.approx(2.0)
    assert value_at(samples, 12.25) == pytest.approx(4.25)
    assert value_at(samples, 12.0) == 4.0
    assert value_at(samples, 9.0) == 0.0 and value_at(samples, 13.0) == 4.5
    assert value_at([(1.0, 3.0), (1.0, 5.0)], 1.0) == 3.0
    assert value_at([], 1.0) is None


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def lockstep_run(ros_env, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo_lockstep") / "run"
    proc = run_demo("--scenario", SCENARIO, "--mode", "lockstep", "--duration", SHORT, "--out", out)
    return out, proc


# --------------------------------------------------------------------------- (a) lockstep
@needs_nodes
def test_lockstep_matches_sampled_simulation(lockstep_run, tmp_path):
    out, proc = lockstep_run
    assert proc.returncode == 0, _fail_msg(proc, out)
    for name in ("bag", "timeseries.csv", "metrics.json", "figure2.png", "paths.png"):
        assert (out / name).exists(), f"{name} missing\n{_fail_msg(proc, out)}"
    assert "Traceback" not in proc.stderr
    how = re.findall(r"\[demo\] started \S+ pid \d+ \((\w+)\)", proc.stdout)
    assert set(how) == {"fork"} and len(how) == 8, proc.stdout  # the default
    sc, ref = _reference(SHORT, tmp_path / "ref")
    assert_csv_close(out / "timeseries.csv", tmp_path / "ref" / "timeseries.csv")

    # the arrays themselves, not only their CSV rendering
    from formation_control.tools.analyze import analyze

    res = analyze(out / "bag", tmp_path / "again", sc)
    assert res.t.shape == ref.t.shape
    np.testing.assert_allclose(res.t, ref.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.q[..., :2], ref.q[..., :2], rtol=1e-9, atol=1e-9, err_msg="x, y")
    np.testing.assert_allclose(
        _wrap(res.q[..., 2] - ref.q[..., 2]), 0.0, rtol=0, atol=1e-9, err_msg="phi"
    )
    for key in ("nu", "u", "d"):
        np.testing.assert_allclose(
            getattr(res, key), getattr(ref, key), rtol=1e-9, atol=1e-9, err_msg=key
        )
    for i, (a, b) in enumerate(zip(res.xi_hat, ref.xi_hat, strict=True)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=f"xi_hat robot {i + 1}")


@needs_nodes
def test_lockstep_full_duration(lockstep_run, tmp_path):
    """The whole 40 s paper scenario, only when the short run predicts it fits in FULL_BUDGET."""
    out_short, proc_short = lockstep_run
    if proc_short.returncode != 0:
        pytest.skip("short lockstep run failed")
    from formation_control.core.scenario import load_scenario

    full = load_scenario(SCENARIO).schedule.duration
    predicted = proc_short.wall * full / SHORT
    if predicted > FULL_BUDGET and not os.environ.get("FC_TEST_FULL_DEMO"):
        pytest.skip(
            f"full run predicted {predicted:.0f} s > {FULL_BUDGET:.0f} s "
            "(FC_TEST_FULL_DEMO=1 forces it)"
        )
    out = tmp_path / "full"
    proc = run_demo("--duration", full, "--out", out, timeout=900)
    assert proc.returncode == 0, _fail_msg(proc, out)
    _reference(full, tmp_path / "ref")
    # every column of every logged sample within 1e-9 (the sampled reference forms
    # the measurements exactly as the nodes do: core.simulation.EdgeMeasurements)
    assert_csv_close(out / "timeseries.csv", tmp_path / "ref" / "timeseries.csv")


# --------------------------------------------------------------------------- (b) bag counts
def _assert_bag_counts(out: Path) -> None:
    """The bag holds what the recorder received, one message per step k = 0..K per topic."""
    from formation_control.bag.reader import read_run
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    run = read_run(out / "bag")
    counts = run["counts"]
    # 1. the bag holds what the recorder says it received
    logged = _recorder_counts(out)
    assert {k: counts.get(k, 0) for k in logged} == logged
    # 2. and that is what the nodes publish: one message per control step k = 0..K
    K = int(round(SHORT * sc.rate))
    n_log = int(round(SHORT * sc.log_rate)) + 1
    expected = {}
    for r in sc.robots:
        expected[f"/{r.name}/odom"] = K + 1
        expected[f"/{r.name}/control"] = K + 1
        expected[f"/{r.name}/disturbance"] = K + 1
        expected[f"/{r.name}/estimates"] = n_log
    for l in range(1, sc.graph.incidence.shape[1] + 1):
        expected[f"/formation/edge_{l}"] = K + 1
    got = {k: counts.get(k, 0) for k in expected}
    assert got == expected, {k: (got[k], v) for k, v in expected.items() if got[k] != v}
    # phases: nominal ... finished, each once, in order
    phases = [p for _, p in run["phases"]]
    assert phases[0] == "nominal" and phases[-1] == "finished", phases
    assert len(phases) == len(set(phases)), phases
    # /clock: lockstep publishes the slowest robot's progress (seen at the log rate)
    assert counts.get("/clock", 0) >= 1, counts.get("/clock")


@needs_nodes
def test_bag_counts_match_published(lockstep_run):
    out, proc = lockstep_run
    assert proc.returncode == 0, _fail_msg(proc, out)
    _assert_bag_counts(out)


@needs_nodes
def test_the_view_draws_every_log_period_from_the_log_rate_odometry(lockstep_run):
    """The visualizer reads ``/robot_i/odom/view`` (the plants' first odometry of each log
    period), not every step's odometry, and still draws one frame per log period from
    step 0 (each plant waits for it at the start barrier); the bag holds every frame."""
    from formation_control.bag.reader import read_run
    from formation_control.core.scenario import load_scenario

    out, proc = lockstep_run
    assert proc.returncode == 0, _fail_msg(proc, out)
    sc = load_scenario(SCENARIO)
    n_log = int(round(SHORT * sc.log_rate)) + 1
    log = (out / "logs" / "visualizer.err").read_text(errors="replace")
    assert f"shutdown: {n_log} frames" in log, log[-2000:]
    # the view is not recorded; every frame is (the viewer holds them for the recorder)
    counts = read_run(out / "bag")["counts"]
    assert not [t for t in counts if t.endswith("/odom/view")], counts
    assert counts.get("/formation/markers") == n_log, counts
    every = round(0.5 * sc.log_rate)  # one path per robot every path_period (0.5 s)
    assert {counts.get(f"/{r.name}/path") for r in sc.robots} == {(n_log - 1) // every + 1}


@needs_nodes
def test_several_robots_per_process_change_nothing_in_the_run(ros_env, tmp_path):
    """--robots-per-process 3: processes robot_1+robot_2+robot_3 and robot_4 (a group and
    a single robot), the same topics, the same bag counts, the same run as the reference."""
    out = tmp_path / "run"
    proc = run_demo("--duration", SHORT, "--robots-per-process", 3, "--out", out)
    assert proc.returncode == 0, _fail_msg(proc, out)
    started = _pids_from_output(proc.stdout)
    robots = sorted(n for n in started if n.startswith("robot_"))
    assert robots == ["robot_1+robot_2+robot_3", "robot_4"], started
    _assert_bag_counts(out)
    _reference(SHORT, tmp_path / "ref")
    assert_csv_close(out / "timeseries.csv", tmp_path / "ref" / "timeseries.csv")


def test_exec_children_change_nothing_in_the_run(ros_env, tmp_path):
    """--exec: every child an exec of its executable (default: forks of the demo), the
    same bag counts and the same run as the reference."""
    out = tmp_path / "run"
    proc = run_demo("--duration", SHORT, "--exec", "--out", out)
    assert proc.returncode == 0, _fail_msg(proc, out)
    how = re.findall(r"\[demo\] started \S+ pid \d+ \((\w+)\)", proc.stdout)
    assert set(how) == {"exec"} and len(how) == len(_pids_from_output(proc.stdout)) == 8
    _assert_bag_counts(out)
    _reference(SHORT, tmp_path / "ref")
    assert_csv_close(out / "timeseries.csv", tmp_path / "ref" / "timeseries.csv")


# --------------------------------------------------------------------------- (c) signals
def _pids_from_output(text: str) -> dict[str, int]:
    return {
        m.group(1): int(m.group(2)) for m in re.finditer(r"\[demo\] started (\S+) pid (\d+)", text)
    }


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _line_queue(stream) -> Queue:
    """The lines of ``stream`` as they come, read by a daemon thread; ``""`` at its end."""
    queue: Queue = Queue()

    def pump() -> None:
        for line in stream:
            queue.put(line)
        queue.put("")

    threading.Thread(target=pump, daemon=True).start()
    return queue


def _lines(queue: Queue, deadline: float):
    """The lines of ``queue`` (from :func:`_line_queue`) until the stream ends or the
    ``time.monotonic()`` ``deadline`` passes."""
    while (left := deadline - time.monotonic()) > 0:
        try:
            line = queue.get(timeout=left)
        except Empty:
            return
        if not line:
            return
        yield line


def _interrupt_midrun(sig: int, tmp_path: Path, libexec: str | None = None):
    out = tmp_path / "run"
    env = _env(**({"FORMATION_DEMO_LIBEXEC": libexec} if libexec else {}))
    proc = subprocess.Popen(
        _demo_cmd() + ["--duration", "40", "--out", str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    lines = []
    deadline = time.monotonic() + 120
    try:
        # wait until sim time advances (a progress line with t > 1 s); lines come through a
        # queue so that a demo that prints nothing more cannot hold the test past the deadline
        queue = _line_queue(proc.stdout)
        for line in _lines(queue, deadline):
            lines.append(line)
            m = re.search(r"\[demo\] t=([0-9.]+)/", line)
            if m and float(m.group(1)) > 1.0:
                break
        else:
            got = "".join(lines)
            raise AssertionError(f"no progress line with t > 1 s (output ended, or 120 s):\n{got}")
        pids = _pids_from_output("".join(lines))
        assert len(pids) >= 4, (
            "".join(lines) + proc.stderr.read() if proc.poll() is not None else "".join(lines)
        )
        assert proc.poll() is None, "demo ended before the signal"
        proc.send_signal(sig)
        t0 = time.monotonic()
        err = proc.stderr.read() if proc.wait(timeout=10) is not None else ""
        rest = "".join(_lines(queue, time.monotonic() + 5.0))
        gone = None
        while time.monotonic() - t0 < 5:
            if not any(_alive(p) for p in pids.values()):
                gone = time.monotonic() - t0
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc, out, pids, gone, "".join(lines) + rest, err


@needs_nodes
def test_sigint_during_the_analysis_stops_it_at_once(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        _demo_cmd() + ["--duration", "1", "--out", str(out)],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
        text=True,
    )  # fmt: skip
    try:
        lines = []
        for line in _lines(_line_queue(proc.stdout), time.monotonic() + 120):
            lines.append(line)
            if line.startswith("[demo] analyzing"):
                break
        else:
            raise AssertionError("no analysis started:\n" + "".join(lines))
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        assert proc.wait(timeout=10) == 130, proc.stderr.read()
        assert time.monotonic() - t0 < 2.0
        assert "Traceback" not in proc.stderr.read()
        assert (out / "bag" / "metadata.yaml").is_file()  # the bag stays for formation_analyze
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@needs_nodes
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_everything(sig, tmp_path):
    proc, out, pids, gone, stdout, stderr = _interrupt_midrun(sig, tmp_path)
    alive = [n for n, p in pids.items() if _alive(p)]
    assert gone is not None and gone <= 2.0, f"still alive after 5 s: {alive}"
    assert proc.returncode == 128 + sig, f"rc={proc.returncode}\n{stderr}"
    assert "Traceback" not in stderr
    from rosbags.rosbag2 import Reader

    with Reader(out / "bag") as reader:
        assert reader.message_count > 0


_STAND_IN = r"""
import os, sys, time
import rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy, HistoryPolicy
from std_msgs.msg import String
from rosgraph_msgs.msg import Clock
role = os.path.basename(sys.argv[0])
params = dict(sys.argv[i + 1].split(":=", 1) for i, a in enumerate(sys.argv) if a == "-p")
rclpy.init()
node = rclpy.create_node("stand_in_" + role[10:] + params.get("robot_id", ""))
if os.environ.get("STAND_IN_FAIL") == params.get("robot_id", role):
    time.sleep(1.0)
    sys.stderr.write("Traceback (most recent call last):\nRuntimeError: boom from stand-in\n")
    sys.exit(3)
try:
    if role == "formation_supervisor":
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        ph = node.create_publisher(String, "/formation/phase", latched)
        ck = node.create_publisher(Clock, "/clock", 10)
        dur = float(params.get("duration", "3.0"))
        ph.publish(String(data="nominal"))
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < dur:
            m = Clock()
            m.clock.sec, m.clock.nanosec = int(t), int((t % 1) * 1e9)
            ck.publish(m)
            time.sleep(0.01)
        ph.publish(String(data="finished"))
        time.sleep(0.5)
    else:
        rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


@pytest.fixture
def stand_ins(tmp_path):
    """A directory of stand-in robot/exosystem/supervisor/visualizer executables (and the real
    recorder)."""
    d = tmp_path / "bin"
    d.mkdir()
    script = d / "stand_in.py"
    script.write_text(f"#!{sys.executable}\n{_STAND_IN}")
    script.chmod(0o755)
    for name in ("formation_robot", "formation_exosystem", "formation_supervisor"):
        (d / name).symlink_to(script)
    (d / "formation_visualizer").symlink_to(script)  # spins until stopped, like a robot
    rec = d / "formation_recorder"
    rec.write_text(
        f"#!{sys.executable}\nimport sys\n"
        "from formation_control.nodes.recorder import main\nsys.exit(main())\n"
    )
    rec.chmod(0o755)
    return str(d)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_stand_ins(sig, tmp_path, stand_ins):
    """The demo's process handling alone, with stand-ins for robot/exosystem/supervisor."""
    proc, out, pids, gone, stdout, stderr = _interrupt_midrun(sig, tmp_path, stand_ins)
    alive = [n for n, p in pids.items() if _alive(p)]
    assert gone is not None and gone <= 2.0, f"still alive after 5 s: {alive}"
    assert proc.returncode == 128 + sig, f"rc={proc.returncode}\n{stderr}"
    assert "Traceback" not in stderr
    assert json.loads((out / "pids.json").read_text())["pgid"] == pids["recorder"]
    from rosbags.rosbag2 import Reader

    with Reader(out / "bag") as reader:  # closed properly; the stand-ins do not wait for it
        assert reader.message_count >= 0


def test_child_failure_is_reported(tmp_path, stand_ins):
    out = tmp_path / "run"
    proc = run_demo(
        "--duration",
        30,
        "--out",
        out,
        timeout=120,
        FORMATION_DEMO_LIBEXEC=stand_ins,
        STAND_IN_FAIL="robot_2",
    )
    assert proc.returncode not in (0, None)
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "robot_2" in err[0] and "boom from stand-in" in err[0], proc.stderr
    pids = _pids_from_output(proc.stdout)
    assert pids and not any(_alive(p) for p in pids.values())


def test_a_fleet_beyond_localhost_reach_gets_one_extended_profile(ros_env, tmp_path):
    """20 participants (16 robots, 3 other processes, the demo's listener) leave less than
    the margin below rmw's 32 localhost indices: every process gets the same generated
    profile, which announces up to index 35 (contract/discovery.py; what the profile
    does: test_process_setup.py).  Shell stand-ins report their environment and end."""
    from formation_control.core.generator import generate_scenario, scenario_yaml

    scenario = tmp_path / "sixteen.yaml"
    scenario.write_text(scenario_yaml(generate_scenario(3, 16, "chords", 1)))
    bin_dir, seen = tmp_path / "bin", tmp_path / "seen"
    bin_dir.mkdir()
    seen.mkdir()
    stand_in = bin_dir / "stand_in.sh"
    stand_in.write_text(
        '#!/bin/sh\nprintf %s "$FASTRTPS_DEFAULT_PROFILES_FILE" > "$STAND_IN_SEEN/$$"\n'
        'case "$0" in *formation_robot) sleep 2; exit 3 ;; esac\nexec sleep 30\n'
    )
    stand_in.chmod(0o755)
    for name in ("robot", "exosystem", "supervisor", "visualizer"):
        (bin_dir / f"formation_{name}").symlink_to(stand_in)
    env = {k: v for k, v in _env().items() if "PROFILES_FILE" not in k}
    env.update(
        FORMATION_DEMO_LIBEXEC=str(bin_dir),
        STAND_IN_SEEN=str(seen),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        TMPDIR=str(tmp_path),
    )
    cmd = ["--scenario", scenario, "--no-record", "--duration", 5, "--out", tmp_path / "run"]
    proc = subprocess.run(
        _demo_cmd() + [str(a) for a in cmd],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 1 and "exited with code 3" in proc.stderr, _fail_msg(proc)
    profiles = {p.read_text() for p in seen.iterdir()}
    assert len(list(seen.iterdir())) == 19 and len(profiles) == 1, profiles
    profile = Path(profiles.pop())
    assert profile.parent.parent == tmp_path and profile.is_file()
    text = profile.read_text()
    last = 7410 + 250 * ros_env.domain_id + 2 * 35
    assert f"<port>{last}</port>" in text and f"<port>{last + 2}</port>" not in text


def test_missing_executable_is_one_line(tmp_path, stand_ins):
    (Path(stand_ins) / "formation_visualizer").unlink()
    proc = run_demo("--duration", 30, "--out", tmp_path / "run", timeout=120,
                    FORMATION_DEMO_LIBEXEC=stand_ins)  # fmt: skip
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1, proc.stderr
    assert len(err) == 1 and "cannot start visualizer" in err[0], proc.stderr
    pids = _pids_from_output(proc.stdout)
    assert pids and not any(_alive(p) for p in pids.values())


# --------------------------------------------------------------------------- (d) bad input
@pytest.mark.parametrize(
    "args, word",
    [
        (["--scenario", "/nonexistent/scenario.yaml"], "scenario"),
        (["--mode", "warp"], "mode"),
        (["--rate", "-10"], "rate"),
        (["--rate", "nan"], "rate"),
        (["--duration", "-1"], "duration"),
        (["--robots-per-process", "0"], "robots-per-process"),
        (["--robots-per-process", "two"], "robots-per-process"),
    ],
    ids=[
        "missing-scenario",
        "bad-mode",
        "negative-rate",
        "nan-rate",
        "negative-duration",
        "zero-robots-per-process",
        "word-robots-per-process",
    ],
)
def test_bad_input(args, word, tmp_path):
    proc = run_demo(*args, "--out", tmp_path / "run", timeout=60)
    assert proc.returncode == 2, _fail_msg(proc)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and word in lines[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("domain", ["240", "abc", "-1"])
def test_bad_domain_id(domain, tmp_path):
    proc = run_demo("--out", tmp_path / "run", timeout=60, ROS_DOMAIN_ID=domain)
    assert proc.returncode == 2, _fail_msg(proc)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "ROS_DOMAIN_ID" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and "started" not in proc.stdout
    assert not (tmp_path / "run").exists()


def test_bad_scenario_content(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENARIO.read_text().replace("lambda_z: 2.0", "lambda_z: -2.0"))
    proc = run_demo("--scenario", bad, "--out", tmp_path / "run", timeout=60)
    assert proc.returncode == 2, _fail_msg(proc)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr


# --------------------------------------------------------------------------- (e) realtime
@needs_nodes
def test_realtime_formation_converges(tmp_path):
    """Real time, seven processes, the recorder included, at 500 Hz: whether the graph
    keeps up with the wall clock at the scenario's 1 kHz on a given machine is a matter
    of speed (bench/bench_ros_multiprocess.py), not of this test; on 2 shared cores a
    1 kHz run falls seconds behind and the recorder misses samples."""
    out = tmp_path / "run"
    proc = run_demo("--mode", "realtime", "--rate", 500, "--duration", 8, "--out", out)
    assert proc.returncode == 0, _fail_msg(proc, out)
    from formation_control.core.scenario import load_scenario
    from formation_control.core.simulation import fleet_norms
    from formation_control.tools.analyze import analyze

    sc = load_scenario(SCENARIO)
    res = analyze(out / "bag", tmp_path / "again", sc)
    e = fleet_norms(sc, res.q, res.nu, res.u, res.d)["formation_error"]
    assert res.rate == 500.0
    assert res.t[-1] > 7.0, res.t[-1]
    assert math.isfinite(e[-1]) and e[-1] < 1e-3 * e[0], (e[0], e[-1])
