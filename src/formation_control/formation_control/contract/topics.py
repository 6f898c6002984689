"""The topic contract of a formation run (docs/design.md, "ROS graph"), as plain data.

Topic names, message type names, the QoS each publisher offers (:class:`QosSpec`,
which the nodes turn into an rclpy ``QoSProfile`` and the bag writer into the
rosbag2 offered-QoS record), who publishes each topic and who reads it
(:data:`TOPICS`), and :func:`expected_subscribers`: how many subscriptions each
topic of a scenario must be matched with before step-0 data are published (the
start barrier) and before the supervisor declares the graph complete.  No rclpy.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from formation_control.core.scenario import Scenario

__all__ = [
    "MODES",
    "ODOM",
    "WRENCH",
    "F64ARRAY",
    "STRING",
    "CLOCK",
    "MARKERS",
    "PATH",
    "TF",
    "QosSpec",
    "QOS_DATA",
    "QOS_LATCHED",
    "QOS_CLOCK",
    "QOS_VIEW",
    "QOS_TF",
    "QOS_TF_STATIC",
    "TopicSpec",
    "TOPICS",
    "TOPIC_SCHEDULE",
    "TOPIC_PHASE",
    "TOPIC_CLOCK",
    "TOPIC_STATUS",
    "TOPIC_REJOIN",
    "QOS_REJOIN",
    "QOS_STATUS",
    "QOS_STATUS_READER",
    "TOPIC_MARKERS",
    "TOPIC_TF",
    "TOPIC_TF_STATIC",
    "FRAME_WORLD",
    "PHASES",
    "topic_odom",
    "topic_odom_view",
    "topic_control",
    "topic_disturbance",
    "topic_estimates",
    "topic_checkpoint",
    "topic_edge",
    "topic_path",
    "frame_base",
    "frame_front",
    "topic_spec",
    "robot_topics",
    "edge_topics",
    "view_topics",
    "odom_readers",
    "EDGE_SENSING",
    "expected_subscribers",
    "NODE_PLANT",
    "NODE_CONTROLLER",
    "NODE_EXOSYSTEM",
    "NODE_SUPERVISOR",
    "node_path",
    "publisher_node",
]

MODES = ("lockstep", "realtime")
#: who computes z_l (eq. (5)) for the controllers (parameter ``edge_sensing``):
#: the plant of the edge's positive end for both ends (``/formation/edge_l``), or
#: each end's plant for its own controller, from the other end's odometry
EDGE_SENSING = ("positive_end", "both_ends")

# message type names (ROS 2 "pkg/msg/Type")
ODOM = "nav_msgs/msg/Odometry"
WRENCH = "geometry_msgs/msg/WrenchStamped"
F64ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"
MARKERS = "visualization_msgs/msg/MarkerArray"
PATH = "nav_msgs/msg/Path"
TF = "tf2_msgs/msg/TFMessage"

TOPIC_SCHEDULE = "/formation/schedule"
TOPIC_PHASE = "/formation/phase"
TOPIC_CLOCK = "/clock"
TOPIC_STATUS = "/formation/status"
TOPIC_REJOIN = "/formation/rejoin"
# "aborted": the supervisor ended a run early (a process silent or refused; lockstep)
PHASES = ("nominal", "mismatch", "adaptation", "finished", "aborted")
TOPIC_MARKERS = "/formation/markers"
#: written by the recorder from the odometry (no tf2 on the live graph)
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"
#: the fixed frame of the odometry, the markers, the paths and /tf
FRAME_WORLD = "world"


@dataclass(frozen=True)
class QosSpec:
    """A keep-last QoS as plain data: history ``depth``, reliable or best effort,
    transient-local or volatile."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


#: every per-step topic: reliable (a lost sample would stall or change a lockstep
#: run), deep enough for a recorder a second behind at 1 kHz
QOS_DATA = QosSpec(1000)
#: the schedule and the phase: a late joiner still gets the latest one
QOS_LATCHED = QosSpec(1, transient_local=True)
QOS_CLOCK = QosSpec(10)
#: status reports: each writer keeps its last one for a late supervisor; the reader
#: holds many, since the topic has one writer per node
QOS_STATUS = QosSpec(1, transient_local=True)
QOS_STATUS_READER = QosSpec(100, transient_local=True)
#: rejoin hand-overs: one per robot may be pending at once
QOS_REJOIN = QosSpec(64, transient_local=True)
#: the 3D view (log rate): a viewer joining late misses frames, not the run; the last
#: ten wait for a reader that matched late (the recorder: the bag has every frame)
QOS_VIEW = QosSpec(10, transient_local=True)
QOS_TF = QosSpec(100)
QOS_TF_STATIC = QosSpec(1, transient_local=True)


def topic_odom(name: str) -> str:
    return f"/{name}/odom"


def topic_odom_view(name: str) -> str:
    """Robot ``name``'s odometry at the log rate, for viewers (the first step of each
    log period that the plant publishes: every one in lockstep)."""
    return f"/{name}/odom/view"


def topic_control(name: str) -> str:
    return f"/{name}/control"


def topic_disturbance(name: str) -> str:
    return f"/{name}/disturbance"


def topic_estimates(name: str) -> str:
    return f"/{name}/estimates"


def topic_checkpoint(name: str) -> str:
    return f"/{name}/checkpoint"


def topic_edge(l: int) -> str:
    """Topic of edge ``l`` (0-based index; topics are 1-based)."""
    return f"/formation/edge_{l + 1}"


def topic_path(name: str) -> str:
    """Robot ``name``'s ``nav_msgs/Path`` (the visualizer's 3D view)."""
    return f"/{name}/path"


def frame_base(name: str) -> str:
    """Robot ``name``'s body frame (the odometry's ``child_frame_id``)."""
    return f"{name}/base_link"


def frame_front(name: str) -> str:
    """Robot ``name``'s front point ``r_i`` (eq. (4)), the frame of its edge measurements."""
    return f"{name}/front"


@dataclass(frozen=True)
class TopicSpec:
    """One row of the design table: name pattern, type, offered QoS, publisher, readers."""

    pattern: re.Pattern[str]
    msgtype: str
    qos: QosSpec
    publisher: str
    readers: str
    per_step: bool  # stamped with the step k; one message per step (estimates: per log step)


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        re.compile(r"^/robot_\w+/odom$"),
        ODOM,
        QOS_DATA,
        "plant i",
        "controller i, plants owning an edge with i (edge_sensing both_ends: every "
        "neighbour's plant), recorder",
        True,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/odom/view$"),
        ODOM,
        QOS_VIEW,
        "plant i (log rate)",
        "visualizer",
        False,
    ),
    TopicSpec(
        re.compile(r"^/formation/edge_\d+$"),
        ODOM,
        QOS_DATA,
        "plant of the edge's positive end",
        "controllers of both ends (edge_sensing both_ends: none), recorder",
        True,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/control$"),
        WRENCH,
        QOS_DATA,
        "controller i",
        "plant i, recorder",
        True,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/disturbance$"),
        WRENCH,
        QOS_DATA,
        "exosystem",
        "plant i, recorder",
        True,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/estimates$"),
        F64ARRAY,
        QOS_DATA,
        "controller i (log rate)",
        "supervisor (progress), recorder",
        False,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/checkpoint$"),
        STRING,
        QOS_LATCHED,
        "controller i (log rate, real time)",
        "supervisor (holds it for robot i restarted)",
        False,
    ),
    TopicSpec(
        re.compile(r"^/formation/schedule$"), STRING, QOS_LATCHED, "supervisor", "everyone", False
    ),
    TopicSpec(
        re.compile(r"^/formation/rejoin$"),
        STRING,
        QOS_REJOIN,
        "supervisor",
        "a restarted robot (real time)",
        False,
    ),
    TopicSpec(
        re.compile(r"^/formation/status$"), STRING, QOS_STATUS, "every node", "supervisor", False
    ),
    TopicSpec(
        re.compile(r"^/formation/phase$"), STRING, QOS_LATCHED, "supervisor", "everyone", False
    ),
    TopicSpec(
        re.compile(r"^/clock$"), CLOCK, QOS_CLOCK, "supervisor", "everyone (use_sim_time)", False
    ),
    TopicSpec(
        re.compile(r"^/formation/markers$"),
        MARKERS,
        QOS_VIEW,
        "visualizer",
        "RViz, recorder",
        False,
    ),
    TopicSpec(
        re.compile(r"^/robot_\w+/path$"), PATH, QOS_VIEW, "visualizer", "RViz, recorder", False
    ),
    TopicSpec(re.compile(r"^/tf$"), TF, QOS_TF, "recorder (into the bag)", "bag viewers", False),
    TopicSpec(
        re.compile(r"^/tf_static$"),
        TF,
        QOS_TF_STATIC,
        "recorder (into the bag)",
        "bag viewers",
        False,
    ),
)


def topic_spec(topic: str) -> TopicSpec | None:
    """The contract row of ``topic``, or ``None`` if it is not a contract topic."""
    for spec in TOPICS:
        if spec.pattern.match(topic):
            return spec
    return None


def robot_topics(name: str) -> list[str]:
    """Robot ``name``'s topics: odom, control, disturbance, estimates."""
    return [topic_odom(name), topic_control(name), topic_disturbance(name), topic_estimates(name)]


def edge_topics(n_edges: int) -> list[str]:
    """``/formation/edge_1`` … ``/formation/edge_M``."""
    return [topic_edge(l) for l in range(int(n_edges))]


def view_topics(robot_names: Iterable[str]) -> list[str]:
    """The visualizer's 3D view: the markers and a path per robot."""
    return [TOPIC_MARKERS] + [topic_path(name) for name in robot_names]


# ------------------------------------------------------------ who publishes
# The node names of a run (formation_demo, ros2 launch and ``ros2 run`` keep them:
# contract/processes.py gives a robot's process the namespace /<robot>, nothing
# renames a node); the nodes take their names from here.
NODE_PLANT = "plant"  # in the namespace /<robot>
NODE_CONTROLLER = "controller"  # in the namespace /<robot>
NODE_EXOSYSTEM = "formation_exosystem"
NODE_SUPERVISOR = "formation_supervisor"


def node_path(name: str, namespace: str = "") -> str:
    """Fully qualified node name: ``node_path("plant", "/robot_1") == "/robot_1/plant"``
    (``namespace`` absolute, ``""`` or ``"/"`` for the root)."""
    return f"{namespace.rstrip('/')}/{name}"


def publisher_node(sc: Scenario, topic: str) -> str | None:
    """The one node that publishes ``topic`` in a run of ``sc`` (the ``publisher`` column
    of :data:`TOPICS`), or ``None`` for a topic that no formation node reads.

    Per-step topics and estimates: plant i (odom and its log-rate view, edges it
    is the positive end of), controller i (control, estimates, checkpoints), the exosystem
    (disturbances); the schedule, the phase, ``/clock`` and the rejoin hand-overs:
    the supervisor.  The recorder and the visualizer only read these topics.
    ``/formation/status`` has a writer per node: ``None``.
    """
    if topic in (TOPIC_SCHEDULE, TOPIC_PHASE, TOPIC_CLOCK, TOPIC_REJOIN):
        return node_path(NODE_SUPERVISOR)
    g = sc.graph
    for l in range(g.n_edges):
        if topic == topic_edge(l):
            return node_path(NODE_PLANT, f"/{sc.robots[int(g.positive[l])].name}")
    for r in sc.robots:
        ns = f"/{r.name}"
        if topic in (topic_odom(r.name), topic_odom_view(r.name)):
            return node_path(NODE_PLANT, ns)
        if topic in (topic_control(r.name), topic_estimates(r.name), topic_checkpoint(r.name)):
            return node_path(NODE_CONTROLLER, ns)
        if topic == topic_disturbance(r.name):
            return node_path(NODE_EXOSYSTEM)
    return None


# --------------------------------------------------------------- graph counts
def odom_readers(sc: Scenario, i: int, edge_sensing: str = "positive_end") -> list[int]:
    """Robots whose plant reads robot ``i``'s odom: the positive ends of its negative
    edges, and with ``both_ends`` sensing every neighbour."""
    g = sc.graph
    both = edge_sensing == "both_ends"
    out = set()
    for l in range(g.n_edges):
        pos, neg = int(g.positive[l]), int(g.negative[l])
        if neg == i:
            out.add(pos)
        elif both and pos == i:
            out.add(neg)
    return sorted(out)


def expected_subscribers(
    sc: Scenario,
    recorder: bool,
    intra_process: bool = True,
    visualizer: bool = False,
    edge_sensing: str = "positive_end",
) -> dict[str, int]:
    """Minimum matched DDS subscriptions per contract topic (``+1`` each with the recorder).

    With ``intra_process`` a robot's own odom and control and the edges it owns
    reach its other node in-process, so they have one DDS subscriber fewer.  The
    visualizer reads only the log-rate views of the odometry (``topic_odom_view``);
    when it runs (``visualizer``) each plant waits for it there, so that the view
    starts at step 0 too, and otherwise nobody waits for a viewer.  With
    ``both_ends`` sensing (which needs ``intra_process``) each plant reads every
    neighbour's odom and no controller reads an edge topic.
    """
    rec = 1 if recorder else 0
    own = 0 if intra_process else 1
    out: dict[str, int] = {}
    for i, r in enumerate(sc.robots):
        out[topic_odom(r.name)] = own + len(odom_readers(sc, i, edge_sensing)) + rec
        if visualizer:
            out[topic_odom_view(r.name)] = 1
        out[topic_control(r.name)] = own + rec
        out[topic_disturbance(r.name)] = 1 + rec
        out[topic_estimates(r.name)] = 1 + rec  # supervisor (+ recorder)
    for l in range(sc.graph.n_edges):
        out[topic_edge(l)] = (0 if edge_sensing == "both_ends" else 1 + own) + rec
    return out
