"""Localhost discovery for fleets of more than 32 processes on one host (rclpy-free).

With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, Jazzy's rmw_fastrtps gives every
participant a UDP transport whose ``maxInitialPeersRange`` is 32: a participant
announces itself to the discovery ports of participant indices 0-31 on
127.0.0.1, and nowhere else (there is no multicast).  A host takes the lowest
free index for each new participant, so in a fleet of more than 32 processes the
participants from index 32 on are discovered by the first 32, which answer
them, but never by each other: their endpoints do not match and a lockstep run
never starts (two such robots may be neighbours; the recorder may be one of them).

:func:`fleet_profile_environment` lets ``formation_demo`` and the launch file
extend the reach for the run they start: a copy of the package's Fast DDS
profile whose participants also announce to the ports of indices 32 up to the
fleet's size plus a margin (:func:`localhost_peer_ports`), written once per
domain and reach (:func:`write_localhost_profile`), and handed to every process
through ``FASTRTPS_DEFAULT_PROFILES_FILE``.  A fleet that needs no more than 32
keeps the package profile; a profile the user chose is left alone (with a
warning when the fleet is larger than its reach).
"""

from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = [
    "FASTDDS_PROFILE",
    "LOCALHOST_MARGIN",
    "LOCALHOST_REACH",
    "PROFILE_VARS",
    "fleet_profile_environment",
    "localhost_peer_ports",
    "open_files",
    "replaced_shm_ports",
    "shm_ports_held",
    "write_localhost_profile",
]

#: the package's Fast DDS profile (``nodes/fastdds_profile.xml``; loaded by every node
#: through ``nodes.common.use_fastdds_profile``)
FASTDDS_PROFILE = Path(__file__).parent.parent / "nodes" / "fastdds_profile.xml"
#: participant indices rmw_fastrtps (Jazzy) announces to with localhost discovery
LOCALHOST_REACH = 32
#: indices left for the participants of other programs on the host (a ros2 CLI,
#: a viewer, a run that is ending): they take the lowest free indices too
LOCALHOST_MARGIN = 16

#: the variables that name a Fast DDS profile file (either one set: the user's choice)
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")

_NS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"


def localhost_peer_ports(n_processes: int, domain: int) -> list[int]:
    """Discovery (metatraffic unicast) ports on 127.0.0.1 beyond rmw's reach that a
    fleet of ``n_processes`` participants needs: indices 32 to ``n_processes +
    LOCALHOST_MARGIN - 1``, port ``7400 + 250 domain + 10 + 2 index`` (RTPS 9.6.1.1,
    Fast DDS's default port parameters).  Empty when 32 indices are enough."""
    base = 7410 + 250 * int(domain)
    return [
        port
        for i in range(LOCALHOST_REACH, int(n_processes) + LOCALHOST_MARGIN)
        if (port := base + 2 * i) <= 65535
    ]


def write_localhost_profile(
    base: Path, ports: Sequence[int], directory: Path | None = None
) -> Path:
    """A copy of the Fast DDS profile ``base`` whose default participant profile also
    announces itself to ``127.0.0.1:<port>`` for every port of ``ports``.

    The file goes to ``directory`` (default: ``formation_control-<uid>`` in the
    temporary directory), named by the ports' range; its text depends only on
    ``base`` and ``ports``, and it is replaced atomically, so processes that start
    together may all write it.
    """
    ET.register_namespace("", _NS)
    tree = ET.parse(base)
    ns = {"p": _NS}
    root = tree.getroot()
    participant = next(
        (p for p in root.findall("p:participant", ns) if p.get("is_default_profile") == "true"),
        None,
    )
    if participant is None:
        participant = ET.SubElement(
            root,
            f"{{{_NS}}}participant",
            {"profile_name": "formation_control_participant", "is_default_profile": "true"},
        )
    peers = participant
    for tag in ("rtps", "builtin", "initialPeersList"):
        found = peers.find(f"p:{tag}", ns)
        peers = found if found is not None else ET.SubElement(peers, f"{{{_NS}}}{tag}")
    for port in ports:
        udp = ET.SubElement(ET.SubElement(peers, f"{{{_NS}}}locator"), f"{{{_NS}}}udpv4")
        ET.SubElement(udp, f"{{{_NS}}}address").text = "127.0.0.1"
        ET.SubElement(udp, f"{{{_NS}}}port").text = str(int(port))
    ET.indent(tree)
    text = (
        f'<?xml version="1.0" encoding="UTF-8" ?>\n<!-- {Path(base).name} with localhost '
        f"discovery beyond rmw's {LOCALHOST_REACH} participant indices "
        "(formation_control.contract.discovery); generated -->\n"
        + ET.tostring(root, encoding="unicode")
        + "\n"
    )
    if directory is None:
        directory = Path(tempfile.gettempdir()) / f"formation_control-{os.getuid()}"
    directory.mkdir(parents=True, exist_ok=True)
    first, last = (min(ports), max(ports)) if ports else (0, 0)
    out = directory / f"{Path(base).stem}_localhost_{first}-{last}.xml"
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, out)
    return out


def fleet_profile_environment(
    n_processes: int, env: Mapping[str, str], base: Path = FASTDDS_PROFILE
) -> tuple[dict[str, str], str | None]:
    """What to add to the environment of a fleet of ``n_processes`` participants on
    this host (``env``: the environment they start with), and a warning line or None.

    Only localhost discovery needs it (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
    or the older ``ROS_LOCALHOST_ONLY=1``); a profile variable the user set, even
    empty, is kept, with a warning when the fleet needs more than rmw's reach.
    """
    range_ = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    localhost = range_ == "LOCALHOST" or (not range_ and env.get("ROS_LOCALHOST_ONLY") == "1")
    try:
        domain = int(env.get("ROS_DOMAIN_ID") or 0)
    except ValueError:
        return {}, None  # rcl refuses the domain itself, with its own message
    ports = localhost_peer_ports(n_processes, domain) if localhost else []
    if not ports:
        return {}, None
    chosen = next((var for var in PROFILE_VARS if var in env), None)
    if chosen is not None:
        return {}, (
            f"{n_processes} processes on this host with localhost discovery: Fast DDS "
            f"reaches {LOCALHOST_REACH} participants there, and {chosen} is set, so the "
            "package cannot extend the reach; list the ports of the higher participant "
            "indices in your profile's initialPeersList, or group robots "
            "(--robots-per-process / robots_per_process:=)"
        )
    try:
        path = write_localhost_profile(base, ports)
    except OSError as exc:
        return {}, (
            f"cannot write the Fast DDS profile for {n_processes} processes on this host "
            f"({exc.strerror or exc}); the participants from index {LOCALHOST_REACH} on "
            "may not discover each other"
        )
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": str(path)}, None


_OWN_PORT_LOCK = re.compile(r"/fast(?:rtps|dds)_port(\d{1,5})_el(?: \(deleted\))?$")
_DELETED_PORT = re.compile(r"/fast(?:rtps|dds)_port(\d{1,5}) \(deleted\)$", re.MULTILINE)


def open_files(pid: int | str = "self") -> list[str] | None:
    """The targets of process ``pid``'s open file descriptors (``/proc/<pid>/fd``);
    None if the process is gone or there is no /proc."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    targets = []
    for fd in fds:
        try:
            targets.append(os.readlink(f"/proc/{pid}/fd/{fd}"))
        except OSError:  # closed meanwhile
            continue
    return targets


def shm_ports_held(fd_targets: Sequence[str]) -> set[int]:
    """The Fast DDS shared-memory ports a process listens on: those whose lock file
    (``fastrtps_port<n>_el``) is among its open files ``fd_targets``."""
    return {int(m.group(1)) for t in fd_targets if (m := _OWN_PORT_LOCK.search(t))}


def replaced_shm_ports(
    maps: str | None = None, fd_targets: Sequence[str] | None = None
) -> list[int]:
    """This process's Fast DDS shared-memory listening ports whose file another
    participant replaced: nothing sent to them over shared memory reaches it.

    A participant listens on the ports whose lock file it holds open
    (:func:`shm_ports_held`).  When another participant, starting at the same
    moment, takes such a port for a dead one's (its lock not yet taken) and makes
    it anew, the listener keeps the old file mapped, deleted (``(deleted)`` in
    ``/proc/self/maps``), and every writer opens the new one.  Seen at 32 robots
    on 2 cores (docs/performance.md).  ``maps``/``fd_targets`` default to
    ``/proc/self/maps`` and :func:`open_files`; [] where /proc is not.
    """
    if fd_targets is None:
        fd_targets = open_files()
    try:
        if maps is None:
            with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
                maps = fh.read()
    except OSError:
        return []
    if fd_targets is None:
        return []
    deleted = {int(n) for n in _DELETED_PORT.findall(maps)}
    return sorted(shm_ports_held(fd_targets) & deleted)
