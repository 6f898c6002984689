"""``formation_recorder``: record the formation topics into a rosbag2 (MCAP) bag.

The node subscribes with ``raw=True`` (the callback gets the CDR bytes, nothing
is deserialized) and hands the bytes straight to the bag writer
(:class:`formation_control.bag.writer.BagRecorder`, storage MCAP).

Topics, in order of precedence:

* ``scenario`` (path to a scenario YAML): the topics of
  :func:`formation_control.bag.topics.scenario_topics` for the robot
  names of ``robots:`` and the M columns of ``graph: incidence:``;
* ``topics`` (string array): exactly these;
* neither: discover — every topic seen in the graph (polled every 0.5 s),
  except ``/rosout``, ``/parameter_events`` and hidden topics.

Types and QoS come from the design table ("ROS graph", see
:data:`formation_control.contract.TOPICS`); a discovered topic
outside the table gets its type from the graph and a QoS compatible with all
its publishers (reliable and transient-local only if every publisher offers
it), like rosbag2's adaptive QoS.

Timestamps: a message's bag (log) time is the node's clock at receipt — sim
time when ``use_sim_time`` is true (0 until the first ``/clock`` arrives; the
latest recorded ``/clock`` message when ``/clock`` is recorded, which is what
the ROS clock holds too), system time otherwise.  The bag order is therefore
receipt order; stamped messages keep their ``header.stamp`` which the analysis uses
(:func:`formation_control.bag.reader.read_run`), so the analysis does not
depend on DDS delivery jitter.

Stopping: on ``/formation/phase`` == ``finished`` (if ``stop_on_finished``)
after ``drain_time`` wall seconds, on SIGINT/SIGTERM (also one that arrives
while the node is still starting), or when the context shuts down.  The bag is
closed (``metadata.yaml`` written) on every path.

Durability (:class:`~formation_control.bag.writer.BagRecorder`): every
``checkpoint_period`` wall seconds the pending messages are flushed to the
MCAP file and ``metadata.yaml`` is rewritten with the counts so far, so a
SIGKILL loses at most the last chunk (64 KiB) or period, and
``formation_bag_repair`` / ``formation_analyze`` read the rest.  Free space:
the recorder does not start with less than ``reserve_mb`` MiB free; when the
free space falls below it while recording, it stops recording, closes the bag
in the reserve (``custom_data.recording_stopped`` says why), logs one error
line and exits with status 0: the run goes on without a recorder and its
analysis reports the bag's early end.

One cohesive thing, the recording node (subscriptions, log time, ``/tf``,
stopping) and its ``main``, hence one module; what it derives before it
subscribes (the scenario, message classes, QoS) is :mod:`.recorder_inputs`.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from formation_control.bag.cdr import cdr_stamp, cdr_string
from formation_control.bag.tf import TfFromOdometry
from formation_control.bag.topics import contract_topic
from formation_control.bag.writer import (
    FOREIGN_KEY,
    RESERVE_BYTES,
    BagRecorder,
    RecorderError,
    topics_from_scenario,
)
from formation_control.contract.schedule import Schedule
from formation_control.contract.signals import STOP_SIGNALS, ignore_all, ignore_repeats
from formation_control.contract.topics import TOPIC_CLOCK, TOPIC_PHASE, TOPIC_SCHEDULE, topic_odom

from .common import (
    ConfigError,
    make_executor,
    print_help,
    settle_heap,
    use_fastdds_profile,
    wants_help,
)
from .conversions import odom_from_cdr
from .guard import PublisherGuard
from .lifecycle import StopDuringBuild, release_ros
from .params import declare
from .recorder_inputs import adapted_qos, msg_class, rclpy_qos, recorded_scenario

__all__ = ["RecorderNode", "main"]

EXCLUDED = ("/rosout", "/parameter_events")
TF_EARLY_MAX = 100_000  # odometry messages kept for /tf until the schedule is in


REC_PARAMS = {
    "output": ("", "bag directory to create (must not exist); required"),
    "scenario": ("", "scenario YAML; derives the topic list"),
    "stop_on_finished": (True, "stop when /formation/phase says 'finished'"),
    "drain_time": (0.5, "wall seconds to keep recording after 'finished'"),
    "executor": ("events", "executor: events (rclpy EventsExecutor) or single"),
    "checkpoint_period": (0.5, "wall seconds between bag checkpoints (flush + metadata.yaml)"),
    "reserve_mb": (RESERVE_BYTES / 2**20, "MiB of free space kept; recording stops below it"),
}


class RecorderNode(Node):
    """Records raw CDR messages into a rosbag2 MCAP bag; see the module docstring."""

    def __init__(self, stop_requested: Callable[[], bool] = lambda: False, **kwargs) -> None:
        """``stop_requested()`` true (a stop signal while the node is built) ends the
        build early: :class:`~.lifecycle.StopDuringBuild` before the bag exists (nothing to
        record), else no more topics."""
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

        period = float(self.get_parameter("checkpoint_period").value)
        reserve = float(self.get_parameter("reserve_mb").value)
        if not (0 < period <= 60 and reserve >= 0):
            raise RecorderError(
                "parameters 'checkpoint_period' (0 < s <= 60) and 'reserve_mb' (>= 0) "
                f"out of range: {period}, {reserve}"
            )
        if stop_requested():
            raise StopDuringBuild
        self.bag = BagRecorder(output, reserve_bytes=int(reserve * 2**20))
        self.bag.set_custom_data("recorder", "formation_recorder")
        self.counts = self.bag.counts  # topic -> messages written
        self.done = Future()
        self._subs: dict[str, object] = {}
        self._pending: set[str] = set()
        self._clock = self.get_clock()
        # Log time source: the node's ROS clock.  Without sim time the ROS clock is the
        # system clock, which time.time_ns() reads without the rclpy call.
        self._now_ns: Callable[[], int] = time.time_ns
        self._clock_ns: int | None = None  # the latest recorded /clock, in ns
        self._select_clock()
        self.add_post_set_parameters_callback(lambda _params: self._select_clock())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._drain_timer = None
        self._started = time.monotonic()
        self._checkpoint_timer = self.create_timer(period, self.checkpoint, clock=self._steady)

        self.tf: TfFromOdometry | None = None
        self._odom_robot: dict[str, str] = {}  # odom topic -> robot, for /tf
        self._tf_early: list[tuple[str, bytes, int]] = []  # odometry before the schedule
        # foreign publishers on the recorded topics: named in the log and in the bag's
        # custom_data (the analysis reports them; their messages cannot be told apart)
        self.foreign: list[dict] = []
        self._flagged: list[tuple[str, bytes]] = []  # (topic, gid) of each entry of foreign
        self.guard: PublisherGuard | None = None
        if scenario:
            sc = recorded_scenario(scenario)
            d_ac = {r.name: float(r.d_ac) for r in sc.robots}
            self.tf = TfFromOdometry(self.bag, d_ac)
            self._odom_robot = {topic_odom(name): name for name in d_ac}
            self.guard = PublisherGuard(self, sc, on_found=self._flag, on_withdrawn=self._unflag)
            self.guard.watch(topics)
        self.discover = not topics
        for topic in topics:
            if stop_requested():
                break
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
            qos = adapted_qos(self.get_publishers_info_by_topic(topic))
        try:
            cls = msg_class(msgtype)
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
        self._subs[topic] = self.create_subscription(cls, topic, callback, rclpy_qos(qos), raw=True)
        return True

    def _select_clock(self) -> None:
        if self.get_parameter("use_sim_time").value:
            now = self._clock.now

            def sim_ns() -> int:
                # sim time is the latest /clock: when /clock is recorded, its messages
                # give it without a Clock.now() per message; before the first one,
                # the ROS clock (0)
                t = self._clock_ns
                return now().nanoseconds if t is None else t

            self._now_ns = sim_ns
        else:
            self._now_ns = time.time_ns

    def _make_callback(self, topic: str) -> Callable[[bytes], None]:
        write = self.bag.writer_for(topic)
        if topic == TOPIC_CLOCK:

            def on_clock(raw: bytes) -> None:
                stamp = cdr_stamp(raw)
                if stamp is not None:
                    self._clock_ns = stamp[0] * 1_000_000_000 + stamp[1]
                write(self._now_ns(), raw)

            return on_clock
        robot = self._odom_robot.get(topic)
        if robot is not None and self.tf is not None:

            def on_odom(raw: bytes) -> None:
                now = self._now_ns()
                write(now, raw)
                self._tf_from_odom(robot, raw, now)

            return on_odom
        if topic == TOPIC_SCHEDULE and self.tf is not None:

            def on_schedule(raw: bytes) -> None:
                now = self._now_ns()
                write(now, raw)
                sch = Schedule.from_json(cdr_string(raw))
                if sch is None:
                    self.get_logger().warning(f"unparsable {TOPIC_SCHEDULE}: no /tf written")
                else:
                    self.tf.on_schedule(sch.rate, sch.log_every, now)
                    early, self._tf_early = self._tf_early, []
                    for args in early:
                        self._tf_from_odom(*args)

            return on_schedule
        if topic == TOPIC_PHASE:

            def on_phase(raw: bytes) -> None:
                write(self._now_ns(), raw)
                self._on_phase(raw)

            return on_phase

        def on_msg(raw: bytes) -> None:
            write(self._now_ns(), raw)

        return on_msg

    def _tf_from_odom(self, robot: str, raw: bytes, now: int) -> None:
        """``/tf`` of one odometry message at a log step; kept until the schedule (the
        log grid) is in: the latched schedule may arrive after the first odometry."""
        tf = self.tf
        if not tf.log_every:
            if len(self._tf_early) < TF_EARLY_MAX:
                self._tf_early.append((robot, bytes(raw), now))
            return
        stamp = tf.log_stamp(raw)
        if stamp is not None:
            got = odom_from_cdr(raw, tf.rate)
            if got is not None:
                tf.write_pose(robot, stamp, got.q, now)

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

    def _flag(self, found) -> None:
        """A foreign publisher on a recorded topic: into ``custom_data.foreign_publishers``
        (JSON: topic, node, why, and the log time it was seen at)."""
        at = (self._clock_ns if self._clock_ns is not None else self._now_ns()) * 1e-9
        self.foreign.append(
            {"topic": found.topic, "node": found.node, "why": found.why, "seen_at": at}
        )
        self._flagged.append((found.topic, found.gid))
        self.bag.set_custom_data(FOREIGN_KEY, json.dumps(self.foreign))

    def _unflag(self, found) -> None:
        """A nameless report withdrawn (its name came late and is the owner's): out of
        ``custom_data.foreign_publishers`` again."""
        key = (found.topic, found.gid)
        if key in self._flagged:
            i = self._flagged.index(key)
            del self._flagged[i], self.foreign[i]
            self.bag.set_custom_data(FOREIGN_KEY, json.dumps(self.foreign))

    # ---- stopping
    def _on_phase(self, raw: bytes) -> None:
        if not self.stop_on_finished or self._drain_timer is not None:
            return
        phase = cdr_string(raw)
        if phase in ("finished", "aborted"):  # aborted: the supervisor ended the run early
            self.get_logger().info(f"phase '{phase}': stopping in {self.drain_time:.2f} s")
            self._drain_timer = self.create_timer(
                max(self.drain_time, 1e-3), self._drained, clock=self._steady
            )

    def checkpoint(self) -> None:
        """Flush the bag and rewrite its metadata; stop when the bag stopped (free space)."""
        self.bag.checkpoint()
        if self.bag.stopped and not self.done.done():
            self.get_logger().error(f"recording stopped: {self.bag.stopped}; closing the bag")
            self.request_stop("recording stopped")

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


def main(args: list[str] | None = None) -> int:
    """Entry point of ``formation_recorder``; returns (and exits with) the status."""
    from rclpy.signals import SignalHandlerOptions

    if wants_help(args):
        summary = __doc__.split("\n\n")[0]
        topics = {"topics": ([], "topics to record; empty = from scenario or discover")}
        return print_help("formation_recorder", summary, {**REC_PARAMS, **topics})
    use_fastdds_profile()
    node = None
    status = 0
    stopped: list[str] = []  # a stop signal before the node exists: stop right after

    def on_signal(signum, _frame):
        ignore_repeats()
        reason = signal.Signals(signum).name
        if node is None:
            stopped.append(reason)
            return
        node.request_stop(reason)
        wake = getattr(executor, "wake", None)
        if wake is not None:
            wake()

    # Our own SIGINT/SIGTERM handlers, from before rclpy.init (the DDS participant must
    # be deleted, not left behind): they only resolve the 'done' future, so spin
    # returns normally and the bag is closed in the finally below.
    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    executor = None
    try:
        try:
            node = RecorderNode(stop_requested=lambda: bool(stopped))
            executor = make_executor(node.get_parameter("executor").value)
        except StopDuringBuild:
            return 0
        except (RecorderError, OSError) as exc:
            print(f"formation_recorder: error: {exc}", file=sys.stderr)
            status = 2
            return status
        if stopped:
            node.request_stop(stopped[0])
        settle_heap()
        executor.add_node(node)
        # Python runs signal handlers between bytecodes of the main thread; spinning
        # in short slices guarantees that even when no message arrives.
        while rclpy.ok() and not node.done.done():
            executor.spin_until_future_complete(node.done, timeout_sec=0.1)
        node.get_logger().info(
            f"stopping ({node.done.result() if node.done.done() else 'shutdown'})"
        )
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # one line, no traceback
        print(f"formation_recorder: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        status = 1
    finally:
        ignore_all()  # closing the bag: it ends by itself (contract/signals.py)
        if node is not None:
            try:
                node.close()
            except Exception as exc:
                print(f"formation_recorder: error closing bag: {exc}", file=sys.stderr)
                status = 1
        release_ros(executor, [node] if node is not None else [], status, "formation_recorder")
    return status


if __name__ == "__main__":
    sys.exit(main())
