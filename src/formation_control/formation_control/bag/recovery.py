"""Recover the messages of an unfinished or truncated rosbag2 MCAP bag, and repair it.

A recorder that is killed (or whose disk fills) leaves a bag directory without
``metadata.yaml`` and an MCAP file without its summary and footer; a copy cut
short ends inside a record.  Every record that reached the disk is still there:
MCAP is a sequence of length-prefixed records, and the rosbags writer puts the
schema and channel records in the data section before the first message that
uses them.  :func:`scan_mcap` walks the file record by record (records parsed
by the ``mcap`` library), opens every complete chunk, and in a chunk that is cut
short (uncompressed, as the recorder writes them) still reads every message
record that is complete.  A cut inside a compressed chunk loses that chunk.

:func:`recover_bag` writes what was read into a new, complete bag (rosbags
writer: MCAP with summary and footer, ``metadata.yaml``); :func:`repair_bag`
does that in place, like ``ros2 bag reindex`` (which only rebuilds
``metadata.yaml``), and also rewrites a truncated MCAP file.
``formation_bag_repair`` (:mod:`formation_control.tools.bag_repair`) is the
command; ``formation_analyze`` reads an unfinished bag through
:func:`recover_bag` into a temporary copy and says what it recovered.

Only single-file MCAP bags are handled (the recorder writes one file);
sqlite3 bags keep their messages in the database and need no recovery.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

__all__ = [
    "MAGIC",
    "RecoveryError",
    "Salvage",
    "bag_problem",
    "find_mcap",
    "recover_bag",
    "repair_bag",
    "scan_mcap",
]

MAGIC = b"\x89MCAP0\r\n"
_KNOWN = {int(op) for op in Opcode}
_CHUNK_FIXED = 8 + 8 + 8 + 4  # message start/end time, uncompressed size, crc


class RecoveryError(Exception):
    """The bag cannot be recovered (one-line message)."""


@dataclass
class Salvage:
    """What :func:`scan_mcap` read from an MCAP file."""

    file: Path
    complete: bool = False  # the file ends with a footer and the magic
    messages: int = 0
    first_ns: int | None = None  # smallest log time [ns]
    last_ns: int | None = None  # largest log time [ns]
    per_topic: dict[str, int] = field(default_factory=dict)
    bytes_read: int = 0  # offset just past the last record used
    size: int = 0
    stop: str = ""  # why reading stopped before the footer ("" if complete)

    def summary(self) -> str:
        """One line: how many messages, up to which log time, and where the file stopped."""
        if self.messages == 0:
            text = "0 messages"
        else:
            text = (
                f"{self.messages} messages on {len(self.per_topic)} topics, log time "
                f"{self.first_ns * 1e-9:.3f} to {self.last_ns * 1e-9:.3f} s"
            )
        if not self.complete:
            lost = self.size - self.bytes_read
            text += f" ({self.stop}; {lost} trailing bytes unused)"
        return text


def find_mcap(bag: str | Path) -> Path:
    """The one ``.mcap`` file of a bag directory (or ``bag`` itself if it is one)."""
    p = Path(bag)
    if p.is_file():
        if p.suffix != ".mcap":
            raise RecoveryError(f"{p} is not an MCAP file")
        return p
    if not p.is_dir():
        raise RecoveryError(f"bag {p} does not exist")
    files = sorted(p.glob("*.mcap"))
    if not files:
        if list(p.glob("*.db3")):
            raise RecoveryError(f"bag {p} is a sqlite3 bag; only MCAP bags can be recovered")
        raise RecoveryError(f"bag {p} has no .mcap file")
    if len(files) > 1:
        raise RecoveryError(f"bag {p} has {len(files)} .mcap files; split bags are not supported")
    return files[0]


def _is_complete(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = fh.read(len(MAGIC))
            fh.seek(0, os.SEEK_END)
            if fh.tell() < 2 * len(MAGIC):
                return False
            fh.seek(-len(MAGIC), os.SEEK_END)
            return head == MAGIC and fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def bag_problem(bag: str | Path) -> str | None:
    """Why ``bag`` (a directory) needs recovery, or ``None`` if it looks finished.

    Unfinished: no ``metadata.yaml``, or an MCAP file without its closing magic
    (truncated, or never closed).  A bag without any ``.mcap`` file is not
    judged here (``None``): the reader reports what is missing.
    """
    p = Path(bag)
    if not p.is_dir():
        return None
    try:
        mcap = find_mcap(p)
    except RecoveryError:
        return None
    reasons = []
    if not (p / "metadata.yaml").exists():
        reasons.append("no metadata.yaml")
    if not _is_complete(mcap):
        reasons.append(f"{mcap.name} has no MCAP footer (truncated or not closed)")
    return "; ".join(reasons) or None


def _records(data: memoryview, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """``(opcode, body_start, body_end)`` of the complete records in ``data[start:end]``.

    Stops (without raising) at the first record that does not fit before ``end``
    or whose opcode is not an MCAP opcode; the caller compares the last
    ``body_end`` with ``end`` to see what was left.
    """
    pos = start
    while pos + 9 <= end:
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        body = pos + 9
        if opcode not in _KNOWN or body + length > end:
            return
        yield opcode, body, body + length
        pos = body + length


def _inner(opcode: int, body: memoryview):
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.SCHEMA:
        return Schema.read(stream)
    if opcode == Opcode.CHANNEL:
        return Channel.read(stream)
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    return None


def scan_mcap(
    path: str | Path,
    on_schema: Callable[[Schema], None] | None = None,
    on_channel: Callable[[Channel], None] | None = None,
    on_message: Callable[[Message], None] | None = None,
) -> Salvage:
    """Read an MCAP file record by record, as far as it goes; see the module docstring.

    The callbacks get the ``mcap`` library's records in file order (a channel
    before its messages, a schema before its channels).  Raises
    :class:`RecoveryError` if the file does not start like an MCAP file.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise RecoveryError(f"cannot read {path}: {err.strerror or err}") from None
    if raw[: len(MAGIC)] != MAGIC:
        raise RecoveryError(f"{path} is not an MCAP file (no MCAP magic at its start)")
    data = memoryview(raw)
    sal = Salvage(file=path, size=len(raw), bytes_read=len(MAGIC))
    channels: dict[int, Channel] = {}

    def take(rec) -> None:
        if isinstance(rec, Schema):
            if on_schema:
                on_schema(rec)
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            if on_channel:
                on_channel(rec)
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:  # a message before its channel: not from a valid writer
                return
            sal.messages += 1
            sal.per_topic[ch.topic] = sal.per_topic.get(ch.topic, 0) + 1
            t = rec.log_time
            sal.first_ns = t if sal.first_ns is None else min(sal.first_ns, t)
            sal.last_ns = t if sal.last_ns is None else max(sal.last_ns, t)
            if on_message:
                on_message(rec)

    in_data = True  # before DataEnd: the summary section repeats schemas/channels
    sal.stop = "the file ends before its footer"
    for opcode, b0, b1 in _records(data, len(MAGIC), len(raw)):
        body = data[b0:b1]
        try:
            if opcode == Opcode.FOOTER:
                sal.complete = data[b1:] == MAGIC
                sal.stop = "" if sal.complete else "no MCAP magic after the footer"
                sal.bytes_read = b1
                break
            if opcode == Opcode.DATA_END:
                in_data = False
            elif in_data and opcode == Opcode.CHUNK:
                chunk = Chunk.read(ReadDataStream(BytesIO(body)))
                for rec in breakup_chunk(chunk):
                    take(rec)
            elif in_data and opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                take(_inner(opcode, body))
        except (McapError, ValueError, EOFError, UnicodeDecodeError) as err:
            sal.stop = f"unreadable record at byte {b0 - 9}: {type(err).__name__}"
            return sal
        sal.bytes_read = b1
    else:
        pos = sal.bytes_read
        if pos + 9 <= len(raw) and data[pos] == Opcode.CHUNK and in_data:
            sal.stop = "the file ends inside a chunk"
            _partial_chunk(data, pos + 9, len(raw), take, sal)
        elif pos + 9 <= len(raw) and data[pos] not in _KNOWN:
            sal.stop = f"no MCAP record at byte {pos}"
        elif pos < len(raw):
            sal.stop = "the file ends inside a record"
    return sal


def _partial_chunk(data: memoryview, body: int, end: int, take, sal: Salvage) -> None:
    """Read the complete records of a chunk the file ends in (uncompressed chunks only)."""
    if body + _CHUNK_FIXED + 4 > end:
        return
    pos = body + _CHUNK_FIXED
    n = int.from_bytes(data[pos : pos + 4], "little")
    pos += 4
    compression = bytes(data[pos : pos + n]).decode("ascii", "replace")
    pos += n + 8  # records length (u64) follows the compression name
    if compression:
        sal.stop = f"the file ends inside a {compression}-compressed chunk (its messages are lost)"
        return
    if pos > end:
        return
    last = pos
    for opcode, b0, b1 in _records(data, pos, end):
        rec = _inner(opcode, data[b0:b1]) if opcode != Opcode.MESSAGE or b1 - b0 >= 22 else None
        if rec is not None:
            take(rec)
        last = b1
    sal.bytes_read = last


# --------------------------------------------------------------------------- writing
_HASHES: dict[tuple[str, str], str] = {}


def _rihs01(msgtype: str, msgdef: str, encoding: str) -> str:
    """The type hash rosbag2 stores in metadata.yaml (from the Jazzy typestore if it knows
    the type, else from the schema text)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    key = (msgtype, msgdef)
    if key in _HASHES:
        return _HASHES[key]
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        _HASHES[key] = store.hash_rihs01(msgtype)
        return _HASHES[key]
    except KeyError:
        pass
    try:
        if encoding == "ros2idl":
            types = get_types_from_idl(msgdef)
        else:
            types = get_types_from_msg(msgdef, msgtype)
        store.register(types)
        return store.hash_rihs01(msgtype)
    except Exception as err:
        raise RecoveryError(f"cannot derive the type hash of {msgtype}: {err}") from None


def recover_bag(src: str | Path, dst: str | Path) -> Salvage:
    """Write every message :func:`scan_mcap` reads from ``src``'s MCAP into a new bag ``dst``.

    ``dst`` must not exist; it becomes a complete rosbag2 bag (bag version 9,
    MCAP, ``metadata.yaml``) with the same topics, types, QoS and log times,
    its MCAP file named ``<dst name>.mcap``.  Returns the :class:`Salvage`.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos

    mcap = find_mcap(src)
    dst = Path(dst)
    if dst.exists():
        raise RecoveryError(f"output {dst} exists already")
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    schemas: dict[int, Schema] = {}
    conns: dict[int, object] = {}
    failure: list[str] = []

    def on_schema(s: Schema) -> None:
        schemas[s.id] = s

    def on_channel(ch: Channel) -> None:
        if ch.id in conns or failure:
            return
        schema = schemas.get(ch.schema_id)
        if schema is None:
            failure.append(f"channel {ch.topic} refers to a schema that is not in the file")
            return
        msgdef = schema.data.decode("utf-8", "replace")
        qos_text = ch.metadata.get("offered_qos_profiles", "")
        try:
            qos = parse_qos(qos_text) if qos_text.strip() else []
        except Exception:
            qos = []
        try:
            conns[ch.id] = writer.add_connection(
                ch.topic,
                schema.name,
                msgdef=msgdef,
                rihs01=_rihs01(schema.name, msgdef, schema.encoding),
                serialization_format=ch.message_encoding or "cdr",
                offered_qos_profiles=qos,
            )
        except RecoveryError as err:
            failure.append(str(err))

    def on_message(m: Message) -> None:
        conn = conns.get(m.channel_id)
        if conn is not None:
            writer.write(conn, m.log_time, m.data)

    try:
        sal = scan_mcap(mcap, on_schema, on_channel, on_message)
        if failure:
            raise RecoveryError(failure[0])
    except BaseException:
        writer.close()
        shutil.rmtree(dst, ignore_errors=True)
        raise
    writer.close()
    return sal


def repair_bag(bag: str | Path) -> Salvage:
    """Repair an unfinished bag directory in place; returns what :func:`scan_mcap` read.

    The recovered copy is written next to the bag first; then its MCAP file
    replaces the bag's (same file name) and its ``metadata.yaml`` is written, each
    by an atomic rename, so an interrupted repair leaves the bag as it was or
    repaired.  A bag that is already finished is left alone (``complete`` true,
    nothing written).
    """
    import yaml

    bag = Path(bag)
    if not bag.is_dir():
        raise RecoveryError(f"bag {bag} is not a directory")
    mcap = find_mcap(bag)
    if bag_problem(bag) is None:
        return scan_mcap(mcap)
    work = Path(tempfile.mkdtemp(prefix=f".{bag.name}.repair-", dir=bag.parent))
    try:
        new_bag = work / mcap.stem
        sal = recover_bag(bag, new_bag)
        meta_path = new_bag / "metadata.yaml"
        meta = yaml.safe_load(meta_path.read_text())
        info = meta["rosbag2_bagfile_information"]
        info["relative_file_paths"] = [mcap.name]
        for f in info.get("files") or []:
            f["path"] = mcap.name
        meta_path.write_text(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
        os.replace(new_bag / f"{mcap.stem}.mcap", mcap)
        os.replace(meta_path, bag / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    sal.complete = False  # it was not: the caller reports a repair
    return sal
