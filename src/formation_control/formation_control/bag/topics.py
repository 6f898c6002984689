"""The topics a formation bag holds, from the contract (:mod:`formation_control.contract`).

:func:`contract_topic` gives a topic's message type and the offered QoS as the
rosbags ``Qos`` record rosbag2 stores in ``metadata.yaml``;
:func:`scenario_topics` every topic a run publishes (what the recorder records),
:func:`required_topics` those :func:`~.reader.read_run` needs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from formation_control.contract.topics import (
    TOPIC_CLOCK,
    TOPIC_PHASE,
    TOPIC_SCHEDULE,
    edge_topics,
    robot_topics,
    topic_spec,
)

__all__ = ["contract_topic", "make_qos", "qos_yaml", "required_topics", "scenario_topics"]

# rmw's "infinite" duration as rosbag2 (Jazzy) writes it in metadata.yaml.
_INFINITE = QosTime(9223372036, 854775807)


def make_qos(depth: int, *, reliable: bool = True, transient_local: bool = False) -> Qos:
    """A rosbags ``Qos`` for a keep-last publisher (what rosbag2 stores as offered QoS)."""
    return Qos(
        QosHistory.KEEP_LAST,
        int(depth),
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,
    )


def qos_yaml(profiles: Sequence[Qos]) -> str:
    """The rosbag2 (bag version 9, Jazzy) YAML text of a list of offered QoS profiles."""
    from io import StringIO

    from rosbags.rosbag2.metadata import dump_qos_v9
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump(dump_qos_v9(list(profiles)), stream)
    return stream.getvalue().strip()


def contract_topic(topic: str) -> tuple[str, Qos] | None:
    """``(msgtype, offered Qos)`` of a contract topic, or None if not in the table."""
    spec = topic_spec(topic)
    if spec is None:
        return None
    q = spec.qos
    return spec.msgtype, make_qos(q.depth, reliable=q.reliable, transient_local=q.transient_local)


def required_topics(robot_names: Iterable[str], n_edges: int) -> list[str]:
    """Topics ``read_run`` needs (with at least one message) to rebuild a run.

    Per robot: odom, control, disturbance, estimates; every edge 1..M; the phase.
    ``/formation/schedule`` and ``/clock`` are optional.
    """
    topics: list[str] = []
    for name in robot_names:
        topics += robot_topics(name)
    return topics + edge_topics(n_edges) + [TOPIC_PHASE]


def scenario_topics(robot_names: Iterable[str], n_edges: int) -> list[str]:
    """Every topic a run of this scenario publishes (what the recorder records)."""
    return required_topics(robot_names, n_edges) + [TOPIC_SCHEDULE, TOPIC_CLOCK]
