"""The ROS environment of the tests: one DDS domain per test module, localhost discovery.

Every test that talks DDS, in this process (rclpy) or in child processes, uses
the :func:`ros_env` fixture.  It takes a ``ROS_DOMAIN_ID`` that no other test
module on this machine holds (a lock file per domain id, held while the module
runs, so concurrent suites cannot collide) and that no earlier module of this
session took (what a module leaves in discovery stays out of the next), sets it and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` in ``os.environ`` for the module
(children inherit them) and restores the environment afterwards.  Before and
after, it removes the Fast DDS shared-memory files of participants that died
without deleting themselves, and the ports a killed creator left half made (tests
SIGKILL processes on purpose; ``tools/fastdds_shm.py``).
"""

from __future__ import annotations

import fcntl
import itertools
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from formation_control.tools.fastdds_shm import STUCK_AFTER, clean_zombie_shm, stuck_segments

MAX_DOMAIN_ID = 232  # the largest domain id whose RTPS ports fit (Fast DDS)
LOCK_DIR = Path(tempfile.gettempdir()) / "formation_control_ros_domains"


@dataclass
class RosEnv:
    """The module's DDS domain; :meth:`env` is a child process's environment."""

    domain_id: int

    def env(self, **extra: str) -> dict[str, str]:
        env = dict(os.environ)
        env.update(extra)
        return env


_MODULES = itertools.count()  # the modules of this session that took a domain so far


def _lock_free_domain() -> tuple[int, object]:
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    # each module starts its search one domain further: a module's participants can
    # outlive it in discovery (a SIGKILLed child's until its lease ends), and in the
    # same domain the next module's guard saw them as foreign publishers
    start = (os.getpid() + next(_MODULES)) % MAX_DOMAIN_ID
    for i in range(MAX_DOMAIN_ID):
        domain = 1 + (start + i) % MAX_DOMAIN_ID
        fh = open(LOCK_DIR / f"{domain}.lock", "w")  # held (locked) until the module ends
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError(f"every ROS domain id 1-{MAX_DOMAIN_ID} is in use by another test run")


def _clean_shm() -> None:
    """What processes other tests killed left in /dev/shm: their ports would delay every
    start-up, and a port a killed creator left half made would hang the next participant
    to open it.  A half-made one too young to tell from one being made is waited for."""
    clean_zombie_shm()
    if stuck_segments(older_than=0.0):
        time.sleep(STUCK_AFTER)
        clean_zombie_shm()


@pytest.fixture(scope="module")
def ros_env():
    """A DDS domain of this module's own with localhost-only discovery (see the module doc)."""
    domain, lock = _lock_free_domain()
    _clean_shm()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("ROS_DOMAIN_ID", str(domain))
            mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            mp.delenv("ROS_LOCALHOST_ONLY", raising=False)
            yield RosEnv(domain)
    finally:
        _clean_shm()
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()


@pytest.fixture(scope="module")
def rclpy_module(ros_env):
    """rclpy initialized once for the module, in its own domain (:func:`ros_env`), with
    the package's Fast DDS profile (as the executables load it)."""
    rclpy = pytest.importorskip("rclpy")
    from formation_control.nodes.common import use_fastdds_profile

    use_fastdds_profile()
    rclpy.init()
    yield rclpy
    rclpy.try_shutdown()
