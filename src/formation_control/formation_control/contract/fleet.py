"""How the processes of a run agree to start, stay alive and rejoin (JSON on String topics).

* ``/formation/status`` (:class:`Status`): every formation node reports its
  state — ``waiting`` (for the schedule or its own matching), ``ready``,
  ``running``, ``refused`` (scenario differs from the fleet's, or a lockstep
  run it cannot join) — on every change and every :data:`HEARTBEAT_PERIOD`
  seconds.  The supervisor starts the run when every node of
  :func:`fleet_nodes` is ready, and its watchdog names a node whose status
  has not arrived for ``watchdog_timeout`` seconds.
* The start: the supervisor publishes ``/formation/schedule`` at once (its
  ``start_time`` 0: the fleet's configuration, to check and match against) and
  again, with ``start_time`` set, when every node is ready: the one event every
  node starts on.  Real time is counted by each node from the moment it
  received it (its own monotonic clock; the first arrival among the nodes of its
  process), not from the hosts' wall clocks;
  ``start_time`` is the supervisor's system time then, against which a node
  measures and reports its clock offset (plus the start's delivery delay).
* ``/robot_i/checkpoint`` (:class:`Checkpoint`, latched): robot i's plant state
  and controller states at a log step, from which a restarted robot process
  rejoins a real-time run.  The writer of a robot's checkpoints dies with its
  process, so the supervisor holds each robot's latest and hands it to the
  restarted process on ``/formation/rejoin`` (:class:`Rejoin`, latched), with
  its own run time, on which the restarted process sets its clock.  Only a
  process that joins a running real-time run subscribes to it.
* A status also says where its process runs (:func:`this_process`: the
  kernel's boot and PID namespace, the pid and its start), so that a watcher on
  the same machine can tell a process that died (:func:`process_alive`) from
  one that is only held up: a neighbour of a killed process can stop reporting
  for a while itself (seen for 3 s, inside the transport, in a lockstep run).
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from .topics import NODE_CONTROLLER, NODE_EXOSYSTEM, NODE_PLANT, node_path

if TYPE_CHECKING:  # pragma: no cover
    from formation_control.core.scenario import Scenario

__all__ = [
    "STATES",
    "HEARTBEAT_PERIOD",
    "WATCHDOG_TIMEOUT",
    "CLOCK_OFFSET_WARN",
    "REJOIN_DETAIL",
    "Status",
    "Checkpoint",
    "Rejoin",
    "fleet_nodes",
    "overdue",
    "process_last_seen",
    "this_process",
    "process_alive",
    "EXOSYSTEM_PROCESS",
]

STATES = ("waiting", "ready", "running", "refused")
HEARTBEAT_PERIOD = 0.25  # s between two status reports of a node
WATCHDOG_TIMEOUT = 1.5  # s of silence after which the supervisor names a node
WATCHDOG_PERIOD = 0.1  # s between two looks of the supervisor's watchdog
HEARD = 2 * HEARTBEAT_PERIOD  # s: the watchdog hears a node that reported this recently
#: s more of silence before a process seen alive on the watcher's machine is named: it is
#: held up, maybe by the loss of another, which is named first (within 2 s of stopping)
STALL_GRACE = 0.4
CLOCK_OFFSET_WARN = 0.5  # s: a node warns when its clock and the supervisor's differ more
#: the detail of a ``waiting`` status that asks the supervisor for the rejoin hand-over
REJOIN_DETAIL = "rejoin: the robot's checkpoint"
EXOSYSTEM_PROCESS = "exosystem"  # the exosystem's name in the fleet (a robot's: its own)


class _Json:
    """JSON text of a dataclass and back (``None`` for text that is not one)."""

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str):
        try:
            d = json.loads(text)
            return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})
        except (ValueError, TypeError, KeyError):
            return None


@dataclass
class Status(_Json):
    """One status report of node ``node`` (fully qualified name) of process ``process``."""

    node: str
    process: str
    state: str
    k: int = -1  # the node's step
    detail: str = ""  # what it waits for, or why it refused
    instance: str = ""  # this process's start (random): a restart is a new instance
    host: str = ""  # where the process runs (:func:`this_process`; empty: unknown)
    pid: int = 0
    pid_start: int = 0  # the process's start time in the kernel's clock ticks

    @classmethod
    def from_json(cls, text: str) -> Status | None:
        s = super().from_json(text)
        return s if s is not None and s.state in STATES else None


@dataclass
class Checkpoint(_Json):
    """Robot state at step ``k``: plant ``q``, ``nu``; controller states by name (η, ζ, ξ̂
    and, with Γ auto, its statistics: ``core.kernel.KernelState``'s fields)."""

    k: int
    q: list
    nu: list
    controller: dict[str, Any] = field(default_factory=dict)


@dataclass
class Rejoin(_Json):
    """For the process ``instance`` of robot ``robot`` joining late: the robot's last
    checkpoint (JSON) and the run time now (a hand-over to an earlier restart, still in
    the topic's history, is not this process's)."""

    robot: str
    run_time: float  # the supervisor's run time when it sent this [s]
    checkpoint: str = ""  # Checkpoint JSON; empty: none yet (start from the initial state)
    instance: str = ""  # the Status.instance it answers


def _host_key() -> str:
    """This kernel's boot and PID namespace: two processes with the same key see each
    other's pids (``""`` where that cannot be read, e.g. not Linux)."""
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            boot = f.read().strip()
        return f"{boot}/{os.readlink('/proc/self/ns/pid')}"
    except OSError:
        return ""


def _pid_state(pid: int) -> tuple[str, int] | None:
    """``(state letter, start time in clock ticks)`` of process ``pid``, or ``None``."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return fields[0], int(fields[19])
    except (OSError, IndexError, ValueError):
        return None


def this_process() -> tuple[str, int, int]:
    """``(host, pid, pid_start)`` of the calling process, for :class:`Status`."""
    host = _host_key()
    got = _pid_state(os.getpid()) if host else None
    return (host, os.getpid(), got[1]) if got is not None else ("", 0, 0)


def process_alive(host: str, pid: int, pid_start: int) -> bool | None:
    """Whether the process of a status (:func:`this_process`'s triple) still runs:
    ``None`` when the watcher cannot see it (another machine or PID namespace, or an
    old status without it); ``False`` when it has exited or is a zombie (killed, not
    yet reaped), or its pid now belongs to a later process."""
    if not host or not pid or host != _host_key():
        return None
    got = _pid_state(pid)
    return got is not None and got[1] == pid_start and got[0] not in ("Z", "X")


def fleet_nodes(sc: Scenario) -> dict[str, str]:
    """``{node: process}`` of the formation nodes the supervisor waits for and watches."""
    out = {node_path(NODE_EXOSYSTEM): EXOSYSTEM_PROCESS}
    for r in sc.robots:
        out[node_path(NODE_PLANT, f"/{r.name}")] = r.name
        out[node_path(NODE_CONTROLLER, f"/{r.name}")] = r.name
    return out


def process_last_seen(reports: dict[str, tuple[str, float]]) -> dict[str, float]:
    """``{node: time}``: when the process of each node last reported, from
    ``reports`` = ``{node: (instance, arrival time of its last status)}``.

    A status from any node of a process instance shows that the process lives
    (one executor thread runs all of its nodes: they stop together), so a node
    counts as seen when any node of its instance was; a node whose report has
    no instance counts on its own.  This keeps a busy process, whose nodes'
    heartbeats reach the watcher unevenly, from being named as stopped while it
    is heard."""
    latest: dict[str, float] = {}
    for instance, t in reports.values():
        if instance:
            latest[instance] = max(latest.get(instance, t), t)
    return {n: latest[i] if i else t for n, (i, t) in reports.items()}


def overdue(
    last_seen: dict[str, float],
    now: float,
    timeout: float,
    named: Collection[str] = (),
    process_of: dict[str, str] | None = None,
    alive: dict[str, bool | None] | None = None,
) -> list[str]:
    """Nodes to name as silent: their last status arrived ``timeout`` s or more before
    ``now``, they are not in ``named`` yet, and the watcher still hears the others.

    ``last_seen`` maps a node to the arrival time of its last status.  A node is only
    silent while a node of another process (``process_of``; each node its own process
    when ``None``) has reported within :data:`HEARD` s: when nobody is heard, it is the
    watcher's own reception that stands still (seen for 1-2 s inside Fast DDS right
    after a peer was killed), and the statuses queued meanwhile come first.  Only when
    nobody has been heard for ``2 * timeout`` s (the others' host gone) are the silent
    named anyway.

    ``alive`` (:func:`process_alive` of a node's process; missing or ``None``: not
    known) sharpens this where the watcher can see the process: one that has exited is
    named once it has been silent :data:`HEARD` s (or ``timeout``, if shorter), heard or
    not; one that still runs is
    held up, not stopped, and is named only after :data:`STALL_GRACE` s more.
    The exited come first, then the longest silent (a killed robot before a neighbour
    held up by its loss)."""
    proc = process_of or {n: n for n in last_seen}
    state = alive or {}
    out = []
    for t, n in sorted((t, n) for n, t in last_seen.items() if n not in named):
        quiet = now - t
        if state.get(n) is False:
            if quiet >= min(HEARD, timeout):
                out.append(n)
            continue
        if quiet < timeout + (STALL_GRACE if state.get(n) else 0.0):
            continue
        others = [u for m, u in last_seen.items() if proc.get(m, m) != proc.get(n, n)]
        heard = max(others, default=-float("inf"))
        if now - heard < HEARD or now - heard >= 2 * timeout:
            out.append(n)
    return sorted(out, key=lambda n: state.get(n) is not False)
