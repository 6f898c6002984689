"""Controller node of one robot: eq. (23) from its own odom and its incident edges only.

``/<robot_id>/controller`` (:class:`ControllerNode`) publishes ``/robot_i/control``
(``u_k``) and ``/robot_i/estimates`` (ξ̂ at the log steps and at the final step).
Its stepping strategy is one of:

* :class:`LockstepController`: odom and edges buffered by step; step k is computed
  once its odom (k) and every incident edge (k) are in, the states then advance
  by one sample (not after the final step K).
* :class:`RealtimeController`: computes with the latest measurements, on a timer
  at the rate or, with the in-process link, right after its plant sensed a step;
  an incident edge older than ``stale_age`` is counted as stale (once per
  measurement; throttled warning, reported at shutdown).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, String

from formation_control.contract.fleet import Checkpoint
from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    NODE_CONTROLLER,
    QOS_LATCHED,
    frame_base,
    topic_checkpoint,
    topic_control,
    topic_edge,
    topic_estimates,
    topic_odom,
)
from formation_control.core.kernel import KernelState, RobotKernel
from formation_control.core.scenario import Scenario

from . import conversions as cv
from .common import qos_profile
from .conversions import EdgeSample, OdomSample
from .robot_base import QOS, RobotNode

__all__ = ["ControllerNode", "LockstepController", "RealtimeController"]


class ControllerNode(RobotNode):
    """Controller i: eq. (23) from its own odom and its incident edges only."""

    def __init__(self, robot_id: str, scenario: Scenario | None = None, **kwargs):
        super().__init__(NODE_CONTROLLER, robot_id, scenario, **kwargs)
        inc = self.graph.incident_edges(self.i)
        self.edges = [l for l, _ in inc]
        self.signs = [float(s) for _, s in inc]
        self.z_star = np.asarray(self.graph.z_star)[self.edges].tolist()
        name = robot_id
        self.pub_u = self.create_publisher(WrenchStamped, topic_control(name), QOS)
        self.pub_est = self.create_publisher(Float64MultiArray, topic_estimates(name), QOS)
        self.barrier(self.pub_u, self.expected[topic_control(name)])
        self.barrier(self.pub_est, self.expected[topic_estimates(name)])
        # own odom and owned edges (this robot the positive end) come from the plant
        # in-process with intra_process, and so do all incident edges with both_ends
        # sensing; otherwise the other incident edges come over DDS
        if self.edge_sensing == "both_ends":
            from_plant = set(self.edges)
        else:
            from_plant = {l for l in self.edges if int(self.graph.positive[l]) == self.i}
        if not self.intra_process:
            self.barrier_sub(
                self.create_subscription(Odometry, topic_odom(name), self.on_odom, QOS, raw=True)
            )
        for l in self.edges:
            if self.intra_process and l in from_plant:
                continue
            self.barrier_sub(
                self.create_subscription(
                    Odometry, topic_edge(l), lambda m, l=l: self.on_edge(l, m), QOS, raw=True
                )
            )
        # real time: the state a restarted process goes on from (held by the supervisor)
        self.pub_checkpoint = self.create_publisher(
            String, topic_checkpoint(name), qos_profile(QOS_LATCHED)
        )
        self._checkpoints = False  # set from the schedule's mode
        self.state = RobotKernel.state_of(self.group.initial_controller())
        self.k = 0
        self.stale = 0
        self.frame = frame_base(name)
        self._u_codec = cv.WrenchCodec(self.frame)
        self.stepping = self.STEPPING[self.mode](self)

    def on_schedule(self, sch) -> None:
        super().on_schedule(sch)
        self._checkpoints = sch.mode == "realtime"

    # --------------------------------------------------------- subscriptions
    def on_odom(self, msg: bytes) -> None:
        """``/robot_i/odom`` (over DDS or in-process)."""
        if (s := self.decode(cv.odom_from_cdr, msg, topic_odom(self.robot_id))) is not None:
            self.stepping.on_odom(s)

    def on_edge(self, l: int, msg: bytes) -> None:
        """``/formation/edge_l`` (over DDS or in-process)."""
        if (s := self.decode(cv.edge_from_cdr, msg, topic_edge(l))) is not None:
            self.stepping.on_edge(l, s)

    def compute_now(self, publish: bool = True) -> None:
        """Real time with the in-process link: u for the plant's step just sensed."""
        self.stepping.tick(publish)

    # --------------------------------------------------------------- one step
    def compute(
        self,
        k: int,
        odom: OdomSample,
        edges: list[EdgeSample],
        last: bool,
        elapsed: int = 1,
        publish: bool = True,
    ) -> None:
        """u_k from (23), then the states advance over ``elapsed`` samples (not if ``last``)."""
        sch = self.schedule
        kern = self.kernel
        s = kern.edge_sum(self.signs, [e.z for e in edges], self.z_star)
        sd = kern.edge_sum(self.signs, [e.zdot for e in edges])
        q, nu = odom.q, odom.nu
        out = kern.output(self.state, nu, q[2], s, sd)
        data = self._u_codec.encode(k, sch.rate, out.u)
        if publish or last:
            self.pub_u.publish(data)
        if self.link is not None:
            self.link.control(data)
        xi = self.state.xi_hat  # replaced, never modified, by update
        if k % sch.log_every == 0:
            self.record(k=k, q=q, nu=nu, u=out.u, xi=xi)
            if self._checkpoints:
                ckpt = Checkpoint(k, list(q), list(nu), asdict(self.state))
                self.pub_checkpoint.publish(String(data=ckpt.to_json()))
        if not last:
            adaptation = (k >= sch.k_adaptation) and sch.adaptation
            # real time: the controller states advance over the steps that elapsed
            self.state = kern.update(self.state, out, self.h * elapsed, adaptation)
        if k % sch.log_every == 0 or last:
            self.pub_est.publish(cv.estimates_to_msg(k, xi))
        self.k = k + 1

    def report(self) -> None:
        self.get_logger().info(
            f"shutdown at step {self.k - 1}: dropped={self.dropped} stale={self.stale} "
            f"foreign={self.guard.foreign}"
        )


class LockstepController:
    """Odom and edges buffered by step; step k runs when all of its data are in."""

    def __init__(self, ctrl: ControllerNode):
        self.ctrl = ctrl
        self.odom: dict[int, OdomSample] = {}
        self.edges: dict[int, dict[int, EdgeSample]] = {l: {} for l in ctrl.edges}

    def on_odom(self, s: OdomSample) -> None:
        if s.k >= self.ctrl.k:
            self.odom[s.k] = s
            self.try_compute()

    def on_edge(self, l: int, s: EdgeSample) -> None:
        if s.k >= self.ctrl.k:
            self.edges[l][s.k] = s
            self.try_compute()

    def start(self) -> None:
        self.try_compute()

    def tick(self, publish: bool) -> None:  # real time only
        pass

    def try_compute(self) -> None:
        c = self.ctrl
        if not c.ready:
            return
        K = c.schedule.n_steps
        while c.k <= K:
            k = c.k
            od = self.odom.get(k)
            if od is None or any(k not in self.edges[l] for l in c.edges):
                return
            del self.odom[k]
            c.compute(k, od, [self.edges[l].pop(k) for l in c.edges], last=(k == K))


class RealtimeController:
    """The latest odom and edges; computes on its timer or when its plant asks."""

    def __init__(self, ctrl: ControllerNode):
        self.ctrl = ctrl
        self.odom: OdomSample | None = None
        # the latest sample of each incident edge; until its first one arrives an edge
        # counts with zero relative error (z = z*), so the controller drives from step 0
        self.edges: dict[int, EdgeSample] = {
            l: EdgeSample(-1, tuple(zs), (0.0, 0.0)) for l, zs in zip(ctrl.edges, ctrl.z_star)
        }
        self.stale_seen: dict[int, int] = {}  # edge -> step of the last one counted stale
        self.timer = None

    def on_odom(self, s: OdomSample) -> None:
        self.odom = s

    def on_edge(self, l: int, s: EdgeSample) -> None:
        self.edges[l] = s

    def start(self) -> None:
        # with the in-process link the plant calls tick right after it has sensed a
        # step (sense -> compute -> actuate, as on a robot); otherwise a timer does
        c = self.ctrl
        if c.checkpoint is not None:  # a restarted process: the robot's last η, ζ, ξ̂
            c.state = KernelState(**c.checkpoint.controller)
        c.k = c.start_step()
        if c.link is None:
            self.timer = c.create_timer(c.h, self.tick)

    def tick(self, publish: bool = True) -> None:
        c = self.ctrl
        sch = c.schedule
        if c.k > sch.n_steps:
            return
        od = self.odom
        e = [self.edges[l] for l in c.edges]
        if od is None:
            return
        now = c.now_seconds()
        if c.link is not None:
            k = od.k  # the plant's step that just triggered this
            if k < c.k:
                return
        else:
            k = min(step_index(now, sch.rate), sch.n_steps)
        elapsed = max(1, min(k + 1 - c.k, c.max_catch_up)) if c.k > 0 else 1
        for l, x in zip(c.edges, e):
            age = now - x.k / sch.rate
            if x.k >= 0 and age > c.stale_age and self.stale_seen.get(l) != x.k:
                self.stale_seen[l] = x.k  # count each stale measurement once
                c.stale += 1
                c.warn_throttled(
                    "stale",
                    lambda l=l, age=age: (
                        f"edge {topic_edge(l)} is stale ({age * 1e3:.1f} ms old; "
                        f"{c.stale} stale so far)"
                    ),
                )
        c.compute(k, od, e, last=(k >= sch.n_steps), elapsed=elapsed, publish=publish)


ControllerNode.STEPPING = {"lockstep": LockstepController, "realtime": RealtimeController}
