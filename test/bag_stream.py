"""The odometry stream of the durable-bag tests and the recorder they start against it.

One publisher process streams ``/robot_1/odom`` with stamp ``sec`` = a counter, so
the stamps a recorder wrote must be consecutive.  Each module that uses it
(``test_bag_durable.py``, ``test_bag_sigkill.py``) runs its own publisher in its
own DDS domain (``conftest.ros_env``), for a reason ``test_bag_sigkill.py`` gives.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import yaml

from formation_control.bag.recovery import scan_mcap

SRC = Path(__file__).resolve().parents[1] / "src" / "formation_control"
TOPIC = "/robot_1/odom"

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


def stream_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def odometry_stream() -> Iterator[subprocess.Popen]:
    """~2000 odometry messages/s (of ~1 kB) until the generator is closed (a fixture's body)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, "600"],
        env=stream_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout.readline().strip() == "publishing"
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait(timeout=10)


def start_recorder(out: Path, *params: str) -> subprocess.Popen:
    """``formation_recorder`` as installed (its stop handlers set before anything loads)."""
    cmd = [sys.executable, str(SRC / "bin" / "formation_recorder"), "--ros-args"]
    for p in (f"output:={out}", f"topics:=[{TOPIC}]", *params):
        cmd += ["-p", p]
    return subprocess.Popen(
        cmd, env=stream_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def recorded_stamps(mcap: Path) -> list[int]:
    """The recorded odometry stamps' ``sec`` (every message the file still holds)."""
    from formation_control.bag.cdr import cdr_stamp

    got: list[int] = []
    scan_mcap(mcap, on_message=lambda m: got.append(cdr_stamp(bytes(m.data))[0]))
    return got


def consecutive(stamps: list[int]) -> bool:
    return stamps == list(range(stamps[0], stamps[0] + len(stamps))) if stamps else True


def metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
