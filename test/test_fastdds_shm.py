"""tools/fastdds_shm.py: a killed participant's /dev/shm files are removed, a live one's kept."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys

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


def _owned_shm(pid: int) -> set[str]:
    """The /dev/shm segments and ports of process ``pid``'s participant: those whose lock
    file it has open (it also maps other participants' files, to write to them)."""
    names = set()
    for line in open(f"/proc/{pid}/maps", encoding="utf-8", errors="replace"):
        path = line.split(None, 5)[-1].strip()
        if path.startswith(f"{SHM_DIR}/fastrtps_"):
            names.add(path.rsplit("/", 1)[1])
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith(f"{SHM_DIR}/fastrtps_"):
            names.add(target.rsplit("/", 1)[1])
    locks = {n for n in names if n.endswith("_el")}
    return locks | {n[:-3] for n in locks}


def test_a_killed_participants_files_are_removed_a_live_ones_kept(ros_env):
    if not SHM_DIR.is_dir():
        pytest.skip(f"{SHM_DIR} is absent: no shared-memory transport here")
    live = _participant(ros_env.env())
    try:
        killed = _participant(ros_env.env())
        live_files = _owned_shm(live.pid)
        killed_files = _owned_shm(killed.pid)
        assert live_files and killed_files, "no shared-memory files: nothing to test"
        killed.send_signal(signal.SIGKILL)
        killed.wait()
        left = {f for f in killed_files if (SHM_DIR / f).exists()}
        assert left, "SIGKILL left nothing behind: nothing to test"
        assert clean_zombie_shm() >= 1
        assert not {f for f in killed_files if (SHM_DIR / f).exists()}, "zombie files left"
        assert all((SHM_DIR / f).exists() for f in live_files), "a live participant's file went"
    finally:
        live.kill()
        live.wait()
        clean_zombie_shm()
