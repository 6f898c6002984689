"""nodes/lifecycle.py StopSignals: a stop while the nodes are built ends the process at once,
cleanly (exit 0, no traceback), and deletes its DDS participant (no /dev/shm files left).

The stop is sent from inside the build, at a chosen place, by the process itself
(``os.kill``), so the moment is exact: in plain code, and inside a finalizer
(``__del__``), where Python cannot pass the exception on and would print
"Exception ignored in ..." with a traceback.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from formation_control.tools.fastdds_shm import SHM_DIR, zombie_locks

_PROGRAM = """
import os, signal, sys, time
from formation_control.nodes.lifecycle import run_nodes

where = sys.argv[1]

class Finalized:
    def __del__(self):
        if where == "finalizer":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs in here

def build():
    import rclpy
    node = rclpy.create_node("stop_probe")
    print("built-started", flush=True)
    if where == "code":
        os.kill(os.getpid(), signal.SIGINT)
    Finalized()  # freed at once: __del__ runs
    for _ in range(500):  # 5 s of building that a stop must cut short
        time.sleep(0.01)
    print("build finished", flush=True)
    return [node], None

t0 = time.monotonic()
status = run_nodes("stop_probe", build)
print(f"status {status} after {time.monotonic() - t0:.2f} s", flush=True)
sys.exit(status)
"""


def _zombies() -> set[str]:
    return set(zombie_locks(SHM_DIR))


@pytest.mark.parametrize("where", ["code", "finalizer"])
def test_a_stop_while_building_ends_cleanly_and_deletes_the_participant(ros_env, where):
    before = _zombies()
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", _PROGRAM, where],
        env=ros_env.env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    wall = time.monotonic() - start
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "built-started" in out, out
    assert "build finished" not in out, out  # the building was cut short
    assert "Traceback" not in out and "Exception ignored" not in out, out
    assert wall < 30, out
    time.sleep(0.1)
    assert not (_zombies() - before), "the participant left its shared-memory files"


_STALLING = """
import ctypes, sys
from rclpy.task import Future
from formation_control.nodes.lifecycle import run_nodes

def build():
    import rclpy
    node = rclpy.create_node("stall_probe")
    def stall():  # as Fast DDS's busy-wait does: a C call that holds the GIL
        print("stalling", flush=True)
        ctypes.PyDLL(None).sleep(30)
    node.destroy_node = stall
    done = Future()
    done.set_result("finished")
    return [node], done

sys.exit(run_nodes("stall_probe", build))
"""


def test_a_release_stalled_in_a_c_call_still_ends_the_process(ros_env):
    """release_ros: a teardown that a C call holds up (GIL and all) ends after
    STALL_EXIT s with the run's status and one line, not when the call returns."""
    from formation_control.nodes.lifecycle import STALL_EXIT

    proc = subprocess.Popen(
        [sys.executable, "-c", _STALLING],
        env=ros_env.env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "stalling"
        stalled = time.monotonic()
        rc = proc.wait(timeout=25)  # the stall itself lasts 30 s
        ended = time.monotonic() - stalled
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, out
    assert STALL_EXIT <= ended < STALL_EXIT + 2.0, (ended, out)
    assert "stall_probe: releasing ROS still runs after" in out, out
    assert "Traceback" not in out and "Timeout" not in out, out


_GOING_ON = """
import sys, time
from rclpy.task import Future
from formation_control.nodes.lifecycle import RELEASE_TIMEOUT, STALL_EXIT, run_nodes

def build():
    import rclpy
    done = Future()
    done.set_result("finished")
    return [rclpy.create_node("going_on")], done

status = run_nodes("going_on", build)
time.sleep(max(STALL_EXIT, RELEASE_TIMEOUT) + 1.0)  # past both watches of the release
print(f"still here, status {status}", flush=True)
sys.exit(7)
"""


def test_a_caller_goes_on_after_a_release(ros_env):
    """run_nodes used as a library: once it has released ROS, neither the stall exit
    nor the teardown watchdog ends the caller's process."""
    proc = subprocess.run(
        [sys.executable, "-c", _GOING_ON],
        env=ros_env.env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 7, out
    assert "still here, status 0" in out, out
    assert "releasing ROS still runs" not in out and "Timeout" not in out, out


def test_exit_now_writes_the_profile_of_a_process_under_cprofile(tmp_path):
    """``python -m cProfile -o FILE`` writes FILE when the program returns; ours end
    through ``exit_now`` (no teardown), which writes it itself (``FORMATION_PROFILE_OUT``:
    how ``FORMATION_DEMO_PROFILE`` profiles a child)."""
    import os
    import pstats

    from formation_control.contract.signals import PROFILE_OUT

    script = tmp_path / "prog.py"
    script.write_text(
        "from formation_control.contract.signals import exit_now\n"
        "def busy():\n    return sum(range(10000))\n"
        "busy()\nexit_now(3)\n"
    )
    for with_env in (False, True):
        out = tmp_path / f"prog{with_env}.prof"
        env = {**os.environ, PROFILE_OUT: str(out)} if with_env else dict(os.environ)
        cmd = [sys.executable, "-m", "cProfile", "-o", str(out), str(script)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 3, proc.stderr
        assert out.exists() == with_env
    names = {func[2] for func in pstats.Stats(str(out)).stats}
    assert "busy" in names


_STUCK_AT_START = """
import ctypes, os, signal, sys
from rclpy.task import Future
from formation_control.nodes import lifecycle

lifecycle.START_STALL = float(sys.argv[1])
stuck_starts = int(sys.argv[2])

def build():
    import rclpy
    start = 1 if os.environ.get(lifecycle.RESTARTED_ENV) == "1" else 0
    print("building", os.getpid(), start, flush=True)
    if start < stuck_starts:
        # stuck in C with the GIL released, as Fast DDS in regenerate_port: the stop
        # signals go to another thread, so no Python handler runs here
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        ctypes.CDLL(None).sleep(30)
    done = Future()
    done.set_result("finished")
    return [rclpy.create_node("stuck_probe")], done

sys.exit(lifecycle.run_nodes("stuck_probe", build))
"""


def _stuck_at_start(tmp_path, ros_env, stuck_starts: int, stop_after: float | None = None):
    import os
    import signal

    script = tmp_path / "stuck_probe.py"
    script.write_text(_STUCK_AT_START)
    proc = subprocess.Popen(
        [sys.executable, str(script), "1.0", str(stuck_starts)],
        env=ros_env.env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        began = time.monotonic()
        if stop_after is not None:
            time.sleep(stop_after)
            os.kill(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=25)  # a stuck start lasts 30 s
        return rc, time.monotonic() - began, first + proc.stdout.read(), proc.pid
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_process_stuck_creating_its_nodes_starts_again_once(tmp_path, ros_env):
    """restart_if_stuck: creating the nodes blocked in C (the GIL released) for
    START_STALL s starts the process again by an exec (same pid, one warning line),
    and the new image runs normally."""
    rc, took, out, pid = _stuck_at_start(tmp_path, ros_env, stuck_starts=1)
    assert rc == 0, out
    assert out.count("building") == 2, out
    assert f"building {pid} 0" in out and f"building {pid} 1" in out, out
    assert out.count("stuck_probe: warning: creating the nodes still runs after 1 s") == 1, out
    assert took < 15, (took, out)
    assert "Traceback" not in out, out


def test_a_process_stuck_again_after_its_restart_ends_with_one_line(tmp_path, ros_env):
    """A restarted process stuck again ends with status 1 and one error line (no
    second restart)."""
    rc, took, out, _ = _stuck_at_start(tmp_path, ros_env, stuck_starts=2)
    assert rc == 1, out
    assert out.count("building") == 2, out
    assert out.count("stuck_probe: error: creating the nodes still runs after 1 s") == 1, out
    assert took < 15, (took, out)
    assert "Traceback" not in out, out


def test_a_stop_while_stuck_creating_the_nodes_ends_without_a_restart(tmp_path, ros_env):
    """A SIGINT while the main thread is stuck (its Python handler cannot run) ends
    the process with status 0 at the stall's deadline instead of starting it again."""
    rc, took, out, _ = _stuck_at_start(tmp_path, ros_env, stuck_starts=1, stop_after=0.3)
    assert rc == 0, out
    assert out.count("building") == 1, out
    assert "stuck_probe: stopped while creating its nodes" in out, out
    assert "warning" not in out and took < 5, (took, out)


def test_the_restart_command_runs_the_same_script_or_the_entry_module(monkeypatch, tmp_path):
    from formation_control.nodes.lifecycle import restart_command

    script = tmp_path / "formation_robot"
    script.write_text("")
    monkeypatch.setattr(sys, "argv", [str(script), "--ros-args", "-p", "robot_id:=2"])
    assert restart_command("robot") == [sys.executable, *sys.argv]
    monkeypatch.setattr(sys, "argv", ["-c", "--ros-args"])
    assert restart_command("robot") == [
        sys.executable,
        "-m",
        "formation_control.nodes.entry",
        "robot",
        "--ros-args",
    ]
