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
"""

from __future__ import annotations

import json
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
    "EXOSYSTEM_PROCESS",
]

STATES = ("waiting", "ready", "running", "refused")
HEARTBEAT_PERIOD = 0.25  # s between two status reports of a node
WATCHDOG_TIMEOUT = 1.5  # s of silence after which the supervisor names a node
WATCHDOG_PERIOD = 0.1  # s between two looks of the supervisor's watchdog
HEARD = 2 * HEARTBEAT_PERIOD  # s: the watchdog hears a node that reported this recently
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
    The longest silent comes first (a killed robot before a neighbour held up by its
    loss)."""
    proc = process_of or {n: n for n in last_seen}
    late = [(t, n) for n, t in last_seen.items() if n not in named and now - t >= timeout]
    out = []
    for _, n in sorted(late):
        others = [u for m, u in last_seen.items() if proc.get(m, m) != proc.get(n, n)]
        heard = max(others, default=-float("inf"))
        if now - heard < HEARD or now - heard >= 2 * timeout:
            out.append(n)
    return out
