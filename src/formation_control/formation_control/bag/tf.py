"""``/tf`` and ``/tf_static`` of a bag from the recorded odometry (no tf2, no rclpy).

:class:`TfFromOdometry` serializes the transforms with the rosbags typestore of
the :class:`~.writer.BagRecorder` it writes to.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import TYPE_CHECKING

from formation_control.contract.timing import stamp_step
from formation_control.contract.topics import (
    FRAME_WORLD,
    QOS_TF,
    QOS_TF_STATIC,
    TF,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    frame_base,
    frame_front,
)

from .cdr import cdr_stamp
from .topics import make_qos

if TYPE_CHECKING:
    from .writer import BagRecorder

__all__ = ["TfFromOdometry"]


#: in a serialized TFMessage of one transform: the header's stamp after the CDR
#: encapsulation and the sequence length; the transform's seven float64 at its end
_STAMP = struct.Struct("<iI")
_STAMP_AT = 8
_TRANSFORM = struct.Struct("<7d")


def _qos(spec):
    return make_qos(spec.depth, reliable=spec.reliable, transient_local=spec.transient_local)


class TfFromOdometry:
    """``/tf`` (``world`` -> ``<robot>/base_link``) from the recorded odometry at the log
    steps, and ``/tf_static`` (``<robot>/base_link`` -> ``<robot>/front``, the front point
    ``d_ac`` ahead, eq. (4): the frames of the edge measurements), serialized with the
    rosbags typestore of ``bag``.

    The caller decodes the pose: ``on_schedule`` once the run's rate and log grid are
    known, then, per odometry message, ``log_stamp(raw)`` (``None`` off the log grid)
    and ``write_pose`` with the decoded ``(x, y, φ)``.
    """

    def __init__(self, bag: BagRecorder, d_ac: Mapping[str, float]) -> None:
        self.d_ac = dict(d_ac)
        self.rate = 0.0
        self.log_every = 0
        ts = self._ts = bag.typestore
        self._types = {n.rsplit("/", 1)[-1]: ts.types[n] for n in (
            TF,
            "geometry_msgs/msg/TransformStamped",
            "geometry_msgs/msg/Transform",
            "geometry_msgs/msg/Vector3",
            "geometry_msgs/msg/Quaternion",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
        )}  # fmt: skip
        bag.add_topic(TOPIC_TF, TF, _qos(QOS_TF))
        bag.add_topic(TOPIC_TF_STATIC, TF, _qos(QOS_TF_STATIC))
        self._write_tf = bag.writer_for(TOPIC_TF)
        self._write_static = bag.writer_for(TOPIC_TF_STATIC)
        self._static_done = False
        self._pose_templates: dict[str, bytes] = {}

    def _transform(self, stamp, parent: str, child: str, x: float, y: float, phi: float):
        t = self._types
        return t["TransformStamped"](
            header=t["Header"](stamp=stamp, frame_id=parent),
            child_frame_id=child,
            transform=t["Transform"](
                translation=t["Vector3"](x=x, y=y, z=0.0),
                rotation=t["Quaternion"](x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2)),
            ),
        )

    def _serialize(self, transforms: list) -> bytes:
        return bytes(self._ts.serialize_cdr(self._types["TFMessage"](transforms=transforms), TF))

    def on_schedule(self, rate: float, log_every: int, log_ns: int) -> None:
        """The run's rate and log grid; writes ``/tf_static`` (once) at ``log_ns``."""
        self.rate, self.log_every = float(rate), int(log_every)
        if self._static_done:
            return
        self._static_done = True
        stamp = self._types["Time"](sec=0, nanosec=0)
        tfs = [
            self._transform(stamp, frame_base(n), frame_front(n), float(d), 0.0, 0.0)
            for n, d in self.d_ac.items()
        ]
        self._write_static(log_ns, self._serialize(tfs))

    def log_stamp(self, raw) -> tuple[int, int] | None:
        """The stamp of serialized odometry ``raw`` if it is at a log step, else ``None``."""
        if not self.log_every:
            return None
        stamp = cdr_stamp(raw)
        if stamp is None or stamp_step(stamp[0], stamp[1], self.rate) % self.log_every:
            return None
        return stamp

    def pose_cdr(self, robot: str, stamp: tuple[int, int], pose) -> bytes:
        """The serialized ``/tf`` message ``world`` -> ``<robot>/base_link`` at
        ``pose = (x, y, φ)``: the typestore's bytes for the robot's frames, made once,
        with the stamp and the seven numbers of the transform written in place."""
        template = self._pose_templates.get(robot)
        if template is None:
            zero = self._types["Time"](sec=0, nanosec=0)
            tf = self._transform(zero, FRAME_WORLD, frame_base(robot), 0.0, 0.0, 0.0)
            template = self._pose_templates[robot] = self._serialize([tf])
        raw = bytearray(template)
        x, y, phi = (float(v) for v in pose)
        _STAMP.pack_into(raw, _STAMP_AT, stamp[0], stamp[1])
        # the transform (translation, then rotation) ends the message
        _TRANSFORM.pack_into(
            raw,
            len(raw) - _TRANSFORM.size,
            x,
            y,
            0.0,
            0.0,
            0.0,
            math.sin(phi / 2),
            math.cos(phi / 2),
        )
        return bytes(raw)

    def write_pose(self, robot: str, stamp: tuple[int, int], pose, log_ns: int) -> None:
        """``/tf`` ``world`` -> ``<robot>/base_link`` at ``pose = (x, y, φ)``."""
        self._write_tf(log_ns, self.pose_cdr(robot, stamp, pose))
