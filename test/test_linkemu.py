"""The forwarding of ``scripts/linkemu.py``'s switch, on socket pairs instead of TAP devices.

No root needed: each port is one end of a ``socketpair`` (datagrams, like frames
on a TAP fd), the test holds the host ends.  Checked: learning and flooding,
seeded loss of IPv4 frames only (ARP is never dropped), the one-way delay and
the order on a path, and that the counters add up.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import linkemu

BROADCAST = b"\xff" * 6
IPV4, ARP = b"\x08\x00", b"\x08\x06"


def _mac(i: int) -> bytes:
    return bytes([2, 0, 0, 0, 0, i])


def _frame(dst: bytes, src: bytes, kind: bytes = IPV4, payload: bytes = b"x") -> bytes:
    return dst + src + kind + payload


class Ports:
    """A running :class:`linkemu.Switch` over socket pairs; ``host[name]`` is the host end."""

    def __init__(self, names, **kwargs):
        self.pairs = {n: socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM) for n in names}
        for sw, host in self.pairs.values():
            sw.setblocking(False)
            host.settimeout(0.05)
        self.host = {n: p[1] for n, p in self.pairs.items()}
        self.switch = linkemu.Switch({n: p[0].fileno() for n, p in self.pairs.items()}, **kwargs)
        self.thread = threading.Thread(target=self.switch.run, args=(time.monotonic() + 60,))
        self.thread.start()

    def received(self, name: str, quiet: float = 0.3) -> list[bytes]:
        """Frames arriving at ``name`` until none came for ``quiet`` s."""
        out, last = [], time.monotonic()
        while time.monotonic() - last < quiet:
            try:
                out.append(self.host[name].recv(65536))
                last = time.monotonic()
            except TimeoutError:
                pass
        return out

    def close(self) -> None:
        self.switch.stop = True
        self.thread.join(5)
        for a, b in self.pairs.values():
            a.close()
            b.close()


@pytest.fixture
def ports(request):
    made = []

    def make(names=("a", "b", "c"), **kwargs):
        p = Ports(names, **kwargs)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def test_floods_broadcast_then_forwards_to_the_learned_port(ports):
    p = ports()
    p.host["a"].send(_frame(BROADCAST, _mac(1), ARP))
    assert len(p.received("b")) == 1 and len(p.received("c")) == 1
    assert p.received("a") == []  # never back to its sender
    p.host["b"].send(_frame(_mac(1), _mac(2), payload=b"to a"))
    assert [f[14:] for f in p.received("a")] == [b"to a"]
    assert p.received("c") == []  # a's MAC is known: not flooded
    c = p.switch.counters()
    assert c["forwarded"] == 3 and c["dropped"] == 0
    assert {n: (v["rx"], v["tx"]) for n, v in c["ports"].items()} == {
        "a": (1, 1),
        "b": (1, 1),
        "c": (0, 1),
    }


def _lossy_run(ports, seed: int) -> tuple[int, int, dict]:
    p = ports(("a", "b"), loss=0.1, seed=seed)
    p.host["b"].send(_frame(BROADCAST, _mac(2), ARP))  # b's MAC is learned
    p.received("a")
    got = []
    for i in range(2000):
        p.host["a"].send(_frame(_mac(2), _mac(1), IPV4, i.to_bytes(4, "big")))
        if i % 50 == 49:  # a few at a time: the receiving socket's buffer is small
            got += [int.from_bytes(f[14:], "big") for f in p.received("b", quiet=0.05)]
    got += [int.from_bytes(f[14:], "big") for f in p.received("b")]
    assert got == sorted(got)  # order kept
    arp = []
    for _ in range(4):  # ARP is forwarded like everything else but never dropped
        for _ in range(50):
            p.host["a"].send(_frame(_mac(2), _mac(1), ARP))
        arp += p.received("b", quiet=0.05)
    assert p.switch.counters()["write_errors"] == 0
    return len(got), len(arp), p.switch.counters()


def test_loss_is_seeded_and_hits_ipv4_only(ports):
    got, arp, c = _lossy_run(ports, seed=3)
    assert arp == 200
    assert c["dropped"] == 2000 - got and c["ports"]["b"]["dropped"] == c["dropped"]
    assert 120 < c["dropped"] < 280, c  # 10 % of 2000, ≈ 5 standard deviations
    again, _, c2 = _lossy_run(ports, seed=3)
    assert again == got and c2["dropped"] == c["dropped"]  # same seed, same draws


def test_one_way_delay_and_order(ports):
    delay = 0.05
    p = ports(("a", "b"), delay=delay)
    sent = {}
    for i in range(5):
        sent[i] = time.monotonic()
        p.host["a"].send(_frame(BROADCAST, _mac(1), IPV4, bytes([i])))
        time.sleep(0.01)
    arrivals = []
    while len(arrivals) < 5:
        frame = p.host["b"].recv(65536)
        arrivals.append((frame[14], time.monotonic()))
    assert [i for i, _ in arrivals] == list(range(5))
    for i, t in arrivals:
        assert t - sent[i] >= delay, (i, t - sent[i])
    assert p.switch.counters()["in_flight"] == 0


def test_switch_rejects_bad_parameters():
    with pytest.raises(ValueError):
        linkemu.Switch({}, delay=-1.0)
    with pytest.raises(ValueError):
        linkemu.Switch({}, loss=1.0)
