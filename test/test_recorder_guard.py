"""The recorder flags foreign publishers on the topics it records (issue #11, item 2;
docs/threat_model.md): in the bag's ``custom_data.foreign_publishers``, and the
analysis' coverage warns of each one.

Its own module, so its own DDS domain and participant (``conftest.ros_env``): the
rogues of ``test_guard.py`` stay out of its graph.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "paper_scenario.yaml"


@pytest.fixture(scope="module")
def rclpy_ctx(ros_env, rclpy_module):
    """conftest.rclpy_module: one context for the module's in-process nodes."""
    return rclpy_module


def test_the_recorder_flags_a_foreign_publisher_in_the_bag(rclpy_ctx, tmp_path):
    """The recorder names a foreign publisher on a recorded topic in the bag's
    custom_data (and its log); the owner is not flagged; the analysis' coverage
    turns it into a warning."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter

    from formation_control.bag.reader import foreign_publishers
    from formation_control.contract.topics import QOS_DATA
    from formation_control.nodes.common import make_executor, qos_profile
    from formation_control.nodes.recorder import RecorderNode
    from formation_control.tools.coverage import coverage

    bag = tmp_path / "bag"
    rec = RecorderNode(
        parameter_overrides=[
            Parameter("output", value=str(bag)),
            Parameter("scenario", value=str(SCENARIO)),
        ]
    )
    owner = rclpy.create_node("plant", namespace="/robot_1")
    rogue = rclpy.create_node("rogue", namespace="/intruder")
    qos = qos_profile(QOS_DATA)
    owner.create_publisher(Odometry, "/robot_1/odom", qos)
    rogue.create_publisher(Odometry, "/robot_1/odom", qos)
    rogue.create_publisher(Odometry, "/formation/edge_2", qos)
    ex = make_executor()
    for n in (rec, owner, rogue):
        ex.add_node(n)
    try:
        deadline = time.monotonic() + 10.0
        while len(rec.foreign) < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(20):  # nothing more to flag (the owner is not foreign)
            ex.spin_once(timeout_sec=0.05)
    finally:
        rec.close()
        for n in (rec, owner, rogue):
            ex.remove_node(n)
            n.destroy_node()
    found = foreign_publishers(bag)
    assert {(f["topic"], f["node"]) for f in found} == {
        ("/robot_1/odom", "/intruder/rogue"),
        ("/formation/edge_2", "/intruder/rogue"),
    }, found
    assert found == rec.foreign
    # the analysis' coverage says so, one line per flagged topic
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    empty = {"robot": {r.name: {"t_odom": []} for r in sc.robots}, "phases": []}
    cov = coverage(empty, sc, {"duration": 0.0}, np.zeros(0), {}, None, found)
    lines = [w for w in cov["warnings"] if "foreign publisher" in w]
    assert len(lines) == 2 and all("node /intruder/rogue" in w for w in lines), cov
    assert cov["foreign_publishers"] == found and not cov["complete"]


def test_a_withdrawn_report_leaves_the_bags_foreign_publishers(tmp_path):
    """The recorder's bookkeeping of the guard's reports: a withdrawn one (its name came
    late and was the owner's) leaves ``custom_data.foreign_publishers``, the others stay."""
    import json
    from types import SimpleNamespace

    pytest.importorskip("rclpy")
    from formation_control.bag.writer import FOREIGN_KEY
    from formation_control.nodes.guard import ForeignPublisher
    from formation_control.nodes.recorder import RecorderNode

    custom = {}
    rec = SimpleNamespace(
        foreign=[],
        _flagged=[],
        _clock_ns=5 * 10**9,
        bag=SimpleNamespace(set_custom_data=custom.__setitem__),
    )
    late = ForeignPublisher("/robot_1/control", "(no ROS node name)", "no node name", b"1", 0.0)
    rogue = ForeignPublisher("/robot_1/odom", "/rogue", "not", b"2", 0.0)
    RecorderNode._flag(rec, late)
    RecorderNode._flag(rec, rogue)
    assert [f["topic"] for f in json.loads(custom[FOREIGN_KEY])] == [
        "/robot_1/control",
        "/robot_1/odom",
    ]
    RecorderNode._unflag(rec, late)
    assert json.loads(custom[FOREIGN_KEY]) == [
        {"topic": "/robot_1/odom", "node": "/rogue", "why": "not", "seen_at": 5.0}
    ]
    RecorderNode._unflag(rec, late)  # once only
    assert len(rec.foreign) == len(rec._flagged) == 1
