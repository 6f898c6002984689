"""``formation_recorder``: record the formation topics into a rosbag2 (MCAP) bag.

The node subscribes with ``raw=True`` (the callback gets the CDR bytes, nothing
is deserialized) and hands the bytes straight to ``rosbags.rosbag2.Writer``
(storage MCAP, bag version 9 as rosbag2 on Jazzy writes it; message
definitions and RIHS01 hashes from the rosbags Jazzy typestore).

Topics, in order of precedence:

* ``scenario`` (path to a scenario YAML): the topics of
  :func:`formation_control.tools.bag_reader.scenario_topics` for the robot
  names of ``robots:`` and the M columns of ``graph: incidence:``;
* ``topics`` (string array): exactly these;
* neither: discover — every topic seen in the graph (polled every 0.5 s),
  except ``/rosout``, ``/parameter_events`` and hidden topics.

Types and QoS come from the design table ("ROS graph", see
:data:`~formation_control.tools.bag_reader.CONTRACT`); a discovered topic
outside the table gets its type from the graph and a QoS compatible with all
its publishers (reliable and transient-local only if every publisher offers
it), like rosbag2's adaptive QoS.

Timestamps: a message's bag (log) time is the node's clock at receipt — sim
time when ``use_sim_time`` is true (0 until the first ``/clock`` arrives; the
latest recorded ``/clock`` message when ``/clock`` is recorded, which is what
the ROS clock holds too), system time otherwise.  The bag order is therefore
receipt order; stamped messages keep their ``header.stamp`` which the analysis uses
(:func:`~formation_control.tools.bag_reader.read_run`), so the analysis does not
depend on DDS delivery jitter.

Stopping: on ``/formation/phase`` == ``finished`` (if ``stop_on_finished``)
after ``drain_time`` wall seconds, on SIGINT/SIGTERM, or when the context shuts
down.  The bag is closed (``metadata.yaml`` written) on every path.
"""

from __future__ import annotations

import importlib
import json
import math
import re
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from formation_control.tools.bag_reader import (
    cdr_stamp,
    contract_topic,
    make_qos,
    scenario_topics,
)

from .base import ConfigError, declare
from .common import print_help, wants_help

__all__ = ["BagRecorder", "RecorderError", "RecorderNode", "main", "topics_from_scenario"]

EXCLUDED = ("/rosout", "/parameter_events")
TF_TYPE = "tf2_msgs/msg/TFMessage"


REC_PARAMS = {
    "output": ("", "bag directory to create (must not exist); required"),
    "scenario": ("", "scenario YAML; derives the topic list"),
    "stop_on_finished": (True, "stop when /formation/phase says 'finished'"),
    "drain_time": (0.5, "wall seconds to keep recording after 'finished'"),
    "executor": ("events", "executor: events (rclpy EventsExecutor) or single"),
}


class RecorderError(Exception):
    """Bad recorder configuration (one-line message)."""


# --------------------------------------------------------------------------- bag writer
class BagRecorder:
    """A rosbag2 writer for already-serialized (CDR) messages; no rclpy needed.

    >>> bag = BagRecorder("runs/x")
    >>> bag.add_topic("/robot_1/odom", "nav_msgs/msg/Odometry", make_qos(100))
    >>> bag.write("/robot_1/odom", t_ns, cdr_bytes)
    >>> bag.close()

    ``qos`` of :meth:`add_topic` is a rosbags ``Qos``, a list of them, or the
    YAML text rosbag2 stores in ``offered_qos_profiles`` (as
    :func:`~formation_control.tools.bag_reader.qos_yaml` makes it).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "mcap",
        version: int = 9,
        typestore=None,  # noqa: ANN001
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

    def add_topic(self, name: str, msgtype: str, qos: Qos | Sequence[Qos] | str | None = None):  # noqa: ANN201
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
        # rosbags names itself as the distribution; the bag is a Jazzy bag (MCAP's
        # embedded metadata record and metadata.yaml alike)
        storage = getattr(self._writer, "storage", None)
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


ROS_DISTRO = "jazzy"


def _jazzy(metadata_text: str) -> str:
    return metadata_text.replace("ros_distro: rosbags", f"ros_distro: {ROS_DISTRO}")


# --------------------------------------------------------------------------- tf
class TfFromOdometry:
    """``/tf`` (``world`` -> ``<robot>/base_link``) from the recorded odometry, at the log
    steps, and ``/tf_static`` (``<robot>/base_link`` -> ``<robot>/front``, the front point
    at ``d_ac`` ahead, the frames of the edge measurements), serialized with the rosbags
    typestore: no tf2 package is needed.
    """

    def __init__(self, bag: BagRecorder, d_ac: dict[str, float]) -> None:
        self.bag = bag
        self.d_ac = d_ac
        self.rate = 0.0
        self.log_every = 0
        ts = bag.typestore
        self._ts = ts
        self._types = {n.rsplit("/", 1)[-1]: ts.types[n] for n in (
            "tf2_msgs/msg/TFMessage",
            "geometry_msgs/msg/TransformStamped",
            "geometry_msgs/msg/Transform",
            "geometry_msgs/msg/Vector3",
            "geometry_msgs/msg/Quaternion",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
        )}  # fmt: skip
        bag.add_topic("/tf", TF_TYPE, make_qos(100))
        bag.add_topic("/tf_static", TF_TYPE, make_qos(1, transient_local=True))
        self._write_tf = bag.writer_for("/tf")
        self._write_static = bag.writer_for("/tf_static")
        self._static_done = False

    def _transform(self, stamp, parent, child, x, y, phi):  # noqa: ANN001, ANN202
        t = self._types
        return t["TransformStamped"](
            header=t["Header"](stamp=stamp, frame_id=parent),
            child_frame_id=child,
            transform=t["Transform"](
                translation=t["Vector3"](x=x, y=y, z=0.0),
                rotation=t["Quaternion"](x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2)),
            ),
        )

    def _serialize(self, transforms) -> bytes:  # noqa: ANN001
        msg = self._types["TFMessage"](transforms=transforms)
        return bytes(self._ts.serialize_cdr(msg, TF_TYPE))

    def on_schedule(self, rate: float, log_every: int, log_ns: int) -> None:
        self.rate, self.log_every = float(rate), int(log_every)
        if self._static_done:
            return
        self._static_done = True
        stamp = self._types["Time"](sec=0, nanosec=0)
        tfs = [
            self._transform(stamp, f"{n}/base_link", f"{n}/front", float(d), 0.0, 0.0)
            for n, d in self.d_ac.items()
        ]
        self._write_static(log_ns, self._serialize(tfs))

    def on_odom(self, robot: str, raw: bytes, log_ns: int) -> None:
        """Write the robot's transform if ``raw`` (its odometry) is at a log step."""
        if not self.log_every:
            return
        from .conversions import odom_from_cdr

        stamp = cdr_stamp(raw)
        if stamp is None or round((stamp[0] + 1e-9 * stamp[1]) * self.rate) % self.log_every:
            return
        got = odom_from_cdr(raw, self.rate)
        if got is None:
            return
        _k, q, _nu = got
        t = self._types["Time"](sec=stamp[0], nanosec=stamp[1])
        tf = self._transform(t, "world", f"{robot}/base_link", q[0], q[1], q[2])
        self._write_tf(log_ns, self._serialize([tf]))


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


# --------------------------------------------------------------------------- node


_ODOM_TOPIC = re.compile(r"^/(\w+)/odom$")


def _d_ac_of(path: str | Path) -> dict[str, float]:
    """``{robot name: d_ac}`` of a scenario (the front point's offset, eq. (4))."""
    from formation_control.core.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(path)
    except (ScenarioError, OSError) as exc:
        raise RecorderError(f"scenario {path}: {exc}") from None
    return {r.name: float(r.d_ac) for r in sc.robots}


def _msg_class(msgtype: str):  # noqa: ANN202
    pkg, sub, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def _rclpy_qos(q: Qos) -> QoSProfile:
    from rosbags.interfaces import QosDurability, QosReliability

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1000, q.depth),  # never shallower than the publisher; absorbs bursts
        reliability=(
            ReliabilityPolicy.BEST_EFFORT
            if q.reliability == QosReliability.BEST_EFFORT
            else ReliabilityPolicy.RELIABLE
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if q.durability == QosDurability.TRANSIENT_LOCAL
            else DurabilityPolicy.VOLATILE
        ),
    )


class RecorderNode(Node):
    """Records raw CDR messages into a rosbag2 MCAP bag; see the module docstring."""

    def __init__(self, **kwargs) -> None:  # noqa: ANN003
        super().__init__("formation_recorder", **kwargs)
        try:
            declare(self, REC_PARAMS, common=False)
        except ConfigError as exc:
            raise RecorderError(str(exc)) from None
        self.declare_parameter(
            "topics",
            Parameter.Type.STRING_ARRAY,
            ParameterDescriptor(
                description="topics to record; empty = from scenario or discover", read_only=True
            ),
        )

        output = self.get_parameter("output").value
        if not output:
            raise RecorderError("parameter 'output' (bag directory) is required")
        try:
            topics_param = self.get_parameter("topics").value
        except ParameterUninitializedException:  # declared by type only: default = empty
            topics_param = []
        topics = [t for t in (topics_param or []) if t]
        scenario = self.get_parameter("scenario").value
        if scenario:
            topics = topics_from_scenario(scenario)
        executor = self.get_parameter("executor").value
        if executor not in ("events", "single"):
            raise RecorderError(
                f"parameter 'executor' must be 'events' or 'single', not {executor!r}"
            )
        self.stop_on_finished = bool(self.get_parameter("stop_on_finished").value)
        self.drain_time = float(self.get_parameter("drain_time").value)

        self.bag = BagRecorder(output)
        self.bag.set_custom_data("recorder", "formation_recorder")
        self.counts = self.bag.counts  # topic -> messages written
        self.done = Future()
        self._subs: dict[str, object] = {}
        self._pending: set[str] = set()
        self._clock = self.get_clock()
        # Log time source: the node's ROS clock.  Without sim time the ROS clock is the
        # system clock, and time.time_ns() reads it ~40x cheaper than Clock.now().
        self._now_ns: Callable[[], int] = time.time_ns
        self._clock_ns: int | None = None  # the latest recorded /clock, in ns
        self._select_clock()
        self.add_post_set_parameters_callback(lambda _params: self._select_clock())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._drain_timer = None
        self._started = time.monotonic()

        self.tf: TfFromOdometry | None = None
        if scenario:
            self.tf = TfFromOdometry(self.bag, _d_ac_of(scenario))
        self.discover = not topics
        for topic in topics:
            if not self._try_subscribe(topic, None):
                self._pending.add(topic)
        self._poll_timer = None
        if self.discover or self._pending:
            self._poll_timer = self.create_timer(0.5, self._poll_graph, clock=self._steady)
            self._poll_graph()
        self.get_logger().info(
            f"recording {len(self._subs)} topics into {output}"
            + (f" ({len(self._pending)} waiting for a publisher)" if self._pending else "")
            + (" (discovering)" if self.discover else "")
        )

    # ---- subscriptions
    def _try_subscribe(self, topic: str, graph_types: Sequence[str] | None) -> bool:
        spec = contract_topic(topic)
        if spec is not None:
            msgtype, qos = spec
        else:
            if not graph_types:
                return False
            msgtype = graph_types[0]
            qos = self._adapted_qos(topic)
        try:
            cls = _msg_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"not recording {topic}: no Python module for {msgtype}")
            self._pending.discard(topic)
            return True
        try:
            self.bag.add_topic(topic, msgtype, qos)
        except RecorderError as exc:
            self.get_logger().warning(f"not recording {topic}: {exc}")
            self._pending.discard(topic)
            return True
        callback = self._make_callback(topic)
        self._subs[topic] = self.create_subscription(
            cls, topic, callback, _rclpy_qos(qos), raw=True
        )
        return True

    def _adapted_qos(self, topic: str) -> Qos:
        infos = self.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos
        )
        transient = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
        )
        depth = max((i.qos_profile.depth for i in infos), default=10)
        return make_qos(depth, reliable=reliable, transient_local=transient)

    def _select_clock(self) -> None:
        if self.get_parameter("use_sim_time").value:
            now = self._clock.now

            def sim_ns() -> int:
                # sim time is the latest /clock: when /clock is recorded, its messages
                # give it without Clock.now() (≈ 20 % of the recorder's Python time in
                # a lockstep run, py-spy); before the first one, the ROS clock (0)
                t = self._clock_ns
                return now().nanoseconds if t is None else t

            self._now_ns = sim_ns
        else:
            self._now_ns = time.time_ns

    def _make_callback(self, topic: str) -> Callable[[bytes], None]:
        write = self.bag.writer_for(topic)
        if topic == "/clock":

            def on_clock(raw: bytes) -> None:
                stamp = cdr_stamp(raw)
                if stamp is not None:
                    self._clock_ns = stamp[0] * 1_000_000_000 + stamp[1]
                write(self._now_ns(), raw)

            return on_clock
        m = _ODOM_TOPIC.match(topic)
        if m is not None and self.tf is not None:
            tf, robot = self.tf, m.group(1)

            def on_odom(raw: bytes) -> None:
                now = self._now_ns()
                write(now, raw)
                tf.on_odom(robot, raw, now)

            return on_odom
        if topic == "/formation/schedule" and self.tf is not None:

            def on_schedule(raw: bytes) -> None:
                now = self._now_ns()
                write(now, raw)
                try:
                    sch = json.loads(_string_data(raw))
                    self.tf.on_schedule(float(sch["rate"]), int(sch["log_every"]), now)
                except (ValueError, KeyError, TypeError):
                    self.get_logger().warning("unparsable /formation/schedule: no /tf written")

            return on_schedule
        if topic == "/formation/phase":

            def on_phase(raw: bytes) -> None:
                write(self._now_ns(), raw)
                self._on_phase(raw)

            return on_phase

        def on_msg(raw: bytes) -> None:
            write(self._now_ns(), raw)

        return on_msg

    def _poll_graph(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        if self.discover:
            for topic, types in graph.items():
                if topic in self._subs or topic in EXCLUDED or "/_" in topic:
                    continue
                if self._try_subscribe(topic, types) and topic in self._subs:
                    self.get_logger().info(f"recording {topic} ({types[0]})")
        for topic in list(self._pending):
            if topic in graph and self._try_subscribe(topic, graph[topic]):
                self._pending.discard(topic)
                self.get_logger().info(f"recording {topic} ({graph[topic][0]})")
        if not self.discover and not self._pending and self._poll_timer is not None:
            self._poll_timer.cancel()

    # ---- stopping
    def _on_phase(self, raw: bytes) -> None:
        if not self.stop_on_finished or self._drain_timer is not None:
            return
        if _string_data(raw) == "finished":
            self.get_logger().info(f"phase 'finished': stopping in {self.drain_time:.2f} s")
            self._drain_timer = self.create_timer(
                max(self.drain_time, 1e-3), self._drained, clock=self._steady
            )

    def _drained(self) -> None:
        self.request_stop("finished")

    def request_stop(self, reason: str = "requested") -> None:
        if not self.done.done():
            self.done.set_result(reason)

    def close(self) -> None:
        """Close the bag (idempotent) and log the per-topic counts."""
        if self.bag.closed:
            return
        self.bag.close()
        total = sum(self.counts.values())
        elapsed = time.monotonic() - self._started
        lines = ", ".join(f"{t}={n}" for t, n in sorted(self.counts.items()))
        self.get_logger().info(
            f"bag {self.bag.path} closed: {total} messages in {elapsed:.1f} s ({lines})"
        )


def _string_data(raw: bytes) -> str:
    """``data`` of a CDR std_msgs/String (4-byte encapsulation, uint32 length, chars, NUL)."""
    if len(raw) < 8:
        return ""
    little = raw[1] in (1, 3)
    n = int.from_bytes(raw[4:8], "little" if little else "big")
    return raw[8 : 8 + max(n - 1, 0)].decode("utf-8", "replace")


def make_executor(kind: str = "events"):  # noqa: ANN201
    """rclpy's EventsExecutor (``kind="events"``, if available), else a SingleThreadedExecutor."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except Exception:  # noqa: BLE001 - not in this rclpy build
            pass
    elif kind != "single":
        raise RecorderError(f"parameter 'executor' must be 'events' or 'single', not {kind!r}")
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``formation_recorder``; returns (and exits with) the status."""
    from rclpy.signals import SignalHandlerOptions

    from .common import settle_heap, use_fastdds_profile

    if wants_help(args):
        summary = __doc__.split("\n\n")[0]
        topics = {"topics": ([], "topics to record; empty = from scenario or discover")}
        return print_help("formation_recorder", summary, {**REC_PARAMS, **topics})
    use_fastdds_profile()
    # Our own SIGINT/SIGTERM handlers: they only resolve the 'done' future, so spin
    # returns normally and the bag is closed in the finally below.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        try:
            node = RecorderNode()
            executor = make_executor(node.get_parameter("executor").value)
        except (RecorderError, OSError) as exc:
            print(f"formation_recorder: error: {exc}", file=sys.stderr)
            return 2
        settle_heap()
        executor.add_node(node)

        def on_signal(signum, _frame):  # noqa: ANN001
            node.request_stop(signal.Signals(signum).name)
            wake = getattr(executor, "wake", None)
            if wake is not None:
                wake()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        # Python runs signal handlers between bytecodes of the main thread; spinning
        # in short slices guarantees that even when no message arrives.
        while rclpy.ok() and not node.done.done():
            executor.spin_until_future_complete(node.done, timeout_sec=0.1)
        node.get_logger().info(
            f"stopping ({node.done.result() if node.done.done() else 'shutdown'})"
        )
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - one line, no traceback
        print(f"formation_recorder: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            try:
                node.close()
            except Exception as exc:  # noqa: BLE001
                print(f"formation_recorder: error closing bag: {exc}", file=sys.stderr)
                status = 1
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
