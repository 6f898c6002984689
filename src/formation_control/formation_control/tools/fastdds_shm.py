"""Remove the shared-memory files that Fast DDS participants of dead processes left behind.

Fast DDS's shared-memory transport keeps, per participant, a segment
(``fastrtps_<id>``) and listening ports (``fastrtps_port<n>``) in ``/dev/shm``,
each with a lock file (``_el``/``_sl``) that its owner holds with ``flock``
while it lives.  A participant deleted normally removes them; a process
killed outright (SIGKILL, a crash) cannot.  A later participant that opens
such a port first waits for the dead listener's health check, one second per
port, so after a few SIGKILLs every start-up on the machine is seconds late.
This is what ``fastdds shm clean`` does, for machines without the Fast DDS
tools (the PyPI wheels): a file whose lock nobody holds belongs to a dead
process.

A process killed while it was *creating* a segment or a port is worse: the file
stays behind half made, and every later participant that opens it spins in
boost's ``managed_open_or_create`` forever, waiting for its creator to finish
(an executable that never gets past creating its node).  Such a file is
recognised by the state word boost keeps at its start: not 2 ("initialized")
``STUCK_AFTER`` seconds after it was last written.  It is removed too, with its
lock files and its mutex.
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

from formation_control.contract.discovery import open_files, shm_ports_held

__all__ = [
    "SHM_DIR",
    "STUCK_AFTER",
    "clean_zombie_shm",
    "port_locks_held",
    "stuck_segments",
    "zombie_locks",
]

SHM_DIR = Path("/dev/shm")
_LOCK = re.compile(r"^fast(?:rtps|dds)_(?:port\d{1,5}|[0-9a-z]{16})(_el|_sl)$")
_SEGMENT = re.compile(r"^fast(?:rtps|dds)_(?:port\d{1,5}|[0-9a-z]{16})$")
#: boost::interprocess managed_open_or_create_impl's state word: initialized
_INITIALIZED = 2
#: s after its last write by which a creator has long finished a segment
STUCK_AFTER = 5.0


def _held(path: Path) -> bool:
    try:
        with open(path, "ab") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return True  # cannot tell: leave it
    return False


def zombie_locks(directory: Path = SHM_DIR) -> list[str]:
    """The lock files in ``directory`` (one per segment or port) that no live process holds."""
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    return sorted(n for n in names if _LOCK.match(n) and not _held(directory / n))


def stuck_segments(
    directory: Path = SHM_DIR, now: float | None = None, older_than: float = STUCK_AFTER
) -> list[str]:
    """The segments and ports in ``directory`` left half made by a creator that died:
    boost's state word at their start is not "initialized" ``older_than`` s after
    their last write (0: every one not made yet)."""
    now = time.time() if now is None else now
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    stuck = []
    for name in sorted(n for n in names if _SEGMENT.match(n)):
        try:
            with open(directory / name, "rb") as fh:
                if now - os.fstat(fh.fileno()).st_mtime < older_than:
                    continue
                head = fh.read(4)
        except OSError:
            continue
        if len(head) < 4 or int.from_bytes(head, "little") != _INITIALIZED:
            stuck.append(name)
    return stuck


def clean_zombie_shm(directory: Path = SHM_DIR) -> int:
    """Delete the segments and ports of ``directory`` whose lock no live process holds,
    and those a dead creator left half made (:func:`stuck_segments`).

    Returns how many segments and ports were removed.  Files of live
    participants are never touched (their locks are held, their segments made).
    """
    victims = {name[:-3]: [name] for name in zombie_locks(directory)}
    for base in stuck_segments(directory):
        victims[base] = [f"{base}_el", f"{base}_sl"]  # its creator's, if it took them
    for base, locks in victims.items():
        for victim in (*locks, base, f"sem.{base}_mutex"):
            try:
                os.remove(directory / victim)
            except OSError:
                pass
    return len(victims)


def port_locks_held(pid: int) -> int:
    """How many Fast DDS shared-memory listening ports process ``pid`` holds (the
    lock files ``fastrtps_port<n>_el`` it has open): a participant holds two once its
    transport is up (-1 if the process is gone)."""
    targets = open_files(pid)
    return -1 if targets is None else len(shm_ports_held(targets))
