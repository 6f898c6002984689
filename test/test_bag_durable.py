"""Durable bags: the recorder's bag survives SIGINT at any moment, SIGKILL and a full disk.

One publisher process streams ``/robot_1/odom`` (stamp ``sec`` = a counter, so
the recorded stamps must be consecutive) for the whole module; each test
starts ``formation_recorder`` children against it.  The truncated-file case
(24 random cuts of a closed bag, every message before the cut read back) is in
``test_bag_recovery.py``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from formation_control.bag.recovery import bag_problem, find_mcap, repair_bag, scan_mcap
from formation_control.tools.process_group import stop_handlers_installed

SRC = Path(__file__).resolve().parents[1] / "src" / "formation_control"
TOPIC = "/robot_1/odom"

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_env")]

PUBLISHER = """
import sys, time, rclpy
from rclpy.qos import QoSProfile
from nav_msgs.msg import Odometry
from rclpy.signals import SignalHandlerOptions
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node('durable_test_pub')
pub = node.create_publisher(Odometry, '/robot_1/odom', QoSProfile(depth=1000))
m = Odometry()
m.child_frame_id = 'x' * int(sys.argv[1])
i = 0
print('publishing', flush=True)
while True:
    for _ in range(20):
        m.header.stamp.sec = i
        pub.publish(m)
        i += 1
    time.sleep(0.01)
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.fixture(scope="module")
def publisher():
    """~2000 odometry messages/s (of ~1 kB) until the module ends."""
    proc = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, "600"],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout.readline().strip() == "publishing"
    yield proc
    proc.kill()
    proc.wait(timeout=10)


def _recorder(out: Path, *params: str) -> subprocess.Popen:
    """``formation_recorder`` as installed (its stop handlers set before anything loads)."""
    cmd = [sys.executable, str(SRC / "bin" / "formation_recorder"), "--ros-args"]
    for p in (f"output:={out}", f"topics:=[{TOPIC}]", *params):
        cmd += ["-p", p]
    return subprocess.Popen(
        cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _stamps(mcap: Path) -> list[int]:
    """The recorded odometry stamps' ``sec`` (every message the file still holds)."""
    from formation_control.bag.cdr import cdr_stamp

    got: list[int] = []
    scan_mcap(mcap, on_message=lambda m: got.append(cdr_stamp(bytes(m.data))[0]))
    return got


def _consecutive(stamps: list[int]) -> bool:
    return stamps == list(range(stamps[0], stamps[0] + len(stamps))) if stamps else True


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_sigint_at_random_moments_always_closes_the_bag(publisher, tmp_path):
    """20 SIGINTs at random moments (start-up included): exit 0, bag closed, no gap.

    The random moment is drawn once the recorder has its stop handlers: a SIGINT
    during the interpreter's own start-up (``site``, before our first line) ends
    any Python program with the interpreter's message, as ``formation_demo``
    knows (``process_group.stop_handlers_installed``).
    """
    rng = random.Random(11)
    stops, closed, messages, slowest = 0, 0, 0, 0.0
    for trial in range(20):
        bag = tmp_path / f"bag{trial}"
        rec = _recorder(bag)
        deadline = time.monotonic() + 10.0
        while not stop_handlers_installed(rec.pid) and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 2.0))
        t0 = time.monotonic()
        rec.send_signal(signal.SIGINT)
        log, _ = rec.communicate(timeout=30)
        slowest = max(slowest, time.monotonic() - t0)
        stops += 1
        assert rec.returncode == 0, log
        assert "Traceback" not in log, log
        if not bag.exists():  # stopped before the bag was created
            continue
        assert bag_problem(bag) is None, log
        meta = _metadata(bag)
        assert meta["custom_data"]["state"] == "closed"
        stamps = _stamps(find_mcap(bag))
        assert len(stamps) == meta["message_count"] and _consecutive(stamps), log
        closed += 1
        messages += len(stamps)
    print(
        f"\nSIGINT stops {stops}, bags closed {closed}, messages {messages}, "
        f"slowest exit {slowest:.2f} s"
    )
    # within the demo's recorder grace; most trials reach the recording stage
    assert slowest < 10.0 and closed >= 10


def test_sigkill_loses_nothing_before_the_last_checkpoint(publisher, tmp_path):
    bag = tmp_path / "bag"
    rec = _recorder(bag, "checkpoint_period:=0.2")
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if _metadata(bag)["message_count"] >= 2000:
                    break
            except (OSError, TypeError, KeyError, yaml.YAMLError):
                pass
            time.sleep(0.05)
        else:
            pytest.fail("the recorder wrote no checkpoint with 2000 messages")
    finally:
        rec.kill()
        log, _ = rec.communicate(timeout=10)
    checkpointed = _metadata(bag)["message_count"]  # the last checkpoint before the kill
    assert bag_problem(bag), "a killed recorder's bag cannot look finished"
    stamps = _stamps(find_mcap(bag))
    assert len(stamps) >= checkpointed and _consecutive(stamps), log
    sal = repair_bag(bag)
    assert sal.messages == len(stamps) and bag_problem(bag) is None
    assert _stamps(find_mcap(bag)) == stamps
    print(f"\nSIGKILL: {checkpointed} messages checkpointed, {len(stamps)} recovered")


@pytest.fixture
def small_fs(tmp_path):
    mnt = tmp_path / "fs"
    mnt.mkdir()
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)],
            check=True,
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {exc}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=10)


def test_full_disk_stops_recording_and_closes_the_bag(publisher, small_fs):
    """8 MiB tmpfs, 3 MiB reserve: one error line, exit 0, a closed bag of consecutive messages."""
    bag = small_fs / "bag"
    rec = _recorder(bag, "reserve_mb:=3.0", "checkpoint_period:=0.2", "stop_on_finished:=false")
    try:
        log, _ = rec.communicate(timeout=60)
    finally:
        if rec.poll() is None:
            rec.kill()
    assert rec.returncode == 0, log
    assert "Traceback" not in log, log
    errors = [ln for ln in log.splitlines() if "ERROR" in ln]
    assert len(errors) == 1 and "below the reserve" in errors[0], log
    assert bag_problem(bag) is None, log
    meta = _metadata(bag)
    assert "below the reserve" in meta["custom_data"]["recording_stopped"]
    stamps = _stamps(find_mcap(bag))
    assert len(stamps) == meta["message_count"] > 1000
    gaps = [(i, a, b) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b != a + 1]
    assert _consecutive(stamps), f"gaps (index, stamp, next stamp): {gaps[:10]}; {log[-2000:]}"
    st = os.statvfs(small_fs)
    assert st.f_bavail * st.f_frsize > 2**20  # the reserve was kept
    print(f"\nfull disk: {len(stamps)} messages in a closed bag; {errors[0].strip()}")


def test_recorder_refuses_to_start_below_the_reserve(small_fs):
    proc = subprocess.run(
        [sys.executable, "-m", "formation_control.nodes.recorder", "--ros-args",
         "-p", f"output:={small_fs / 'bag'}", "-p", "reserve_mb:=100.0"],
        env=_env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "below the reserve" in lines[0], proc.stderr
    assert not (small_fs / "bag").exists()
