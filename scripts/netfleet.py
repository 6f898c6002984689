#!/usr/bin/env python3
"""Run the formation with every process on its own "host": a network namespace behind ``linkemu``.

One namespace per process (``recorder``, ``exosystem``, ``robot_1`` ..
``robot_n``, ``supervisor``), joined by the user-space switch of
``scripts/linkemu.py`` (one-way delay, seeded loss, packet counters) or by a
kernel bridge (``--bridge``).  The
installed executables are started directly, as on separate machines, with the
parameters ``formation_demo`` gives them, and with

    ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET   (multicast discovery on the links)
    FASTDDS_BUILTIN_TRANSPORTS=UDPv4       (no shared memory between the "hosts")

With ``--demo`` the hosts are a core host (recorder, exosystem, visualizer,
supervisor) and one per robot, each running ``formation_demo --only <its share>
--discovery subnet``, as a user would on separate machines.

The run ends when the supervisor and the recorder have exited (the rest get
SIGINT); the switch is stopped then and its counters read.  The lockstep rate
is taken from the supervisor's own log: the time between its "graph complete"
and "phase finished" lines.  Needs root.

    sudo -E python3 scripts/netfleet.py --mode lockstep --duration 3 --delay-ms 2 --loss 0.01 \\
        --out /tmp/fleet
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "FleetRun",
    "fleet_processes",
    "namespaces_available",
    "run_fleet",
    "demo_commands",
    "fleet_commands",
    "profile_path",
    "main",
]

HERE = Path(__file__).resolve().parent
LINKEMU = HERE / "linkemu.py"
LINKS_PROFILE = "fastdds_profile_links.xml"
LINKS_LOCKSTEP_PROFILE = "fastdds_profile_links_lockstep.xml"
GRACE = 3.0  # s between SIGINT and SIGKILL of the remaining processes
_LOG_TIME = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*supervisor[^\]]*\]: (.*)")


def namespaces_available() -> str | None:
    """``None`` when this process may build namespaces and TAPs, else the reason it may not."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns, /dev/net/tun)"
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    if not os.access("/dev/net/tun", os.R_OK | os.W_OK):
        return "/dev/net/tun is not available"
    probe = f"fclinkprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def profile_path(profile: str) -> str:
    """The Fast DDS profile file of ``"default"``, ``"links"``, ``"links-lockstep"`` or a path."""
    from formation_control.nodes.common import FASTDDS_PROFILE

    named = {
        "default": FASTDDS_PROFILE,
        "links": FASTDDS_PROFILE.with_name(LINKS_PROFILE),
        "links-lockstep": FASTDDS_PROFILE.with_name(LINKS_LOCKSTEP_PROFILE),
    }
    return str(named.get(profile, profile))


def fleet_processes(
    scenario: Path, robots: list[str], mode: str, rate: float, duration: float,
    bag: Path | None, edge_sensing: str = "positive_end",
) -> list:  # fmt: skip
    """The run's processes (:func:`formation_control.contract.processes.run_processes`, as
    ``formation_demo`` starts them) without the visualizer: one host each."""
    from formation_control.contract.processes import run_processes

    # the 3D view is not part of the exchange the links are measured on
    return run_processes(
        scenario, robots, mode, rate, duration, bag, visualize=False, edge_sensing=edge_sensing
    )


CORE_HOST = "core"  # with demo=True: the host of everything but the robots


def demo_commands(
    scenario: Path,
    robots: list[str],
    mode: str,
    rate: float,
    duration: float,
    out: Path,
    edge_sensing: str = "positive_end",
) -> dict[str, list[str]]:
    """``{host: argv}`` of a run on hosts that each start their share with
    ``formation_demo --only ... --discovery subnet``: the core host (recorder,
    exosystem, visualizer, supervisor; its bag and analysis in ``out/core``) and one
    host per robot (``out/<robot>``)."""
    from formation_control.tools.process_group import executable

    common = ["--scenario", str(scenario), "--mode", mode, "--rate", repr(float(rate))]
    common += ["--duration", repr(float(duration)), "--discovery", "subnet", "--quiet"]
    common += ["--edge-sensing", edge_sensing]
    shares = {CORE_HOST: "recorder,exosystem,visualizer,supervisor", **{r: r for r in robots}}
    return {
        host: executable("formation_demo") + common + ["--only", only, "--out", str(out / host)]
        for host, only in shares.items()
    }


def fleet_commands(
    scenario: Path, robots: list[str], mode: str, rate: float, duration: float,
    bag: Path | None, edge_sensing: str = "positive_end",
) -> dict[str, list[str]]:  # fmt: skip
    """``{host: argv}`` of a run: what ``formation_demo`` starts, in its order."""
    from formation_control.contract.processes import ros_arguments
    from formation_control.tools.process_group import executable

    return {
        p.name: executable(p.executable) + ros_arguments(p)
        for p in fleet_processes(scenario, robots, mode, rate, duration, bag, edge_sensing)
    }


@dataclass
class FleetRun:
    """What a run left: return codes, the switch's counters, the supervisor's timing."""

    out: Path
    returncodes: dict[str, int | None] = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    hosts: dict = field(default_factory=dict)
    links: dict = field(default_factory=dict)  # {host: eth0 counters of its kernel}
    graph_complete: float | None = None  # supervisor log time [s]
    finished: float | None = None
    duration: float = 0.0
    timed_out: bool = False

    required: tuple[str, ...] = ("supervisor",)  # the processes the run waits for

    @property
    def ok(self) -> bool:
        return not self.timed_out and all(self.returncodes.get(n, 0) == 0 for n in self.required)

    @property
    def rtf(self) -> float | None:
        """Simulated seconds per wall second, graph complete to finished."""
        if self.graph_complete is None or self.finished is None:
            return None
        return self.duration / max(self.finished - self.graph_complete, 1e-9)

    def log_tail(self, name: str, n: int = 5) -> str:
        lines: list[str] = []
        for ext in ("err", "out"):
            p = self.out / "logs" / f"{name}.{ext}"
            if p.is_file():
                lines += [ln for ln in p.read_text(errors="replace").splitlines() if ln.strip()]
        return "\n".join(lines[-n:])


def _batch() -> None:
    """Child side: like ``formation_demo``'s lockstep children, SCHED_BATCH (and die with us)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except Exception:
        pass
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def _supervisor_times(run: FleetRun) -> None:
    for ext in ("err", "out"):
        p = run.out / "logs" / f"supervisor.{ext}"
        if not p.is_file():
            continue
        for line in p.read_text(errors="replace").splitlines():
            m = _LOG_TIME.search(line)
            if not m:
                continue
            if m.group(2).startswith("graph complete"):
                run.graph_complete = float(m.group(1))
            elif m.group(2).startswith("phase finished"):
                run.finished = float(m.group(1))


def _link_counters(netns: str) -> dict:
    """The kernel's packet counters of a host's ``eth0`` (``ip -s -j link``)."""
    proc = subprocess.run(
        ["ip", "-n", netns, "-s", "-j", "link", "show", "eth0"], capture_output=True, text=True
    )
    try:
        stats = json.loads(proc.stdout)[0]["stats64"]
    except (ValueError, IndexError, KeyError):
        return {}
    return {"rx_packets": stats["rx"]["packets"], "tx_packets": stats["tx"]["packets"]}


def _stop(procs: dict[str, subprocess.Popen], grace: float) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    end = time.monotonic() + grace
    while time.monotonic() < end and any(p.poll() is None for p in procs.values()):
        time.sleep(0.05)
    for p in procs.values():
        if p.poll() is None:
            p.kill()
        p.wait()


def run_fleet(
    scenario: Path,
    out: Path,
    mode: str = "lockstep",
    rate: float | None = None,
    duration: float = 3.0,
    delay: float = 0.0,
    loss: float = 0.0,
    seed: int = 0,
    domain: int = 0,
    record: bool = True,
    timeout: float = 300.0,
    profile: str | None = None,
    bridge: bool = False,
    demo: bool = False,
    edge_sensing: str = "positive_end",
) -> FleetRun:
    """One run across namespaces; ``delay`` [s] one-way, ``loss`` per frame copy.

    ``profile``: ``"default"`` (the package's profile), ``"links"``
    (``fastdds_profile_links.xml``), ``"links-lockstep"``
    (``fastdds_profile_links_lockstep.xml``) or a file, given to every process as
    ``FASTRTPS_DEFAULT_PROFILES_FILE``; ``None`` leaves the environment as it is.
    ``bridge``: a kernel bridge instead of the user-space switch (no delay, no loss).
    ``demo``: the hosts of :func:`demo_commands` (``formation_demo --only``, which sets
    the discovery range itself) instead of one host per process; the bag and the
    analysis are then ``out/core/``.  ``edge_sensing``: every node's parameter
    (``contract.topics.EDGE_SENSING``).

    Raises ``OSError`` when the network cannot be built.  The bag is ``out/bag``,
    the processes' output ``out/logs/<host>.{out,err}``.
    """
    from formation_control.core.scenario import load_scenario

    sc = load_scenario(scenario)
    rate = float(rate or sc.rate)
    out = Path(out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    robots = [r.name for r in sc.robots]
    bag = out / "bag" if record else None
    where = (Path(scenario).resolve(), robots, mode, rate, duration, bag)
    if demo:
        cmds = demo_commands(*where[:5], out, edge_sensing)
        required = tuple(cmds)  # every host's demo ends by itself
    else:
        cmds = fleet_commands(*where, edge_sensing)
        required = tuple(p.name for p in fleet_processes(*where, edge_sensing) if p.required)
    run = FleetRun(out=out, duration=duration, required=required)
    if bridge and (delay or loss):
        raise ValueError("a bridge has no delay or loss")
    link = ["--bridge"] if bridge else ["--delay-ms", repr(delay * 1e3), "--loss", repr(loss)]
    switch = subprocess.Popen(
        [sys.executable, str(LINKEMU), "--hosts", ",".join(cmds), *link, "--seed", str(seed)]
        + ["--duration", repr(timeout + 30.0), "--counters", str(out / "counters.json")]
        + ["--cleanup-stale"],  # namespaces of emulators that were SIGKILLed
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = switch.stdout.readline()
    if not line.startswith("ready "):
        switch.wait(timeout=10)
        raise OSError(f"linkemu did not start: {switch.stderr.read().strip() or line.strip()}")
    run.hosts = json.loads(line.split(" ", 1)[1])["hosts"]
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
        FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
        PYTHONUNBUFFERED="1",
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
    )
    env.pop("ROS_STATIC_PEERS", None)
    if demo:
        env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE")  # --discovery subnet sets it
    if profile is not None:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = profile_path(profile)
    procs: dict[str, subprocess.Popen] = {}
    files = []
    try:
        for host, argv in cmds.items():
            fo = open(out / "logs" / f"{host}.out", "wb")
            fe = open(out / "logs" / f"{host}.err", "wb")
            files += [fo, fe]
            procs[host] = subprocess.Popen(
                ["ip", "netns", "exec", run.hosts[host]["netns"]] + argv,
                stdin=subprocess.DEVNULL,
                stdout=fo,
                stderr=fe,
                env=env,
                preexec_fn=_batch if mode == "lockstep" else None,
            )
        waited = [procs[n] for n in required]
        end = time.monotonic() + timeout
        while any(p.poll() is None for p in waited):
            if time.monotonic() > end:
                run.timed_out = True
                break
            if any(p.poll() not in (None, 0) for p in procs.values()):
                break  # a process failed: the fleet cannot finish
            time.sleep(0.1)
        _stop({n: p for n, p in procs.items() if p not in waited}, GRACE)
        _stop(procs, GRACE)
        run.links = {h: _link_counters(v["netns"]) for h, v in run.hosts.items()}
    finally:
        _stop(procs, 0.5)
        for f in files:
            f.close()
        if switch.poll() is None:
            switch.send_signal(signal.SIGTERM)
        try:
            tail, _ = switch.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            switch.kill()
            tail, _ = switch.communicate()
    run.returncodes = {n: p.returncode for n, p in procs.items()}
    for ln in tail.splitlines():
        if ln.startswith("counters "):
            run.counters = json.loads(ln.split(" ", 1)[1])
    _supervisor_times(run)
    return run


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage block
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def main(argv=None) -> int:
    p = _Parser(prog="netfleet", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", type=Path, default=HERE.parent / "config" / "paper_scenario.yaml")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--rate", type=float, default=None)
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument(
        "--profile", default=None, help="default, links, links-lockstep or a Fast DDS XML file"
    )
    p.add_argument("--bridge", action="store_true", help="kernel bridge, no delay/loss")
    p.add_argument(
        "--edge-sensing",
        choices=("positive_end", "both_ends"),
        default="positive_end",
        help="who computes z_l for the controllers (every node's parameter edge_sensing)",
    )
    p.add_argument(
        "--demo",
        action="store_true",
        help="per host formation_demo --only (a core host + one per robot)",
    )
    a = p.parse_args(argv)
    reason = namespaces_available()
    if reason:
        print(f"netfleet: {reason}", file=sys.stderr)
        return 2
    try:
        run = run_fleet(
            a.scenario, a.out, a.mode, a.rate, a.duration, a.delay_ms * 1e-3, a.loss, a.seed,
            a.domain, timeout=a.timeout, profile=a.profile, bridge=a.bridge, demo=a.demo,
            edge_sensing=a.edge_sensing,
        )  # fmt: skip
    except KeyboardInterrupt:  # the processes and the network are gone already (finally)
        return 130
    except OSError as exc:
        print(f"netfleet: {exc}", file=sys.stderr)
        return 1
    c = run.counters
    rtf = f"{run.rtf:.3f}" if run.rtf is not None else "n/a"
    print(
        f"netfleet: {'ok' if run.ok else 'FAILED'} rc={run.returncodes} RTF={rtf} "
        f"forwarded={c.get('forwarded')} dropped={c.get('dropped')}"
    )
    return 0 if run.ok else 1


if __name__ == "__main__":
    sys.exit(main())
