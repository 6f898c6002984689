"""What every formation process sets up before it runs: Fast DDS profile, throttled warnings.

The profile test is behavioural: a paced reliable publisher in a fresh process,
with and without the profile, and the wake-ups of its Fast DDS event thread
per message (read from /proc).  With Fast DDS's defaults each write re-arms two
timers (≈ 2.5 wake-ups per message); with the profile the timers stay armed.
So is the participant test: when a fresh participant's discovery announcements
reach another participant's port, with and without the profile; and the one of
the localhost reach of a large fleet (``contract/discovery.py``): whether they
reach the port of participant index 40.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from formation_control.contract.discovery import (
    LOCALHOST_MARGIN,
    LOCALHOST_REACH,
    fleet_profile_environment,
    localhost_peer_ports,
    open_files,
    replaced_shm_ports,
    shm_ports_held,
)
from formation_control.nodes.base import FormationNode
from formation_control.nodes.common import FASTDDS_PROFILE, use_fastdds_profile

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "formation_control"


def test_profile_is_set_unless_the_user_chose_one():
    env: dict[str, str] = {}
    assert use_fastdds_profile(env) == str(FASTDDS_PROFILE)
    assert env == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(FASTDDS_PROFILE)}
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    assert use_fastdds_profile(mine) == "/etc/my_profile.xml"
    assert mine == {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    off = {"FASTDDS_DEFAULT_PROFILES_FILE": ""}  # set but empty: no profile at all
    assert use_fastdds_profile(off) is None and off == {"FASTDDS_DEFAULT_PROFILES_FILE": ""}


def test_profile_changes_only_writer_timing():
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(FASTDDS_PROFILE).getroot()
    writers = root.findall("p:data_writer", ns)
    assert len(writers) == 1 and writers[0].get("is_default_profile") == "true"
    assert [c.tag.split("}")[1] for c in writers[0]] == ["times"]  # no QoS from XML
    times = {c.tag.split("}")[1]: c for c in writers[0].find("p:times", ns)}
    ns_of = {k: int(v.find("p:sec", ns).text) * 10**9 + int(v.find("p:nanosec", ns).text)
             for k, v in times.items()}  # fmt: skip
    assert ns_of == {"heartbeatPeriod": 100_000_000, "nackSupressionDuration": 50_000_000}
    assert root.findall("p:data_reader", ns) == []


def _times(profile: Path, kind: str) -> dict[str, int]:
    """``{name: ns}`` of the ``<times>`` of the one default ``kind`` profile (no QoS in XML)."""
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    found = ET.parse(profile).getroot().findall(f"p:{kind}", ns)
    assert len(found) == 1 and found[0].get("is_default_profile") == "true"
    assert [c.tag.split("}")[1] for c in found[0]] == ["times"]
    return {
        c.tag.split("}")[1]: int(c.find("p:sec", ns).text) * 10**9
        + int(c.find("p:nanosec", ns).text)
        for c in found[0].find("p:times", ns)
    }


def _participant(profile: Path) -> str:
    """The one default participant profile of ``profile``, as XML text without its name."""
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    found = ET.parse(profile).getroot().findall("p:participant", ns)
    assert len(found) == 1 and found[0].get("is_default_profile") == "true"
    del found[0].attrib["profile_name"]
    return ET.tostring(found[0], encoding="unicode")


@pytest.mark.parametrize(
    "links", ["fastdds_profile_links.xml", "fastdds_profile_links_lockstep.xml"]
)
def test_links_profiles_announce_a_new_participant_as_the_default_one_does(links):
    """Processes on several hosts start together too: the same first announcements
    (what they do: test_profile_keeps_a_new_participant_announcing_through_the_start_up)."""
    default = _participant(FASTDDS_PROFILE)
    assert "<count>30</count>" in default.replace("ns0:", "")
    assert _participant(FASTDDS_PROFILE.with_name(links)) == default


def test_links_profile_has_short_repair_timers_only():
    """The profile for lossy links (README, "Robots on several machines"): timing only.

    A lost lockstep sample waits for a heartbeat, the end of its nack suppression
    and both response delays; all of them short.  Exactness over a lossy link with
    it: ``test_multihost.py``.
    """
    links = FASTDDS_PROFILE.with_name("fastdds_profile_links.xml")
    writer = _times(links, "data_writer")
    assert writer == {
        "heartbeatPeriod": 10_000_000,
        "nackResponseDelay": 0,
        "nackSupressionDuration": 10_000_000,
    }
    assert _times(links, "data_reader") == {"heartbeatResponseDelay": 0}
    assert "fastdds_profile_links.xml" in (PKG / "setup.py").read_text()  # installed


def test_lockstep_links_profile_repairs_sooner_still_timing_only():
    """The profile for lockstep over lossy links: the links profile's timers, shorter.

    Without them, a lost lockstep sample waits for a 10 ms heartbeat (at 2 ms one-way
    and 1 % loss that cost 18 % of the lossless rate, docs/performance.md).
    """
    lockstep = FASTDDS_PROFILE.with_name("fastdds_profile_links_lockstep.xml")
    assert _times(lockstep, "data_writer") == {
        "heartbeatPeriod": 3_000_000,
        "nackResponseDelay": 0,
        "nackSupressionDuration": 3_000_000,
    }
    assert _times(lockstep, "data_reader") == {"heartbeatResponseDelay": 0}
    assert "fastdds_profile_links_lockstep.xml" in (PKG / "setup.py").read_text()


_PUBLISHER = textwrap.dedent(
    """
    import glob, os, sys, time
    from formation_control.nodes.common import use_fastdds_profile
    if sys.argv[1] == "profile":
        use_fastdds_profile()
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    def event_thread_switches():
        total = 0
        for task in glob.glob(f"/proc/{os.getpid()}/task/*"):
            if open(task + "/comm").read().startswith("dds.ev"):
                for line in open(task + "/status"):
                    if "ctxt_switches" in line:
                        total += int(line.split()[1])
        return total

    rclpy.init()
    node = rclpy.create_node("profile_probe_pub")
    qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Odometry, "/profile_probe", qos)
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    data, n = serialize_message(Odometry()), 400
    before = event_thread_switches()
    for _ in range(n):
        pub.publish(data)
        time.sleep(0.001)  # paced like a 1 kHz lockstep publisher
    print((event_thread_switches() - before) / n)
    """
)
_SUBSCRIBER = textwrap.dedent(
    """
    import time
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node("profile_probe_sub")
    qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Odometry, "/profile_probe", lambda m: None, qos, raw=True)
    end = time.monotonic() + 30
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    """
)


def _event_wakeups_per_message(variant: str, domain: int) -> float:
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONPATH=os.pathsep.join([str(PKG), env.get("PYTHONPATH", "")]),
    )
    sub = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER], env=env)
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PUBLISHER, variant],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        sub.kill()
        sub.wait()
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_profile_is_loaded_and_keeps_the_event_thread_asleep(ros_env):
    domain = ros_env.domain_id
    default = _event_wakeups_per_message("default", domain)
    profiled = _event_wakeups_per_message("profile", domain)
    assert default > 1.0, default  # two timers re-armed per write
    assert profiled < 0.3, profiled


_ANNOUNCER = textwrap.dedent(
    """
    import sys
    from formation_control.nodes.common import use_fastdds_profile
    if sys.argv[1] == "profile":
        use_fastdds_profile()
    import rclpy
    rclpy.init()
    node = rclpy.create_node("profile_probe_announcer")
    print("up", flush=True)  # its participant exists
    sys.stdin.read()  # until the test closes it, then a clean exit
    node.destroy_node()
    rclpy.shutdown()
    """
)


def _port(domain: int, index: int) -> int:
    """The discovery (metatraffic unicast) port of participant ``index`` in ``domain``."""
    return 7410 + 250 * domain + 2 * index


def _from(datagram: bytes, pid: int) -> bool:
    """An RTPS message of a participant of process ``pid``: Fast DDS puts the low 16 bits
    of the process id, little-endian, in bytes 2-3 of the GUID prefix (message bytes
    8-19).  Other participants of the domain (a test module before this one that used
    it, a process still ending) announce to the same ports."""
    return datagram[:4] == b"RTPS" and datagram[12:14] == (pid & 0xFFFF).to_bytes(2, "little")


def _announcements(variant: str, domain: int, listen: float = 4.0) -> list[float]:
    """When a fresh participant's discovery announcements reach another participant's port.

    The probe is alone in ``domain``; with localhost discovery Fast DDS sends its
    announcements (SPDP) to the unicast discovery port of each of the first
    participant indices on 127.0.0.1 (7410 + 250 d + 2 i).  This binds the port of
    an index the probe does not take and records the arrival times of the probe's
    RTPS datagrams, from the first one on.
    """
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONPATH=os.pathsep.join([str(PKG), env.get("PYTHONPATH", "")]),
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for index in (2, 3):
        try:
            sock.bind(("127.0.0.1", _port(domain, index)))
            break
        except OSError:
            continue
    else:
        pytest.skip("the discovery ports of participant indices 2 and 3 are taken")
    sock.settimeout(0.05)
    probe = subprocess.Popen(
        [sys.executable, "-c", _ANNOUNCER, variant],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
    )
    times: list[float] = []
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (not times or time.monotonic() - times[0] < listen):
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            if _from(data, probe.pid):
                times.append(time.monotonic())
    finally:
        sock.close()
        probe.stdin.close()
        probe.wait(timeout=20)
    assert times, "no discovery announcement arrived"
    return [t - times[0] for t in times]


def test_profile_keeps_a_new_participant_announcing_through_the_start_up(ros_env):
    """A run starts its processes together and they come up over seconds on busy cores:
    with the profile a participant announces itself every 100 ms for its first 3 s;
    with Fast DDS's defaults it stops after 0.5 s and is silent for the next 3 s, so a
    process that missed those waited seconds for the run's start (fastdds_profile.xml)."""
    domain = ros_env.domain_id

    def largest_gap(times: list[float], until: float) -> float:
        early = [t for t in times if t <= until] + [until]
        return max(b - a for a, b in zip(early, early[1:]))

    default = _announcements("default", domain)
    profiled = _announcements("profile", domain)
    assert largest_gap(default, 2.5) > 1.5, default
    assert largest_gap(profiled, 2.5) < 0.6, profiled
    assert sum(t <= 2.5 for t in profiled) >= 20, profiled


def test_a_large_fleet_gets_the_ports_beyond_rmw_localhost_reach():
    assert LOCALHOST_REACH == 32
    assert localhost_peer_ports(LOCALHOST_REACH - LOCALHOST_MARGIN, 0) == []
    assert localhost_peer_ports(37, 5) == [_port(5, i) for i in range(32, 37 + LOCALHOST_MARGIN)]
    top = localhost_peer_ports(60, 232)  # the highest domain: ports stop at 65535
    assert top and max(top) <= 65535 < max(top) + 2


def test_fleet_profile_is_the_package_profile_plus_the_peers(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    local = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "7"}
    assert fleet_profile_environment(10, local) == ({}, None)  # rmw's reach is enough
    assert fleet_profile_environment(40, {**local, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}) == (
        {},
        None,
    )
    extra, warning = fleet_profile_environment(40, local)
    assert warning is None and list(extra) == ["FASTRTPS_DEFAULT_PROFILES_FILE"]
    path = Path(extra["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert path.parent.parent == tmp_path and path.is_file()
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(path).getroot()
    ports = [
        (loc.find("p:udpv4/p:address", ns).text, int(loc.find("p:udpv4/p:port", ns).text))
        for loc in root.findall("p:participant/p:rtps/p:builtin/p:initialPeersList/p:locator", ns)
    ]
    assert ports == [("127.0.0.1", _port(7, i)) for i in range(32, 40 + LOCALHOST_MARGIN)]
    # everything else as in the package's profile
    assert _times(path, "data_writer") == _times(FASTDDS_PROFILE, "data_writer")
    count = "p:participant/p:rtps/p:builtin/p:discovery_config/p:initialAnnouncements/p:count"
    assert root.find(count, ns).text == "30"
    assert fleet_profile_environment(40, local) == (extra, None)  # the same file again
    older = {"ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": "7"}
    assert fleet_profile_environment(40, older) == (extra, None)
    mine = {**local, "FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    extra, warning = fleet_profile_environment(40, mine)
    assert extra == {} and "FASTRTPS_DEFAULT_PROFILES_FILE is set" in warning


def _datagrams_at(port: int, profile: Path, domain: int, listen: float = 2.0) -> int:
    """RTPS datagrams a fresh participant with ``profile`` sends to 127.0.0.1:``port`` in
    its first ``listen`` seconds (its first announcements: every 100 ms)."""
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError:
        sock.close()
        pytest.skip(f"port {port} is taken")
    sock.settimeout(0.05)
    probe = subprocess.Popen(
        [sys.executable, "-c", _ANNOUNCER, "as-set"],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    count = 0
    try:
        assert probe.stdout.readline().strip() == "up"
        end = time.monotonic() + listen
        while time.monotonic() < end:
            try:
                data = sock.recv(65536)  # (what came before "up" waits in the socket)
            except TimeoutError:
                continue
            count += _from(data, probe.pid)
    finally:
        sock.close()
        probe.stdin.close()
        probe.wait(timeout=20)
    return count


def test_fleet_profile_makes_a_participant_announce_beyond_rmw_reach(
    ros_env, tmp_path, monkeypatch
):
    """With localhost discovery a participant announces to participant indices 0-31 only,
    so two participants from index 32 on never discover each other (a fleet of more than
    32 processes never starts); with the fleet's profile it announces to index 40 too."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    domain = ros_env.domain_id
    extra, _ = fleet_profile_environment(
        41, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}
    )
    port = _port(domain, 40)
    assert _datagrams_at(port, FASTDDS_PROFILE, domain) == 0
    assert _datagrams_at(port, Path(extra["FASTRTPS_DEFAULT_PROFILES_FILE"]), domain) >= 10


class _Probe:
    """Just what :meth:`FormationNode.warn_throttled` needs."""

    def __init__(self):
        self._warned: dict[str, float] = {}
        self.lines: list[str] = []

    def get_logger(self):
        return self

    def warning(self, text: str) -> None:
        self.lines.append(text)


def test_throttled_warning_builds_the_message_only_when_it_logs():
    probe, built = _Probe(), []

    def message(i):
        built.append(i)
        return f"stale #{i}"

    for i in range(1000):
        FormationNode.warn_throttled(probe, "stale", lambda i=i: message(i), period=3600.0)
        FormationNode.warn_throttled(probe, "drop", lambda i=i: f"drop #{i}", period=3600.0)
    assert probe.lines == ["stale #0", "drop #0"]
    assert built == [0]
    FormationNode.warn_throttled(probe, "stale", lambda: "again", period=0.0)
    assert probe.lines[-1] == "again"


MAPS = """\
7f4b0181d000-7f4b0182a000 rw-s 00000000 00:1c 3321929    /dev/shm/fastrtps_port31233
7f4b0185e000-7f4b0186b000 rw-s 00000000 00:1c 3358058    /dev/shm/fastrtps_port7028 (deleted)
7f4b0186b000-7f4b01878000 rw-s 00000000 00:1c 3358059    /dev/shm/fastrtps_port31189 (deleted)
7f4b01c51000-7f4b01c5e000 rw-s 00000000 00:1c 3356065    /dev/shm/fastrtps_port7026
7f4b01c5e000-7f4b01c6b000 rw-s 00000000 00:1c 3355803    /dev/shm/fastrtps_0d94674f613bbf10
"""


def test_replaced_shm_ports_are_own_ports_mapped_deleted():
    """Own = the port's lock file held open; replaced = its file mapped deleted (a
    32-robot run's stuck robot had its port 31189 so; 7028 was another's)."""
    own = ["/dev/shm/fastrtps_port31189_el", "/dev/shm/fastrtps_port7026_el", "socket:[1]"]
    assert replaced_shm_ports(MAPS, own) == [31189]
    assert replaced_shm_ports(MAPS, ["/dev/shm/fastrtps_port7026_el"]) == []
    assert replaced_shm_ports(MAPS, ["/dev/shm/fastrtps_port7028_el (deleted)"]) == [7028]
    assert replaced_shm_ports("", own) == []


def test_replaced_shm_ports_of_a_live_participant_is_empty(rclpy_module):
    """A participant of this process: its ports' lock files are open here, whole."""
    node = rclpy_module.create_node("shm_ports_probe")
    try:
        targets = open_files()
        assert shm_ports_held(targets), targets
        assert replaced_shm_ports() == []
    finally:
        node.destroy_node()
