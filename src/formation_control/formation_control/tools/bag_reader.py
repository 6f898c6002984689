"""Read a formation run recorded as a rosbag2 (MCAP or sqlite3) into numpy arrays.

This module depends on ``rosbags`` and numpy only (no rclpy), so the analysis
tools can read bags on machines without ROS.  It also holds the topic contract
of ``docs/design.md`` ("ROS graph" table) in a form both the recorder and the
reader use: :func:`contract_topic` maps a topic name to its message type and
the QoS its publisher offers.

``read_run(bag)`` returns a dict::

    {
      "path": str,
      "robots": ["robot_1", ...],            # sorted by their number
      "n_edges": M,
      "counts": {topic: message count},
      "robot": {name: {
          "t_odom": (K,), "q": (K,3), "nu": (K,2),      # header stamps [s]
          "t_u": (K,), "u": (K,2),                        # /control (force.x, torque.z)
          "t_d": (K,), "d": (K,2),                        # /disturbance
          "t_est": (K,), "xi_hat": (K,p),                 # bag (receipt) time [s]
      }},
      "edges": [{"t": (K,), "z": (K,2), "zdot": (K,2)}, ...],   # index l-1
      "phases": [(t_s, "nominal"), ...],                 # bag (receipt) time [s]
      "schedule": [(t_s, json_str), ...],
    }

With ``log_steps_only=True`` and a lockstep bag (its ``/formation/schedule``
says so) the per-step topics keep only the logged steps (``k % log_every ==
0``), judged from the CDR stamp before a message is deserialized: the analysis
needs no more, and a 40 s 1 kHz bag reads several times faster.  ``counts``
still counts every message.

Errors (missing path, corrupt/truncated bag, missing required topic) raise
:class:`BagError` with a one-line message.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

__all__ = [
    "BagError",
    "CONTRACT",
    "cdr_stamp",
    "contract_topic",
    "make_qos",
    "qos_yaml",
    "read_run",
    "required_topics",
    "scenario_topics",
]


class BagError(Exception):
    """A bag cannot be read as a formation run (one-line message)."""


# --------------------------------------------------------------------------- contract
ODOM = "nav_msgs/msg/Odometry"
WRENCH = "geometry_msgs/msg/WrenchStamped"
F64ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"
MARKERS = "visualization_msgs/msg/MarkerArray"
PATH = "nav_msgs/msg/Path"
TF = "tf2_msgs/msg/TFMessage"

#: (regex, message type, history depth, transient_local) per the design table.
CONTRACT: tuple[tuple[re.Pattern[str], str, int, bool], ...] = (
    (re.compile(r"^/robot_\w+/odom$"), ODOM, 1000, False),
    (re.compile(r"^/formation/edge_\d+$"), ODOM, 1000, False),
    (re.compile(r"^/robot_\w+/control$"), WRENCH, 1000, False),
    (re.compile(r"^/robot_\w+/disturbance$"), WRENCH, 1000, False),
    (re.compile(r"^/robot_\w+/estimates$"), F64ARRAY, 1000, False),
    (re.compile(r"^/formation/schedule$"), STRING, 1, True),
    (re.compile(r"^/formation/phase$"), STRING, 1, True),
    (re.compile(r"^/clock$"), CLOCK, 10, False),
    (re.compile(r"^/formation/markers$"), MARKERS, 10, False),
    (re.compile(r"^/robot_\w+/path$"), PATH, 10, False),
    (re.compile(r"^/tf$"), TF, 100, False),
    (re.compile(r"^/tf_static$"), TF, 1, True),
)

# rmw's "infinite" duration as rosbag2 (Jazzy) writes it in metadata.yaml.
_INFINITE = QosTime(9223372036, 854775807)


def make_qos(depth: int, *, reliable: bool = True, transient_local: bool = False) -> Qos:
    """A rosbags ``Qos`` for a keep-last publisher (what rosbag2 stores as offered QoS)."""
    return Qos(
        QosHistory.KEEP_LAST,
        int(depth),
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,
    )


def qos_yaml(profiles: Sequence[Qos]) -> str:
    """The rosbag2 (bag version 9, Jazzy) YAML text of a list of offered QoS profiles."""
    from io import StringIO

    from rosbags.rosbag2.metadata import dump_qos_v9
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump(dump_qos_v9(list(profiles)), stream)
    return stream.getvalue().strip()


def contract_topic(topic: str) -> tuple[str, Qos] | None:
    """``(msgtype, offered Qos)`` of a contract topic, or None if not in the table."""
    for pattern, msgtype, depth, transient in CONTRACT:
        if pattern.match(topic):
            return msgtype, make_qos(depth, transient_local=transient)
    return None


def _run_topics(robot_names: Iterable[str], n_edges: int) -> list[str]:
    """Per robot odom, control, disturbance, estimates; every edge 1..M; the phase."""
    topics: list[str] = []
    for name in robot_names:
        topics += [f"/{name}/{t}" for t in ("odom", "control", "disturbance", "estimates")]
    topics += [f"/formation/edge_{l}" for l in range(1, int(n_edges) + 1)]
    topics.append("/formation/phase")
    return topics


def view_topics(robot_names: Iterable[str]) -> list[str]:
    """The 3D view of ``formation_visualizer``: the markers and a path per robot."""
    return ["/formation/markers"] + [f"/{name}/path" for name in robot_names]


def scenario_topics(robot_names: Iterable[str], n_edges: int) -> list[str]:
    """Every topic a run of this scenario publishes (what the recorder records).

    ``/tf`` and ``/tf_static`` are not among them: the recorder writes those
    itself, from the odometry (there is no tf2 for the live graph).
    """
    names = list(robot_names)
    return _run_topics(names, n_edges) + ["/formation/schedule", "/clock"] + view_topics(names)


def required_topics(robot_names: Iterable[str], n_edges: int) -> list[str]:
    """Topics ``read_run`` needs (with at least one message) to rebuild a run.

    Per robot: odom, control, disturbance, estimates; every edge 1..M; the phase.
    ``/formation/schedule`` and ``/clock`` are optional.
    """
    return _run_topics(robot_names, n_edges)


# --------------------------------------------------------------------------- reading
_ROBOT_TOPIC = re.compile(r"^/(?P<name>robot_\w+?)/(?P<kind>odom|control|disturbance|estimates)$")
_EDGE_TOPIC = re.compile(r"^/formation/edge_(?P<l>\d+)$")


def _robot_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def _yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _stamp(header) -> float:  # noqa: ANN001
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _open_reader(path: Path):  # noqa: ANN202
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, but storage plugins may leak others
        raise BagError(
            f"bag {path} cannot be opened (corrupt or truncated?): {_one_line(exc)}"
        ) from None
    return reader


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}  # CDR_LE / CDR_BE


def cdr_stamp(raw) -> tuple[int, int] | None:
    """``(sec, nanosec)`` of the leading builtin_interfaces/Time of a CDR message
    (a Header's stamp, a rosgraph_msgs/Clock) without deserializing it; ``None``
    if too short."""
    if len(raw) < 12:
        return None
    return _STAMP[raw[1] & 1].unpack_from(raw, 4)


def _stamp_step(raw, rate: float) -> int | None:
    """Step ``k`` of a serialized stamped message (Header first) without deserializing it."""
    stamp = cdr_stamp(raw)
    if stamp is None:
        return None
    return int(round((stamp[0] + stamp[1] * 1e-9) * rate))


def _lockstep_log_grid(reader, topics: dict, deser) -> tuple[float, int] | None:
    """``(rate, log_every)`` of a lockstep bag from its schedule, else ``None``."""
    conn = topics.get("/formation/schedule")
    if conn is None:
        return None
    try:
        texts = [deser(raw, conn.msgtype).data for _, _, raw in reader.messages([conn])]
        sched = json.loads(texts[-1]) if texts else {}
        if sched.get("mode", "lockstep") != "lockstep":
            return None
        return float(sched["rate"]), int(sched["log_every"])
    except Exception:  # noqa: BLE001 - no usable schedule: read every message
        return None


def read_run(
    bag_path: str | Path,
    *,
    robot_names: Sequence[str] | None = None,
    n_edges: int | None = None,
    required: Iterable[str] | None = None,
    log_steps_only: bool = False,
) -> dict:
    """Read a recorded run; see the module docstring for the result layout.

    ``robot_names``/``n_edges`` default to what the bag contains (robots from any
    ``/robot_*/{odom,control,disturbance,estimates}`` topic, edges 1..max found).
    ``required`` defaults to :func:`required_topics` of those; pass ``()`` to
    read whatever is there.  ``log_steps_only``: see the module docstring.
    """
    from rosbags.typesys import Stores, get_typestore

    path = Path(bag_path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise BagError(f"bag {path} has no metadata.yaml (recording not closed?)")

    typestore = get_typestore(Stores.ROS2_JAZZY)
    reader = _open_reader(path)
    try:
        topics = {c.topic: c for c in reader.connections}
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount

        found_robots = sorted(
            {m.group("name") for t in topics if (m := _ROBOT_TOPIC.match(t))}, key=_robot_key
        )
        found_edges = [int(m.group("l")) for t in topics if (m := _EDGE_TOPIC.match(t))]
        robots = list(robot_names) if robot_names is not None else found_robots
        m_edges = int(n_edges) if n_edges is not None else max(found_edges, default=0)
        need = list(required) if required is not None else required_topics(robots, m_edges)
        for topic in need:
            if topic not in topics:
                raise BagError(f"bag {path} lacks topic {topic}")
            if counts.get(topic, 0) == 0:
                raise BagError(f"bag {path} has no messages on topic {topic}")

        # Collect per topic (bag order is log-time order).
        rows: dict[str, list] = {t: [] for t in topics}
        deser = typestore.deserialize_cdr
        grid = _lockstep_log_grid(reader, topics, deser) if log_steps_only else None
        stepped = {
            t
            for t in topics
            if _EDGE_TOPIC.match(t)
            or ((m := _ROBOT_TOPIC.match(t)) is not None and m.group("kind") != "estimates")
        }
        try:
            for conn, timestamp, raw in reader.messages():
                if grid is not None and conn.topic in stepped:
                    k = _stamp_step(raw, grid[0])
                    if k is not None and k % grid[1]:
                        continue
                rows[conn.topic].append((timestamp, deser(raw, conn.msgtype)))
        except BagError:
            raise
        except Exception as exc:  # truncated chunk, bad CDR, ...
            raise BagError(f"bag {path} is corrupt or truncated: {_one_line(exc)}") from None
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a broken bag must not mask the real error
            pass

    def msgs(topic: str, msgtype: str) -> list:
        conn = topics.get(topic)
        if conn is None:
            return []
        if conn.msgtype != msgtype:
            raise BagError(f"bag {path} topic {topic} has type {conn.msgtype}, expected {msgtype}")
        return rows[topic]

    run_robots: dict[str, dict[str, np.ndarray]] = {}
    for name in robots:
        odom = msgs(f"/{name}/odom", ODOM)
        t_odom = np.array([_stamp(m.header) for _, m in odom], dtype=np.float64)
        q = np.array(
            [
                (
                    m.pose.pose.position.x,
                    m.pose.pose.position.y,
                    _yaw(
                        m.pose.pose.orientation.x,
                        m.pose.pose.orientation.y,
                        m.pose.pose.orientation.z,
                        m.pose.pose.orientation.w,
                    ),
                )
                for _, m in odom
            ],
            dtype=np.float64,
        ).reshape(-1, 3)
        nu = np.array(
            [(m.twist.twist.linear.x, m.twist.twist.angular.z) for _, m in odom], dtype=np.float64
        ).reshape(-1, 2)
        entry: dict[str, np.ndarray] = {"t_odom": t_odom, "q": q, "nu": nu}
        for key, kind in (("u", "control"), ("d", "disturbance")):
            wr = msgs(f"/{name}/{kind}", WRENCH)
            entry[f"t_{key}"] = np.array([_stamp(m.header) for _, m in wr], dtype=np.float64)
            entry[key] = np.array(
                [(m.wrench.force.x, m.wrench.torque.z) for _, m in wr], dtype=np.float64
            ).reshape(-1, 2)
        est = msgs(f"/{name}/estimates", F64ARRAY)
        entry["t_est"] = np.array([ts * 1e-9 for ts, _ in est], dtype=np.float64)
        widths = {len(m.data) for _, m in est}
        if len(widths) > 1:
            raise BagError(
                f"bag {path} topic /{name}/estimates has messages of lengths {sorted(widths)}"
            )
        p = widths.pop() if widths else 0
        entry["xi_hat"] = (
            np.array([np.asarray(m.data, dtype=np.float64) for _, m in est]).reshape(-1, p)
            if est
            else np.zeros((0, 0))
        )
        run_robots[name] = entry

    edges = []
    for l in range(1, m_edges + 1):
        em = msgs(f"/formation/edge_{l}", ODOM)
        edges.append(
            {
                "t": np.array([_stamp(m.header) for _, m in em], dtype=np.float64),
                "z": np.array(
                    [(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in em],
                    dtype=np.float64,
                ).reshape(-1, 2),
                "zdot": np.array(
                    [(m.twist.twist.linear.x, m.twist.twist.linear.y) for _, m in em],
                    dtype=np.float64,
                ).reshape(-1, 2),
            }
        )

    phases = [(ts * 1e-9, m.data) for ts, m in msgs("/formation/phase", STRING)]
    schedule = [(ts * 1e-9, m.data) for ts, m in msgs("/formation/schedule", STRING)]
    return {
        "path": str(path),
        "robots": robots,
        "n_edges": m_edges,
        "counts": counts,
        "robot": run_robots,
        "edges": edges,
        "phases": phases,
        "schedule": schedule,
    }
