"""``tools/forked.py``: a node process forked from the demo.

The forked entry point is a stand-in, patched in before the fork (the child inherits
it), so that only the last test makes a DDS participant."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formation_control.nodes import entry
from formation_control.tools import forked
from formation_control.tools.forked import ForkedProcess, fork_node, node_module

LIB = "/opt/ws/install/formation_control/lib/formation_control"


@pytest.mark.parametrize(
    "cmd, module",
    [
        ([f"{LIB}/formation_robot", "--ros-args"], "robot"),
        ([f"{LIB}/formation_recorder"], "recorder"),
        ([f"{LIB}/formation_visualizer"], "visualizer"),
        ([f"{LIB}/formation_demo"], None),  # not a node
        (["/tmp/bin/formation_robot"], None),  # a stand-in, not the installed one
        ([sys.executable, "-m", "cProfile", f"{LIB}/formation_robot"], None),  # profiled
        ([], None),
    ],
)
def test_only_our_installed_node_executables_are_forked(cmd, module):
    assert node_module(cmd) == module


def _report(module: str, unblock=None):
    """Stand-in for ``entry.start`` in the child: what the child was given, on stdout."""
    from formation_control.contract.signals import install_early

    install_early()
    pending = sorted(int(s) for s in signal.sigpending())
    if unblock is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, unblock)
    print(
        json.dumps(
            {
                "module": module,
                "argv": sys.argv,
                "env": os.environ.get("FORKED_TEST"),
                "demo_only": os.environ.get("FORKED_DEMO_ONLY"),
                "pgid": os.getpgid(0),
                "pid": os.getpid(),
                "comm": Path("/proc/self/comm").read_text().strip(),
                "nice": os.nice(0),
                "pending": pending,
            }
        )
    )
    raise SystemExit(int(os.environ.get("FORKED_STATUS", "0")))


def _fork(monkeypatch, tmp_path, start, env_extra=None, setup=lambda: None, name="robot"):
    monkeypatch.setattr(entry, "start", start)
    out = open(tmp_path / "out", "wb")
    err = open(tmp_path / "err", "wb")
    env = {"PATH": os.environ.get("PATH", ""), "FORKED_TEST": "child", **(env_extra or {})}
    try:
        return fork_node(
            [f"{LIB}/formation_{name}", "--ros-args", "-r", "__ns:=/robot_1"],
            env,
            out.fileno(),
            err.fileno(),
            0,
            setup,
            [],
        )
    finally:
        out.close()
        err.close()


def test_the_child_gets_its_arguments_environment_group_and_log_files(monkeypatch, tmp_path):
    monkeypatch.setenv("FORKED_DEMO_ONLY", "demo")
    proc = _fork(monkeypatch, tmp_path, _report, {"FORKED_STATUS": "7"}, setup=lambda: os.nice(3))
    assert isinstance(proc, ForkedProcess)
    assert proc.wait(timeout=20) == 7
    got = json.loads((tmp_path / "out").read_text())
    assert got["module"] == "robot"
    assert got["argv"] == [f"{LIB}/formation_robot", "--ros-args", "-r", "__ns:=/robot_1"]
    assert got["env"] == "child" and got["demo_only"] is None  # its environment, not ours
    assert got["pgid"] == got["pid"] == proc.pid  # a process group of its own (0)
    assert got["comm"] == "formation_robot"
    assert got["nice"] == os.nice(0) + 3  # the setup ran in the child
    assert (tmp_path / "err").read_text() == ""
    assert proc.poll() == 7 and proc.returncode == 7


def _raise(module: str, unblock=None):
    raise RuntimeError(f"boom in {module}")


def test_an_exception_in_the_child_ends_it_with_1_and_never_returns_here(monkeypatch, tmp_path):
    parent = os.getpid()
    proc = _fork(monkeypatch, tmp_path, _raise, name="supervisor")
    assert os.getpid() == parent  # only the parent gets here
    assert proc.wait(timeout=20) == 1
    err = (tmp_path / "err").read_text()
    assert "RuntimeError: boom in supervisor" in err


def _wait_for_signal(module: str, unblock=None):
    from formation_control.contract.signals import install_early

    install_early(lambda signum: 40 + signum)  # the early handler: exit 40 + signal
    if unblock is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, unblock)
    time.sleep(30)
    raise SystemExit(5)


def test_a_signal_sent_before_the_early_handlers_reaches_them(monkeypatch, tmp_path):
    """The stop signals stay blocked from before the fork until the child's early
    handlers are in: a SIGINT while the child is still being set up (its ``setup``
    sleeps) ends it through them, not through the demo's handler or the default."""
    old = signal.signal(signal.SIGINT, lambda *_: None)  # the demo's handler, in the parent
    try:
        proc = _fork(monkeypatch, tmp_path, _wait_for_signal, setup=lambda: time.sleep(0.5))
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=20) == 40 + signal.SIGINT
    finally:
        signal.signal(signal.SIGINT, old)
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == set()  # ours unblocked again


def test_kill_and_wait_like_popen(monkeypatch, tmp_path):
    proc = _fork(monkeypatch, tmp_path, _wait_for_signal)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.2)
    proc.kill()
    assert proc.wait(timeout=20) == -signal.SIGKILL
    proc.send_signal(signal.SIGINT)  # ended: nothing to signal, no error


def _python_passes(code: str) -> None:
    """``code`` run in a fresh interpreter (its asserts) ends with status 0."""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_preload_imports_the_node_modules_and_freezes_the_heap():
    _python_passes(
        "import gc, sys\n"
        "from formation_control.tools.forked import preload\n"
        "preload(['exosystem'])\n"
        "assert 'formation_control.nodes.exosystem' in sys.modules\n"
        "assert 'formation_control.nodes.recorder' not in sys.modules\n"
        "assert 'rosidl_generator_py.generate_py_impl' in sys.modules\n"
        "assert gc.get_freeze_count() > 10000, gc.get_freeze_count()\n"
        "import rclpy; assert not rclpy.ok()\n"
    )
    assert forked.NODE_MODULES["formation_robot"] == "robot"


def test_no_fork_from_a_process_with_threads_or_a_ros_context(ros_env):
    _python_passes(
        "import threading, time\n"
        "from formation_control.tools.forked import can_fork\n"
        "assert can_fork()\n"
        "t = threading.Thread(target=time.sleep, args=(1,)); t.start()\n"
        "assert not can_fork()\n"
        "t.join()\n"
        "import rclpy\n"
        "assert can_fork()\n"
        "rclpy.init()\n"
        "assert not can_fork()\n"
        "rclpy.shutdown()\n"
        "assert can_fork()\n"
    )


def test_lttng_ust_fork_hooks_are_found_where_rclpy_loads_lttng():
    """rclpy's libraries load LTTng-UST; a fork without exec must go through its hooks."""
    _python_passes(
        "import rclpy\n"
        "from formation_control.tools.forked import _ust_fork_hooks\n"
        "maps = open('/proc/self/maps').read()\n"
        "hooks = _ust_fork_hooks()\n"
        "assert (hooks is not None) == ('/liblttng-ust' in maps), maps.count('lttng')\n"
        "assert hooks is None or len(hooks) == 3\n"
    )
