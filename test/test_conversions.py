"""The CDR fast path of nodes/conversions.py against rclpy's own serializer."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from formation_control.nodes import conversions as cv

RATE = 1000.0


@pytest.mark.parametrize("seed", range(5))
def test_cdr_encoders_are_standard_messages(seed):
    rng = np.random.default_rng(seed)
    for trial in range(60):
        k = int(rng.integers(0, 10**7))
        q = rng.normal(size=3) * 3
        nu = rng.normal(size=2)
        name = f"robot_{rng.integers(1, 300)}" + "x" * (trial % 7)  # every string padding
        odom = cv.OdomCodec("world", f"{name}/base_link").state(k, RATE, q, nu)
        assert deserialize_message(odom, Odometry) == cv.odom_to_msg(name, k, RATE, q, nu)
        edge = cv.OdomCodec(f"robot_x{trial}/front", f"{name}/front").edge(k, RATE, q[:2], nu)
        ref = cv.edge_to_msg(name, f"robot_x{trial}", k, RATE, q[:2], nu)
        assert deserialize_message(edge, Odometry) == ref
        wrench = cv.WrenchCodec(f"{name}/base_link").encode(k, RATE, nu)
        ref_w = cv.wrench_to_msg(f"{name}/base_link", k, RATE, nu)
        assert deserialize_message(wrench, WrenchStamped) == ref_w


def test_cdr_decoders_read_rclpy_bytes_exactly():
    rng = np.random.default_rng(7)
    for _ in range(100):
        k = int(rng.integers(0, 10**7))
        q = rng.normal(size=3) * 3
        nu = rng.normal(size=2)
        m = cv.odom_to_msg("robot_1", k, RATE, q, nu)
        k1, q1, nu1 = cv.odom_from_cdr(bytes(serialize_message(m)), RATE)
        k2, q2, nu2 = cv.odom_from_msg(m, RATE)
        assert k1 == k2 == k and np.array_equal(q1, q2) and np.array_equal(nu1, nu2)
        e = cv.edge_to_msg("robot_2", "robot_1", k, RATE, q[:2], nu)
        ke, z, zd = cv.edge_from_cdr(bytes(serialize_message(e)), RATE)
        assert ke == k and np.array_equal(z, q[:2]) and np.array_equal(zd, nu)
        w = cv.wrench_to_msg("robot_1/base_link", k, RATE, nu)
        kw, f = cv.wrench_from_cdr(bytes(serialize_message(w)), RATE)
        assert kw == k and np.array_equal(f, nu)


def test_cdr_decoders_drop_malformed_and_non_finite():
    good = cv.OdomCodec("world", "robot_1/base_link").state(3, RATE, (1.0, 2.0, 0.5), (0.1, 0.2))
    assert cv.odom_from_cdr(good, RATE) is not None
    assert cv.odom_from_cdr(good[: len(good) // 2], RATE) is None  # truncated
    assert cv.odom_from_cdr(b"\x00\x00" + good[2:], RATE) is None  # big-endian header
    assert cv.odom_from_cdr(b"", RATE) is None
    nan = cv.OdomCodec("world", "robot_1/base_link").state(3, RATE, (math.nan, 2.0, 0.5), (0, 0))
    assert cv.odom_from_cdr(nan, RATE) is None
    inf = cv.WrenchCodec("robot_1/base_link").encode(3, RATE, (0.0, math.inf))
    assert cv.wrench_from_cdr(inf, RATE) is None
    bad_edge = cv.OdomCodec("a/front", "b/front").edge(3, RATE, (0.0, 0.0), (math.nan, 0.0))
    assert cv.edge_from_cdr(bad_edge, RATE) is None


@pytest.mark.parametrize("seed", [None, 3, 7, 21])
def test_scene_markers_codec_gives_rclpys_bytes(seed):
    """The visualizer's markers, written into a serialized template, are the
    MarkerArray that ``scene_markers`` builds (the paper fleet and generated ones
    of other sizes and graphs), and a scene from a kept layout is the scene."""
    from pathlib import Path

    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import MarkerArray

    from formation_control.core.generator import generate_scenario
    from formation_control.core.scenario import load_scenario, parse_scenario
    from formation_control.core.scene import scene, scene_layout
    from formation_control.nodes.visualizer import SceneMarkersCodec, scene_markers

    if seed is None:
        sc = load_scenario(Path(__file__).resolve().parents[1] / "config" / "paper_scenario.yaml")
    else:
        sc = parse_scenario(generate_scenario(seed))
    layout = scene_layout(sc)
    codec = SceneMarkersCodec(sc, layout)
    rng = np.random.default_rng(seed or 0)
    for _ in range(20):
        q = rng.normal(size=(sc.n_robots, 3)) * 10.0 ** rng.integers(-3, 3)
        stamp = Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9)))
        s = scene(sc, q, layout)
        ref = scene(sc, q)
        for a, b in zip(vars(s).values(), vars(ref).values()):
            assert np.array_equal(a, b)
        got = codec.encode(s, stamp)
        want = serialize_message(scene_markers(sc, ref, stamp))
        # rclpy's serializer leaves alignment padding unset: compare what they carry
        # (the colours read back as float32)
        assert len(got) == len(want)
        assert deserialize_message(got, MarkerArray) == deserialize_message(want, MarkerArray)
