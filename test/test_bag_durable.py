"""Durable bags: the recorder's bag survives SIGINT at any moment and a full disk.

One publisher process streams ``/robot_1/odom`` (stamp ``sec`` = a counter, so
the recorded stamps must be consecutive; ``bag_stream.py``) for the whole module;
each test starts ``formation_recorder`` children against it.  SIGKILL is in
``test_bag_sigkill.py`` (a module of its own, which says why); the truncated-file
case (24 random cuts of a closed bag, every message before the cut read back) is
in ``test_bag_recovery.py``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pytest
from bag_stream import (
    consecutive,
    metadata,
    odometry_stream,
    recorded_stamps,
    start_recorder,
    stream_env,
)

from formation_control.bag.recovery import bag_problem, find_mcap
from formation_control.tools.process_group import stop_handlers_installed

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_env")]


@pytest.fixture(scope="module")
def publisher():
    yield from odometry_stream()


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
        rec = start_recorder(bag)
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
        meta = metadata(bag)
        assert meta["custom_data"]["state"] == "closed"
        stamps = recorded_stamps(find_mcap(bag))
        assert len(stamps) == meta["message_count"] and consecutive(stamps), log
        closed += 1
        messages += len(stamps)
    print(
        f"\nSIGINT stops {stops}, bags closed {closed}, messages {messages}, "
        f"slowest exit {slowest:.2f} s"
    )
    # within the demo's recorder grace; most trials reach the recording stage
    assert slowest < 10.0 and closed >= 10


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
    rec = start_recorder(
        bag, "reserve_mb:=3.0", "checkpoint_period:=0.2", "stop_on_finished:=false"
    )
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
    meta = metadata(bag)
    assert "below the reserve" in meta["custom_data"]["recording_stopped"]
    stamps = recorded_stamps(find_mcap(bag))
    assert len(stamps) == meta["message_count"] > 1000
    gaps = [(i, a, b) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b != a + 1]
    assert consecutive(stamps), f"gaps (index, stamp, next stamp): {gaps[:10]}; {log[-2000:]}"
    st = os.statvfs(small_fs)
    assert st.f_bavail * st.f_frsize > 2**20  # the reserve was kept
    print(f"\nfull disk: {len(stamps)} messages in a closed bag; {errors[0].strip()}")


def test_recorder_refuses_to_start_below_the_reserve(small_fs):
    proc = subprocess.run(
        [sys.executable, "-m", "formation_control.nodes.recorder", "--ros-args",
         "-p", f"output:={small_fs / 'bag'}", "-p", "reserve_mb:=100.0"],
        env=stream_env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "below the reserve" in lines[0], proc.stderr
    assert not (small_fs / "bag").exists()
