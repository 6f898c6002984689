"""The formation across "hosts": every process in its own network namespace (issue #13).

The namespaces are joined by a kernel bridge, or by the user-space switch
``scripts/linkemu.py`` (this kernel has no netem) with delay and loss;
``scripts/netfleet.py`` starts the installed executables
in them with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and
``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``, so every sample crosses a link.  Checked:
the lockstep bag, analysed by ``formation_analyze``, equals ``formation_sim
--time sampled`` to 1e-9, over the bridge (the default Fast DDS profile) and
over a lossy, delayed switch (``fastdds_profile_links_lockstep.xml``, fast repair, and
``edge_sensing`` ``both_ends``), and
the traffic went over the links (the bridge's or the switch's port counters
against each host's kernel counters of ``eth0``); and with the hosts started as a
user would, ``formation_demo --only <share> --discovery subnet`` per host.  Skipped,
with the reason, where namespaces cannot be built (not root, no /dev/net/tun).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "paper_scenario.yaml"
DURATION = 2.0  # s simulated
# the smallest RTPS DATA submessage a per-step sample makes: submessage header, reader
# and writer ids, sequence number (24 bytes), then the serialized payload of the
# smallest per-step message, rosgraph_msgs/Clock (4-byte encapsulation + 8 bytes)
RTPS_DATA_MIN = 24 + 4 + 8

sys.path.insert(0, str(REPO / "scripts"))
import netfleet  # noqa: E402
from test_demo import assert_csv_close  # noqa: E402

_reason = netfleet.namespaces_available()
pytestmark = pytest.mark.skipif(_reason is not None, reason=f"no network namespaces: {_reason}")


def _tool(name: str, *args) -> None:
    exe = shutil.which(name)
    if exe is None:
        pytest.skip(f"{name} is not installed (source scripts/env.sh)")
    proc = subprocess.run([exe, *map(str, args)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{name}: {proc.stderr[-2000:]}"


@pytest.fixture(scope="module")
def sampled_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sampled")
    _tool("formation_sim", "--scenario", SCENARIO, "--out", out, "--time", "sampled",
          "--duration", DURATION, "--quiet")  # fmt: skip
    return out / "timeseries.csv"


@pytest.mark.parametrize(
    "bridge, delay, loss, profile, sensing",
    [
        (True, 0.0, 0.0, "default", "positive_end"),
        (False, 0.002, 0.01, "links-lockstep", "both_ends"),
    ],
    ids=["bridge", "switch-2ms-1pct-loss"],
)
def test_lockstep_across_namespaces_is_exact(
    bridge, delay, loss, profile, sensing, sampled_reference, tmp_path
):
    """A kernel bridge with the package's Fast DDS profile; the lossy switch with the
    profile for lockstep over lossy links and each robot sensing all its edges."""
    domain = 150 + (os.getpid() + int(loss * 100)) % 50
    run = netfleet.run_fleet(
        SCENARIO, tmp_path / "run", mode="lockstep", duration=DURATION, delay=delay,
        loss=loss, seed=7, domain=domain, timeout=240.0, profile=profile, bridge=bridge,
        edge_sensing=sensing,
    )  # fmt: skip
    tails = "\n".join(f"--- {h}\n{run.log_tail(h)}" for h in run.returncodes)
    assert run.ok and all(rc == 0 for rc in run.returncodes.values()), (run.returncodes, tails)

    # the traffic crossed the links: every host sent and received through the bridge
    # or switch, and its kernel counted the same frames on eth0 (nothing went another way)
    c = run.counters
    assert c["write_errors"] == 0 and c["in_flight"] == 0, c
    steps = int(round(DURATION * 1000))
    for host, port in c["ports"].items():
        # every host publishes and receives at least one sample per lockstep step (the
        # exosystem host receives only /clock).  Fast DDS may pack several samples of a
        # writer into one datagram, so frames can be fewer than steps; each sample
        # still crosses as an RTPS DATA submessage of at least RTPS_DATA_MIN bytes
        assert port["bytes_rx"] >= steps * RTPS_DATA_MIN, (host, port)
        assert port["bytes_tx"] >= steps * RTPS_DATA_MIN, (host, port)
        kernel = run.links[host]
        assert kernel["tx_packets"] == pytest.approx(port["rx"], rel=0.01), (host, kernel, port)
        assert kernel["rx_packets"] == pytest.approx(port["tx"], rel=0.01), (host, kernel, port)
    if loss > 0:
        frames = c["forwarded"] + c["dropped"]
        assert 0.5 * loss * frames < c["dropped"] < 2 * loss * frames, c
    else:
        assert c["dropped"] == 0, c

    # and the run is the sampled reference simulation, every logged column to 1e-9
    _tool("formation_analyze", run.out / "bag", "--out", tmp_path / "analysis")
    assert_csv_close(tmp_path / "analysis" / "timeseries.csv", sampled_reference)


def test_hosts_started_with_formation_demo_only(sampled_reference, tmp_path):
    """Each host starts its share with ``formation_demo --only ... --discovery subnet``
    (a core host: recorder, exosystem, visualizer, supervisor; a host per robot) over
    a kernel bridge: every host's demo ends by itself with status 0, the traffic
    crossed the bridge, and the core host's own analysis is the sampled reference."""
    domain = 100 + os.getpid() % 50
    run = netfleet.run_fleet(
        SCENARIO, tmp_path / "run", mode="lockstep", duration=DURATION, domain=domain,
        timeout=240.0, profile="default", bridge=True, demo=True,
    )  # fmt: skip
    tails = "\n".join(f"--- {h}\n{run.log_tail(h)}" for h in run.returncodes)
    assert set(run.returncodes) == {"core", "robot_1", "robot_2", "robot_3", "robot_4"}
    assert run.ok and all(rc == 0 for rc in run.returncodes.values()), (run.returncodes, tails)
    steps = int(round(DURATION * 1000))
    for host, port in run.counters["ports"].items():
        assert port["bytes_rx"] >= steps * RTPS_DATA_MIN, (host, port)
        assert port["bytes_tx"] >= steps * RTPS_DATA_MIN, (host, port)
        kernel = run.links[host]
        assert kernel["tx_packets"] == pytest.approx(port["rx"], rel=0.01), (host, kernel, port)
    core = run.out / "core"
    assert "[demo] started robot" not in (run.out / "logs" / "core.out").read_text()
    assert_csv_close(core / "timeseries.csv", sampled_reference)
    robot_log = (run.out / "logs" / "robot_2.out").read_text()
    assert "[demo] the recorder runs on another host: no analysis here" in robot_log
