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
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

__all__ = ["SHM_DIR", "clean_zombie_shm", "zombie_locks"]

SHM_DIR = Path("/dev/shm")
_LOCK = re.compile(r"^fast(?:rtps|dds)_(?:port\d{1,5}|[0-9a-z]{16})(_el|_sl)$")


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


def clean_zombie_shm(directory: Path = SHM_DIR) -> int:
    """Delete the segments and ports of ``directory`` whose lock no live process holds.

    Returns how many segments and ports were removed.  Files of live
    participants are never touched (their locks are held).
    """
    removed = 0
    for name in zombie_locks(directory):
        base = name[:-3]
        for victim in (name, base, f"sem.{base}_mutex"):
            try:
                os.remove(directory / victim)
            except OSError:
                pass
        removed += 1
    return removed
