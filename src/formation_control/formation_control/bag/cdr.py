"""Reading fields of serialized (CDR) messages without deserializing them.

A ``builtin_interfaces/Time`` that leads a message (a ``std_msgs/Header``'s
stamp, a ``rosgraph_msgs/Clock``) sits right after the 4-byte encapsulation
header: ``int32 sec, uint32 nanosec`` in the byte order the header names.

:func:`cdr_odometry` and :func:`cdr_wrench` read the fields the analysis uses
from a ``nav_msgs/Odometry`` and a ``geometry_msgs/WrenchStamped`` (XCDR1, either
byte order): after the stamp come the frame strings (``uint32`` length with the
NUL, 4-aligned), then the doubles, 8-aligned, alignment counted from the end of
the encapsulation header.
"""

from __future__ import annotations

import struct

from formation_control.contract.timing import stamp_step

__all__ = ["cdr_odometry", "cdr_stamp", "cdr_step", "cdr_string", "cdr_wrench"]

_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}  # CDR_LE / CDR_BE
_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}
#: pose.position (3), orientation (4), [pose covariance: 36], twist.linear (3), angular (3)
_ODOM = {o: struct.Struct(f"{c}7d288x6d") for o, c in ((1, "<"), (0, ">"))}
_ODOM_BYTES = 8 * (3 + 4 + 36 + 3 + 3 + 36)  # ... and the twist covariance
#: wrench.force (3), wrench.torque (3)
_WRENCH = {o: struct.Struct(f"{c}6d") for o, c in ((1, "<"), (0, ">"))}


def cdr_stamp(raw) -> tuple[int, int] | None:
    """``(sec, nanosec)`` of the leading builtin_interfaces/Time of a CDR message
    (a Header's stamp, a rosgraph_msgs/Clock) without deserializing it; ``None``
    if too short."""
    if len(raw) < 12:
        return None
    return _STAMP[raw[1] & 1].unpack_from(raw, 4)


def cdr_step(raw, rate: float) -> int | None:
    """Step ``k`` of a serialized stamped message (Header first), or ``None``."""
    stamp = cdr_stamp(raw)
    if stamp is None:
        return None
    return stamp_step(stamp[0], stamp[1], rate)


def cdr_string(raw) -> str:
    """``data`` of a CDR std_msgs/String (4-byte encapsulation, uint32 length, chars, NUL)."""
    if len(raw) < 8:
        return ""
    little = raw[1] in (1, 3)
    n = int.from_bytes(raw[4:8], "little" if little else "big")
    return raw[8 : 8 + max(n - 1, 0)].decode("utf-8", "replace")


def _first_double(raw, n_strings: int) -> int:
    """Offset in ``raw`` of the first double after the leading stamp and ``n_strings``
    strings; ``ValueError`` if the message is too short for them."""
    if len(raw) < 12:
        raise ValueError("shorter than a stamp")
    u32 = _U32[raw[1] & 1]
    off = 8  # in the body: after the stamp
    for _ in range(n_strings):
        off += (-off) % 4
        (n,) = u32.unpack_from(raw, 4 + off)
        off += 4 + n
    return 4 + off + (-off) % 8


def cdr_odometry(raw) -> tuple[float, ...]:
    """``(sec, nanosec, x, y, z, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz)`` of a CDR
    nav_msgs/Odometry (stamp, pose.pose, twist.twist) without deserializing it;
    ``ValueError`` or ``struct.error`` if it is truncated."""
    p = _first_double(raw, 2)
    if len(raw) < p + _ODOM_BYTES:
        raise ValueError("truncated Odometry")
    return _STAMP[raw[1] & 1].unpack_from(raw, 4) + _ODOM[raw[1] & 1].unpack_from(raw, p)


def cdr_wrench(raw) -> tuple[float, ...]:
    """``(sec, nanosec, fx, fy, fz, tx, ty, tz)`` of a CDR geometry_msgs/WrenchStamped
    without deserializing it; ``ValueError`` or ``struct.error`` if it is truncated."""
    p = _first_double(raw, 1)
    return _STAMP[raw[1] & 1].unpack_from(raw, 4) + _WRENCH[raw[1] & 1].unpack_from(raw, p)
