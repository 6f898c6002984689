"""What the two nodes of one robot share: parameters, the robot's core objects, the link.

:class:`RobotNode` reads ``robot_id`` and the common parameters (its own
parameters, so node-keyed parameter files work), builds ``RobotGroup(scenario,
[i])`` and its :class:`~formation_control.core.kernel.RobotKernel` (the
floating-point operations of ``simulate_sampled``'s batched functions on Python
floats).  :class:`IntraProcess` hands a robot's serialized messages between its
plant and its controller in-process.
"""

from __future__ import annotations

from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    QOS_DATA,
    expected_subscribers,
    topic_control,
    topic_disturbance,
    topic_edge,
    topic_odom,
)
from formation_control.core.group import RobotGroup
from formation_control.core.kernel import RobotKernel
from formation_control.core.plausibility import bounds
from formation_control.core.scenario import Scenario, ScenarioError

from .base import FormationNode
from .common import ConfigError, qos_profile
from .conversions import implausible

__all__ = ["RobotNode", "IntraProcess", "ROBOT_PARAMS", "CATCH_UP_S", "QOS"]

ROBOT_PARAMS = {
    "robot_id": ("", "name of the robot in the scenario, e.g. robot_1"),
    "robots": ("", "several robots in this process, e.g. robot_1,robot_2 (root namespace)"),
    "stale_age": (0.05, "realtime: an edge measurement older than this [s] counts as stale"),
}

CATCH_UP_S = 0.25  # realtime: a tick integrates at most this much elapsed time [s]

QOS = qos_profile(QOS_DATA)


class RobotNode(FormationNode):
    """Base of :class:`~.plant.PlantNode` and :class:`~.controller.ControllerNode`."""

    def __init__(self, name: str, robot_id: str, scenario: Scenario | None = None, **kwargs):
        kwargs.setdefault("parameter_overrides", [])
        super().__init__(
            name, namespace=f"/{robot_id}", scenario=scenario, extra_params=ROBOT_PARAMS, **kwargs
        )
        self.robot_id = robot_id
        given = self.params["robot_id"]
        if given and given != robot_id:
            raise ConfigError(
                f"parameter robot_id {given!r} of {self.get_fully_qualified_name()} does not "
                f"match the robot {robot_id!r} (its namespace)"
            )
        try:
            self.i = self.sc.robot_index(robot_id)
        except ScenarioError as exc:
            raise ConfigError(str(exc)) from None
        self.stale_age = float(self.params["stale_age"])
        if not self.stale_age > 0:
            raise ConfigError(f"parameter 'stale_age' must be > 0, not {self.params['stale_age']}")
        self.group = RobotGroup(self.sc, [self.i])
        # the per-step math on floats, bit for bit the group code (core/kernel.py)
        self.kernel = RobotKernel(self.group)
        self.expected = expected_subscribers(
            self.sc,
            self.expect_recorder,
            self.intra_process,
            self.expect_visualizer,
            self.edge_sensing,
        )
        self.link: IntraProcess | None = None  # set by build_robot when intra_process
        self.graph = self.sc.graph
        self.bounds = bounds(self.sc)  # plausibility limits of the decoded samples
        self.log: dict[str, list] = {}

    def start_step(self) -> int:
        """The step this node starts at: 0, or the run's current step when joining late."""
        if self._rejoin is None:
            return 0
        return min(step_index(self.now_seconds(), self.step_rate), self.schedule.n_steps)

    def topic_source(self, topic: str) -> str:
        """Who publishes ``topic`` (the waiting log)."""
        for l in range(self.graph.n_edges):
            if topic == topic_edge(l):
                return f"{self.sc.robots[int(self.graph.positive[l])].name}'s plant"
        for r in self.sc.robots:
            if topic == topic_odom(r.name):
                return f"{r.name}'s plant"
            if topic == topic_control(r.name):
                return f"{r.name}'s controller"
            if topic == topic_disturbance(r.name):
                return "formation_exosystem"
        return ""

    def record(self, **kv) -> None:
        """Append one logged sample (``self.log[key]`` lists; tests and benches read them)."""
        for key, val in kv.items():
            self.log.setdefault(key, []).append(val)

    STEPPING: dict[str, type] = {}  # mode -> stepping strategy (set by the subclass)

    def on_schedule(self, sch) -> None:
        if not isinstance(self.stepping, self.STEPPING[sch.mode]):  # the schedule's mode rules
            self.stepping = self.STEPPING[sch.mode](self)

    def start(self) -> None:
        self.stepping.start()

    def decode(self, decoder, msg: bytes, topic: str):
        """``decoder(msg, rate)``, or ``None`` after counting the message as dropped (malformed,
        non-finite, or beyond the scenario's plausibility bounds)."""
        got = decoder(msg, self.step_rate)
        if got is None:
            self.drop(topic)
        elif (why := implausible(got, self.bounds)) is not None:
            self.drop(topic, why)
            return None
        return got

    @property
    def max_catch_up(self) -> int:
        """Steps one real-time tick may integrate (``CATCH_UP_S`` of elapsed time)."""
        return max(1, int(round(CATCH_UP_S * self.step_rate)))


class IntraProcess:
    """In-process delivery between a robot's plant and controller (like rclcpp's
    intra-process communication): the publisher's serialized message is handed to
    the other node's subscription callback directly.  Deliveries are queued and
    drained iteratively, so a lockstep chain (odom -> u -> odom ...) never recurses.
    """

    def __init__(self, plant, controller) -> None:
        self.plant, self.controller = plant, controller
        self._queue: list = []
        self._draining = False

    def post(self, fn, *args) -> None:
        self._queue.append((fn, args))
        if self._draining:
            return
        self._draining = True
        try:
            while self._queue:
                f, a = self._queue.pop(0)
                f(*a)
        finally:
            self._draining = False

    # the three topics a robot delivers to itself
    def odom(self, data: bytes) -> None:
        self.post(self.controller.on_odom, data)

    def edge(self, l: int, data: bytes) -> None:
        self.post(self.controller.on_edge, l, data)

    def control(self, data: bytes) -> None:
        self.post(self.plant.on_control, data)

    def compute(self, publish: bool) -> None:
        """Real time: the controller computes u for the plant's step just sensed."""
        self.controller.compute_now(publish)
