"""contract/processes.py: one host's share of a run (``--only`` / ``only:=``) and the
discovery choice (``--discovery`` / ``discovery:=``), without starting anything."""

from __future__ import annotations

from pathlib import Path

import pytest

from formation_control.contract.processes import (
    awaited,
    discovery_environment,
    robot_groups,
    ros_arguments,
    run_processes,
    select_processes,
)

SC = Path(__file__).resolve().parents[1] / "config" / "paper_scenario.yaml"
ROBOTS = ["robot_1", "robot_2", "robot_3", "robot_4"]


def _run(bag="/tmp/b"):
    return run_processes(SC, ROBOTS, bag=bag)


def test_all_processes_without_a_selection():
    procs = _run()
    assert select_processes(procs, None) == procs
    assert select_processes(procs, "") == procs
    assert awaited(procs) == {"recorder", "supervisor"}


def test_a_selection_keeps_the_start_order_and_every_parameter():
    procs = _run()
    mine = select_processes(procs, "supervisor, robot_2,recorder")
    assert [p.name for p in mine] == ["recorder", "robot_2", "supervisor"]
    assert mine == [p for p in procs if p.name in {"recorder", "robot_2", "supervisor"}]
    # a host without the recorder still tells its nodes that the run is recorded
    robot = select_processes(procs, ["robot_2"])[0]
    assert robot.parameters["expect_recorder"] is True


def test_a_host_without_required_processes_waits_for_all_of_its_own():
    procs = _run()
    assert awaited(select_processes(procs, "robot_1,robot_2")) == {"robot_1", "robot_2"}
    assert awaited(select_processes(procs, "robot_1,supervisor")) == {"supervisor"}
    # nor for a viewer: one that missed a short run would wait for it forever
    assert awaited(select_processes(procs, "robot_1,visualizer")) == {"robot_1"}
    assert awaited(select_processes(procs, "visualizer")) == {"visualizer"}


@pytest.mark.parametrize(
    "only, message",
    [
        ("robot_9", "no process 'robot_9' in this run; its processes are recorder, exosystem"),
        ("robot_1,robot_1", "process 'robot_1' named twice"),
    ],
)
def test_a_bad_selection_is_one_line(only, message):
    with pytest.raises(ValueError, match=message) as err:
        select_processes(_run(), only)
    assert "\n" not in str(err.value)


def test_the_recorder_is_not_in_a_run_without_a_bag():
    with pytest.raises(ValueError, match="no process 'recorder'"):
        select_processes(_run(bag=None), "recorder")


def test_robots_grouped_per_process_keep_their_namespaces_in_the_nodes():
    assert robot_groups(ROBOTS, 1) == [[r] for r in ROBOTS]
    assert robot_groups(ROBOTS, 3) == [ROBOTS[:3], ROBOTS[3:]]
    assert robot_groups(ROBOTS, 9) == [ROBOTS]
    procs = run_processes(SC, ROBOTS, robots_per_process=3)
    robots = [p for p in procs if p.executable == "formation_robot"]
    assert [p.name for p in robots] == ["robot_1+robot_2+robot_3", "robot_4"]
    group, single = robots
    # a group runs in the root namespace (each node gets its robot's), a single robot in its own
    assert group.namespace == "" and group.parameters["robots"] == "robot_1,robot_2,robot_3"
    assert "robot_id" not in group.parameters
    assert single.namespace == "/robot_4" and single.parameters["robot_id"] == "robot_4"
    assert "-p" in ros_arguments(group) and "robots:=robot_1,robot_2,robot_3" in ros_arguments(
        group
    )
    assert "-r" not in ros_arguments(group)
    # every other process and every other parameter as with one robot per process
    others = [p for p in procs if p.executable != "formation_robot"]
    assert others == [p for p in _run(bag=None) if p.executable != "formation_robot"]
    assert select_processes(procs, "robot_4,robot_1+robot_2+robot_3") == robots


@pytest.mark.parametrize("k", [0, -1, 1.5, True])
def test_robots_per_process_below_one_or_not_an_integer_is_refused(k):
    with pytest.raises(ValueError, match="robots per process must be"):
        run_processes(SC, ROBOTS, robots_per_process=k)


def test_edge_sensing_goes_to_every_node_of_the_fleet():
    procs = {p.name: p for p in run_processes(SC, ROBOTS, bag="/tmp/b", edge_sensing="both_ends")}
    fleet = ["exosystem", *ROBOTS, "supervisor"]
    assert all(procs[n].parameters["edge_sensing"] == "both_ends" for n in fleet)
    for viewer in ("recorder", "visualizer"):  # neither reads an edge from a plant
        assert "edge_sensing" not in procs[viewer].parameters
    # the default is the parameter's own default: nothing extra on the command lines
    assert not any("edge_sensing" in p.parameters for p in _run())
    with pytest.raises(ValueError, match="edge sensing must be one of positive_end, both_ends"):
        run_processes(SC, ROBOTS, edge_sensing="sideways")


def test_the_visualizer_yields_the_cpu_in_real_time_only():
    from formation_control.contract.processes import VIEWER_NICE

    for mode, nice in (("lockstep", 0), ("realtime", VIEWER_NICE)):
        procs = run_processes(SC, ROBOTS, mode=mode, bag="/tmp/b")
        assert {p.name: p.nice for p in procs if p.nice} == ({"visualizer": nice} if nice else {})
    assert VIEWER_NICE > 0


def test_a_child_starts_with_its_niceness(tmp_path):
    """formation_demo's children: ``Child.nice`` is added to the niceness the child
    inherits, in lockstep (SCHED_BATCH) and in real time."""
    import os
    import sys

    from formation_control.tools.process_group import Child, ProcessGroup

    probe = [sys.executable, "-c", "import os; print(os.nice(0), os.sched_getscheduler(0))"]
    base = os.nice(0)
    for batch in (False, True):
        for name, nice in (("plain", 0), ("viewer", 7)):
            group = ProcessGroup(tmp_path / f"logs-{batch}", batch=batch)
            child = Child(name, probe, nice=nice)
            group.start(child, dict(os.environ))
            assert child.proc.wait(timeout=30) == 0
            group.close()
            got = child.out_path.read_text().split()
            assert int(got[0]) == min(base + nice, 19), (batch, name, got)
            assert int(got[1]) == (os.SCHED_BATCH if batch else os.SCHED_OTHER), (batch, got)


def test_discovery_choices():
    assert discovery_environment("localhost") == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert discovery_environment("subnet") == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    with pytest.raises(ValueError, match="one of localhost, subnet, not 'lan'"):
        discovery_environment("lan")


def test_the_launch_file_signals_children_without_reaping_them():
    """launch/formation.launch.py: a signal to a child goes straight to ``os.kill``;
    ``Popen.send_signal`` would ``poll()`` first and reap a child that has just
    exited, before asyncio's watcher (python/cpython#87744: launch then reports a
    clean exit as "process has died ... exit code 255")."""
    import importlib.util
    import os
    import signal
    import subprocess
    import sys
    from asyncio import base_subprocess

    if sys.version_info >= (3, 13):
        pytest.skip("Python 3.13 signals asyncio children with os.kill itself")
    path = SC.parents[1] / "src" / "formation_control" / "launch" / "formation.launch.py"
    spec = importlib.util.spec_from_file_location("formation_launch", path)
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    launch_file._signal_children_directly()

    child = subprocess.Popen(["true"])
    while True:  # exited, not reaped: what the watcher would collect
        if os.waitid(os.P_PID, child.pid, os.WEXITED | os.WNOWAIT | os.WNOHANG):
            break
    transport = object.__new__(base_subprocess.BaseSubprocessTransport)
    transport._proc, transport._returncode = child, None
    transport.send_signal(signal.SIGINT)
    transport.terminate()
    transport._closed = True  # not a real transport: nothing to close
    assert child.returncode is None  # nothing polled it
    _, status = os.waitpid(child.pid, 0)  # still there for the watcher, exit status 0
    assert os.waitstatus_to_exitcode(status) == 0
