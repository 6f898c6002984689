"""tools/fastdds_shm.py: a killed participant's /dev/shm files are removed, a live one's kept."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time

import pytest

from formation_control.tools.fastdds_shm import SHM_DIR, clean_zombie_shm


def test_unlocked_files_go_and_held_ones_stay(tmp_path):
    for name in (
        "fastrtps_port7411",
        "fastrtps_port7411_el",
        "sem.fastrtps_port7411_mutex",
        "fastrtps_0123456789abcdef",
        "fastrtps_0123456789abcdef_el",
        "fastrtps_port7413",
        "fastrtps_port7413_el",
        "unrelated_el",
    ):
        (tmp_path / name).write_bytes(b"")
    with open(tmp_path / "fastrtps_port7413_el", "ab") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert clean_zombie_shm(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fastrtps_port7413",
        "fastrtps_port7413_el",
        "unrelated_el",
    ]
    assert clean_zombie_shm(tmp_path / "missing") == 0


_PARTICIPANT = """
import sys, time
import rclpy
rclpy.init()
node = rclpy.create_node("shm_probe")
print("up", flush=True)
time.sleep(60)
"""


def _participant(env) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", _PARTICIPANT], env=env, stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "up"
    return p


def _ours(before: set[str]) -> set[str]:
    return {n for n in os.listdir(SHM_DIR) if n.startswith("fastrtps_")} - before


def test_a_killed_participants_files_are_removed_a_live_ones_kept(ros_env):
    if not SHM_DIR.is_dir():
        pytest.skip(f"{SHM_DIR} is absent: no shared-memory transport here")
    clean_zombie_shm()
    before = {n for n in os.listdir(SHM_DIR) if n.startswith("fastrtps_")}
    live = _participant(ros_env.env())
    try:
        live_files = _ours(before)
        killed = _participant(ros_env.env())
        killed_files = _ours(before | live_files)
        assert killed_files, "the participant made no shared-memory files"
        killed.send_signal(signal.SIGKILL)
        killed.wait()
        time.sleep(0.1)
        assert killed_files <= _ours(before), "SIGKILL left nothing behind: nothing to test"
        assert clean_zombie_shm() >= 1
        left = _ours(before)
        assert not left & killed_files, "the killed participant's files are still there"
        assert live_files <= left, "a live participant's files were removed"
    finally:
        live.kill()
        live.wait()
        clean_zombie_shm()
