"""Tests of the rosbag2 recorder (BagRecorder, RecorderNode) and the bag reader."""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_control.bag.reader import BagError, read_run
from formation_control.bag.topics import (
    contract_topic,
    make_qos,
    qos_yaml,
    required_topics,
    scenario_topics,
)

SRC = Path(__file__).resolve().parents[1] / "src" / "formation_control"

# DDS tests here, in-process and in children, use the module's own domain (conftest.ros_env)
pytestmark = pytest.mark.usefixtures("ros_env")

ODOM = "nav_msgs/msg/Odometry"
WRENCH = "geometry_msgs/msg/WrenchStamped"
F64 = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"


# --------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def ts():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _header(ts, t: float, frame: str):
    T = ts.types
    sec = int(math.floor(t))
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))),
        frame_id=frame,
    )


def _odom(ts, t, x, y, yaw, v, w):
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = T["geometry_msgs/msg/Twist"](
        linear=vec(x=v, y=w, z=0.0), angular=vec(x=0.0, y=0.0, z=w)
    )
    msg = T[ODOM](
        header=_header(ts, t, "world"),
        child_frame_id="robot/base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )
    return bytes(ts.serialize_cdr(msg, ODOM))


def _wrench(ts, t, f, tau):
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    msg = T[WRENCH](
        header=_header(ts, t, "base_link"),
        wrench=T["geometry_msgs/msg/Wrench"](
            force=vec(x=f, y=0.0, z=0.0), torque=vec(x=0.0, y=0.0, z=tau)
        ),
    )
    return bytes(ts.serialize_cdr(msg, WRENCH))


def _f64(ts, data):
    T = ts.types
    msg = T[F64](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
        data=np.asarray(data, float),
    )
    return bytes(ts.serialize_cdr(msg, F64))


def _string(ts, text):
    return bytes(ts.serialize_cdr(ts.types[STRING](data=text), STRING))


def _write_run(
    ts,
    path: Path,
    robots=("robot_1", "robot_2"),
    n_edges=1,
    k=50,
    skip=(),
    seed=0,
    storage="mcap",
    schedule='{"duration": 1.0}',
):
    """A synthetic run written with BagRecorder; returns the expected arrays."""
    from formation_control.bag.writer import BagRecorder

    rng = np.random.default_rng(seed)
    expected = {}
    bag = BagRecorder(path, storage=storage)
    for topic in scenario_topics(robots, n_edges):
        if topic in skip:
            continue
        msgtype, qos = contract_topic(topic)
        bag.add_topic(topic, msgtype, qos_yaml([qos]) if topic.endswith("phase") else qos)
    t = 100.0 + np.arange(k) * 0.01
    for name in robots:
        q = rng.normal(size=(k, 3))
        q[:, 2] = rng.uniform(-3.0, 3.0, size=k)
        nu, u, d = rng.normal(size=(k, 2)), rng.normal(size=(k, 2)), rng.normal(size=(k, 2))
        xi = rng.normal(size=(k // 5, 4))
        expected[name] = dict(q=q, nu=nu, u=u, d=d, xi=xi)
        for i in range(k):
            ns = int(round(t[i] * 1e9))
            if f"/{name}/odom" not in skip:
                bag.write(f"/{name}/odom", ns, _odom(ts, t[i], *q[i], *nu[i]))
            bag.write(f"/{name}/control", ns + 1, _wrench(ts, t[i], *u[i]))
            bag.write(f"/{name}/disturbance", ns + 2, _wrench(ts, t[i], *d[i]))
        for j in range(k // 5):
            bag.write(f"/{name}/estimates", int(round(t[5 * j] * 1e9)) + 3, _f64(ts, xi[j]))
    z, zd = rng.normal(size=(n_edges, k, 2)), rng.normal(size=(n_edges, k, 2))
    for l in range(n_edges):
        for i in range(k):
            bag.write(
                f"/formation/edge_{l + 1}",
                int(round(t[i] * 1e9)) + 4,
                _odom(
                    ts, t[i], z[l, i, 0], z[l, i, 1], 0.0, zd[l, i, 0], zd[l, i, 1]
                ),  # twist.linear = zdot
            )
    expected["z"], expected["zd"] = z, zd
    expected["t"] = t
    bag.write("/formation/phase", 1, _string(ts, "nominal"))
    bag.write("/formation/phase", int(t[-1] * 1e9) + 5, _string(ts, "finished"))
    bag.write("/formation/schedule", 1, _string(ts, schedule))
    bag.close()
    return expected


# ------------------------------------------------------------------- (a) BagRecorder round trip
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_recorder_roundtrip_bitwise(ts, tmp_path, storage):
    bag = tmp_path / "run"
    exp = _write_run(ts, bag, k=60, storage=storage)
    assert (bag / "metadata.yaml").exists() and (
        bag / f"run.{'mcap' if storage == 'mcap' else 'db3'}"
    ).exists()
    run = read_run(bag)
    assert run["robots"] == ["robot_1", "robot_2"] and run["n_edges"] == 1
    for name in ("robot_1", "robot_2"):
        r, e = run["robot"][name], exp[name]
        assert r["q"].shape == (60, 3) and r["nu"].shape == (60, 2)
        # x, y, v, w, u, d are carried bitwise; the yaw goes through a quaternion.
        assert np.array_equal(r["q"][:, :2], e["q"][:, :2])
        np.testing.assert_allclose(r["q"][:, 2], e["q"][:, 2], atol=1e-12)
        for key in ("nu", "u", "d"):
            assert np.array_equal(r[key], e[key]), key
        assert np.array_equal(r["xi_hat"], e["xi"])
        np.testing.assert_allclose(r["t_odom"], exp["t"], atol=1e-9)
        assert np.array_equal(r["t_odom"], r["t_u"]) and np.array_equal(r["t_u"], r["t_d"])
        assert r["t_est"].shape == (12,)
    assert np.array_equal(run["edges"][0]["z"], exp["z"][0])
    assert np.array_equal(run["edges"][0]["zdot"], exp["zd"][0])
    np.testing.assert_allclose(run["edges"][0]["t"], exp["t"], atol=1e-9)
    assert [p for _, p in run["phases"]] == ["nominal", "finished"]
    assert run["schedule"][0][1] == '{"duration": 1.0}'
    assert run["counts"]["/robot_1/odom"] == 60 and run["counts"]["/robot_2/estimates"] == 12
    assert run["counts"]["/clock"] == 0


def test_the_mcap_scan_yields_the_messages_in_rosbags_order(ts, tmp_path):
    """read_run's own MCAP scan: the messages rosbags' reader yields, in its order
    (log time; equal times in file order), here across many small chunks whose times
    go back (robot after robot) and repeat (the same stamp on several topics)."""
    from rosbags.rosbag2 import Reader

    from formation_control.bag.reader import _mcap_in_log_time_order
    from formation_control.bag.writer import BagRecorder

    bag = tmp_path / "run"
    rec = BagRecorder(bag, chunk_bytes=2048)
    for topic in ("/robot_1/odom", "/robot_2/odom", "/robot_1/control"):
        rec.add_topic(topic, *contract_topic(topic))
    for name in ("robot_1", "robot_2"):
        for i in range(40):
            t = 1.0 + 0.01 * (i // 2)  # each stamp twice in a row
            rec.write(f"/{name}/odom", int(t * 1e9), _odom(ts, t, i, -i, 0.1, 0.0, 0.0))
            if name == "robot_1":
                rec.write("/robot_1/control", int(t * 1e9), _wrench(ts, t, i, 0.0))
    rec.close()
    got = [(topic, t, bytes(raw)) for topic, t, raw in _mcap_in_log_time_order(bag)]
    with Reader(bag) as reader:
        want = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert len(want) == 120 and got == want
    assert _mcap_in_log_time_order(tmp_path) is None  # no .mcap file there


@pytest.mark.parametrize("little", [True, False], ids=["little-endian", "big-endian"])
def test_cdr_field_readers_match_the_typestore(ts, little):
    from formation_control.bag.cdr import cdr_odometry, cdr_wrench

    rng = np.random.default_rng(3)
    for frame, child in (("world", "robot_1/base_link"), ("", "x"), ("odom_frame_abc", "")):
        T = ts.types
        vec, v = T["geometry_msgs/msg/Vector3"], rng.normal(size=13)
        msg = T[ODOM](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=345), frame_id=frame
            ),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]),
                ),
                covariance=rng.normal(size=36),
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=vec(x=v[7], y=v[8], z=v[9]), angular=vec(x=v[10], y=v[11], z=v[12])
                ),
                covariance=rng.normal(size=36),
            ),
        )
        raw = bytes(ts.serialize_cdr(msg, ODOM, little_endian=little))
        assert cdr_odometry(raw) == (12, 345, *v)
        with pytest.raises((ValueError, struct.error)):
            cdr_odometry(raw[:-8])
        w = T[WRENCH](
            header=msg.header,
            wrench=T["geometry_msgs/msg/Wrench"](
                force=vec(x=v[0], y=v[1], z=v[2]), torque=vec(x=v[3], y=v[4], z=v[5])
            ),
        )
        raw = bytes(ts.serialize_cdr(w, WRENCH, little_endian=little))
        assert cdr_wrench(raw) == (12, 345, *v[:6])
        with pytest.raises((ValueError, struct.error)):
            cdr_wrench(raw[:-8])


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_read_run_log_steps_only(ts, tmp_path, mode):
    """Lockstep bags: only the logged steps are deserialized; real-time bags: everything."""
    bag = tmp_path / "run"
    sched = json.dumps({"mode": mode, "rate": 100.0, "log_every": 5, "duration": 0.6})
    exp = _write_run(ts, bag, k=60, schedule=sched)  # t = 100 + 0.01 i: step 10000 + i
    full, thin = read_run(bag), read_run(bag, log_steps_only=True)
    keep = slice(None) if mode == "realtime" else slice(0, None, 5)
    for name in ("robot_1", "robot_2"):
        r, e = thin["robot"][name], exp[name]
        assert np.array_equal(r["t_odom"], full["robot"][name]["t_odom"][keep])
        assert np.array_equal(r["q"][:, :2], e["q"][keep, :2])
        for key in ("nu", "u", "d"):
            assert np.array_equal(r[key], e[key][keep]), key
        assert np.array_equal(r["xi_hat"], e["xi"])  # not a per-step topic
    assert np.array_equal(thin["edges"][0]["z"], exp["z"][0][keep])
    assert thin["counts"] == full["counts"] and thin["counts"]["/robot_1/odom"] == 60
    assert thin["robot"]["robot_1"]["q"].shape[0] == (12 if mode == "lockstep" else 60)


def test_bag_metadata_is_jazzy_v9_with_qos(ts, tmp_path):
    import yaml
    from rosbags.rosbag2 import Reader

    bag = tmp_path / "run"
    _write_run(ts, bag, k=3)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    tops = {
        t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]
    }
    odom_qos = tops["/robot_1/odom"]["offered_qos_profiles"][0]
    assert (odom_qos["reliability"], odom_qos["durability"], odom_qos["depth"]) == (
        "reliable",
        "volatile",
        1000,
    )
    phase_qos = tops["/formation/phase"]["offered_qos_profiles"][0]
    assert (phase_qos["reliability"], phase_qos["durability"]) == ("reliable", "transient_local")
    assert tops["/robot_1/disturbance"]["offered_qos_profiles"][0]["depth"] == 1000
    assert tops["/robot_1/odom"]["type_description_hash"].startswith("RIHS01_")
    with Reader(bag) as reader:
        conn = next(c for c in reader.connections if c.topic == "/formation/phase")
        assert conn.ext.offered_qos_profiles == [make_qos(1, transient_local=True)]
        assert "string data" in conn.msgdef.data


def test_bag_recorder_channels_carry_rosbags_own_qos_text(ts, tmp_path):
    """The recorder's QoS text (made once per profile list) is what rosbags writes itself."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from formation_control.bag.writer import BagRecorder

    topics = [
        ("/robot_1/odom", "nav_msgs/msg/Odometry", [make_qos(1000)]),
        ("/robot_2/odom", "nav_msgs/msg/Odometry", [make_qos(1000)]),
        ("/formation/phase", "std_msgs/msg/String", [make_qos(1, transient_local=True)]),
        ("/formation/extra", "std_msgs/msg/String", [make_qos(5), make_qos(7, reliable=False)]),
        ("/formation/none", "std_msgs/msg/String", []),
    ]
    ours = BagRecorder(tmp_path / "ours")
    for name, msgtype, qos in topics:
        ours.add_topic(name, msgtype, qos)
    ours.close()
    with Writer(tmp_path / "plain", version=9, storage_plugin=StoragePlugin.MCAP) as plain:
        for name, msgtype, qos in topics:
            plain.add_connection(name, msgtype, typestore=ts, offered_qos_profiles=qos)

    def channels(bag):
        with open(next(bag.glob("*.mcap")), "rb") as f:
            summary = make_reader(f).get_summary()
        return {c.topic: dict(c.metadata) for c in summary.channels.values()}

    got, want = channels(tmp_path / "ours"), channels(tmp_path / "plain")
    assert got == want and len(got) == len(topics)
    assert got["/formation/extra"]["offered_qos_profiles"].count("depth:") == 2
    import rosbags.rosbag2.writer as rosbags_writer
    from rosbags.rosbag2.metadata import dump_qos_v9

    assert rosbags_writer.dump_qos_v9 is dump_qos_v9  # rosbags' own again after add_topic


def test_bag_recorder_checkpoints_and_chunks_hold_every_message(ts, tmp_path):
    """Messages over many small chunks, log times out of order, a topic and custom data
    added while recording: each checkpoint's metadata.yaml has the counts and times so
    far, and the closed bag gives every message back (rosbags and the mcap library)."""
    import random

    import yaml
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    from formation_control.bag.writer import BagRecorder

    rng = random.Random(14)
    path = tmp_path / "run"
    bag = BagRecorder(path, typestore=ts, chunk_bytes=2048)
    topics = ["/robot_1/odom", "/robot_1/control"]
    for t in topics:
        bag.add_topic(t, *contract_topic(t))
    written: list[tuple[str, int, bytes]] = []

    def write(n: int) -> None:
        for _ in range(n):
            topic = rng.choice(topics)
            stamp = rng.randrange(10**9, 5 * 10**9)
            raw = b"\x00\x01\x00\x00" + rng.randbytes(rng.randrange(8, 400))
            bag.write(topic, stamp, raw)
            written.append((topic, stamp, raw))

    def metadata() -> dict:
        return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]

    def expect(info: dict, state: str) -> None:
        stamps = [s for _, s, _ in written]
        assert info["message_count"] == len(written)
        assert info["files"][0]["message_count"] == len(written)
        assert info["starting_time"]["nanoseconds_since_epoch"] == min(stamps)
        assert info["duration"]["nanoseconds"] == max(stamps) - min(stamps)
        counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info[
            "topics_with_message_count"]}  # fmt: skip
        assert counts == {t: sum(1 for w in written if w[0] == t) for t in topics}
        assert info["custom_data"]["state"] == state

    write(500)
    bag.checkpoint()
    expect(metadata(), "recording")
    topics.append("/robot_1/estimates")
    bag.add_topic(topics[-1], *contract_topic(topics[-1]))
    bag.set_custom_data("note", "added a topic")
    write(300)
    bag.checkpoint()
    info = metadata()
    expect(info, "recording")
    assert info["custom_data"]["note"] == "added a topic"
    write(200)
    bag.close()
    expect(metadata(), "closed")

    with Reader(path) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert sorted(got) == sorted(written)
    with open(path / "run.mcap", "rb") as f:
        mcap = make_reader(f)
        assert mcap.get_summary().statistics.message_count == len(written)
        assert len(mcap.get_summary().chunk_indexes) > 20
        in_order = [(ch.topic, m.log_time, m.data) for _, ch, m in mcap.iter_messages(
            log_time_order=False)]  # fmt: skip
    assert in_order == written


def test_bag_recorder_chunks_are_the_bytes_rosbags_writes(ts, tmp_path, monkeypatch):
    """The recorder's own chunk writer: the same MCAP file, byte for byte, as the one
    whose chunks rosbags' ``McapWriter.close_chunk`` writes (many chunks, three
    channels, log times out of order, a checkpoint and the close)."""
    import random

    from mcap.reader import make_reader

    import formation_control.bag.writer as writer

    def record(path, close_chunk):
        monkeypatch.setattr(writer, "_close_chunk", close_chunk)
        path.parent.mkdir()
        rng = random.Random(7)
        bag = writer.BagRecorder(path, typestore=ts, chunk_bytes=1024)
        topics = ["/robot_1/odom", "/robot_1/control", "/formation/edge_1"]
        for t in topics:
            bag.add_topic(t, *contract_topic(t))
        for n in range(900):
            raw = b"\x00\x01\x00\x00" + rng.randbytes(rng.randrange(8, 200))
            bag.write(rng.choice(topics), rng.randrange(10**9, 3 * 10**9), raw)
            if n == 400:
                bag.checkpoint()
        bag.close()
        return (path / "run.mcap").read_bytes()

    # the same bag name: the file names are in the MCAP metadata
    ours = record(tmp_path / "ours" / "run", writer._close_chunk)
    theirs = record(tmp_path / "theirs" / "run", lambda storage: storage.close_chunk())
    assert ours == theirs
    with open(tmp_path / "ours" / "run" / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.chunk_indexes) > 50 and summary.statistics.message_count == 900


def test_tf_poses_are_the_typestores_own_bytes(ts, tmp_path):
    """``/tf`` from odometry: each pose's message, made from a per-robot template, is
    the typestore's serialization of the same transform, and reads back as the pose."""
    import math
    import random

    from formation_control.bag.tf import TfFromOdometry
    from formation_control.bag.writer import BagRecorder

    rng = random.Random(3)
    bag = BagRecorder(tmp_path / "run", typestore=ts)
    tf = TfFromOdometry(bag, {"robot_1": 0.1, "robot_12": 0.2})
    for _ in range(50):
        robot = rng.choice(["robot_1", "robot_12"])
        stamp = (rng.randrange(0, 2**31), rng.randrange(0, 10**9))
        pose = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-4, 4))
        want = tf._serialize(
            [
                tf._transform(
                    tf._types["Time"](sec=stamp[0], nanosec=stamp[1]),
                    "world",
                    f"{robot}/base_link",
                    *pose,
                )
            ]
        )
        got = tf.pose_cdr(robot, stamp, pose)
        assert got == want
        (msg,) = ts.deserialize_cdr(got, "tf2_msgs/msg/TFMessage").transforms
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == stamp
        assert msg.child_frame_id == f"{robot}/base_link"
        assert (msg.transform.translation.x, msg.transform.translation.y) == pose[:2]
        assert msg.transform.rotation.z == math.sin(pose[2] / 2)
    bag.close()


def test_bag_recorder_refuses_existing_output(tmp_path):
    from formation_control.bag.writer import BagRecorder, RecorderError

    with pytest.raises(RecorderError, match="exists already"):
        BagRecorder(tmp_path)


def test_topics_from_scenario(tmp_path):
    from formation_control.bag.writer import RecorderError, topics_from_scenario

    sc = tmp_path / "s.yaml"
    sc.write_text(
        "robots:\n- {name: robot_1}\n- {name: robot_2}\n- {name: robot_3}\n"
        "graph:\n  incidence: [[1, 0], [-1, 1], [0, -1]]\n"
    )
    topics = topics_from_scenario(sc)
    # per robot 4, 2 edges, phase + schedule + clock, the view: markers + a path per robot
    assert len(topics) == 3 * 4 + 2 + 3 + 1 + 3
    assert "/robot_3/estimates" in topics and "/formation/edge_2" in topics and "/clock" in topics
    assert "/formation/markers" in topics and "/robot_2/path" in topics
    assert "/tf" not in topics  # written by the recorder itself
    assert all(contract_topic(t) is not None for t in topics)
    with pytest.raises(RecorderError, match="cannot read scenario"):
        topics_from_scenario(tmp_path / "missing.yaml")


# --------------------------------------------------------------------------- (d) reader errors
def test_read_run_missing_dir(tmp_path):
    with pytest.raises(BagError, match=r"bag .*nothere does not exist"):
        read_run(tmp_path / "nothere")


def test_read_run_truncated(ts, tmp_path):
    bag = tmp_path / "run"
    _write_run(ts, bag, k=400)
    mcap = bag / "run.mcap"
    size = mcap.stat().st_size
    with mcap.open("r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(BagError, match=r"bag .*run is unfinished: run.mcap has no MCAP footer"):
        read_run(bag)


def test_read_run_missing_topic(ts, tmp_path):
    bag = tmp_path / "run"
    _write_run(ts, bag, robots=("robot_1", "robot_2", "robot_3"), skip=("/robot_3/odom",), k=10)
    with pytest.raises(BagError) as info:
        read_run(bag)
    assert str(info.value) == f"bag {bag} lacks topic /robot_3/odom"
    # An explicit robot list is checked too, and an empty requirement reads what is there.
    with pytest.raises(BagError, match="lacks topic /robot_4/odom"):
        read_run(bag, robot_names=["robot_1", "robot_4"])
    assert read_run(bag, required=())["robot"]["robot_3"]["q"].shape == (0, 3)


def test_read_run_empty_required_topic(ts, tmp_path):
    from formation_control.bag.writer import BagRecorder

    bag = tmp_path / "run"
    with BagRecorder(bag) as rec:
        for topic in required_topics(["robot_1"], 0):
            rec.add_topic(topic, *contract_topic(topic))
    with pytest.raises(BagError, match="has no messages on topic /robot_1/odom"):
        read_run(bag)


def test_read_run_unclosed_bag(ts, tmp_path):
    from formation_control.bag.writer import BagRecorder

    bag = tmp_path / "run"
    rec = BagRecorder(bag)
    rec.add_topic("/robot_1/odom", *contract_topic("/robot_1/odom"))
    rec.write("/robot_1/odom", 1, _odom(ts, 0.0, 0, 0, 0, 0, 0))
    with pytest.raises(BagError, match="unfinished: run.mcap has no MCAP footer"):
        read_run(bag)
    rec.close()
    read_run(bag, required=["/robot_1/odom"])


def test_string_data_parser(ts):
    from formation_control.bag.cdr import cdr_string

    for text in ("finished", "", "adaptation"):
        assert cdr_string(_string(ts, text)) == text


# --------------------------------------------------------------------------- DDS tests
@pytest.fixture
def rclpy_ctx(ros_env):
    """rclpy initialized in the module's own DDS domain (conftest.ros_env) for this test."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    yield rclpy
    if rclpy.ok():
        rclpy.shutdown()


def _spin_until(executor, cond, timeout):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return cond()


@pytest.mark.ros
def test_recorder_node_counts_match(rclpy_ctx, tmp_path):
    rclpy = rclpy_ctx
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from formation_control.nodes.common import make_executor
    from formation_control.nodes.recorder import RecorderNode

    K = 500
    topics = ["/robot_1/odom", "/robot_1/control"]
    out = tmp_path / "bag"
    rec = RecorderNode(
        parameter_overrides=[
            Parameter("output", value=str(out)),
            Parameter("topics", value=topics),
        ]
    )
    pub_node = rclpy.create_node("test_publisher")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {
        "/robot_1/odom": pub_node.create_publisher(Odometry, "/robot_1/odom", qos),
        "/robot_1/control": pub_node.create_publisher(WrenchStamped, "/robot_1/control", qos),
    }
    executor = make_executor("events")
    executor.add_node(rec)
    try:
        assert _spin_until(
            executor, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 10
        )
        odom, wrench = Odometry(), WrenchStamped()
        for i in range(K):
            odom.header.stamp.nanosec = wrench.header.stamp.nanosec = i
            odom.pose.pose.position.x = float(i)
            wrench.wrench.force.x = float(i)
            pubs["/robot_1/odom"].publish(odom)
            pubs["/robot_1/control"].publish(wrench)
            if i % 20 == 19:  # keep within the keep-last-100 queues: let the recorder catch up
                sent = i + 1
                assert _spin_until(executor, lambda n=sent: min(rec.counts.values()) >= n, 10)
        assert _spin_until(executor, lambda: min(rec.counts.values()) >= K, 10)
        time.sleep(0.1)
        executor.spin_once(timeout_sec=0.05)
    finally:
        rec.close()
        executor.shutdown()
        rec.destroy_node()
        pub_node.destroy_node()
    assert rec.counts == {t: K for t in topics}
    run = read_run(out, required=topics)
    assert run["counts"] == {t: K for t in topics}
    assert np.array_equal(run["robot"]["robot_1"]["q"][:, 0], np.arange(K, dtype=float))
    assert np.array_equal(run["robot"]["robot_1"]["u"][:, 0], np.arange(K, dtype=float))


def _publisher_script(n: int, finished: bool) -> str:
    return f"""
import time, rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy
from nav_msgs.msg import Odometry
from std_msgs.msg import String
from rclpy.signals import SignalHandlerOptions
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node('test_pub')
pub = node.create_publisher(Odometry, '/robot_1/odom', QoSProfile(depth=100))
latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
phase = node.create_publisher(String, '/formation/phase', latched)
t0 = time.monotonic()
while pub.get_subscription_count() == 0 or phase.get_subscription_count() == 0:
    assert time.monotonic() - t0 < 20, 'no subscriber'
    time.sleep(0.01)
time.sleep(0.2)
phase.publish(String(data='nominal'))
m = Odometry()
for i in range({n}):
    m.header.stamp.sec = i
    pub.publish(m)
    time.sleep(0.001)
if {finished!r}:
    phase.publish(String(data='finished'))
time.sleep(1.0)
print('published', flush=True)
"""


def _env():
    """A child's environment: the module's DDS domain (conftest.ros_env) and the sources."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start_recorder(out: Path, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "formation_control.nodes.recorder",
        "--ros-args",
        "-p",
        f"output:={out}",
        "-p",
        "topics:=[/robot_1/odom,/formation/phase]",
        *extra,
    ]
    return subprocess.Popen(
        cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_recorder_subprocess_signal(tmp_path, sig):
    from rosbags.rosbag2 import Reader

    out = tmp_path / "bag"
    rec = _start_recorder(out, "-p", "stop_on_finished:=false")
    pub = subprocess.run(
        [sys.executable, "-c", _publisher_script(200, finished=True)],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    if pub.returncode != 0:  # the publisher never saw the recorder's subscriptions: why
        alive = rec.poll() is None
        rec.kill()
        raise AssertionError(
            f"{pub.stderr}\nrecorder {'still running' if alive else f'exited {rec.returncode}'}"
            f", its output:\n{rec.communicate(timeout=10)[0][-3000:]}"
        )
    assert rec.poll() is None, "recorder stopped although stop_on_finished is false"
    t0 = time.monotonic()
    rec.send_signal(sig)
    log, _ = rec.communicate(timeout=10)
    assert time.monotonic() - t0 < 2.0, log
    assert rec.returncode == 0, log
    assert "Traceback" not in log
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {"/robot_1/odom": 200, "/formation/phase": 2}, log


@pytest.mark.ros
def test_recorder_subprocess_stops_on_finished(tmp_path):
    out = tmp_path / "bag"
    rec = _start_recorder(out, "-p", "drain_time:=0.3")
    pub = subprocess.Popen(
        [sys.executable, "-c", _publisher_script(100, finished=True)],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        log, _ = rec.communicate(timeout=30)
    finally:
        pub.communicate(timeout=30)
    assert rec.returncode == 0, log
    assert "stopping (finished)" in log
    run = read_run(out, required=["/robot_1/odom", "/formation/phase"])
    assert run["counts"]["/robot_1/odom"] == 100
    assert [p for _, p in run["phases"]] == ["nominal", "finished"]


@pytest.mark.ros
def test_discovered_topic_qos_is_compatible_with_every_publisher():
    """A topic outside the contract is recorded reliable / transient-local only if every
    publisher offers it, as deep as the deepest; the subscription never shallower than 1000."""
    from types import SimpleNamespace

    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.interfaces import QosDurability, QosReliability

    from formation_control.nodes.recorder_inputs import adapted_qos, rclpy_qos

    def pub(reliable, transient, depth):
        return SimpleNamespace(
            qos_profile=SimpleNamespace(
                reliability=ReliabilityPolicy.RELIABLE
                if reliable
                else ReliabilityPolicy.BEST_EFFORT,
                durability=(
                    DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE
                ),
                depth=depth,
            )
        )

    both = adapted_qos([pub(True, True, 5), pub(True, True, 20)])
    assert (both.reliability, both.durability, both.depth) == (
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL,
        20,
    )
    mixed = adapted_qos([pub(True, True, 5), pub(False, False, 1)])
    assert (mixed.reliability, mixed.durability, mixed.depth) == (
        QosReliability.BEST_EFFORT,
        QosDurability.VOLATILE,
        5,
    )
    none = adapted_qos([])
    assert (none.reliability, none.depth) == (QosReliability.BEST_EFFORT, 10)
    sub = rclpy_qos(both)
    assert sub.depth == 1000 and sub.reliability == ReliabilityPolicy.RELIABLE
    assert sub.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert rclpy_qos(make_qos(5000)).depth == 5000


@pytest.mark.ros
@pytest.mark.parametrize(
    "args, message",
    [
        (["-p", "output:={existing}"], "exists already"),
        (["-p", "output:={new}", "-p", "scenario:={missing}"], "cannot read scenario"),
        ([], "parameter 'output'"),
    ],
)
def test_recorder_bad_parameters(tmp_path, args, message):
    fill = {"existing": tmp_path, "new": tmp_path / "new", "missing": tmp_path / "missing.yaml"}
    cmd = [
        sys.executable,
        "-m",
        "formation_control.nodes.recorder",
        "--ros-args",
        *[a.format(**fill) for a in args],
    ]
    proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=30)
    assert proc.returncode != 0
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "new").exists()


@pytest.mark.ros
@pytest.mark.parametrize("record_clock", [True, False])
def test_recorder_node_sim_time_log_time(rclpy_ctx, tmp_path, record_clock):
    """With use_sim_time the bag (log) time is the /clock time at receipt (read from the
    recorded /clock messages, or from the node's ROS clock when /clock is not recorded)."""
    rclpy = rclpy_ctx
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rosbags.rosbag2 import Reader
    from rosgraph_msgs.msg import Clock

    from formation_control.nodes.common import make_executor
    from formation_control.nodes.recorder import RecorderNode

    out = tmp_path / "bag"
    rec = RecorderNode(
        parameter_overrides=[
            Parameter("output", value=str(out)),
            Parameter("topics", value=["/robot_1/odom"] + (["/clock"] if record_clock else [])),
            Parameter("use_sim_time", value=True),
        ]
    )
    pub_node = rclpy.create_node("test_clock_publisher")
    clock_pub = pub_node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
    odom_pub = pub_node.create_publisher(Odometry, "/robot_1/odom", QoSProfile(depth=100))
    executor = make_executor("events")
    executor.add_node(rec)
    try:
        # the node's TimeSource and (if recorded) the recorder's raw /clock subscription
        n_clock = 2 if record_clock else 1
        assert _spin_until(executor, lambda: clock_pub.get_subscription_count() >= n_clock, 10)
        assert _spin_until(executor, lambda: odom_pub.get_subscription_count() >= 1, 10)
        msg = Clock()
        msg.clock.sec = 42
        msg.clock.nanosec = 5
        clock_pub.publish(msg)
        assert _spin_until(
            executor, lambda: rec.get_clock().now().nanoseconds == 42_000_000_005, 10
        )
        if record_clock:
            assert _spin_until(executor, lambda: rec.counts["/clock"] == 1, 10)
        odom_pub.publish(Odometry())
        assert _spin_until(executor, lambda: rec.counts["/robot_1/odom"] == 1, 10)
    finally:
        rec.close()
        executor.shutdown()
        rec.destroy_node()
        pub_node.destroy_node()
    with Reader(out) as reader:
        stamps = {c.topic: ts for c, ts, _ in reader.messages()}
    assert stamps["/robot_1/odom"] == 42_000_000_005
    if record_clock:
        assert stamps["/clock"] == 42_000_000_005
