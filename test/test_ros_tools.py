"""The graph operated with the real ROS 2 tools: ``ros2 launch``, ``ros2 run``, ``ros2 param``.

These drive the launch file and the executables as a ROS user would.  The tools come
from ``../shared/ros2-cli-wheels`` (installed by ``scripts/setup.sh``); without them
(a user's clone) the tests skip, saying so.  Each test has its own ROS_DOMAIN_ID
(201..230) and localhost-only discovery.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
import random
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "paper_scenario.yaml"
PARAMS_FILE = REPO / "config" / "formation_params.yaml"
CLI_WHEELS = REPO.parent / "shared" / "ros2-cli-wheels"
EXECUTABLES = (
    "formation_robot",
    "formation_exosystem",
    "formation_supervisor",
    "formation_recorder",
    "formation_visualizer",
)
BAD = re.compile(r"FATAL|Traceback|process has died|exited with code")
_counter = itertools.count()


def _tools_missing() -> str | None:
    have = shutil.which("ros2") is not None and importlib.util.find_spec("launch_ros") is not None
    if have:
        return None
    if CLI_WHEELS.is_dir():
        return None  # present but not installed: the tests fail below (setup.sh should)
    return (
        f"the ros2 CLI and launch_ros are not installed and {CLI_WHEELS} is absent "
        "(scripts/setup.sh installs them from there)"
    )


pytestmark = pytest.mark.skipif(_tools_missing() is not None, reason=str(_tools_missing()))


def _env(**extra) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(201 + (os.getpid() * 11 + next(_counter)) % 30)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    env.update(extra)
    return env


def _ros2(*args, env, timeout=60, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["ros2", *map(str, args)],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _start(cmd, env, log: Path, cwd=REPO) -> subprocess.Popen:
    """A process in its own process group (SIGINT to the group = Ctrl-C in its terminal)."""
    fh = open(log, "wb")
    return subprocess.Popen(
        [str(c) for c in cmd],
        stdin=subprocess.DEVNULL,
        stdout=fh,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=cwd,
        process_group=0,
    )


def _wait_for(path: Path, pattern: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if re.search(pattern, path.read_text(errors="replace")):
            return True
        time.sleep(0.1)
    return False


def _launch(*args) -> list[str]:
    return ["ros2", "launch", "formation_control", "formation.launch.py", *map(str, args)]


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


# --------------------------------------------------------------------------- launch
def test_launch_records_a_bag_that_formation_analyze_reads(tmp_path):
    from rosbags.rosbag2 import Reader

    bag = tmp_path / "bag"
    proc = subprocess.run(
        _launch("record:=true", "duration:=3", f"bag:={bag}"),
        env=_env(),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert not BAD.search(out), out[-3000:]
    assert "K=3000 at 1000 Hz (lockstep)" in out  # duration and the scenario's rate
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert reader.ros_distro == "jazzy"
    for topic in ("/tf", "/tf_static", "/formation/markers", "/robot_1/path", "/robot_4/path"):
        assert counts.get(topic, 0) > 0, (topic, counts)
    assert counts["/robot_1/odom"] == 3001
    assert counts["/tf"] == 4 * 301  # every robot at every log step (100 Hz)
    analyzed = subprocess.run(
        ["formation_analyze", str(bag), "--out", str(tmp_path / "analysis")],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert analyzed.returncode == 0, analyzed.stderr
    for name in ("timeseries.csv", "metrics.json", "figure2.png", "paths.png"):
        assert (tmp_path / "analysis" / name).is_file(), name


def _niceness(pid: int) -> int:
    return int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[16])


def test_launch_in_real_time_starts_the_visualizer_at_its_niceness(tmp_path):
    """``mode:=realtime``: the visualizer runs at ``VIEWER_NICE`` (the launch file's
    ``prefix``), every other process at the launch's own niceness; the run ends by itself."""
    from formation_control.contract.processes import VIEWER_NICE

    log = tmp_path / "launch.log"
    proc = _start(_launch("mode:=realtime", "duration:=2"), _env(), log, cwd=tmp_path)
    try:
        assert _wait_for(log, r"graph complete", 120), log.read_text()[-3000:]
        started = dict(
            re.findall(r"\[INFO\] \[([\w+-]+)-\d+\]: process started with pid \[(\d+)\]",
                       log.read_text())
        )  # fmt: skip
        nice = {name: _niceness(int(pid)) for name, pid in started.items()}
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            _kill_group(proc)
    base = os.nice(0)
    assert nice.pop("visualizer") == min(base + VIEWER_NICE, 19), nice
    assert len(nice) == 6 and set(nice.values()) == {base}, nice  # 4 robots, exosystem, supervisor
    assert rc == 0, log.read_text()[-3000:]


def test_launch_exits_nonzero_naming_a_killed_robot(tmp_path):
    log = tmp_path / "launch.log"
    proc = _start(_launch("duration:=60"), _env(), log, cwd=tmp_path)
    try:
        assert _wait_for(log, r"graph complete", 120), log.read_text()[-3000:]
        pid = int(
            re.search(r"\[robot_2-\d+\]: process started with pid \[(\d+)\]", log.read_text())[1]
        )
        os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        rc = proc.wait(timeout=30)
        took = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            _kill_group(proc)
    text = log.read_text()
    assert rc != 0, text[-2000:]
    assert took < 10.0, took
    assert re.search(rf"process robot_2 \(pid {pid}\) died: killed by SIGKILL", text), text[-2000:]


def test_launch_rejects_an_unknown_argument(tmp_path):
    proc = subprocess.run(
        _launch("duration_s:=3"), env=_env(), cwd=tmp_path, capture_output=True, text=True,
        timeout=60,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "unknown launch argument(s) duration_s" in proc.stdout + proc.stderr


def test_launch_arguments_have_descriptions():
    proc = _ros2("launch", "formation_control", "formation.launch.py", "-s", env=_env())
    assert proc.returncode == 0, proc.stderr
    for name in ("scenario", "mode", "rate", "duration", "record", "bag"):
        assert re.search(rf"'{name}':\n\s+\S", proc.stdout), (name, proc.stdout)


# --------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("exe", EXECUTABLES)
def test_every_executable_answers_help_with_its_parameters(exe):
    proc = _ros2("run", "formation_control", exe, "--help", env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: ros2 run formation_control {exe}")
    names = {"formation_recorder": ("output", "topics")}.get(exe, ("scenario", "mode", "rate"))
    for name in names:
        assert re.search(rf"^  {name} +\S", proc.stdout, re.M), (name, proc.stdout)


def test_wrong_parameter_type_is_one_line_and_exit_2():
    proc = _ros2(
        "run", "formation_control", "formation_robot", "--ros-args", "-r", "__ns:=/robot_1",
        "-p", f"scenario:={SCENARIO}", "-p", "rate:=1000", env=_env(),
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == [
        "formation_robot: error: parameter 'rate' must be a double (write 1000.0), not '1000'"
    ], proc.stderr


def _param_set(node: str, name: str, value: str, env: dict, timeout: float = 30.0):
    """``ros2 param set`` once the node is discovered (each ``ros2`` call is a new
    participant that discovers the graph afresh: "Node not found" until it has)."""
    deadline = time.monotonic() + timeout
    while True:
        got = _ros2("param", "set", "--no-daemon", node, name, value, env=env)
        if "Node not found" not in got.stderr or time.monotonic() > deadline:
            return got


def _param(node: str, name: str, env: dict, timeout: float = 30.0) -> str:
    """``ros2 param get`` once the node is discovered."""
    deadline = time.monotonic() + timeout
    while True:
        got = _ros2("param", "get", "--no-daemon", node, name, env=env)
        if got.returncode == 0 or time.monotonic() > deadline:
            return got.stdout + got.stderr
        time.sleep(0.5)


def test_node_keyed_params_file_read_only_parameters_and_waiting_log(tmp_path):
    env = _env()
    log = tmp_path / "robot_1.log"
    robot = _start(
        ["ros2", "run", "formation_control", "formation_robot", "--ros-args",
         "-r", "__ns:=/robot_1", "--params-file", PARAMS_FILE],
        env, log,
    )  # fmt: skip
    try:
        # the node-keyed entries reach /robot_1/plant and /robot_1/controller
        assert "Double value is: 0.04" in _param("/robot_1/plant", "stale_age", env)
        assert "Double value is: 0.04" in _param("/robot_1/controller", "stale_age", env)
        refused = _param_set("/robot_1/plant", "rate", "500.0", env)
        assert "read-only" in refused.stdout + refused.stderr, refused.stdout + refused.stderr
        assert "Double value is: 0.0" in _param("/robot_1/plant", "rate", env)
        # alone, it says what it waits for, every few seconds
        assert _wait_for(log, r"(?s)robot_1\.plant\]: waiting for .*robot_1\.plant\]: waiting", 20)
        text = log.read_text()
        assert "the supervisor's schedule on /formation/schedule" in text
        assert "a publisher on /robot_3/odom (robot_3's plant)" in text
        assert "a publisher on /formation/edge_1 (robot_2's plant)" in text
        os.killpg(robot.pid, signal.SIGINT)
        assert robot.wait(timeout=5) == 0
    finally:
        if robot.poll() is None:
            _kill_group(robot)
    assert not BAD.search(log.read_text()), log.read_text()[-2000:]


# --------------------------------------------------------------------------- hosts
@pytest.mark.parametrize(
    "per_process, robot_processes, sensing",
    [
        (1, ["robot_1", "robot_2", "robot_3", "robot_4"], "positive_end"),
        (2, ["robot_1+robot_2", "robot_3+robot_4"], "both_ends"),
    ],
    ids=["one-robot-per-process", "two-robots-per-process-both-ends"],
)
def test_a_run_split_between_the_demo_and_a_launch_equals_the_reference(
    tmp_path, per_process, robot_processes, sensing
):
    """Two "hosts" on one machine: ``formation_demo --only`` runs the recorder, the
    exosystem and the supervisor, ``ros2 launch ... only:=`` the robots and the
    visualizer (one robot per process, or two: ``robots_per_process:=2``, then with
    every robot sensing its edges, ``edge_sensing:=both_ends``); each ends by itself,
    and the demo's analysis of the bag is the sampled reference simulation to 1e-9."""
    import sys

    from formation_control.tools.process_group import executable

    sys.path.insert(0, str(REPO / "test"))
    from test_demo import assert_csv_close

    env = _env()  # one domain for both
    out = tmp_path / "supervisor_host"
    demo = _start(
        [*executable("formation_demo"), "--only", "recorder,exosystem,supervisor"]
        + ["--discovery", "localhost", "--duration", "1", "--out", out]
        + ["--edge-sensing", sensing],
        env,
        tmp_path / "demo.log",
    )
    robots = _start(
        _launch(
            f"only:={','.join(robot_processes)},visualizer",
            f"robots_per_process:={per_process}",
            "discovery:=localhost",
            "record:=true",  # the run is recorded (on the other host)
            "duration:=1",
            f"edge_sensing:={sensing}",
        ),
        env,
        tmp_path / "launch.log",
        cwd=tmp_path,
    )
    try:
        rc_demo = demo.wait(timeout=300)
        rc_robots = robots.wait(timeout=60)
    finally:
        for p in (demo, robots):
            if p.poll() is None:
                _kill_group(p)
    demo_log = (tmp_path / "demo.log").read_text(errors="replace")
    launch_log = (tmp_path / "launch.log").read_text(errors="replace")
    assert rc_demo == 0, demo_log[-3000:]
    assert rc_robots == 0, launch_log[-3000:]
    for log in (demo_log, launch_log):
        assert not BAD.search(log), log[-3000:]
    assert "[demo] started robot" not in demo_log
    # each side started only its share (launch names its processes "[<name>-<n>]")
    assert all(f"[{name}-" in launch_log for name in robot_processes), launch_log[-3000:]
    assert not any(f"[{n}-" in launch_log for n in ("supervisor", "exosystem", "recorder"))
    ref = tmp_path / "ref"
    sim = subprocess.run(
        ["formation_sim", "--scenario", str(SCENARIO), "--out", str(ref), "--time", "sampled"]
        + ["--duration", "1", "--quiet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert sim.returncode == 0, sim.stderr
    assert_csv_close(out / "timeseries.csv", ref / "timeseries.csv")


def test_only_and_discovery_refuse_bad_values_in_one_line(tmp_path):
    from formation_control.tools.process_group import executable

    demo = subprocess.run(
        [*executable("formation_demo"), "--only", "robot_9", "--out", tmp_path / "x"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert demo.returncode == 2, demo.stderr
    assert demo.stderr.strip().splitlines() == [
        "formation_demo: error: argument --only: no process 'robot_9' in this run; its "
        "processes are recorder, exosystem, robot_1, robot_2, robot_3, robot_4, visualizer, "
        "supervisor"
    ]
    for arg, message in [
        ("discovery:=lan", "discovery must be one of localhost, subnet, not 'lan'"),
        ("robots_per_process:=0", "robots_per_process:=0 must be an integer >= 1"),
        ("edge_sensing:=sideways", "edge_sensing:='sideways': one of positive_end, both_ends"),
    ]:
        launch = subprocess.run(
            _launch(arg), env=_env(), capture_output=True, text=True, timeout=60
        )
        assert launch.returncode != 0
        assert message in launch.stdout + launch.stderr
        assert "Traceback" not in launch.stdout + launch.stderr


# --------------------------------------------------------------------------- stops
def _ros2_run_graph(tmp_path: Path, env: dict, trial: int) -> list[tuple[str, subprocess.Popen]]:
    from formation_control.contract.processes import ros_arguments, run_processes
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    procs = run_processes(SCENARIO, [r.name for r in sc.robots], duration=1.0)
    return [
        (
            p.name,
            _start(
                ["ros2", "run", "formation_control", p.executable, *ros_arguments(p)],
                env,
                tmp_path / f"{trial}-{p.name}.log",
            ),
        )
        for p in procs
    ]


def _stop_and_check(
    group: list[tuple[str, subprocess.Popen]],
    logs: list[Path],
    ros2_run: bool = False,
    launched: int = 0,
) -> list[str]:
    """SIGINT every process group; each must exit 0 within 2 s.  Returns the failures.

    ``ros2_run``: each group is a ``ros2 run`` CLI with our executable as its child.  The
    CLI waits for the child catching ``KeyboardInterrupt`` and returns the child's
    status (a child ended by SIGINT gives 254); exit -2 is the CLI itself ended by the
    signal outside that wait (our executable ended with the run and the CLI was tearing
    down: Python ends by SIGINT when ``KeyboardInterrupt`` ends it), the CLI's business;
    the logs are still judged.  ``launched``: the group is one ``ros2 launch`` of that
    many processes; its exit -2 is the same teardown of the launch CLI, and only
    counts as the CLI's when its log showed every one of them finished cleanly before
    the signal was sent (the run was over by itself)."""
    failures = []
    over = launched > 0 and _all_finished_cleanly(logs, launched)
    for _name, p in group:
        try:
            os.killpg(p.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    sent = time.monotonic()
    for name, p in group:
        try:
            rc = p.wait(timeout=max(0.0, 2.0 - (time.monotonic() - sent)) + 0.05)
        except subprocess.TimeoutExpired:
            failures.append(f"{name}: still running 2 s after SIGINT")
            _kill_group(p)
            continue
        if rc != 0 and not (ros2_run and rc == -signal.SIGINT):
            if rc == -signal.SIGINT and over:
                continue
            failures.append(f"{name}: exit {rc}")
    for path in logs:
        text = path.read_text(errors="replace")
        if ros2_run:
            text = CLI_FINALIZATION.sub("", text)
        for line in text.splitlines():
            if BAD.search(line):
                failures.append(f"{path.name}: {line}")
    return failures


#: the ``ros2 run`` CLI's own last words when the SIGINT reaches it in its interpreter's
#: finalization (``threading._shutdown``): Python prints the ``KeyboardInterrupt`` as an
#: ignored exception instead of dying by the signal (exit -2, _stop_and_check's docstring)
CLI_FINALIZATION = re.compile(
    r"Exception ignored in: <module 'threading' from [^\n]*\n"
    r"Traceback \(most recent call last\):\n"
    r'  File "[^"\n]*threading\.py", line \d+, in _shutdown\n'
    r"(?:    [^\n]*\n)*"
    r"KeyboardInterrupt: ?(?:\n|$)"
)


def _all_finished_cleanly(logs: list[Path], count: int) -> bool:
    """``ros2 launch``'s log shows ``count`` processes that finished cleanly."""
    text = "\n".join(p.read_text(errors="replace") for p in logs)
    return (
        len(set(re.findall(r"\[INFO\] \[([\w-]+)\]: process has finished cleanly", text))) == count
    )


def _ours_in_group(pgid: int) -> list[int]:
    """Pids of our executables (``lib/formation_control/formation_*``) in process group
    ``pgid`` (not the ``ros2`` CLI that started them)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[2]) != pgid:
            continue
        if any(b"/lib/formation_control/formation_" in a for a in argv[:2]):
            pids.append(int(d.name))
    return pids


def _wait_until_ours_run(group, expected: int, timeout: float = 60.0) -> None:
    """Until ``expected`` of our processes run in the groups with their stop handlers set."""
    from formation_control.tools.process_group import stop_handlers_installed

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(p.poll() is not None for _, p in group):
            return
        ours = [pid for _, p in group for pid in _ours_in_group(p.pid)]
        if len(ours) >= expected and all(stop_handlers_installed(pid) for pid in ours):
            return
        time.sleep(0.01)


def test_sigint_at_random_moments_stops_everything_cleanly(tmp_path):
    """24 stops: 8 each of formation_demo, a ros2 run graph and ros2 launch, each at a
    random moment (fixed seed) between start-up and the end of a 1 s run.

    The moment is drawn once our processes run (each has set its stop handlers, the
    first thing it does): a Ctrl-C while the ``ros2`` CLI itself is still importing
    (before it has started our executable) ends in ``ros2``'s own KeyboardInterrupt
    traceback, which is the CLI's business, not this package's.  formation_demo's
    own children, started while the signal may already be on its way, are its
    business (``ProcessGroup.interrupt``)."""
    rng = random.Random(20261215)
    kinds = ["demo", "run", "launch"] * 8
    failures: dict[int, list[str]] = {}
    stopped = 0
    for trial, kind in enumerate(kinds):
        env = _env()
        delay = rng.uniform(0.0, 5.0)  # after our processes run: start-up, run, end
        if kind == "run":
            group = _ros2_run_graph(tmp_path, env, trial)
            logs = [tmp_path / f"{trial}-{name}.log" for name, _ in group]
        elif kind == "demo":
            out = tmp_path / f"{trial}-demo"
            log = tmp_path / f"{trial}-demo.log"
            from formation_control.tools.process_group import executable

            cmd = executable("formation_demo")
            group = [("demo", _start([*cmd, "--duration", "1", "--out", out], env, log))]
            logs = [log]
        else:
            log = tmp_path / f"{trial}-launch.log"
            bag = tmp_path / f"{trial}-bag"
            group = [
                ("launch", _start(_launch("duration:=1", "record:=true", f"bag:={bag}"), env, log))
            ]
            logs = [log]
        expected = {"run": len(group), "launch": 8, "demo": 1}[kind]
        _wait_until_ours_run(group, expected)
        time.sleep(delay)
        if all(p.poll() is not None for _, p in group):
            # finished before the signal: not a stop, but it must have ended cleanly
            bad = [n for n, p in group if p.returncode != 0]
            assert not bad, (trial, kind, bad)
            continue
        stopped += 1
        got = _stop_and_check(
            group, logs, ros2_run=kind == "run", launched=expected if kind == "launch" else 0
        )
        if kind == "demo":
            # the demo reports 130 on SIGINT; its children must all have stopped cleanly
            got = [f for f in got if f != "demo: exit 130"]
            got += [
                f"{p.name}: {ln}"
                for p in sorted((out / "logs").glob("*.err")) if out.is_dir()
                for ln in p.read_text(errors="replace").splitlines() if BAD.search(ln)
            ]  # fmt: skip
        if got:
            failures[trial] = [f"{kind} after {delay:.1f} s"] + got
    print(f"\n{stopped} SIGINT stops ({len(kinds)} trials): {len(failures)} with failures")
    for trial, lines in failures.items():
        print(f"trial {trial}: " + "\n    ".join(lines))
    assert not failures, failures
    assert stopped >= 20, stopped
