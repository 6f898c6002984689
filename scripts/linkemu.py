#!/usr/bin/env python3
"""A user-space Ethernet switch between network namespaces, with one-way delay and random loss.

This kernel has no ``tc netem``; this stands in for it in tests and benchmarks
(issue #13).  It needs root (``ip netns``, ``/dev/net/tun``); stdlib only.

Topology, for hosts ``h_1 .. h_n``::

    namespace <prefix>-h_1          namespace <prefix>-h_n
      lo, eth0 10.213.0.1/24   ...    lo, eth0 10.213.0.n/24
        |  (a TAP device)                 |
        +------ this process: one fd per TAP, a learning switch ------+

Each host gets a namespace with ``lo`` and one TAP device (renamed ``eth0``,
address ``10.213.0.<i>/24``, a route for ``224.0.0.0/4`` so multicast, i.e.
Fast DDS's SPDP discovery on 239.255.0.1, leaves through it; IPv6 off).  The
TAPs are created by this process, which keeps their file descriptors: every
frame a host sends is read here and written into the TAP of the destination
host (learned source MACs; broadcast, multicast and unknown destinations go to
every other port).  A TAP without offloads hands over complete frames with
their checksums, so nothing is recomputed.

Link model, per forwarded copy of an IPv4 frame: dropped with probability
``loss`` (one seeded :class:`random.Random`; each port a multicast frame is
flooded to draws on its own), otherwise delivered ``delay`` seconds after it
was read (FIFO, so the order on every path is kept; select() timeouts have
microsecond resolution).  ARP frames are delayed but never dropped (a lost ARP
reply would cost a 1 s kernel retry, which is not what a lossy link means).
The delay is one-way host-to-host; a round trip is ``2 * delay``.

The process is bounded: it stops by itself after ``--duration`` s, on SIGINT
or SIGTERM, and when its parent dies (``PR_SET_PDEATHSIG``), and always removes
its namespaces (closing the fds removes the TAPs).  Stale namespaces of an
emulator that was SIGKILLed are removed by ``--cleanup-stale``.

``--bridge`` builds the kernel's version instead, for runs without delay or
loss: a namespace ``<prefix>-switch`` with a bridge and one veth pair per host
(``eth0`` in the host, the same addresses); the counters are then the bridge
ports' kernel counters, and this process only waits and cleans up.

Protocol with the caller: once the network is up, one line on stdout::

    ready {"hosts": {"h_1": {"netns": "...", "address": "10.213.0.1"}, ...}}

and at exit one line ``counters {...}`` (JSON: per port ``rx`` frames read
from that host, ``tx`` frames delivered to it, ``dropped`` lost on the way to
it, ``bytes_rx``/``bytes_tx``; totals ``forwarded``, ``dropped``,
``write_errors``, ``cpu_s``; the link parameters), also written to ``--counters FILE``.
Processes are run in a host with ``ip netns exec <netns> <command>``.

    sudo python3 scripts/linkemu.py --hosts a,b,c --delay-ms 2 --loss 0.01 --duration 60
"""

from __future__ import annotations

import argparse
import collections
import fcntl
import json
import os
import random
import re
import select
import signal
import struct
import subprocess
import sys
import time

__all__ = [
    "Switch",
    "create_network",
    "create_bridge",
    "bridge_counters",
    "remove_namespaces",
    "cleanup_stale",
    "main",
]

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
SUBNET = "10.213.0"
NS_PREFIX = "fclink"  # namespaces are <NS_PREFIX><pid>-<host>
ETH_IPV4 = b"\x08\x00"


def _ip(*args: str, netns: str | None = None) -> None:
    cmd = ["ip"] + (["-n", netns] if netns else []) + list(args)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise OSError(f"{' '.join(cmd)}: {proc.stderr.strip()}")


def _open_tap(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    try:
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    except OSError:
        os.close(fd)
        raise
    return fd


def _configure_host(ns: str, i: int) -> None:
    """``lo`` and ``eth0`` up, ``eth0`` = 10.213.0.<i>/24 with the multicast route, no IPv6."""
    subprocess.run(
        ["ip", "netns", "exec", ns, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1"],
        capture_output=True,
    )
    _ip("link", "set", "lo", "up", netns=ns)
    _ip("addr", "add", f"{SUBNET}.{i}/24", "dev", "eth0", netns=ns)
    _ip("link", "set", "eth0", "up", netns=ns)
    _ip("route", "add", "224.0.0.0/4", "dev", "eth0", netns=ns)


def create_network(hosts: list[str], prefix: str) -> tuple[dict[str, int], dict[str, dict]]:
    """One namespace and TAP per host; returns ``({host: tap fd}, {host: {netns, address}})``.

    On failure everything created so far is removed and the OSError re-raised.
    """
    fds: dict[str, int] = {}
    info: dict[str, dict] = {}
    try:
        for i, host in enumerate(hosts, start=1):
            ns = f"{prefix}-{host}"
            tap = f"{prefix[-9:]}t{i}"[-15:]
            _ip("netns", "add", ns)
            info[host] = {"netns": ns, "address": f"{SUBNET}.{i}"}
            fds[host] = _open_tap(tap)
            _ip("link", "set", tap, "netns", ns)
            _ip("link", "set", tap, "name", "eth0", netns=ns)
            _configure_host(ns, i)
    except OSError:
        for fd in fds.values():
            os.close(fd)
        remove_namespaces([v["netns"] for v in info.values()])
        raise
    return fds, info


def create_bridge(hosts: list[str], prefix: str) -> dict[str, dict]:
    """The kernel alternative: veth pairs into a bridge in ``<prefix>-switch`` (no delay, loss).

    Returns ``{host: {netns, address, port}}``; ``port`` is the veth end on the bridge.
    """
    info: dict[str, dict] = {}
    sw = f"{prefix}-switch"
    try:
        _ip("netns", "add", sw)
        _ip("link", "add", "br0", "type", "bridge", "mcast_snooping", "0", netns=sw)
        _ip("link", "set", "br0", "up", netns=sw)
        for i, host in enumerate(hosts, start=1):
            ns = f"{prefix}-{host}"
            _ip("netns", "add", ns)
            info[host] = {"netns": ns, "address": f"{SUBNET}.{i}", "port": f"p{i}"}
            _ip("link", "add", f"p{i}", "type", "veth", "peer", "name", "eth0", "netns", ns,
                netns=sw)  # fmt: skip
            _ip("link", "set", f"p{i}", "master", "br0", "up", netns=sw)
            _configure_host(ns, i)
    except OSError:
        remove_namespaces([sw] + [v["netns"] for v in info.values()])
        raise
    return info


def bridge_counters(prefix: str, info: dict[str, dict]) -> dict:
    """:meth:`Switch.counters` of a bridge, from its ports' kernel counters."""
    ports = {}
    for host, v in info.items():
        proc = subprocess.run(
            ["ip", "-n", f"{prefix}-switch", "-s", "-j", "link", "show", v["port"]],
            capture_output=True,
            text=True,
        )
        st = json.loads(proc.stdout)[0]["stats64"]
        ports[host] = {
            "rx": st["rx"]["packets"],
            "tx": st["tx"]["packets"],
            "dropped": st["tx"]["dropped"],
            "bytes_rx": st["rx"]["bytes"],
            "bytes_tx": st["tx"]["bytes"],
        }
    return {
        "bridge": True,
        "delay_s": 0.0,
        "loss": 0.0,
        "forwarded": sum(p["tx"] for p in ports.values()),
        "dropped": sum(p["dropped"] for p in ports.values()),
        "write_errors": 0,
        "in_flight": 0,
        "cpu_s": 0.0,
        "ports": ports,
    }


def remove_namespaces(names: list[str]) -> None:
    for ns in names:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _emulator_alive(pid: int) -> bool:
    """Is ``pid`` a running (not zombie) linkemu process?"""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            cmdline = fh.read()
    except OSError:
        return False
    return state not in ("Z", "X") and b"linkemu" in cmdline


def cleanup_stale() -> list[str]:
    """Remove ``<NS_PREFIX><pid>-*`` namespaces whose emulator process is gone."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    stale = []
    for line in out.splitlines():
        m = re.match(rf"({NS_PREFIX}(\d+)-\S+)", line.strip())
        if m and not _emulator_alive(int(m.group(2))):
            stale.append(m.group(1))
    remove_namespaces(stale)
    return stale


class Switch:
    """The forwarding loop over TAP fds (learning switch, delay, loss, counters).

    ``ports`` maps a port name to a non-blocking TAP fd.  :meth:`run` returns
    when ``deadline`` (``time.monotonic()``) passes or :attr:`stop` is set.
    """

    def __init__(self, ports: dict[str, int], delay: float = 0.0, loss: float = 0.0, seed: int = 0):
        if delay < 0 or not 0.0 <= loss < 1.0:
            raise ValueError("delay must be >= 0 and loss in [0, 1)")
        self.ports = dict(ports)
        self.delay = float(delay)
        self.loss = float(loss)
        self.rng = random.Random(seed)
        self.seed = seed
        self.stop = False
        self.macs: dict[bytes, str] = {}
        self.queue: collections.deque = collections.deque()  # (due, port, frame)
        self.count = {
            p: {"rx": 0, "tx": 0, "dropped": 0, "bytes_rx": 0, "bytes_tx": 0} for p in self.ports
        }
        self.write_errors = 0

    def _deliver(self, port: str, frame: bytes) -> None:
        try:
            os.write(self.ports[port], frame)
        except OSError:  # the host's queue is full or its device went down
            self.write_errors += 1
            return
        c = self.count[port]
        c["tx"] += 1
        c["bytes_tx"] += len(frame)

    def _ingress(self, src: str, frame: bytes, now: float) -> None:
        c = self.count[src]
        c["rx"] += 1
        c["bytes_rx"] += len(frame)
        if len(frame) < 14:
            return
        self.macs[frame[6:12]] = src
        dst = frame[0:6]
        if dst[0] & 1 or dst not in self.macs:
            out = [p for p in self.ports if p != src]
        else:
            out = [self.macs[dst]]
            if out[0] == src:
                return
        lossy = self.loss > 0.0 and frame[12:14] == ETH_IPV4
        due = now + self.delay
        for port in out:
            if lossy and self.rng.random() < self.loss:
                self.count[port]["dropped"] += 1
            elif self.delay == 0.0:
                self._deliver(port, frame)
            else:
                self.queue.append((due, port, frame))

    def run(self, deadline: float) -> None:
        by_fd = {fd: name for name, fd in self.ports.items()}
        fds = list(by_fd)
        queue = self.queue
        while not self.stop:
            now = time.monotonic()
            while queue and queue[0][0] <= now:
                _, port, frame = queue.popleft()
                self._deliver(port, frame)
            if now >= deadline:
                break
            timeout = min(0.2, deadline - now)
            if queue:
                timeout = min(timeout, max(0.0, queue[0][0] - now))
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except InterruptedError:
                continue
            now = time.monotonic()
            for fd in ready:
                src = by_fd[fd]
                for _ in range(64):  # drain, but let the delay queue in between
                    try:
                        frame = os.read(fd, 65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    self._ingress(src, frame, now)

    def drain(self) -> None:
        """Deliver the frames still on the wire (each at its due time, at most one delay
        from now): frames a host sent before the switch stopped are not lost, as on a
        real link (the last ones are often the participants' goodbyes)."""
        while self.queue:
            due, port, frame = self.queue.popleft()
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._deliver(port, frame)

    def counters(self) -> dict:
        forwarded = sum(c["tx"] for c in self.count.values())
        dropped = sum(c["dropped"] for c in self.count.values())
        return {
            "delay_s": self.delay,
            "loss": self.loss,
            "seed": self.seed,
            "forwarded": forwarded,
            "dropped": dropped,
            "write_errors": self.write_errors,
            "in_flight": len(self.queue),
            "cpu_s": round(time.process_time(), 3),  # this process's CPU: is the switch saturated?
            "ports": self.count,
        }


def _parent_death_signal() -> None:
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage block
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _args(argv):
    p = _Parser(prog="linkemu", description=__doc__.split("\n\n")[0])
    p.add_argument("--hosts", default="", help="comma-separated host names (namespaces)")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay [ms] (default 0)")
    p.add_argument("--loss", type=float, default=0.0, help="loss probability per frame copy")
    p.add_argument("--seed", type=int, default=0, help="seed of the loss draws")
    p.add_argument("--duration", type=float, default=600.0, help="stop after this many s")
    p.add_argument("--prefix", default=None, help=f"namespace prefix (default {NS_PREFIX}<pid>)")
    p.add_argument("--bridge", action="store_true", help="a kernel bridge instead (no delay/loss)")
    p.add_argument("--counters", default=None, help="also write the final counters to this file")
    p.add_argument("--cleanup-stale", action="store_true", help="remove namespaces of dead runs")
    a = p.parse_args(argv)
    a.hosts = [h for h in a.hosts.split(",") if h]
    if a.bridge and (a.delay_ms or a.loss):
        p.error("--bridge has no delay or loss")
    if a.delay_ms < 0 or not 0.0 <= a.loss < 1.0 or a.duration <= 0:
        p.error("need --delay-ms >= 0, 0 <= --loss < 1, --duration > 0")
    if len(a.hosts) > 250 or any(not re.fullmatch(r"[A-Za-z0-9_]{1,40}", h) for h in a.hosts):
        p.error("--hosts: up to 250 names of letters, digits and '_'")
    if not a.hosts and not a.cleanup_stale:
        p.error("--hosts is required")
    return a


def main(argv=None) -> int:
    a = _args(argv)
    if a.cleanup_stale:
        for ns in cleanup_stale():
            print(f"linkemu: removed stale namespace {ns}", file=sys.stderr)
        if not a.hosts:
            return 0
    _parent_death_signal()
    deadline = time.monotonic() + a.duration
    prefix = a.prefix or f"{NS_PREFIX}{os.getpid()}"
    switch = None

    def on_signal(signum, frame):
        if switch is not None:
            switch.stop = True
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if a.bridge:
        return _run_bridge(a, prefix, deadline)
    try:
        fds, info = create_network(a.hosts, prefix)
    except OSError as exc:
        print(f"linkemu: cannot build the network: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    try:
        switch = Switch(fds, delay=a.delay_ms * 1e-3, loss=a.loss, seed=a.seed)
        print("ready " + json.dumps({"hosts": info}), flush=True)
        switch.run(deadline)
        switch.drain()
    finally:
        for fd in fds.values():
            os.close(fd)
        remove_namespaces([v["netns"] for v in info.values()])
    _report(a, switch.counters())
    return 0


def _run_bridge(a, prefix: str, deadline: float) -> int:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    try:
        info = create_bridge(a.hosts, prefix)
    except OSError as exc:
        print(f"linkemu: cannot build the network: {exc}", file=sys.stderr)
        return 1
    try:
        print("ready " + json.dumps({"hosts": info}), flush=True)
        while not stop and time.monotonic() < deadline:
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
        counters = bridge_counters(prefix, info)
    finally:
        remove_namespaces([f"{prefix}-switch"] + [v["netns"] for v in info.values()])
    _report(a, counters)
    return 0


def _report(a, counters: dict) -> None:
    text = json.dumps(counters)
    if a.counters:
        with open(a.counters, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    print("counters " + text, flush=True)


if __name__ == "__main__":
    sys.exit(main())
