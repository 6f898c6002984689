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
