"""Reading fields of serialized (CDR) messages without deserializing them.

A ``builtin_interfaces/Time`` that leads a message (a ``std_msgs/Header``'s
stamp, a ``rosgraph_msgs/Clock``) sits right after the 4-byte encapsulation
header: ``int32 sec, uint32 nanosec`` in the byte order the header names.
"""

from __future__ import annotations

import struct

from formation_control.contract.timing import stamp_step

__all__ = ["cdr_stamp", "cdr_step", "cdr_string"]

_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}  # CDR_LE / CDR_BE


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
