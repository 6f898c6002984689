"""What the recorder derives before it subscribes: the scenario it records (the
robots' ``d_ac`` for ``/tf``, eq. (4), and the topics' owners), a topic's message
class from its type name, its rclpy QoS from the bag's (rosbags) QoS, and the bag
QoS of a discovered topic from its publishers' (rosbag2's adaptive QoS).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import Qos

from formation_control.bag.topics import make_qos
from formation_control.bag.writer import RecorderError
from formation_control.core.scenario import Scenario

__all__ = ["adapted_qos", "msg_class", "rclpy_qos", "recorded_scenario"]


def recorded_scenario(path: str) -> Scenario:
    """The scenario the recorder records (for ``/tf``: the robots' ``d_ac``, eq. (4);
    for the guard: who publishes what); a bad file is a :class:`RecorderError`."""
    from formation_control.core.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(path)
    except (ScenarioError, OSError) as exc:
        raise RecorderError(f"scenario {path}: {exc}") from None


def msg_class(msgtype: str) -> type:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, sub, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def rclpy_qos(q: Qos) -> QoSProfile:
    """A subscription QoS that matches a publisher of ``q`` (never shallower than it)."""
    from rosbags.interfaces import QosDurability, QosReliability

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1000, q.depth),  # never shallower than the publisher; absorbs bursts
        reliability=(
            ReliabilityPolicy.BEST_EFFORT
            if q.reliability == QosReliability.BEST_EFFORT
            else ReliabilityPolicy.RELIABLE
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if q.durability == QosDurability.TRANSIENT_LOCAL
            else DurabilityPolicy.VOLATILE
        ),
    )


def adapted_qos(infos: Sequence[TopicEndpointInfo]) -> Qos:
    """The bag QoS of a topic outside the contract, compatible with all ``infos`` (its
    publishers): reliable and transient-local only if every publisher offers it."""
    reliable = bool(infos) and all(
        i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos
    )
    transient = bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
    )
    depth = max((i.qos_profile.depth for i in infos), default=10)
    return make_qos(depth, reliable=reliable, transient_local=transient)
