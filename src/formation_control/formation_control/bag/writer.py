"""Write a rosbag2 bag (MCAP, bag version 9 as rosbag2 on Jazzy writes it) from CDR bytes.

:class:`BagRecorder` needs no rclpy: it takes already-serialized messages and
hands them to ``rosbags.rosbag2.Writer`` with the message definitions and
RIHS01 hashes of the rosbags Jazzy typestore.  :func:`topics_from_scenario`
lists the topics a scenario's run publishes (:func:`~.topics.scenario_topics`)
from the scenario YAML alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from .topics import scenario_topics

__all__ = ["BagRecorder", "RecorderError", "topics_from_scenario"]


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
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(
                f"output {self.path} exists already; the recorder only creates new bags"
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
        """A fast ``write(timestamp_ns, raw)`` bound to one topic (the per-message path)."""
        conn = self.connections[name]
        write = self._writer.write
        counts = self.counts

        def write_one(timestamp_ns: int, raw: bytes) -> None:
            write(conn, timestamp_ns, raw)
            counts[name] += 1

        return write_one

    def write(self, name: str, timestamp_ns: int, raw: bytes | memoryview) -> None:
        """Append one serialized message of topic ``name`` at log time ``timestamp_ns``."""
        self._writer.write(self.connections[name], int(timestamp_ns), raw)
        self.counts[name] += 1

    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Finish the bag (MCAP summary + metadata.yaml); idempotent."""
        if self.closed:
            return
        self.closed = True
        self._writer.close()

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
