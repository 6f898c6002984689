"""Plant node of one robot: RK4 steps of (2) and the edges whose positive end it is.

``/<robot_id>/plant`` (:class:`PlantNode`) publishes ``/robot_i/odom`` (and the first
of each log period also on ``/robot_i/odom/view``, for viewers) and, for every edge l
whose positive end is i, ``/formation/edge_l`` with ``z_l = r_i - r_j``
(eq. (5)) from its own state and robot j's odometry.  With ``edge_sensing``
``both_ends`` it also computes, for its own controller only, every edge whose
negative end it is (``z_l = r_j - r_i`` from robot j's odometry): a lockstep step
then waits for one network hop (a neighbour's odometry) instead of two (odometry to
the positive end, its edge back).  How it steps is one of two
strategies behind the same interface (``on_control``, ``on_disturbance``,
``on_neighbour``, ``start``):

* :class:`LockstepPlant`: inputs are buffered by the step in their stamps; step k
  runs once ``u_k``, ``d_k`` and ``d_{k+1}`` are in (bit-compatible with
  ``simulate_sampled``); edge k goes out once the negative end's odom (k) is in.
* :class:`RealtimePlant`: a timer at the rate integrates every elapsed step with
  the latest ``u`` and ``d`` held (zero-order hold), once its controller runs, and
  publishes the tick's last state and edges.
"""

from __future__ import annotations

from typing import NamedTuple

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry

from formation_control.contract.timing import step_index
from formation_control.contract.topics import (
    FRAME_WORLD,
    NODE_PLANT,
    QOS_VIEW,
    frame_base,
    frame_front,
    topic_control,
    topic_disturbance,
    topic_edge,
    topic_odom,
    topic_odom_view,
)
from formation_control.core import kernel
from formation_control.core.scenario import Scenario

from . import conversions as cv
from .common import qos_profile
from .conversions import OdomSample, WrenchSample
from .robot_base import QOS, RobotNode

__all__ = ["PlantNode", "LockstepPlant", "RealtimePlant"]


class PendingEdges(NamedTuple):
    """Lockstep: this robot's front point and velocity at a step, edges still to publish."""

    r: tuple
    rdot: tuple
    todo: set


class PlantNode(RobotNode):
    """Plant i: RK4 integration of (2) and the edges whose positive end is i."""

    def __init__(self, robot_id: str, scenario: Scenario | None = None, **kwargs):
        super().__init__(NODE_PLANT, robot_id, scenario, **kwargs)
        i, g, name = self.i, self.graph, robot_id
        self.owned = [(l, int(g.negative[l])) for l in range(g.n_edges) if int(g.positive[l]) == i]
        # the edges this plant computes: (l, the other end); those it does not own
        # (both_ends sensing) go to its own controller only
        self.sensed = list(self.owned)
        if self.edge_sensing == "both_ends":
            self.sensed += [
                (l, int(g.positive[l])) for l in range(g.n_edges) if int(g.negative[l]) == i
            ]
        self.neighbours = sorted({j for _, j in self.sensed})
        self.names = [r.name for r in self.sc.robots]
        self.d_ac_all = [float(r.d_ac) for r in self.sc.robots]
        self.pub_odom = self.create_publisher(Odometry, topic_odom(name), QOS)
        # the log-rate view for viewers: they draw a frame per log period, and taking
        # every step's odometry cost a viewer more than drawing the frames
        self.pub_view = self.create_publisher(
            Odometry, topic_odom_view(name), qos_profile(QOS_VIEW)
        )
        self._view_period = -1  # the log period of the last view sent
        self.barrier(self.pub_view, self.expected.get(topic_odom_view(name), 0))
        self.pub_edge = {
            l: self.create_publisher(Odometry, topic_edge(l), QOS) for l, _ in self.owned
        }
        self.barrier(self.pub_odom, self.expected[topic_odom(name)])
        for l, p in self.pub_edge.items():
            self.barrier(p, self.expected[topic_edge(l)])
        # per-step topics travel as serialized CDR (conversions.py, "CDR fast path")
        self._odom_codec = cv.OdomCodec(FRAME_WORLD, frame_base(name))
        self._edge_codec = {
            l: cv.OdomCodec(
                frame_front(self.names[int(g.negative[l])]),
                frame_front(self.names[int(g.positive[l])]),
            )
            for l, _ in self.sensed
        }
        subs = []
        if not self.intra_process:
            subs.append(
                self.create_subscription(
                    WrenchStamped, topic_control(name), self.on_control, QOS, raw=True
                )
            )
        subs.append(
            self.create_subscription(
                WrenchStamped, topic_disturbance(name), self.on_disturbance, QOS, raw=True
            )
        )
        for j in self.neighbours:
            subs.append(
                self.create_subscription(
                    Odometry,
                    topic_odom(self.names[j]),
                    lambda m, j=j: self.on_neighbour(j, m),
                    QOS,
                    raw=True,
                )
            )
        for sub in subs:
            self.barrier_sub(sub)
        q, nu = self.group.initial_plant()
        self.q, self.nu = q[0].tolist(), nu[0].tolist()  # (x_A, y_A, φ), (v_f, v_a) at self.k
        self.k = -1
        self.stepping = self.STEPPING[self.mode](self)

    # --------------------------------------------------------- subscriptions
    def on_control(self, msg: bytes) -> None:
        """``/robot_i/control`` (over DDS or in-process)."""
        if (s := self.decode(cv.wrench_from_cdr, msg, topic_control(self.robot_id))) is not None:
            self.stepping.on_control(s)

    def on_disturbance(self, msg: bytes) -> None:
        if (
            s := self.decode(cv.wrench_from_cdr, msg, topic_disturbance(self.robot_id))
        ) is not None:
            self.stepping.on_disturbance(s)

    def on_neighbour(self, j: int, msg: bytes) -> None:
        if (s := self.decode(cv.odom_from_cdr, msg, topic_odom(self.names[j]))) is not None:
            self.stepping.on_neighbour(j, s)

    # ------------------------------------------------------ shared by both modes
    def advance(self, u, d0, d1) -> None:
        """One RK4 step of (2) from step ``k`` with the true masses in force at ``k``."""
        k = self.k
        self.q, self.nu = self.kernel.plant_step(
            self.q, self.nu, u, d0, d1, self.h, mismatched=(k >= self.schedule.k_mismatch)
        )
        self.k = k + 1

    def send_state(self, publish: bool = True) -> None:
        """Odometry at step ``self.k`` to DDS (if ``publish``) and to the own controller."""
        data = self._odom_codec.state(self.k, self.schedule.rate, self.q, self.nu)
        if publish:
            self.pub_odom.publish(data)
            period = self.k // self.schedule.log_every
            if period > self._view_period:
                self._view_period = period
                self.pub_view.publish(data)
        if self.link is not None:
            self.link.odom(data)

    def front(self) -> tuple[tuple, tuple]:
        """This robot's front point (4) and its velocity (7) at step ``self.k``."""
        return self.kernel.front_point(self.q), self.kernel.front_velocity(self.q, self.nu)

    def send_edge(self, l: int, r, rd, nbr: OdomSample, publish: bool = True) -> None:
        """Edge ``l`` at step ``self.k`` from this robot's front point ``r``, ``rd`` and
        ``nbr``, the other end's odom: ``z_l = r_positive - r_negative`` (5) and ``ż_l``.
        Published (if ``publish``) only when this robot is the positive end."""
        owned = l in self.pub_edge
        dj = self.d_ac_all[int(self.graph.negative[l] if owned else self.graph.positive[l])]
        rj = kernel.front_point(nbr.q, dj)
        rdj = kernel.front_velocity(nbr.q, nbr.nu, dj)
        (rp, rdp), (rn, rdn) = ((r, rd), (rj, rdj)) if owned else ((rj, rdj), (r, rd))
        z = (rp[0] - rn[0], rp[1] - rn[1])
        zd = (rdp[0] - rdn[0], rdp[1] - rdn[1])
        # an edge only for the own controller carries the older of its two ends' steps
        # (the same in lockstep), so that real time counts it stale when the
        # neighbour's data is; a published edge carries this robot's step
        k = self.k if owned else min(self.k, nbr.k)
        data = self._edge_codec[l].edge(k, self.schedule.rate, z, zd)
        if publish and owned:
            self.pub_edge[l].publish(data)
        if self.link is not None:
            self.link.edge(l, data)


class LockstepPlant:
    """Inputs buffered by step; step k runs when ``u_k``, ``d_k`` and ``d_{k+1}`` are in."""

    def __init__(self, plant: PlantNode):
        self.plant = plant
        self.u: dict[int, tuple] = {}  # step -> (force, torque)
        self.d: dict[int, tuple] = {}
        self.nbr: dict[int, dict[int, OdomSample]] = {j: {} for j in plant.neighbours}
        self.pending: dict[int, PendingEdges] = {}
        self.logged_final = False

    def on_control(self, s: WrenchSample) -> None:
        if s.k >= max(self.plant.k, 0):
            self.u[s.k] = s.value
            self.try_step()

    def on_disturbance(self, s: WrenchSample) -> None:
        if s.k >= max(self.plant.k, 0):
            self.d[s.k] = s.value
            self.try_step()

    def on_neighbour(self, j: int, s: OdomSample) -> None:
        self.nbr[j][s.k] = s
        self.try_edges(s.k)

    def start(self) -> None:
        self.publish_state(0)
        self.try_step()

    def publish_state(self, k: int) -> None:
        p = self.plant
        p.k = k
        p.send_state()
        if p.sensed:
            r, rd = p.front()
            self.pending[k] = PendingEdges(r, rd, {l for l, _ in p.sensed})
            self.try_edges(k)

    def try_edges(self, k: int) -> None:
        entry = self.pending.get(k)
        if entry is None:
            return
        p = self.plant
        for l, j in p.sensed:
            if l in entry.todo and k in self.nbr[j]:
                p.send_edge(l, entry.r, entry.rdot, self.nbr[j][k])
                entry.todo.discard(l)
        if not entry.todo:
            del self.pending[k]
            for j in p.neighbours:
                self.nbr[j].pop(k, None)

    def try_step(self) -> None:
        p = self.plant
        if not p.ready:
            return
        sch = p.schedule
        K, every = sch.n_steps, sch.log_every
        while p.k < K:
            k = p.k
            u = self.u.get(k)
            d0 = self.d.get(k)
            d1 = self.d.get(k + 1)
            if u is None or d0 is None or d1 is None:
                return
            if k % every == 0:
                p.record(k=k, q=tuple(p.q), nu=tuple(p.nu), d=tuple(d0))
            p.advance(u, d0, d1)
            del self.u[k], self.d[k]
            self.publish_state(k + 1)
        if p.k == K and not self.logged_final and K in self.d:
            self.logged_final = True
            if K % every == 0:
                p.record(k=K, q=tuple(p.q), nu=tuple(p.nu), d=tuple(self.d[K]))


class RealtimePlant:
    """Timer at the rate; every elapsed step integrates with the latest u and d held."""

    def __init__(self, plant: PlantNode):
        self.plant = plant
        self.u: tuple | None = None  # none until the robot's controller has computed
        self.d: tuple | None = None
        self.nbr: dict[int, OdomSample] = {}  # the latest odom of each neighbour
        self.timer = None

    def on_control(self, s: WrenchSample) -> None:
        self.u = s.value

    def on_disturbance(self, s: WrenchSample) -> None:
        self.d = s.value

    def on_neighbour(self, j: int, s: OdomSample) -> None:
        self.nbr[j] = s

    def start(self) -> None:
        p = self.plant
        if p.checkpoint is not None:  # a restarted process: the robot's last state
            p.q, p.nu = list(p.checkpoint.q), list(p.checkpoint.nu)
        p.k = p.start_step()
        self.sense(publish=True)
        self.timer = p.create_timer(p.h, self.tick)

    def tick(self) -> None:
        p = self.plant
        sch = p.schedule
        if p.k >= sch.n_steps or self.d is None:
            return
        # the plant steps only with its own controller running: the start (or a
        # rejoin) reaches the two nodes in separate callbacks, and a plant that went on
        # alone integrated d uncompensated until the controller's first u kicked it back
        if p.link is None:
            if self.u is None:
                return
        elif not p.link.controller.running:
            return
        elif p.k < p.link.controller.k:
            p.k = p.link.controller.k  # the pair goes on from the later start (held till then)
        k_now = min(step_index(p.now_seconds(), sch.rate), sch.n_steps)
        # catch up every elapsed step (at most CATCH_UP_S of them per tick): the plant's
        # time follows the wall clock even when this process got no CPU for a while
        n = max(0, min(k_now - p.k, p.max_catch_up))
        if not n:
            return
        if p.link is not None:
            # sense -> compute -> actuate at every elapsed step, with the robot's own
            # state always fresh and the neighbours' latest (held) data, as on a robot
            # whose inner loop outruns its network; DDS carries the tick's last state
            # (u goes out once per tick too: a burst of n reliable writes to a lagging
            # recorder would block this process on its full writer history)
            for j in range(n):
                self.sense(publish=False)
                p.link.compute(publish=j == n - 1)
                p.advance(self.u, self.d, self.d)
            self.sense(publish=True)
            if p.k >= sch.n_steps:  # the final step's u and estimates: the robot's end report
                p.link.compute(publish=True)
            return
        for _ in range(n):
            p.advance(self.u, self.d, self.d)
        self.sense(publish=True)

    def sense(self, publish: bool) -> None:
        """Own state and owned edges (latest neighbour data) at step ``plant.k``."""
        p = self.plant
        p.send_state(publish)
        if not p.sensed:
            return
        r, rd = p.front()
        for l, j in p.sensed:
            latest = self.nbr.get(j)
            if latest is not None:
                p.send_edge(l, r, rd, latest, publish)


PlantNode.STEPPING = {"lockstep": LockstepPlant, "realtime": RealtimePlant}
