"""Read a formation run recorded as a rosbag2 (MCAP or sqlite3) into numpy arrays.

This module depends on ``rosbags`` and numpy only (no rclpy), so the analysis
tools can read bags on machines without ROS.  The topics and their types come
from the contract (:mod:`formation_control.contract`, :mod:`.topics`).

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
needs no more, and most messages are never deserialized.  ``counts``
still counts every message.

Only the topics above are read.  A single-file MCAP bag with uncompressed chunks
(what the recorder writes) is walked by :func:`_mcap_in_log_time_order`, which
yields what rosbags' reader would, in its order; other bags go through rosbags'
reader.  Odometry and WrenchStamped fields come straight from the CDR bytes
(:func:`~.cdr.cdr_odometry`, :func:`~.cdr.cdr_wrench`); the other types are
deserialized with the rosbags Jazzy typestore.

Errors (missing path, corrupt/truncated bag, missing required topic) raise
:class:`BagError` with a one-line message.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterable, Sequence
from operator import itemgetter
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode

from formation_control.contract.timing import stamp_seconds
from formation_control.contract.topics import (
    F64ARRAY,
    ODOM,
    STRING,
    TOPIC_PHASE,
    TOPIC_SCHEDULE,
    WRENCH,
    robot_topics,
    topic_edge,
    topic_odom,
)

from .cdr import cdr_odometry, cdr_step, cdr_wrench
from .recovery import bag_problem
from .topics import required_topics

__all__ = ["BagError", "custom_data", "foreign_publishers", "read_run"]


class BagError(Exception):
    """A bag cannot be read as a formation run (one-line message)."""


def custom_data(bag: str | Path) -> dict:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (``{}`` when it has none or
    cannot be read)."""
    import yaml

    try:
        meta = yaml.safe_load((Path(bag) / "metadata.yaml").read_text(encoding="utf-8"))
        custom = meta["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return {}
    return dict(custom) if isinstance(custom, dict) else {}


def foreign_publishers(bag: str | Path) -> list[dict]:
    """The foreign publishers the recorder saw on the recorded topics
    (``custom_data.foreign_publishers``; ``[]`` when none or unreadable)."""
    from .writer import FOREIGN_KEY

    try:
        found = json.loads(custom_data(bag).get(FOREIGN_KEY) or "[]")
    except ValueError:
        return []
    return [f for f in found if isinstance(f, dict) and {"topic", "node"} <= set(f)]


# --------------------------------------------------------------------------- reading
_ROBOT_TOPIC = re.compile(r"^/(?P<name>robot_\w+?)/(?P<kind>odom|control|disturbance|estimates)$")
_EDGE_TOPIC = re.compile(r"^/formation/edge_(?P<l>\d+)$")


def _robot_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def _yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _stamps(rows: list[tuple]) -> np.ndarray:
    """Header stamps [s] of decoded rows that begin ``(sec, nanosec, ...)``."""
    return np.array([stamp_seconds(m[0], m[1]) for m in rows], dtype=np.float64)


def _open_reader(path: Path):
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


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_RECORD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQI")  # message start and end time, uncompressed size, CRC
# plain ints for the per-record comparisons
_OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END, _OP_FOOTER = (
    int(op) for op in (Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.DATA_END, Opcode.FOOTER)
)


def _channel(data: memoryview, body: int, topics: dict[int, str]) -> None:
    """Note an MCAP Channel record's id and topic (``uint16 id, uint16 schema id,
    string topic, ...``)."""
    (n,) = _U32.unpack_from(data, body + 4)
    topics[_U16.unpack_from(data, body)[0]] = bytes(data[body + 8 : body + 8 + n]).decode()


def _mcap_in_log_time_order(path: Path) -> list[tuple[str, int, memoryview]] | None:
    """Every message of the bag's one MCAP file as ``(topic, log time, CDR bytes)``, in
    the order rosbags' reader yields them: by log time, equal times in file order (its
    chunks in file order, each one's messages stably sorted).  ``None`` where this
    reader does not apply (a split bag, compressed chunks, messages outside chunks:
    the caller uses rosbags' reader); ``ValueError`` or ``struct.error`` where a
    record does not fit.
    """
    import mmap

    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if len(files) != 1 or files[0].suffix != ".mcap":
        return None
    with open(files[0], "rb") as fh:
        data = memoryview(mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ))
    topics: dict[int, str] = {}
    out: list[tuple[str, int, memoryview]] = []
    last, ordered = -1, True
    pos, end = 8, len(data)  # after the magic
    while pos + 9 <= end:
        op, length = _RECORD.unpack_from(data, pos)
        body, pos = pos + 9, pos + 9 + length
        if pos > end:
            raise ValueError("a record runs past the end of the file")
        if op == _OP_CHANNEL:
            _channel(data, body, topics)
        elif op == _OP_MESSAGE:
            return None  # outside a chunk
        elif op == _OP_CHUNK:
            _start, _end, size, _crc = _CHUNK.unpack_from(data, body)
            if _U32.unpack_from(data, body + 28)[0]:  # the compression's name
                return None
            rec = body + 32 + 8  # after the empty name, the records' length
            rec_end = rec + size
            while rec < rec_end:
                op, length = _RECORD.unpack_from(data, rec)
                rec, nxt = rec + 9, rec + 9 + length
                if op == _OP_MESSAGE:
                    channel, _seq, log_ns, _pub = _MESSAGE.unpack_from(data, rec)
                    ordered = ordered and log_ns >= last
                    last = log_ns
                    out.append((topics[channel], log_ns, data[rec + 22 : nxt]))
                elif op == _OP_CHANNEL:
                    _channel(data, rec, topics)
                rec = nxt
        elif op in (_OP_DATA_END, _OP_FOOTER):
            break
    if not ordered:  # e.g. what a recorder writes late with an early log time
        out.sort(key=itemgetter(1))  # stable: equal times keep the file order
    return out


def _lockstep_log_grid(reader, topics: dict, deser) -> tuple[float, int] | None:
    """``(rate, log_every)`` of a lockstep bag from its schedule, else ``None``."""
    conn = topics.get(TOPIC_SCHEDULE)
    if conn is None:
        return None
    try:
        texts = [deser(raw, conn.msgtype).data for _, _, raw in reader.messages([conn])]
        sched = json.loads(texts[-1]) if texts else {}
        if sched.get("mode", "lockstep") != "lockstep":
            return None
        return float(sched["rate"]), int(sched["log_every"])
    except Exception:  # no usable schedule: read every message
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
    problem = bag_problem(path)
    if problem:
        raise BagError(f"bag {path} is unfinished: {problem} (recording not closed?)")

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
        # the per-step types' fields straight from the CDR bytes; the rest deserialized
        fast = {ODOM: cdr_odometry, WRENCH: cdr_wrench}
        read = {TOPIC_PHASE, TOPIC_SCHEDULE} | {topic_edge(l) for l in range(m_edges)}
        for name in robots:
            read |= set(robot_topics(name))
        try:
            messages = _mcap_in_log_time_order(path)
            if messages is None:
                messages = ((c.topic, ts, raw) for c, ts, raw in reader.messages())
            for topic, timestamp, raw in messages:
                if topic not in read:
                    continue
                if grid is not None and topic in stepped:
                    k = cdr_step(raw, grid[0])
                    if k is not None and k % grid[1]:
                        continue
                msgtype = topics[topic].msgtype
                decode = fast.get(msgtype)
                rows[topic].append(
                    (timestamp, decode(raw) if decode else deser(bytes(raw), msgtype))
                )
        except BagError:
            raise
        except Exception as exc:  # truncated chunk, bad CDR, ...
            raise BagError(f"bag {path} is corrupt or truncated: {_one_line(exc)}") from None
    finally:
        try:
            reader.close()
        except Exception:  # closing a broken bag must not mask the real error
            pass

    def msgs(topic: str, msgtype: str) -> list:
        conn = topics.get(topic)
        if conn is None:
            return []
        if conn.msgtype != msgtype:
            raise BagError(f"bag {path} topic {topic} has type {conn.msgtype}, expected {msgtype}")
        return rows[topic]

    # rows of ODOM: (sec, nanosec, x, y, z, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz);
    # of WRENCH: (sec, nanosec, fx, fy, fz, tx, ty, tz) (bag/cdr.py)
    run_robots: dict[str, dict[str, np.ndarray]] = {}
    for name in robots:
        odom = [m for _, m in msgs(topic_odom(name), ODOM)]
        entry: dict[str, np.ndarray] = {
            "t_odom": _stamps(odom),
            "q": np.array(
                [(m[2], m[3], _yaw(m[5], m[6], m[7], m[8])) for m in odom], dtype=np.float64
            ).reshape(-1, 3),
            "nu": np.array([(m[9], m[14]) for m in odom], dtype=np.float64).reshape(-1, 2),
        }
        for key, kind in (("u", "control"), ("d", "disturbance")):
            wr = [m for _, m in msgs(f"/{name}/{kind}", WRENCH)]
            entry[f"t_{key}"] = _stamps(wr)
            entry[key] = np.array([(m[2], m[7]) for m in wr], dtype=np.float64).reshape(-1, 2)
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
        em = [m for _, m in msgs(topic_edge(l - 1), ODOM)]
        edges.append(
            {
                "t": _stamps(em),
                "z": np.array([(m[2], m[3]) for m in em], dtype=np.float64).reshape(-1, 2),
                "zdot": np.array([(m[9], m[10]) for m in em], dtype=np.float64).reshape(-1, 2),
            }
        )

    phases = [(ts * 1e-9, m.data) for ts, m in msgs(TOPIC_PHASE, STRING)]
    schedule = [(ts * 1e-9, m.data) for ts, m in msgs(TOPIC_SCHEDULE, STRING)]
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
