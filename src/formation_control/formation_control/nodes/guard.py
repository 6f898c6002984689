"""Foreign publishers: who else publishes on the topics a node reads (docs/threat_model.md).

The topic contract names the one node that publishes each topic of a run
(:func:`formation_control.contract.topics.publisher_node`).  A
:class:`PublisherGuard` compares it with the ROS graph
(``get_publishers_info_by_topic``) whenever one of the node's subscriptions is
matched with a publisher (the subscription's ``matched`` event), and on a
steady 0.5 s timer for the topics a node watches without such an event (the
supervisor watches every per-step topic of the run; ``/clock``, subscribed by
rclpy itself); while an endpoint's node name has not reached the graph yet (it
travels apart from the endpoint), that topic every 50 ms.  The timer looks at
up to :data:`BUDGET` topics per tick, in turn, at each one's publisher count
(``count_publishers``, no endpoint list), and reads a topic's endpoints only
when its count changed since they were last read, or every :data:`FULL_EVERY`
ticks (a publisher replaced by another within one tick keeps the count).
Graph queries cost in proportion to the graph (rmw's graph cache walks every
writer), so a guard that read every topic twice a second grew with the square
of the fleet.  Each foreign endpoint is
logged once, with its node and topic, and counted (``foreign``, printed at
shutdown).  Foreign is

* an endpoint of any other node;
* a second endpoint under the owner's node name (a process claiming the
  owner's name: the owner has one publisher per topic);
* an endpoint whose participant announced no ROS node name for
  ``UNNAMED_GRACE`` s (a plain DDS writer; a ROS node's name follows its
  endpoints within a fraction of a second on a quiet machine).  Such a report
  is provisional: the timer reads that topic's endpoints at every tick while the
  endpoint is there, and if its name then turns out to be the owner's (on a
  machine loaded with a large fleet it can come seconds late) the report is
  withdrawn, logged, and the ``on_withdrawn`` callback told.

It detects and names; it does not refuse a foreign message: rclpy 7.1.6 gives
a callback no publisher identity (docs/threat_model.md).  Nothing
here runs per message.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import NamedTuple

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks

from formation_control.contract.topics import node_path, publisher_node
from formation_control.core.scenario import Scenario

__all__ = [
    "PublisherGuard",
    "ForeignPublisher",
    "CHECK_PERIOD",
    "FULL_EVERY",
    "BUDGET",
    "UNNAMED_GRACE",
    "RETRY_PERIOD",
]

CHECK_PERIOD = 0.5  # s, steady clock
FULL_EVERY = 10  # timer ticks between two reads of every watched topic's endpoints
BUDGET = 32  # topics looked at per timer tick, in turn
UNNAMED_GRACE = 2.0  # s an endpoint may stay without a node name before it is reported
RETRY_PERIOD = 0.05  # s between checks while an endpoint's node name is not in the graph yet
_UNKNOWN = "_NODE_NAME_UNKNOWN_"
_NAMELESS = "(no ROS node name)"  # the node of a report of an endpoint without a name


class ForeignPublisher(NamedTuple):
    """One reported endpoint: topic, its node (``namespace/name``), why, when (monotonic)."""

    topic: str
    node: str
    why: str
    gid: bytes
    seen_at: float


class PublisherGuard:
    """Watches the publishers of ``node``'s contract topics (module doc)."""

    def __init__(
        self,
        node,
        sc: Scenario,
        period: float = CHECK_PERIOD,
        on_found: Callable[[ForeignPublisher], None] | None = None,
        on_withdrawn: Callable[[ForeignPublisher], None] | None = None,
    ) -> None:
        self.node = node
        self.sc = sc
        self.on_found = on_found  # called with each reported endpoint, after its log line
        self.on_withdrawn = on_withdrawn  # called with a nameless report found the owner's
        self.expected: dict[str, str] = {}  # topic -> the owner's node path
        self.owner_gid: dict[str, bytes] = {}  # topic -> the owner's (first) endpoint
        self.known: set[tuple[str, bytes]] = set()  # (topic, gid) judged already
        self.unnamed: dict[tuple[str, bytes], float] = {}  # first seen without a name
        # reported without a name, still in the graph: read again until named or gone
        self.nameless: dict[tuple[str, bytes], ForeignPublisher] = {}
        self.found: list[ForeignPublisher] = []
        self.counts: dict[str, int] = {}  # topic -> publishers when its endpoints were read
        self.evented: set[str] = set()  # topics whose subscription's matched event checks them
        self._ticks = 0
        self._turn = 0  # where the timer's next look starts, among the polled topics
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = node.create_timer(period, self._tick, clock=steady)
        # while an endpoint waits for its node name: a check every RETRY_PERIOD
        self.retry = node.create_timer(RETRY_PERIOD, self._retry, clock=steady)
        self.retry.cancel()

    @property
    def foreign(self) -> int:
        """Foreign endpoints reported so far."""
        return len(self.found)

    def watch(self, topics: Iterable[str]) -> None:
        """Watch ``topics`` (those with an owner in the contract; others are ignored)."""
        for topic in topics:
            owner = publisher_node(self.sc, topic)
            if owner is not None:
                self.expected[topic] = owner

    def subscription_events(self, topic: str) -> SubscriptionEventCallbacks | None:
        """Event callbacks for a subscription on ``topic``: a check when it is matched
        (``None`` if ``topic`` has no owner in the contract).  Watches ``topic``."""
        self.watch([topic])
        if topic not in self.expected:
            return None
        self.evented.add(topic)
        return SubscriptionEventCallbacks(matched=lambda _status: self.check_topic(topic))

    def _retry(self) -> None:
        # only the topics with an endpoint still waiting for its node name: every graph
        # query costs in proportion to the graph, and this runs every RETRY_PERIOD
        for topic in dict.fromkeys(topic for topic, _ in self.unnamed):
            self.check_topic(topic)
        if not self.unnamed:
            self.retry.cancel()

    def check(self) -> None:
        """Read the endpoints of every watched topic."""
        for topic in self.expected:
            self.check_topic(topic)

    def _tick(self) -> None:
        self._ticks += 1
        for topic in dict.fromkeys(topic for topic, _ in self.nameless):
            self.check_topic(topic)
        polled = [t for t in self.expected if t not in self.evented]
        if not polled:
            return
        n = len(polled)
        first = self._turn % n
        self._turn = first + min(n, BUDGET)
        full = self._ticks % FULL_EVERY == 0
        for j in range(first, self._turn):
            topic = polled[j % n]
            if full:
                self.check_topic(topic)
                continue
            try:
                count = self.node.count_publishers(topic)
            except Exception:  # the context is shutting down
                return
            if count != self.counts.get(topic):
                self.check_topic(topic)

    def check_topic(self, topic: str) -> None:
        owner = self.expected[topic]
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # the context is shutting down
            return
        self.counts[topic] = len(infos)
        # an endpoint that left before its node name arrived is not waited for any more
        # (the retry would otherwise read this topic every RETRY_PERIOD for the whole run)
        present = {bytes(info.endpoint_gid) for info in infos}
        for key in [k for k in self.unnamed if k[0] == topic and k[1] not in present]:
            del self.unnamed[key]
        for key in [k for k in self.nameless if k[0] == topic and k[1] not in present]:
            del self.nameless[key]  # gone without a name: the report stands
        for info in infos:
            gid = bytes(info.endpoint_gid)
            key = (topic, gid)
            if key in self.known:
                if key in self.nameless and info.node_name != _UNKNOWN:
                    self._named_late(self.nameless.pop(key), info, owner)
                continue
            now = time.monotonic()
            if info.node_name == _UNKNOWN:
                first = self.unnamed.setdefault(key, now)
                if now - first < UNNAMED_GRACE:
                    if self.retry.is_canceled():
                        self.retry.reset()
                    continue  # a ROS node's name is on its way
                name, why = _NAMELESS, f"no node name for {UNNAMED_GRACE:g} s"
            else:
                name = node_path(info.node_name, info.node_namespace)
                if name == owner and topic not in self.owner_gid:
                    self.owner_gid[topic] = gid
                    self.known.add(key)
                    self.unnamed.pop(key, None)  # its name came: no more retries for it
                    continue
                why = "a second publisher under the owner's name" if name == owner else "not"
            self.known.add(key)
            self.unnamed.pop(key, None)
            self._report(ForeignPublisher(topic, name, why, gid, now), owner)

    def _named_late(self, f: ForeignPublisher, info, owner: str) -> None:
        """A nameless report whose endpoint has its node name now: withdrawn if that is
        the owner (and the owner has no endpoint on the topic yet)."""
        name = node_path(info.node_name, info.node_namespace)
        if name != owner or f.topic in self.owner_gid:
            return  # another node (or a second one under the owner's name): still foreign
        self.owner_gid[f.topic] = f.gid
        self.found.remove(f)
        late = time.monotonic() - f.seen_at + UNNAMED_GRACE
        self.node.get_logger().info(
            f"the publisher on {f.topic} reported without a node name is {owner} (its name "
            f"came {late:.1f} s after it): not foreign; {self.foreign} foreign so far"
        )
        if self.on_withdrawn is not None:
            self.on_withdrawn(f)

    def _report(self, f: ForeignPublisher, owner: str) -> None:
        self.found.append(f)
        if f.node == _NAMELESS:
            self.nameless[(f.topic, f.gid)] = f
        detail = f"expected only {owner}" if f.why == "not" else f"{f.why}; expected {owner}"
        self.node.get_logger().warning(
            f"foreign publisher on {f.topic}: node {f.node} ({detail}; {self.foreign} foreign "
            "so far; its plausible messages are not refused)"
        )
        if self.on_found is not None:
            self.on_found(f)
