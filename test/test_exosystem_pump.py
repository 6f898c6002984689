"""The exosystem's lockstep window in slices: its heartbeat keeps going, the run does not change.

A large fleet's first window is thousands of writes. Published in one callback they
kept the exosystem's heartbeat from going out for seconds on a loaded machine, and
the supervisor's watchdog aborted the run at step 0 ("exosystem silent for 2.0 s").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "paper_scenario.yaml"
DURATION = 1.0


def test_the_window_in_one_step_slices_lets_the_fleet_run_and_gives_the_reference(
    rclpy_module, monkeypatch
):
    """With a budget of no time, every callback publishes one step and leaves the rest to
    the next turn: the in-process lockstep run still equals ``simulate_sampled``, and
    other callbacks ran between the slices of the first window (the plants stepped
    before the exosystem had published it; in one callback they could not have)."""
    from formation_control.core.simulation import simulate_sampled
    from formation_control.nodes import exosystem
    from formation_control.nodes.inprocess import destroy, run_inprocess
    from formation_control.nodes.plant import PlantNode

    monkeypatch.setattr(exosystem, "PUMP_BUDGET", 0.0)
    events: list[tuple[str, int]] = []  # ("slice", exosystem's next step) / ("step", k)
    pump_more = exosystem.ExosystemNode._pump_more
    advance = PlantNode.advance

    def counted_more(self):
        events.append(("slice", self.k))
        pump_more(self)

    def counted_advance(self, *args):
        events.append(("step", self.k))
        advance(self, *args)

    monkeypatch.setattr(exosystem.ExosystemNode, "_pump_more", counted_more)
    monkeypatch.setattr(PlantNode, "advance", counted_advance)
    sc, nodes, _wall, ok = run_inprocess(str(SCENARIO), duration=DURATION, timeout=300)
    try:
        assert ok, "the run did not finish"
        K = int(round(DURATION * sc.rate))
        assert nodes["exosystem"].k == K + 1  # every step's disturbance went out
        slices = [k for what, k in events if what == "slice"]
        assert len(slices) >= 200  # the first window alone is 201 one-step slices
        first_step = next(i for i, (what, _) in enumerate(events) if what == "step")
        window_done = next(i for i, e in enumerate(events) if e == ("slice", 200))
        assert first_step < window_done
        ref = simulate_sampled(sc, sc.rate, DURATION)
        for i, rb in enumerate(sc.robots):
            p = nodes[f"{rb.name}/plant"].log
            c = nodes[f"{rb.name}/controller"].log
            assert np.abs(np.asarray(p["d"]) - ref.d[:, i]).max() < 1e-9
            assert np.abs(np.asarray(p["q"]) - ref.q[:, i]).max() < 1e-9
            assert np.abs(np.asarray(c["u"]) - ref.u[:, i]).max() < 1e-9
        assert all(n.dropped == 0 for n in nodes.values())
    finally:
        destroy(nodes)


def test_a_long_window_sends_the_heartbeat_between_its_slices(rclpy_module, monkeypatch):
    """The exosystem sends its status between slices when one is due (here: always),
    whether or not the executor ran the heartbeat's timer meanwhile: statuses with the
    steps of the first window (1..200) go out while it is published."""
    from formation_control.nodes import base, exosystem
    from formation_control.nodes.inprocess import destroy, run_inprocess

    monkeypatch.setattr(exosystem, "PUMP_BUDGET", 0.0)
    monkeypatch.setattr(base, "KEEP_ALIVE_PERIOD", 0.0)
    steps = []
    report = exosystem.ExosystemNode.report_status

    def counted(self):
        steps.append(self.k)
        report(self)

    monkeypatch.setattr(exosystem.ExosystemNode, "report_status", counted)
    _sc, nodes, _wall, ok = run_inprocess(str(SCENARIO), duration=0.3, timeout=300)
    try:
        assert ok, "the run did not finish"
        assert len([k for k in steps if 0 < k <= 200]) >= 150, steps[:20]
    finally:
        destroy(nodes)
