"""Message <-> array conversions: the only place where ROS messages meet numpy.

Every ``*_from_msg`` returns ``None`` when any value is non-finite (or the
message is otherwise unusable); the caller then logs a throttled warning,
counts the message as dropped and ignores it.  NaN never enters a node's state.
A decoded sample beyond the scenario's plausibility bounds
(:func:`formation_control.core.plausibility.bounds`) is dropped the same way
(:func:`implausible` says why).

Stamps carry the integer step ``k`` of the discrete-time scheme
(:mod:`formation_control.contract.timing`: ``stamp = k / rate``, back
``k = round(t · rate)``).  The CDR decoders return named tuples
(:class:`OdomSample`, :class:`EdgeSample`, :class:`WrenchSample`) of floats.

Yaw is stored as the quaternion ``(0, 0, sin(φ/2), cos(φ/2))`` *without*
canonicalizing the sign of ``w``, so ``φ = 2·atan2(z, w)`` recovers any
``φ ∈ (-2π, 2π]`` to within an ulp or two.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from formation_control.bag.cdr import cdr_stamp
from formation_control.contract.timing import stamp_step, step_stamp
from formation_control.contract.topics import FRAME_WORLD, frame_base, frame_front
from formation_control.core.plausibility import Bounds

__all__ = [
    "step_to_time",
    "time_to_step",
    "odom_to_msg",
    "odom_from_msg",
    "edge_to_msg",
    "edge_from_msg",
    "wrench_to_msg",
    "wrench_from_msg",
    "estimates_to_msg",
    "estimates_from_msg",
    "ESTIMATES_LABEL",
    "OdomSample",
    "EdgeSample",
    "WrenchSample",
    "OdomCodec",
    "WrenchCodec",
    "odom_from_cdr",
    "edge_from_cdr",
    "wrench_from_cdr",
    "implausible",
]

ESTIMATES_LABEL = "xi_hat@step="
_isfinite = math.isfinite


class OdomSample(NamedTuple):
    """A robot state at step ``k``: ``q = (x_A, y_A, φ)``, ``nu = (v_f, v_a)``."""

    k: int
    q: tuple
    nu: tuple


class EdgeSample(NamedTuple):
    """An edge measurement at step ``k``: ``z = z_l``, ``zdot = ż_l`` (2-tuples)."""

    k: int
    z: tuple
    zdot: tuple


class WrenchSample(NamedTuple):
    """A control or disturbance sample at step ``k``: ``value = (force, torque)``."""

    k: int
    value: tuple


# ----------------------------------------------------------------------- stamps
def step_to_time(k: int, rate: float) -> Time:
    """``builtin_interfaces/Time`` of step ``k`` (:func:`.contract.timing.step_stamp`)."""
    sec, nanosec = step_stamp(k, rate)
    return Time(sec=sec, nanosec=nanosec)


def _set_stamp(stamp, k: int, rate: float) -> None:
    stamp.sec, stamp.nanosec = step_stamp(k, rate)


def time_to_step(stamp, rate: float) -> int:
    """Step index of a stamp: ``round(t · rate)``."""
    return stamp_step(stamp.sec, stamp.nanosec, rate)


# ------------------------------------------------------------------------- odom
def odom_to_msg(robot: str, k: int, rate: float, q, nu, out: Odometry | None = None) -> Odometry:
    """Odometry of ``robot`` at step ``k``: ``q = (x_A, y_A, φ)``, ``nu = (v_f, v_a)``.

    ``out``: a message to fill instead of a new one (publishers may reuse one
    message: it is serialized at ``publish``).
    """
    m = Odometry() if out is None else out
    _set_stamp(m.header.stamp, k, rate)
    m.header.frame_id = FRAME_WORLD
    m.child_frame_id = frame_base(robot)
    p = m.pose.pose
    p.position.x = float(q[0])
    p.position.y = float(q[1])
    half = 0.5 * float(q[2])
    p.orientation.z = math.sin(half)
    p.orientation.w = math.cos(half)
    m.twist.twist.linear.x = float(nu[0])
    m.twist.twist.angular.z = float(nu[1])
    return m


def odom_from_msg(msg: Odometry, rate: float):
    """``(k, q (3,), nu (2,))`` or ``None`` if anything used is non-finite."""
    p = msg.pose.pose
    o = p.orientation
    vals = (
        p.position.x,
        p.position.y,
        o.z,
        o.w,
        msg.twist.twist.linear.x,
        msg.twist.twist.angular.z,
    )
    if not all(map(_isfinite, vals)) or (o.z == 0.0 and o.w == 0.0):
        return None
    x, y, qz, qw, vf, va = vals
    q = np.array((x, y, 2.0 * math.atan2(qz, qw)))
    return time_to_step(msg.header.stamp, rate), q, np.array((vf, va))


# ------------------------------------------------------------------------- edge
def edge_to_msg(
    pos: str, neg: str, k: int, rate: float, z, zdot, out: Odometry | None = None
) -> Odometry:
    """Edge message ``z_l = r_pos - r_neg`` (frame ``neg/front``, child ``pos/front``)."""
    m = Odometry() if out is None else out
    _set_stamp(m.header.stamp, k, rate)
    m.header.frame_id = frame_front(neg)
    m.child_frame_id = frame_front(pos)
    m.pose.pose.position.x = float(z[0])
    m.pose.pose.position.y = float(z[1])
    m.twist.twist.linear.x = float(zdot[0])
    m.twist.twist.linear.y = float(zdot[1])
    return m


def edge_from_msg(msg: Odometry, rate: float):
    """``(k, z (2,), zdot (2,))`` or ``None``."""
    pp = msg.pose.pose.position
    tl = msg.twist.twist.linear
    vals = (pp.x, pp.y, tl.x, tl.y)
    if not all(map(_isfinite, vals)):
        return None
    return time_to_step(msg.header.stamp, rate), np.array(vals[:2]), np.array(vals[2:])


# ----------------------------------------------------------------------- wrench
def wrench_to_msg(
    frame: str, k: int, rate: float, f, out: WrenchStamped | None = None
) -> WrenchStamped:
    """``f = (force, torque)`` -> WrenchStamped (force.x, torque.z) stamped at step ``k``."""
    m = WrenchStamped() if out is None else out
    _set_stamp(m.header.stamp, k, rate)
    m.header.frame_id = frame
    m.wrench.force.x = float(f[0])
    m.wrench.torque.z = float(f[1])
    return m


def wrench_from_msg(msg: WrenchStamped, rate: float):
    """``(k, f (2,))`` or ``None``."""
    a, b = msg.wrench.force.x, msg.wrench.torque.z
    if not (_isfinite(a) and _isfinite(b)):
        return None
    return time_to_step(msg.header.stamp, rate), np.array((a, b))


# -------------------------------------------------------------------- estimates
def estimates_to_msg(k: int, xi) -> Float64MultiArray:
    """``ξ̂`` at step ``k``; ``data`` is exactly ξ̂, the step is in ``layout.dim[0].label``."""
    xi = [float(v) for v in np.ravel(xi)]
    m = Float64MultiArray()
    m.layout.dim = [
        MultiArrayDimension(label=f"{ESTIMATES_LABEL}{int(k)}", size=len(xi), stride=len(xi))
    ]
    m.data = xi
    return m


def estimates_from_msg(msg: Float64MultiArray):
    """``(k, xi (p,))`` or ``None`` (non-finite data or no step label)."""
    try:
        label = msg.layout.dim[0].label
        if not label.startswith(ESTIMATES_LABEL):
            return None
        k = int(label[len(ESTIMATES_LABEL) :])
    except (IndexError, ValueError):
        return None
    xi = np.asarray(msg.data, dtype=float)
    if not np.all(np.isfinite(xi)):
        return None
    return k, xi


# ---------------------------------------------------------------- CDR fast path
# The per-step topics are published and read as serialized CDR (rclpy's
# ``publish(bytes)`` and ``create_subscription(..., raw=True)``): building and
# parsing the Python message objects of nav_msgs/Odometry (two 36-element
# covariances) cost several times more than the control law.  The byte layout
# is the standard XCDR1 little-endian encoding of the same message types, so
# every other ROS tool sees ordinary messages; test_conversions.py checks the
# bytes against rclpy's own serializer.
_ENCAP = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_D2 = struct.Struct("<2d")
_D1 = struct.Struct("<d")
_ODOM_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36  # pose, orientation, cov, linear, angular, cov
_TWIST = (3 + 4 + 36) * 8  # offset of twist.twist.linear from pose.position


def _cdr_prefix(frames: tuple[str, ...]) -> tuple[bytearray, int]:
    """Header stamp (zeros) + strings, padded to 8: ``(body, offset of the first double)``."""
    body = bytearray(8)
    for s in frames:
        body += bytes((-len(body)) % 4)
        raw = s.encode()
        body += _U32.pack(len(raw) + 1) + raw + b"\x00"
    body += bytes((-len(body)) % 8)
    return body, len(body)


class OdomCodec:
    """Serializer of nav_msgs/Odometry with fixed frame ids (robot state or edge)."""

    def __init__(self, frame_id: str, child_frame_id: str):
        body, off = _cdr_prefix((frame_id, child_frame_id))
        template = bytearray(_ENCAP + body + bytes(8 * _ODOM_DOUBLES))
        self._p = 4 + off  # pose.pose.position.x
        self._t = self._p + _TWIST  # twist.twist.linear.x
        _D1.pack_into(template, self._p + 48, 1.0)  # identity orientation (w = 1), as Odometry()
        self._template = bytes(template)

    def state(self, k: int, rate: float, q, nu) -> bytes:
        """Robot state: ``q = (x_A, y_A, φ)``, ``nu = (v_f, v_a)`` at step ``k``."""
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *step_stamp(k, rate))
        p, t = self._p, self._t
        _D2.pack_into(buf, p, float(q[0]), float(q[1]))
        half = 0.5 * float(q[2])
        _D2.pack_into(buf, p + 40, math.sin(half), math.cos(half))
        _D1.pack_into(buf, t, float(nu[0]))
        _D1.pack_into(buf, t + 40, float(nu[1]))
        return bytes(buf)

    def edge(self, k: int, rate: float, z, zdot) -> bytes:
        """Edge: ``pose.position = z_l``, ``twist.linear = ż_l`` at step ``k``."""
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *step_stamp(k, rate))
        _D2.pack_into(buf, self._p, float(z[0]), float(z[1]))
        _D2.pack_into(buf, self._t, float(zdot[0]), float(zdot[1]))
        return bytes(buf)


class WrenchCodec:
    """Serializer of geometry_msgs/WrenchStamped (force.x, torque.z) with a fixed frame."""

    def __init__(self, frame_id: str):
        body, off = _cdr_prefix((frame_id,))
        self._template = bytes(_ENCAP + body + bytes(8 * 6))
        self._f = 4 + off

    def encode(self, k: int, rate: float, f) -> bytes:
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *step_stamp(k, rate))
        _D1.pack_into(buf, self._f, float(f[0]))
        _D1.pack_into(buf, self._f + 40, float(f[1]))
        return bytes(buf)


def _payload(data: bytes, n_strings: int, n_doubles: int) -> tuple[int, float, int]:
    """``(stamp_sec, stamp_nanosec, offset of the first double)``; raises on bad data."""
    if data[:2] != b"\x00\x01":
        raise ValueError("not little-endian CDR")
    sec, nsec = cdr_stamp(data) or (0, 0)  # too short: the length check below fails
    off = 8  # body offset (after the stamp)
    for _ in range(n_strings):
        off += (-off) % 4
        (n,) = _U32.unpack_from(data, 4 + off)
        off += 4 + n
    off += (-off) % 8
    if len(data) < 4 + off + 8 * n_doubles:
        raise ValueError("truncated")
    return sec, nsec, 4 + off


def odom_from_cdr(data: bytes, rate: float):
    """``(k, q, nu)`` (tuples of floats) from serialized Odometry, or ``None`` if malformed
    or non-finite; ``q = (x, y, yaw)`` with the yaw read from the quaternion."""
    try:
        sec, nsec, p = _payload(data, 2, _ODOM_DOUBLES)
        x, y = _D2.unpack_from(data, p)
        qz, qw = _D2.unpack_from(data, p + 40)
        (vf,) = _D1.unpack_from(data, p + _TWIST)
        (va,) = _D1.unpack_from(data, p + _TWIST + 40)
    except (ValueError, struct.error):
        return None
    vals = (x, y, qz, qw, vf, va)
    if not all(map(_isfinite, vals)) or (qz == 0.0 and qw == 0.0):
        return None
    return OdomSample(stamp_step(sec, nsec, rate), (x, y, 2.0 * math.atan2(qz, qw)), (vf, va))


def edge_from_cdr(data: bytes, rate: float):
    """``(k, z, zdot)`` (2-tuples of floats) from a serialized edge Odometry, or ``None``."""
    try:
        sec, nsec, p = _payload(data, 2, _ODOM_DOUBLES)
        z = _D2.unpack_from(data, p)
        zd = _D2.unpack_from(data, p + _TWIST)
    except (ValueError, struct.error):
        return None
    if not all(map(_isfinite, z + zd)):
        return None
    return EdgeSample(stamp_step(sec, nsec, rate), z, zd)


def wrench_from_cdr(data: bytes, rate: float):
    """``(k, (force.x, torque.z))`` from a serialized WrenchStamped, or ``None``."""
    try:
        sec, nsec, p = _payload(data, 1, 6)
        (a,) = _D1.unpack_from(data, p)
        (b,) = _D1.unpack_from(data, p + 40)
    except (ValueError, struct.error):
        return None
    if not (_isfinite(a) and _isfinite(b)):
        return None
    return WrenchSample(stamp_step(sec, nsec, rate), (a, b))


# --------------------------------------------------------------- plausibility
def _beyond(values: tuple, limit: float) -> float | None:
    for v in values:
        if not -limit <= v <= limit:
            return v
    return None


def implausible(s: OdomSample | EdgeSample | WrenchSample, b: Bounds) -> str | None:
    """Why sample ``s`` is beyond the plausibility bounds ``b``, or ``None`` if it is not.

    Odometry: ``x_A, y_A`` against ``b.position``, ``ν = (v_f, v_a)`` against
    ``b.speed`` (the yaw is any angle); edge: ``z_l`` (eq. (5)) against
    ``b.position``, ``ż_l`` against ``b.speed``; wrench (u or d): force and
    torque against ``b.wrench``.  Comparisons only.
    """
    if isinstance(s, WrenchSample):
        checks = ((s.value, b.wrench, "force/torque", "N"),)
    elif isinstance(s, EdgeSample):
        checks = ((s.z, b.position, "relative position", "m"), (s.zdot, b.speed, "speed", "/s"))
    else:
        checks = ((s.q[:2], b.position, "position", "m"), (s.nu, b.speed, "speed", "/s"))
    for values, limit, what, unit in checks:
        v = _beyond(values, limit)
        if v is not None:
            return f"{what} {v:.3g} beyond the plausibility bound {limit:.3g} {unit}"
    return None
