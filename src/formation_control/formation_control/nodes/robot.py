"""``formation_robot``: the plant and the controller of one robot, in one process.

Nodes ``/<robot_id>/plant`` (:class:`PlantNode`) and ``/<robot_id>/controller``
(:class:`ControllerNode`) each build ``RobotGroup(scenario, [i])`` and step with
its :class:`~formation_control.core.kernel.RobotKernel`: the floating-point
operations of ``simulate_sampled``'s batched functions, in the same order and
with the same values, on Python floats (docs/design.md, "Discrete-time scheme"
and "Core API").

Lockstep mode (default; bit-compatible with ``simulate_sampled``): every
message carries its step ``k`` in its stamp and is buffered by step, so the
arrival order across topics does not matter.  Step k:

* plant i publishes ``/robot_i/odom`` (k); for every edge l whose positive end
  is i it publishes ``/formation/edge_l`` (k) once it also has the negative
  end's odom (k);
* controller i, with its odom (k) and all incident edges (k), publishes
  ``/robot_i/control`` u_k, then updates its states (not at the final step
  K), and publishes ``/robot_i/estimates`` (ξ̂ at t_k) at every log step and at K;
* plant i, with u_k and the exosystem's d_k and d_{k+1}, does one RK4 step and
  publishes odom (k+1).  After odom (K) and u_K nothing steps any more.

Nothing steps before ``/formation/schedule`` arrives (step indices of the
mismatch/adaptation switches, K, rate) and before every publisher is matched
with the subscriptions the scenario graph implies (start barrier).

Real-time mode: timers at the rate on the ROS clock.  With ``use_sim_time``
the ROS clock is the supervisor's ``/clock``, which in real-time mode is the
*wall clock* elapsed since the schedule was published, published at the
control rate (see ``supervisor.py``); without it, the system clock minus the
schedule's ``start_time``.  The plant integrates with the latest u and the
latest disturbance sample (zero-order hold on both), the controller computes
with the latest measurements; an incident edge whose stamp is older than
``stale_age`` is counted as stale (throttled warning, the counter is printed
at shutdown) and the controller still computes with the last data.

Parameters (both nodes): ``scenario`` (path), ``robot_id`` (e.g. robot_1),
``mode`` (lockstep|realtime), ``rate`` (Hz, 0 = scenario's), ``stale_age`` (s),
``expect_recorder`` (bool), and rclpy's own ``use_sim_time``.
"""

from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from formation_control.core import kernel
from formation_control.core.kernel import RobotKernel
from formation_control.core.scenario import Scenario, ScenarioError
from formation_control.core.simulation import RobotGroup

from . import conversions as cv
from .base import PARAMS, FormationNode
from .common import (
    QOS_DATA,
    QOS_DIST,
    ConfigError,
    expected_subscribers,
    print_help,
    robot_identity,
    run_nodes,
    topic_control,
    topic_disturbance,
    topic_edge,
    topic_estimates,
    topic_odom,
    wants_help,
)

__all__ = ["PlantNode", "ControllerNode", "main", "build_robot"]

ROBOT_PARAMS = {
    "robot_id": ("", "name of the robot in the scenario, e.g. robot_1"),
    "stale_age": (0.05, "realtime: an edge measurement older than this [s] counts as stale"),
}


CATCH_UP_S = 0.25  # realtime: a tick integrates at most this much elapsed time [s]


class _RobotNode(FormationNode):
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
        if self.stale_age <= 0:
            raise ConfigError(f"parameter 'stale_age' must be > 0, not {self.stale_age}")
        self.group = RobotGroup(self.sc, [self.i])
        # the per-step math on floats, bit for bit the group code (core/kernel.py)
        self.kernel = RobotKernel(self.group)
        self.expected = expected_subscribers(self.sc, self.expect_recorder, self.intra_process)
        self.peer: _RobotNode | None = None  # the other node of this robot (intra-process)
        self.mailbox: IntraProcess | None = None
        g = self.sc.graph
        self.graph = g
        self.d_ac_all = [float(r.d_ac) for r in self.sc.robots]
        self.log: dict[str, list] = {}

    def topic_source(self, topic: str) -> str:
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

    def _log(self, **kv) -> None:
        for key, val in kv.items():
            self.log.setdefault(key, []).append(val)

    def _rate(self) -> float:
        return self.rate_param if self.schedule is None else self.schedule.rate

    @property
    def max_catch_up(self) -> int:
        """Steps one real-time tick may integrate (``CATCH_UP_S`` of elapsed time)."""
        return max(1, int(round(CATCH_UP_S * self._rate())))

    def now_seconds(self) -> float:
        t = self.get_clock().now().nanoseconds * 1e-9
        if not self.get_parameter("use_sim_time").value and self.schedule is not None:
            t -= getattr(self.schedule, "start_time", 0.0) or 0.0
        return t


# ============================================================================= plant
class PlantNode(_RobotNode):
    """Plant i: RK4 integration of (2) and the edges whose positive end is i."""

    def __init__(self, robot_id: str, scenario: Scenario | None = None, **kwargs):
        super().__init__("plant", robot_id, scenario, **kwargs)
        i, g, name = self.i, self.graph, robot_id
        self.owned = [(l, int(g.negative[l])) for l in range(g.n_edges) if int(g.positive[l]) == i]
        self.neighbours = sorted({j for _, j in self.owned})
        self.names = [r.name for r in self.sc.robots]
        self.pub_odom = self.create_publisher(Odometry, topic_odom(name), QOS_DATA)
        self.pub_edge = {
            l: self.create_publisher(Odometry, topic_edge(l), QOS_DATA) for l, _ in self.owned
        }
        self.barrier(self.pub_odom, self.expected[topic_odom(name)])
        for l, p in self.pub_edge.items():
            self.barrier(p, self.expected[topic_edge(l)])
        # per-step topics travel as serialized CDR (conversions.py, "CDR fast path")
        self._odom_codec = cv.OdomCodec("world", f"{name}/base_link")
        self._edge_codec = {
            l: cv.OdomCodec(f"{self.names[j]}/front", f"{name}/front") for l, j in self.owned
        }
        if not self.intra_process:
            self.create_subscription(
                WrenchStamped, topic_control(name), self._on_control, QOS_DATA, raw=True
            )
        self.create_subscription(
            WrenchStamped, topic_disturbance(name), self._on_disturbance, QOS_DIST, raw=True
        )
        for j in self.neighbours:
            self.create_subscription(
                Odometry,
                topic_odom(self.names[j]),
                lambda m, j=j: self._on_neighbour(j, m),
                QOS_DATA,
                raw=True,
            )
        q, nu = self.group.initial_plant()
        self.q, self.nu = q[0].tolist(), nu[0].tolist()  # (x_A, y_A, φ), (v_f, v_a) at self.k
        self.k = -1
        self.u_buf: dict[int, tuple] = {}  # step -> (force, torque)
        self.d_buf: dict[int, tuple] = {}
        self.nbr: dict[int, dict[int, tuple]] = {j: {} for j in self.neighbours}
        self.pending: dict[int, tuple] = {}  # step -> (r, rdot, set of edges still to publish)
        self.u_latest = (0.0, 0.0)
        self.d_latest = None
        self._timer = None
        self._logged_final = False

    # ------------------------------------------------------------------ inputs
    def _on_control(self, msg: bytes) -> None:
        self._on_wrench(msg, topic_control(self.robot_id), self.u_buf, "u_latest")

    def _on_disturbance(self, msg: bytes) -> None:
        self._on_wrench(msg, topic_disturbance(self.robot_id), self.d_buf, "d_latest")

    def _on_wrench(self, msg: bytes, topic: str, buf: dict, latest: str) -> None:
        """A control or disturbance sample: buffer it by step (lockstep) or keep the latest."""
        got = cv.wrench_from_cdr(msg, self._rate())
        if got is None:
            self.drop(topic)
            return
        k, f = got
        if self.mode == "realtime":
            setattr(self, latest, f)
            return
        if k >= max(self.k, 0):
            buf[k] = f
            self._try_step()

    def _on_neighbour(self, j: int, msg: bytes) -> None:
        got = cv.odom_from_cdr(msg, self._rate())
        if got is None:
            self.drop(topic_odom(self.names[j]))
            return
        k, q, nu = got
        if self.mode == "realtime":
            self.nbr[j] = {0: (q, nu)}
            return
        self.nbr[j][k] = (q, nu)
        self._try_edges(k)

    # ------------------------------------------------------------------- steps
    def start(self) -> None:
        if self.mode == "realtime":
            self.k = 0
            self._rt_sense(publish=True)
            self._timer = self.create_timer(self.h, self._rt_tick)
            return
        self._publish_state(0)
        self._try_step()

    def _publish_state(self, k: int) -> None:
        self.k = k
        sch = self.schedule
        data = self._odom_codec.state(k, sch.rate, self.q, self.nu)
        self.pub_odom.publish(data)
        if self.mailbox is not None:
            self.mailbox.post(self.peer._on_odom, data)
        if self.owned:
            self.pending[k] = (
                self.kernel.front_point(self.q),
                self.kernel.front_velocity(self.q, self.nu),
                {l for l, _ in self.owned},
            )
            self._try_edges(k)

    def _try_edges(self, k: int) -> None:
        entry = self.pending.get(k)
        if entry is None:
            return
        r, rd, todo = entry
        rate = self.schedule.rate
        for l, j in self.owned:
            if l in todo and k in self.nbr[j]:
                qj, nuj = self.nbr[j][k]
                data = self._edge_codec[l].edge(k, rate, *self._edge(r, rd, j, qj, nuj))
                self.pub_edge[l].publish(data)
                if self.mailbox is not None:
                    self.mailbox.post(self.peer._on_edge, l, data)
                todo.discard(l)
        if not todo:
            del self.pending[k]
            for j in self.neighbours:
                self.nbr[j].pop(k, None)

    def _edge(self, r, rd, j: int, qj, nuj) -> tuple[tuple, tuple]:
        """``z_l = r_i - r_j`` and ``ż_l`` from this robot's front point and j's odometry."""
        dj = self.d_ac_all[j]
        rj = kernel.front_point(qj, dj)
        rdj = kernel.front_velocity(qj, nuj, dj)
        return (r[0] - rj[0], r[1] - rj[1]), (rd[0] - rdj[0], rd[1] - rdj[1])

    def _try_step(self) -> None:
        if not self.ready or self.mode != "lockstep":
            return
        sch = self.schedule
        K, every = sch.n_steps, sch.log_every
        while self.k < K:
            k = self.k
            u = self.u_buf.get(k)
            d0 = self.d_buf.get(k)
            d1 = self.d_buf.get(k + 1)
            if u is None or d0 is None or d1 is None:
                return
            if k % every == 0:
                self._log(k=k, q=tuple(self.q), nu=tuple(self.nu), d=tuple(d0))
            self.q, self.nu = self.kernel.plant_step(
                self.q, self.nu, u, d0, d1, self.h, mismatched=(k >= sch.k_mismatch)
            )
            del self.u_buf[k], self.d_buf[k]
            self._publish_state(k + 1)
        if self.k == K and not self._logged_final and K in self.d_buf:
            self._logged_final = True
            if K % every == 0:
                self._log(k=K, q=tuple(self.q), nu=tuple(self.nu), d=tuple(self.d_buf[K]))

    def _rt_tick(self) -> None:
        sch = self.schedule
        if self.k >= sch.n_steps or self.d_latest is None:
            return
        k_now = min(int(round(self.now_seconds() * sch.rate)), sch.n_steps)
        # catch up every elapsed step (at most CATCH_UP_S of them per tick): the plant's
        # time follows the wall clock even when this process got no CPU for a while
        n = max(0, min(k_now - self.k, self.max_catch_up))
        if not n:
            return
        if self.mailbox is not None:
            # sense -> compute -> actuate at every elapsed step, with the robot's own
            # state always fresh and the neighbours' latest (held) data, as on a robot
            # whose inner loop outruns its network; DDS carries the tick's last state
            # (u goes out once per tick too: a burst of n reliable writes to a lagging
            # recorder would block this process on its full writer history)
            for j in range(n):
                self._rt_sense(publish=False)
                self.peer._rt_tick(publish=j == n - 1)
                self._rt_advance()
            self._rt_sense(publish=True)
            return
        for _ in range(n):
            self._rt_advance()
        self._rt_sense(publish=True)

    def _rt_advance(self) -> None:
        sch = self.schedule
        k = self.k
        d = self.d_latest
        self.q, self.nu = self.kernel.plant_step(
            self.q, self.nu, self.u_latest, d, d, self.h, mismatched=(k >= sch.k_mismatch)
        )
        self.k = k + 1

    def _rt_sense(self, publish: bool) -> None:
        """Own state and owned edges (latest neighbour data) at step ``self.k``."""
        sch = self.schedule
        k = self.k
        data = self._odom_codec.state(k, sch.rate, self.q, self.nu)
        if publish:
            self.pub_odom.publish(data)
        if self.peer is not None:
            self.peer._on_odom(data)
        if not self.owned:
            return
        r = self.kernel.front_point(self.q)
        rd = self.kernel.front_velocity(self.q, self.nu)
        for l, j in self.owned:
            latest = self.nbr[j].get(0)
            if latest is None:
                continue
            data = self._edge_codec[l].edge(k, sch.rate, *self._edge(r, rd, j, *latest))
            if publish:
                self.pub_edge[l].publish(data)
            if self.peer is not None:
                self.peer._on_edge(l, data)


# ======================================================================= controller
class ControllerNode(_RobotNode):
    """Controller i: eq. (23) from its own odom and its incident edges only."""

    def __init__(self, robot_id: str, scenario: Scenario | None = None, **kwargs):
        super().__init__("controller", robot_id, scenario, **kwargs)
        inc = self.graph.incident_edges(self.i)
        self.edges = [l for l, _ in inc]
        self.signs = [float(s) for _, s in inc]
        self.z_star = np.asarray(self.graph.z_star)[self.edges].tolist()
        name = robot_id
        self.pub_u = self.create_publisher(WrenchStamped, topic_control(name), QOS_DATA)
        self.pub_est = self.create_publisher(Float64MultiArray, topic_estimates(name), QOS_DATA)
        self.barrier(self.pub_u, self.expected[topic_control(name)])
        self.barrier(self.pub_est, self.expected[topic_estimates(name)])
        # own odom and owned edges (this robot the positive end) come from the plant
        # in-process with intra_process; the other incident edges always over DDS
        owned = {l for l in self.edges if int(self.graph.positive[l]) == self.i}
        if not self.intra_process:
            self.create_subscription(Odometry, topic_odom(name), self._on_odom, QOS_DATA, raw=True)
        for l in self.edges:
            if self.intra_process and l in owned:
                continue
            self.create_subscription(
                Odometry, topic_edge(l), lambda m, l=l: self._on_edge(l, m), QOS_DATA, raw=True
            )
        self.state = RobotKernel.state_of(self.group.initial_controller())
        self.k = 0
        self.odom_buf: dict[int, tuple] = {}
        self.edge_buf: dict[int, dict[int, tuple]] = {l: {} for l in self.edges}
        self.stale = 0
        self._stale_seen: dict[int, int] = {}
        self._timer = None
        self.frame = f"{name}/base_link"
        self._u_codec = cv.WrenchCodec(self.frame)

    def _on_odom(self, msg: bytes) -> None:
        got = cv.odom_from_cdr(msg, self._rate())
        if got is None:
            self.drop(topic_odom(self.robot_id))
            return
        k, q, nu = got
        if self.mode == "realtime":
            self.odom_buf = {0: (q, nu, k)}
            return
        if k >= self.k:
            self.odom_buf[k] = (q, nu)
            self._try_compute()

    def _on_edge(self, l: int, msg: bytes) -> None:
        got = cv.edge_from_cdr(msg, self._rate())
        if got is None:
            self.drop(topic_edge(l))
            return
        k, z, zd = got
        if self.mode == "realtime":
            self.edge_buf[l] = {0: (z, zd, k)}
            return
        if k >= self.k:
            self.edge_buf[l][k] = (z, zd)
            self._try_compute()

    def start(self) -> None:
        if self.mode == "realtime":
            # with the in-process link the plant triggers _rt_tick right after it has
            # published the new state and edges (sense -> compute -> actuate, as on a
            # robot); otherwise a timer at the rate does
            if self.mailbox is None:
                self._timer = self.create_timer(self.h, self._rt_tick)
        else:
            self._try_compute()

    def _compute(
        self,
        k: int,
        q,
        nu,
        zs,
        zds,
        adaptation: bool,
        last: bool,
        elapsed: int = 1,
        publish: bool = True,
    ):
        sch = self.schedule
        kern = self.kernel
        s = kern.edge_sum(self.signs, zs, self.z_star)
        sd = kern.edge_sum(self.signs, zds)
        out = kern.output(self.state, nu, q[2], s, sd)
        data = self._u_codec.encode(k, sch.rate, out.u)
        if publish or last:
            self.pub_u.publish(data)
        if self.mailbox is not None:
            self.mailbox.post(self.peer._on_control, data)
        xi = self.state.xi_hat  # replaced, never modified, by update
        if k % sch.log_every == 0:
            self._log(k=k, q=q, nu=nu, u=out.u, xi=xi)
        if not last:
            # real time: the controller states advance over the steps that elapsed
            self.state = kern.update(self.state, out, self.h * elapsed, adaptation)
        if k % sch.log_every == 0 or last:
            self.pub_est.publish(cv.estimates_to_msg(k, xi))

    def _try_compute(self) -> None:
        if not self.ready or self.mode != "lockstep":
            return
        sch = self.schedule
        K = sch.n_steps
        while self.k <= K:
            k = self.k
            od = self.odom_buf.get(k)
            if od is None or any(k not in self.edge_buf[l] for l in self.edges):
                return
            del self.odom_buf[k]
            e = [self.edge_buf[l].pop(k) for l in self.edges]
            self._compute(
                k,
                od[0],
                od[1],
                [x[0] for x in e],
                [x[1] for x in e],
                adaptation=(k >= sch.k_adaptation) and sch.adaptation,
                last=(k == K),
            )
            self.k = k + 1

    def _rt_tick(self, publish: bool = True) -> None:
        sch = self.schedule
        if self.k > sch.n_steps:
            return
        od = self.odom_buf.get(0)
        e = [self.edge_buf[l].get(0) for l in self.edges]
        if od is None or any(x is None for x in e):
            return
        now = self.now_seconds()
        if self.mailbox is not None:
            k = od[2]  # the plant's step that just triggered this
            if k < self.k:
                return
        else:
            k = min(int(round(now * sch.rate)), sch.n_steps)
        elapsed = max(1, min(k + 1 - self.k, self.max_catch_up)) if self.k > 0 else 1
        for l, x in zip(self.edges, e):
            age = now - x[2] / sch.rate
            if age > self.stale_age and self._stale_seen.get(l) != x[2]:
                self._stale_seen[l] = x[2]  # count each stale measurement once
                self.stale += 1
                self.warn_throttled(
                    "stale",
                    lambda l=l, age=age: (
                        f"edge {topic_edge(l)} is stale ({age * 1e3:.1f} ms old; "
                        f"{self.stale} stale so far)"
                    ),
                )
        q, nu, _ = od
        self._compute(
            k,
            q,
            nu,
            [x[0] for x in e],
            [x[1] for x in e],
            adaptation=(k >= sch.k_adaptation) and sch.adaptation,
            last=(k >= sch.n_steps),
            elapsed=elapsed,
            publish=publish,
        )
        self.k = k + 1

    def report(self) -> None:
        self.get_logger().info(
            f"shutdown at step {self.k - 1}: dropped={self.dropped} stale={self.stale}"
        )


# ============================================================================== main
class IntraProcess:
    """In-process delivery between a robot's plant and controller (like rclcpp's
    intra-process communication): the publisher's serialized message is handed to
    the other node's callback directly.  Deliveries are queued and drained
    iteratively, so a lockstep chain (odom -> u -> odom ...) never recurses.
    """

    def __init__(self) -> None:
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


def build_robot(robot_id: str, scenario: Scenario, **kwargs) -> list[FormationNode]:
    """The two nodes of robot ``robot_id`` (plant first), linked in-process if enabled."""
    plant = PlantNode(robot_id, scenario, **kwargs)
    controller = ControllerNode(robot_id, scenario, **kwargs)
    if plant.intra_process and controller.intra_process:
        box = IntraProcess()
        plant.peer, controller.peer = controller, plant
        plant.mailbox = controller.mailbox = box
    return [plant, controller]


def main(args=None) -> int:
    from rclpy.task import Future

    if wants_help(args):
        return print_help("formation_robot", __doc__.split("\n\n")[0], {**PARAMS, **ROBOT_PARAMS})

    def build():
        robot_id, _ns = robot_identity(args)
        nodes = build_robot(robot_id, None)
        done = Future()

        def check():
            if any(n.finished for n in nodes) and not done.done():
                done.set_result("finished")

        for n in nodes:
            n.on_finished = check
        return nodes, done

    return run_nodes("formation_robot", build, args)


if __name__ == "__main__":
    sys.exit(main())
