"""tools/fastdds_shm.py: a killed participant's /dev/shm files are removed, a live one's kept."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys

import pytest

from formation_control.contract.discovery import open_files
from formation_control.tools.fastdds_shm import SHM_DIR, clean_zombie_shm, port_locks_held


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


def test_a_segment_its_creator_left_half_made_goes(tmp_path):
    """A process killed while creating a port leaves boost's state word at 1
    ("initializing"); every later participant opening that port spins forever.
    Older than STUCK_AFTER, such a file goes with its mutex; a made one, or one
    being made right now, stays."""
    import time

    from formation_control.tools.fastdds_shm import STUCK_AFTER, stuck_segments

    made, half, empty, fresh = (
        "fastrtps_port10913", "fastrtps_port10915", "fastrtps_0123456789abcdef",
        "fastrtps_port10917",
    )  # fmt: skip
    (tmp_path / made).write_bytes((2).to_bytes(4, "little") + bytes(60))
    (tmp_path / half).write_bytes((1).to_bytes(4, "little") + bytes(60))
    (tmp_path / empty).write_bytes(b"")
    (tmp_path / fresh).write_bytes((1).to_bytes(4, "little") + bytes(60))
    for name in (made, half, empty):
        (tmp_path / f"sem.{name}_mutex").write_bytes(b"")
    old = time.time() - STUCK_AFTER - 1
    for name in (made, half, empty):
        os.utime(tmp_path / name, (old, old))
    assert stuck_segments(tmp_path) == [empty, half]
    assert clean_zombie_shm(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        made, fresh, f"sem.{made}_mutex"
    ]  # fmt: skip


def test_a_participant_starts_past_a_port_a_dead_creator_left_half_made(ros_env):
    """The port a participant of the domain opens first, left at boost's state 1 by a
    killed creator, hangs it in its node's creation; cleaned, it starts."""
    import time

    from formation_control.tools.fastdds_shm import STUCK_AFTER

    if not SHM_DIR.is_dir():
        pytest.skip(f"{SHM_DIR} is absent: no shared-memory transport here")
    port = SHM_DIR / f"fastrtps_port{7411 + 250 * ros_env.domain_id}"  # participant 0
    port.write_bytes((1).to_bytes(4, "little") + bytes(52396))
    old = time.time() - STUCK_AFTER - 1
    os.utime(port, (old, old))
    probe = [sys.executable, "-c", "import rclpy; rclpy.init(); rclpy.create_node('p')"]
    try:
        with pytest.raises(subprocess.TimeoutExpired):  # what the tests met
            subprocess.run(probe, env=ros_env.env(), timeout=5, capture_output=True)
        assert clean_zombie_shm() >= 1 and not port.exists()
        done = subprocess.run(probe, env=ros_env.env(), timeout=30, capture_output=True)
        assert done.returncode == 0, done.stderr
    finally:
        port.unlink(missing_ok=True)
        clean_zombie_shm()  # the probe killed by the timeout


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
    for target in open_files(pid) or []:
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


def test_port_locks_held_counts_a_participants_two_ports(ros_env):
    """What formation_demo waits for before the next child of a large fleet."""
    if not SHM_DIR.is_dir():
        pytest.skip(f"{SHM_DIR} is absent: no shared-memory transport here")
    bare = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    live = _participant(ros_env.env())
    try:
        assert port_locks_held(live.pid) == 2
        assert port_locks_held(bare.pid) == 0
    finally:
        for p in (bare, live):
            p.kill()
            p.wait()
        clean_zombie_shm()
    assert port_locks_held(live.pid) == -1
