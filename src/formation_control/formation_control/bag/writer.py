"""Write a rosbag2 bag (MCAP, bag version 9 as rosbag2 on Jazzy writes it) from CDR bytes.

:class:`BagRecorder` needs no rclpy: it takes already-serialized messages and
hands them to ``rosbags.rosbag2.Writer`` with the message definitions and
RIHS01 hashes of the rosbags Jazzy typestore, and names the bag a Jazzy bag
(``ros_distro: jazzy``).  :class:`~.tf.TfFromOdometry` writes ``/tf`` and
``/tf_static`` from the recorded odometry with the same typestore (no tf2 is
needed).  :func:`topics_from_scenario` lists the topics a scenario's run
publishes (:func:`~.topics.scenario_topics`) from the scenario YAML alone.

Durability: the bag is valid wherever it is cut.  ``metadata.yaml`` is
written when the bag is opened and rewritten (atomically) at every
:meth:`BagRecorder.checkpoint`, with ``custom_data.state: recording`` until
:meth:`BagRecorder.close` writes the final one (``state: closed``).  Messages go to the MCAP
file in chunks of at most ``chunk_bytes`` (rosbags alone buffers 1 MiB),
each flushed to the kernel when it is full and at every checkpoint, so a
process killed outright loses at most the pending chunk; what reached the
file is read back by :mod:`.recovery`.  Free space is checked at every
flush: below ``reserve_bytes`` the bag stops taking messages
(:attr:`BagRecorder.stopped` says why) and can still be closed in the
reserve.
"""

from __future__ import annotations

import os
import re
import struct
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache
from io import BytesIO, StringIO
from pathlib import Path

import rosbags.rosbag2.storage_mcap as _storage_mcap
import rosbags.rosbag2.writer as _rosbags_writer
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from .topics import qos_yaml, scenario_topics

__all__ = [
    "BagRecorder",
    "FOREIGN_KEY",
    "RecorderError",
    "ROS_DISTRO",
    "CHUNK_BYTES",
    "RESERVE_BYTES",
    "free_bytes",
    "topics_from_scenario",
]

#: what ``metadata.yaml`` and MCAP's metadata record name as the distribution
ROS_DISTRO = "jazzy"
#: ``custom_data`` key of the foreign publishers the recorder saw (a JSON list of
#: ``{topic, node, why, seen_at}``; ``nodes/guard.py``)
FOREIGN_KEY = "foreign_publishers"


def _jazzy(metadata_text: str) -> str:
    return metadata_text.replace("ros_distro: rosbags", f"ros_distro: {ROS_DISTRO}")


#: an MCAP Message record's opcode, length, channel id, sequence, log and publish time
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_OP = 0x05
_MESSAGE_FIELDS = _MESSAGE.size - 9  # the fixed part of the record's body (after op + length)
_RECORD_HEAD = struct.Struct("<BQ")  # a record's opcode and body length
_CHUNK_OP = 0x06
_MESSAGE_INDEX_OP = 0x07
_CHUNK_FIELDS = struct.Struct("<QQQI")  # start, end, uncompressed size, CRC (0: none)
_INDEX_HEAD = struct.Struct("<HI")  # channel id, byte length of the (log time, offset) pairs


def _close_chunk(storage: _storage_mcap.McapWriter) -> None:
    """Write rosbags' pending MCAP chunk and its message indexes, as its ``close_chunk`` does.

    The same bytes and the same chunk-index entry as
    ``rosbags.rosbag2.storage_mcap.McapWriter.close_chunk``
    (``test_bag_recorder.py`` compares the two files), built with one ``struct``
    call per record instead of two ``bytes`` writes per message, and with the
    file offsets counted instead of asked of the file (each ``tell`` on the
    buffered file is an ``lseek``).
    """
    chunk = storage.chunk
    data = chunk.bio.getvalue()
    compressed = storage.compressor(data)
    compression = storage.compression.encode()
    body = b"".join(
        (
            _CHUNK_FIELDS.pack(chunk.message_start_time, chunk.message_end_time, len(data), 0),
            struct.pack("<I", len(compression)),
            compression,
            struct.pack("<Q", len(compressed)),
            compressed,
        )
    )
    bio = storage.bio
    chunk_start = bio.tell()
    parts = [_RECORD_HEAD.pack(_CHUNK_OP, len(body)), body]
    chunk_end = position = chunk_start + _RECORD_HEAD.size + len(body)
    offsets = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, position))
        pairs = [value for entry in msgs for value in entry]
        index = _INDEX_HEAD.pack(cid, 8 * len(pairs)) + struct.pack(f"<{len(pairs)}Q", *pairs)
        parts += (_RECORD_HEAD.pack(_MESSAGE_INDEX_OP, len(index)), index)
        position += _RECORD_HEAD.size + len(index)
    bio.write(b"".join(parts))
    entry = BytesIO()
    entry.write(
        struct.pack(
            "<QQQQI",
            chunk.message_start_time,
            chunk.message_end_time,
            chunk_start,
            chunk_end - chunk_start,
            10 * len(offsets),
        )
    )
    for cid, offset in offsets:
        entry.write(struct.pack("<HQ", cid, offset))
    entry.write(struct.pack("<QI", position - chunk_end, len(compression)))
    entry.write(compression)
    entry.write(struct.pack("<QQ", len(compressed), len(data)))
    storage.chunks.append(entry)
    storage.chunk = _storage_mcap.PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


#: stands for the k-th number of metadata.yaml in its cached text (see _metadata_text)
_SLOT = 3141592653589793 * 10**4
_SLOTS = re.compile(r"\b3141592653589793(\d{4})\b")

CHUNK_BYTES = 64 * 1024  # at most this much of a bag is lost to a SIGKILL (+ the tail)
RESERVE_BYTES = 32 * 2**20  # free space kept on the bag's file system


def free_bytes(path: str | Path) -> int:
    """Bytes an unprivileged writer may still use on the file system of ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


@lru_cache(maxsize=64)
def _qos_text(profiles: tuple[Qos, ...]) -> str:
    return qos_yaml(profiles)


@contextmanager
def _qos_dumped_once(version: int) -> Iterator[None]:
    """Within it, rosbags' ``Writer.add_connection`` takes a v9 bag's QoS text from a cache.

    rosbags dumps every connection's offered QoS profiles with a new ruamel YAML
    emitter; a run's topics have a handful of distinct profile lists, and the dump
    is most of the recorder's start-up CPU after its imports.  The cached text is
    :func:`~.topics.qos_yaml`, which is what rosbags makes from the same profiles
    (``test_bag_recorder.py`` compares the bags).
    """
    original = getattr(_rosbags_writer, "dump_qos_v9", None)
    if version < 9 or original is None:
        yield
        return
    _rosbags_writer.dump_qos_v9 = lambda qos: _qos_text(tuple(qos))
    try:
        yield
    finally:
        _rosbags_writer.dump_qos_v9 = original


class RecorderError(Exception):
    """Bad recorder configuration (one-line message)."""


class BagRecorder:
    """A rosbag2 writer for already-serialized (CDR) messages; no rclpy needed.

    >>> bag = BagRecorder("runs/x")
    >>> bag.add_topic("/robot_1/odom", "nav_msgs/msg/Odometry", make_qos(100))
    >>> bag.write("/robot_1/odom", t_ns, cdr_bytes)
    >>> bag.close()

    ``qos`` of :meth:`add_topic` is a rosbags ``Qos``, a list of them, or the
    YAML text rosbag2 stores in ``offered_qos_profiles`` (as
    :func:`~.topics.qos_yaml` makes it).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "mcap",
        version: int = 9,
        typestore=None,
        chunk_bytes: int = CHUNK_BYTES,
        reserve_bytes: int = RESERVE_BYTES,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(
                f"output {self.path} exists already; the recorder only creates new bags"
            )
        self.reserve_bytes = int(reserve_bytes)
        self.chunk_bytes = int(chunk_bytes)
        parent = self.path.parent if str(self.path.parent) else Path(".")
        try:
            free = free_bytes(parent)
        except OSError as exc:
            raise RecorderError(f"cannot use {parent}: {exc.strerror or exc}") from None
        if free < self.reserve_bytes:
            raise RecorderError(
                f"only {free / 2**20:.1f} MiB free on {parent}, below the reserve of "
                f"{self.reserve_bytes / 2**20:.1f} MiB; not recording"
            )
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
        if plugin is None:
            raise RecorderError(f"unknown storage {storage!r} (mcap or sqlite3)")
        self.typestore = typestore if typestore is not None else get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=version, storage_plugin=plugin)
        self._writer.open()
        self.connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.closed = False
        #: why the bag stopped taking messages ("" while recording): free space below
        #: the reserve, or a write error
        self.stopped = ""
        self.refused = 0  # messages not written after the stop
        self._writers: dict[str, Callable[[int, bytes], None]] = {}
        self._mcap = getattr(self._writer.storage, "chunk", None) is not None
        self._meta_template: tuple[tuple, str] | None = None  # see _metadata_text
        self.checkpoint()

    def add_topic(self, name: str, msgtype: str, qos: Qos | Sequence[Qos] | str | None = None):
        """Register a topic (a rosbag2 connection); returns the rosbags Connection."""
        if name in self.connections:
            raise RecorderError(f"topic {name} added twice")
        if qos is None:
            profiles: list[Qos] = []
        elif isinstance(qos, str):
            profiles = parse_qos(qos)
        elif isinstance(qos, Qos):
            profiles = [qos]
        else:
            profiles = list(qos)
        try:
            with _qos_dumped_once(self._writer.version):
                conn = self._writer.add_connection(
                    name, msgtype, typestore=self.typestore, offered_qos_profiles=profiles
                )
        except KeyError:
            raise RecorderError(
                f"message type {msgtype} of {name} is not in the Jazzy typestore"
            ) from None
        self.connections[name] = conn
        self.counts[name] = 0
        return conn

    def writer_for(self, name: str) -> Callable[[int, bytes], None]:
        """A fast ``write(timestamp_ns, raw)`` bound to one topic (the per-message path).

        MCAP: the Message record goes straight into rosbags' pending chunk with its
        entry in the chunk's message index; the counts and time ranges rosbags keeps
        are brought up to date when the chunk is written (:meth:`_seal_chunk`).
        """
        conn = self.connections[name]
        counts = self.counts
        if not self._mcap:
            write = self._writer.write

            def write_other(timestamp_ns: int, raw: bytes) -> None:
                if self.stopped:
                    self.refused += 1
                    return
                write(conn, timestamp_ns, raw)
                counts[name] += 1

            return write_other
        storage = self._writer.storage
        cid = conn.id
        pack = _MESSAGE.pack
        limit = self.chunk_bytes

        def write_one(timestamp_ns: int, raw: bytes) -> None:
            if self.stopped:
                self.refused += 1
                return
            chunk = storage.chunk
            bio = chunk.bio
            offset = bio.tell()
            size = len(raw)
            bio.write(pack(_MESSAGE_OP, _MESSAGE_FIELDS + size, cid, 0, timestamp_ns, timestamp_ns))
            bio.write(raw)
            chunk.msgs[cid].append((timestamp_ns, offset))
            counts[name] += 1
            if offset + _MESSAGE.size + size > limit:
                self._flush()

        return write_one

    def write(self, name: str, timestamp_ns: int, raw: bytes | memoryview) -> None:
        """Append one serialized message of topic ``name`` at log time ``timestamp_ns``."""
        write = self._writers.get(name)
        if write is None:
            write = self._writers[name] = self.writer_for(name)
        write(int(timestamp_ns), raw)

    # ---- durability
    def _flush(self) -> None:
        """Write the pending MCAP chunk to the file and the kernel; check the free space."""
        if self.stopped or self.closed:
            return
        try:
            if self._mcap:
                self._seal_chunk()
                self._writer.storage.bio.flush()
            free = free_bytes(self.path)
        except OSError as exc:
            self.stopped = f"write error: {exc.strerror or exc}"
            return
        if free < self.reserve_bytes:
            self.stopped = (
                f"free space on {self.path} fell to {free / 2**20:.1f} MiB, below the "
                f"reserve of {self.reserve_bytes / 2**20:.1f} MiB"
            )

    def _seal_chunk(self) -> None:
        """Write the pending MCAP chunk (if any) after folding its messages into the
        counts and time ranges of rosbags' writer and storage (what its ``write`` keeps)."""
        w = self._writer
        storage = w.storage
        chunk = storage.chunk
        if not chunk.bio.tell():
            return
        first, last = chunk.message_start_time, chunk.message_end_time
        for cid, index in chunk.msgs.items():
            if index:
                storage.channel_stats[cid] += len(index)
                w.counts[cid] += len(index)
                first = min(first, min(index)[0])
                last = max(last, max(index)[0])
        chunk.message_start_time, chunk.message_end_time = first, last
        if last >= first:  # the chunk holds messages
            storage.message_start_time = min(storage.message_start_time, first)
            storage.message_end_time = max(storage.message_end_time, last)
            w.min_timestamp = min(w.min_timestamp, first)
            w.max_timestamp = max(w.max_timestamp, last)
        _close_chunk(storage)

    def checkpoint(self) -> None:
        """Flush the pending messages and rewrite ``metadata.yaml`` with the counts so far.

        After it returns, the bag on disk holds every message written so far and
        a ``metadata.yaml`` whose counts are those messages
        (``custom_data.state: recording``).
        """
        if self.closed:
            return
        self._flush()
        try:
            self._write_metadata(self._metadata_text("recording"))
        except OSError as exc:
            if not self.stopped:
                self.stopped = f"cannot write metadata.yaml: {exc.strerror or exc}"

    def _metadata_text(self, state: str) -> str:
        """``metadata.yaml`` as rosbags' ``Writer.close`` writes it, for the messages so far.

        The YAML text is made once per set of topics and custom data, with slots for
        the numbers (:data:`_SLOT`), which each call fills in: dumping the whole
        document (every topic's QoS profiles) at every checkpoint costs far more
        than the checkpoint's flush.
        """
        w = self._writer
        count = sum(w.counts.values())
        start = w.min_timestamp if count else 0
        duration = max(0, w.max_timestamp - w.min_timestamp) if count else 0
        conns = self._bag_connections()
        custom = {**(w.custom_data or {}), "state": state}
        if self.stopped:
            custom["recording_stopped"] = self.stopped
        key = (tuple(c.id for c in conns), tuple(sorted(custom.items())))
        numbers = [duration, start, count] + [w.counts[c.id] for c in conns]
        if self._meta_template is None or self._meta_template[0] != key:
            slots = [_SLOT + k for k in range(len(numbers))]
            text = self._metadata_dump(conns, custom, *slots[:3], slots[3:])
            used = [int(m.group(1)) for m in _SLOTS.finditer(text)]
            # each number is in the text where its slot is: duration, start and the
            # count twice (the bag and its one file), every topic's count once
            if sorted(used) != sorted([0, 0, 1, 1, 2, 2, *range(3, len(numbers))]):
                return self._metadata_dump(conns, custom, duration, start, count, numbers[3:])
            self._meta_template = (key, text)
        text = self._meta_template[1]
        return _SLOTS.sub(lambda m: str(numbers[int(m.group(1))]), text)

    def _bag_connections(self) -> list:
        from rosbags.rosbag2.writer import ConnectionExtRosbag2

        return [c for c in self._writer.connections if isinstance(c.ext, ConnectionExtRosbag2)]

    def _metadata_dump(
        self, conns: list, custom: dict, duration: int, start: int, count: int, counts: list[int]
    ) -> str:
        from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9
        from ruamel.yaml import YAML

        w = self._writer
        dump_qos = dump_qos_v9 if w.version >= 9 else dump_qos_v8
        name = w.storage.path.name
        info = {
            "version": w.version,
            "storage_identifier": w.storage_plugin.name.lower(),
            "relative_file_paths": [name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msgtype,
                        "serialization_format": c.ext.serialization_format,
                        "offered_qos_profiles": dump_qos(c.ext.offered_qos_profiles),
                        "type_description_hash": c.digest,
                    },
                    "message_count": n,
                }
                for c, n in zip(conns, counts, strict=True)
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": custom,
            "ros_distro": ROS_DISTRO,
        }
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        out = StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, out)
        return out.getvalue()

    def _write_metadata(self, text: str) -> None:
        meta = self.path / "metadata.yaml"
        tmp = meta.with_suffix(".yaml.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, meta)

    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Finish the bag (MCAP summary + metadata.yaml); idempotent."""
        if self.closed:
            return
        self.closed = True
        self._writer.set_custom_data("state", "closed")
        if self.stopped:
            self._writer.set_custom_data("recording_stopped", self.stopped)
        # rosbags names itself as the distribution; the bag is a Jazzy bag (MCAP's
        # embedded metadata record and metadata.yaml alike)
        storage = getattr(self._writer, "storage", None)
        if self._mcap:
            self._seal_chunk()
        if storage is not None:
            close_storage = storage.close
            storage.close = lambda version, meta: close_storage(version, _jazzy(meta))
        self._writer.close()
        meta = self.path / "metadata.yaml"
        if meta.is_file():
            meta.write_text(_jazzy(meta.read_text(encoding="utf-8")), encoding="utf-8")

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- scenario
def topics_from_scenario(path: str | Path) -> list[str]:
    """Contract topics of a scenario YAML (robot names from ``robots:``, M from the incidence)."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RecorderError(f"cannot read scenario {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise RecorderError(
            f"scenario {path} is not valid YAML: {str(exc).splitlines()[0]}"
        ) from None
    if not isinstance(data, dict):
        raise RecorderError(f"scenario {path}: top level is not a mapping")
    robots = data.get("robots")
    if not isinstance(robots, list) or not robots:
        raise RecorderError(f"scenario {path}: 'robots' must be a non-empty list")
    names = []
    for k, item in enumerate(robots):
        name = item.get("name") if isinstance(item, dict) else None
        if not isinstance(name, str) or not name:
            raise RecorderError(f"scenario {path}: robots[{k}].name missing")
        names.append(name)
    graph = data.get("graph")
    inc = graph.get("incidence") if isinstance(graph, dict) else None
    if not isinstance(inc, list) or not inc or not all(isinstance(r, list) for r in inc):
        raise RecorderError(f"scenario {path}: 'graph.incidence' must be a list of rows")
    widths = {len(r) for r in inc}
    if len(widths) != 1:
        raise RecorderError(f"scenario {path}: 'graph.incidence' rows have different lengths")
    if len(inc) != len(names):
        raise RecorderError(
            f"scenario {path}: 'graph.incidence' has {len(inc)} rows for {len(names)} robots"
        )
    return scenario_topics(names, widths.pop())
