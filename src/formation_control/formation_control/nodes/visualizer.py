"""``formation_visualizer``: what RViz and Foxglove show of a run, in the ``world`` frame.

At the log rate (one frame per ``simulation.log_rate`` period of the run's
steps) it publishes

* ``/formation/markers`` (``visualization_msgs/MarkerArray``): every robot as an
  arrow along its heading with its name, the graph's edges between the front
  points, and the desired formation (points and edges) placed where the fleet
  converges (:func:`formation_control.core.scene.scene`);
* ``/<robot>/path`` (``nav_msgs/Path``): each robot's path so far, one pose and
  one message every ``path_period`` s (a Path carries its whole history, so one
  per log frame would make the bag grow with the square of the run's length).

It reads the robots' ``/<robot>/odom/view`` (the plants publish there the
first odometry of each log period) best-effort, so it never slows the run down;
the geometry comes from ``core/scene.py``.  In a recorded run
(``expect_recorder``) it holds its messages, in order, until the recorder has
matched its publishers, so the bag has the view from step 0.  It stops on the
``finished`` phase like the other nodes.
"""

from __future__ import annotations

import math
import struct
import sys

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from formation_control.contract.topics import (
    FRAME_WORLD,
    QOS_VIEW,
    TOPIC_MARKERS,
    topic_odom_view,
    topic_path,
)
from formation_control.core.scenario import Scenario
from formation_control.core.scene import Scene, SceneLayout, scene, scene_layout

from . import conversions as cv
from .base import FormationNode
from .common import print_help, qos_profile, wants_help
from .lifecycle import run_node
from .params import PARAMS

__all__ = ["SceneMarkersCodec", "VisualizerNode", "main", "scene_markers"]

FRAME = FRAME_WORLD
VIS_PARAMS = {
    "max_path_poses": (5000, "poses kept per robot path (oldest dropped)"),
    "path_period": (0.5, "seconds of run time between two poses (and messages) of a path"),
}
# best effort: a slow visualizer loses samples instead of back-pressuring the plants
QOS_ODOM_VIEW = QoSProfile(
    depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT
)
HOLD_MAX = 2000  # messages held for a recorder not matched yet (then the oldest are kept)
HOLD_CHECK = 0.05  # s between two looks for that match while messages are held

_PALETTE = [
    (0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
]  # fmt: skip


def _color(i: int, a: float = 1.0) -> ColorRGBA:
    r, g, b = _PALETTE[i % len(_PALETTE)]
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _yaw_quaternion(pose, phi: float) -> None:
    pose.orientation.z = math.sin(phi / 2.0)
    pose.orientation.w = math.cos(phi / 2.0)


def scene_markers(sc: Scenario, s: Scene, stamp) -> MarkerArray:
    """The MarkerArray of one :class:`~formation_control.core.scene.Scene`."""
    out = MarkerArray()

    def marker(ns: str, mid: int, mtype: int) -> Marker:
        m = Marker()
        m.header.frame_id = FRAME
        m.header.stamp = stamp
        m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
        m.pose.orientation.w = 1.0
        m.frame_locked = False
        out.markers.append(m)
        return m

    L = s.scale
    for i, r in enumerate(sc.robots):
        m = marker("robots", i, Marker.ARROW)
        m.pose.position.x, m.pose.position.y = float(s.base[i, 0]), float(s.base[i, 1])
        _yaw_quaternion(m.pose, float(s.heading[i]))
        m.scale.x, m.scale.y, m.scale.z = L, 0.3 * L, 0.3 * L
        m.color = _color(i)
        t = marker("names", i, Marker.TEXT_VIEW_FACING)
        t.pose.position.x, t.pose.position.y = float(s.front[i, 0]), float(s.front[i, 1])
        t.pose.position.z = 0.6 * L
        t.scale.z = 0.5 * L
        t.color = _color(i)
        t.text = r.name
    edges = marker("edges", 0, Marker.LINE_LIST)
    edges.scale.x = 0.06 * L
    edges.color = ColorRGBA(r=0.2, g=0.2, b=0.2, a=0.9)
    desired_edges = marker("desired_edges", 0, Marker.LINE_LIST)
    desired_edges.scale.x = 0.04 * L
    desired_edges.color = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.6)
    for a, b in s.edges:
        for pts, pos in ((edges.points, s.front), (desired_edges.points, s.desired)):
            pts.append(Point(x=float(pos[a, 0]), y=float(pos[a, 1])))
            pts.append(Point(x=float(pos[b, 0]), y=float(pos[b, 1])))
    desired = marker("desired", 0, Marker.SPHERE_LIST)
    desired.scale.x = desired.scale.y = desired.scale.z = 0.3 * L
    desired.color = ColorRGBA(r=0.0, g=0.0, b=0.0, a=0.35)
    for i in range(sc.n_robots):
        desired.points.append(Point(x=float(s.desired[i, 0]), y=float(s.desired[i, 1])))
        desired.colors.append(_color(i, 0.5))
    return out


_DOUBLE = struct.Struct("<d")
_STAMP = struct.Struct("<iI")
_STAMP_SENTINEL = (1_654_321_987, 987_654_321)


class SceneMarkersCodec:
    """:func:`scene_markers` of one scenario, serialized without building messages.

    Every frame of a run has the same markers, strings and sizes; only the stamp
    and the robots', front points' and desired formation's coordinates change.
    The codec serializes the markers of a scene of distinct sentinel numbers once,
    notes where each sentinel's bytes are, and writes a frame's numbers there:
    the frame's MarkerArray as rclpy's serializer gives it, but for the alignment
    padding, which that leaves unset (``test_conversions.py``), at a fraction of
    the cost of building and serializing some forty message objects per frame.
    """

    def __init__(self, sc: Scenario, layout: SceneLayout) -> None:
        n = sc.n_robots
        sentinel = iter(1.0e6 + 1.000_001 * k + math.pi * 1e-7 for k in range(6 * n))
        base = np.array([[next(sentinel), next(sentinel)] for _ in range(n)])
        heading = np.array([0.1 + 0.01 * k + math.e * 1e-7 for k in range(n)])
        front = np.array([[next(sentinel), next(sentinel)] for _ in range(n)])
        desired = np.array([[next(sentinel), next(sentinel)] for _ in range(n)])
        probe = Scene(base, heading, front, desired, layout.edges, layout.scale)
        stamp = Time(sec=_STAMP_SENTINEL[0], nanosec=_STAMP_SENTINEL[1])
        self.template = serialize_message(scene_markers(sc, probe, stamp))

        def where(pattern: bytes) -> list[int]:
            at, found = self.template.find(pattern), []
            while at >= 0:
                found.append(at)
                at = self.template.find(pattern, at + 1)
            if not found:
                raise RuntimeError("a marker field is missing from the serialized markers")
            return found

        self.stamp_at = where(_STAMP.pack(*_STAMP_SENTINEL))
        # one slot per number of a frame, in the order of :meth:`_numbers`
        self.slots = [where(_DOUBLE.pack(v)) for v in self._numbers(probe)]

    @staticmethod
    def _numbers(s: Scene) -> list[float]:
        half = s.heading / 2.0
        return [
            *s.base.ravel().tolist(),
            *np.sin(half).tolist(),
            *np.cos(half).tolist(),
            *s.front.ravel().tolist(),
            *s.desired.ravel().tolist(),
        ]

    def encode(self, s: Scene, stamp: Time) -> bytes:
        """The serialized ``MarkerArray`` of ``s`` at ``stamp``."""
        raw = bytearray(self.template)
        for at in self.stamp_at:
            _STAMP.pack_into(raw, at, stamp.sec, stamp.nanosec)
        pack = _DOUBLE.pack_into
        for slot, value in zip(self.slots, self._numbers(s)):
            for at in slot:
                pack(raw, at, value)
        return bytes(raw)


class VisualizerNode(FormationNode):
    FLEET = False  # a viewer: started at any time, nobody waits for it

    def __init__(self, scenario: Scenario | None = None, **kwargs):
        super().__init__(
            "formation_visualizer", scenario=scenario, extra_params=VIS_PARAMS, **kwargs
        )
        sc = self.sc
        self.names = [r.name for r in sc.robots]
        self.max_poses = int(self.params["max_path_poses"])
        self.path_every = max(1, round(float(self.params["path_period"]) * self.sc.log_rate))
        view = qos_profile(QOS_VIEW)
        self.pub_markers = self.create_publisher(MarkerArray, TOPIC_MARKERS, view)
        self.pub_paths = [self.create_publisher(Path, topic_path(n), view) for n in self.names]
        self.paths = [Path() for _ in self.names]
        self.layout = scene_layout(sc)
        self.markers = SceneMarkersCodec(sc, self.layout)
        for p in self.paths:
            p.header.frame_id = FRAME
        self.samples: dict[int, dict[int, tuple]] = {}  # log period -> robot -> q
        self.last_period = -1
        self.frames = 0
        # with a recorder, the view waits (serialized, in order) until the recorder has
        # matched it, so that the bag holds it from step 0: nobody waits for a viewer's
        # publishers at the start barrier
        self._held: list[tuple[object, bytes]] = []
        self._hold_timer = None
        self._holding = self.expect_recorder  # until the recorder has matched the view
        for i, n in enumerate(self.names):
            self.create_subscription(
                Odometry,
                topic_odom_view(n),
                lambda m, i=i: self._on_odom(i, m),
                QOS_ODOM_VIEW,
                raw=True,
            )

    def _on_odom(self, i: int, raw: bytes) -> None:
        sch = self.schedule
        if sch is None:
            return
        got = cv.odom_from_cdr(raw, sch.rate)
        if got is None:
            self.drop(topic_odom_view(self.names[i]))
            return
        k, q, _nu = got
        period = k // sch.log_every
        if period <= self.last_period:
            return
        per = self.samples.setdefault(period, {})
        if i in per:
            return
        per[i] = (k, q)
        if len(per) == len(self.names):
            self._publish(period, per)

    def _publish(self, period: int, per: dict) -> None:
        self.last_period = period
        for old in [p for p in self.samples if p <= period]:
            del self.samples[old]
        k = min(kq[0] for kq in per.values())
        stamp = cv.step_to_time(k, self.schedule.rate)
        q = np.array([per[i][1] for i in range(len(self.names))])
        s = scene(self.sc, q, self.layout)
        self._send(self.pub_markers, self.markers.encode(s, stamp))
        self.frames += 1
        if (self.frames - 1) % self.path_every:
            return
        for i, path in enumerate(self.paths):
            pose = PoseStamped()
            pose.header.frame_id = FRAME
            pose.header.stamp = stamp
            pose.pose.position.x, pose.pose.position.y = float(s.base[i, 0]), float(s.base[i, 1])
            _yaw_quaternion(pose.pose, float(s.heading[i]))
            path.poses.append(pose)
            if len(path.poses) > self.max_poses:
                del path.poses[0]
            path.header.stamp = stamp
            self._send(self.pub_paths[i], path)

    def _send(self, pub, msg) -> None:
        """Publish ``msg``, or hold it (serialized: a path grows in place) while a
        recorder that this run expects has not matched the view yet."""
        if not self._holding:
            pub.publish(msg)
            return
        if len(self._held) < HOLD_MAX:
            self._held.append((pub, msg if isinstance(msg, bytes) else serialize_message(msg)))
        if self._hold_timer is None:
            self._hold_timer = self.create_timer(HOLD_CHECK, self._flush, clock=self._steady)
        self._flush()

    def _view_matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in (self.pub_markers, *self.pub_paths))

    def _flush(self) -> None:
        if not self._view_matched():
            return
        self._holding = False  # a matched recorder stays matched for the run
        for pub, data in self._held:
            pub.publish(data)
        self._held.clear()
        if self._hold_timer is not None:
            self._hold_timer.cancel()
            self.destroy_timer(self._hold_timer)
            self._hold_timer = None

    def report(self) -> None:
        self.get_logger().info(
            f"shutdown: {self.frames} frames, dropped={self.dropped} foreign={self.guard.foreign}"
        )


def main(args=None) -> int:
    if wants_help(args):
        return print_help(
            "formation_visualizer", __doc__.split("\n\n")[0], {**PARAMS, **VIS_PARAMS}
        )
    return run_node("formation_visualizer", VisualizerNode, args)


if __name__ == "__main__":
    sys.exit(main())
