"""An honest analysis (issue #11, item 3): metrics.json says when a run ended before
its planned duration and why, when a robot's stream stops early, and when a process
restarted (stamps going back); the restarted segment is reported, not blended: the
analysed samples are exactly those of the undisturbed run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from run_bags import simulate, write_sim_bag

from formation_control.tools.analyze import main


@pytest.fixture(scope="module")
def sim():
    return simulate(3.0)


@pytest.fixture(scope="module")
def reference(sim, tmp_path_factory):
    sc, res = sim
    d = tmp_path_factory.mktemp("ref")
    write_sim_bag(d / "bag", sc, res)
    assert main([str(d / "bag"), "--out", str(d / "out")]) == 0
    return d / "out"


def _analyze(tmp_path, capsys, sc, res, **kw):
    write_sim_bag(tmp_path / "bag", sc, res, **kw)
    capsys.readouterr()
    assert main([str(tmp_path / "bag"), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    ts = np.loadtxt(tmp_path / "out" / "timeseries.csv", delimiter=",", skiprows=1)
    warnings = [ln for ln in out.splitlines() if "warning:" in ln]
    assert [w.split("warning: ", 1)[1] for w in warnings] == m["coverage"]["warnings"]
    return m, ts, out


def _ref(reference):
    m = json.loads((reference / "metrics.json").read_text())
    ts = np.loadtxt(reference / "timeseries.csv", delimiter=",", skiprows=1)
    return m, ts


def test_complete_run_has_no_warnings(reference):
    m, ts = _ref(reference)
    cov = m["coverage"]
    assert cov["complete"] and cov["warnings"] == [] and not cov["ended_early"]
    assert cov["finished"] and cov["planned_duration"] == 3.0 == cov["analysed_until"]
    assert len(ts) == 301


def test_aborted_run(sim, reference, tmp_path, capsys):
    sc, res = sim
    m, ts, out = _analyze(tmp_path, capsys, sc, res, until=1.17)
    cov = m["coverage"]
    assert cov["ended_early"] and not cov["finished"] and not cov["complete"]
    assert cov["planned_duration"] == 3.0 and cov["analysed_until"] == pytest.approx(1.17)
    assert m["duration"] == pytest.approx(1.17)
    (w,) = cov["warnings"]
    assert "ended before its planned duration" in w and "1.17 s of 3 s" in w
    assert "never announced 'finished'" in w and "last phase 'nominal'" in w
    np.testing.assert_array_equal(ts, _ref(reference)[1][: len(ts)])


def test_aborted_run_without_a_robots_last_estimates(sim, reference, tmp_path, capsys):
    # a robot killed between its control and its estimates of the last logged step
    sc, res = sim
    m, ts, out = _analyze(tmp_path, capsys, sc, res, until=1.17, estimates_until={"robot_2": 1.16})
    cov = m["coverage"]
    assert cov["ended_early"] and cov["analysed_until"] == pytest.approx(1.16)
    assert len(ts) == 117
    np.testing.assert_array_equal(ts, _ref(reference)[1][: len(ts)])


def test_robot_stream_stops_early(sim, reference, tmp_path, capsys):
    sc, res = sim
    m, ts, out = _analyze(tmp_path, capsys, sc, res, stop={"robot_3": 1.5})
    cov = m["coverage"]
    assert cov["ended_early"] and cov["finished"]
    assert cov["streams"]["robot_3"]["last_stamp"] == pytest.approx(1.5)
    assert cov["streams"]["robot_1"]["last_stamp"] == pytest.approx(3.0)
    assert any("robot_3's stream stops at 1.5 s" in w for w in cov["warnings"]), cov
    assert any("robot_3 stopped early" in w for w in cov["warnings"]), cov
    np.testing.assert_array_equal(ts, _ref(reference)[1][: len(ts)])
    assert len(ts) == 151


def test_restart_is_reported_not_blended(sim, reference, tmp_path, capsys):
    sc, res = sim
    m, ts, out = _analyze(tmp_path, capsys, sc, res, restart={"robot_2": 2.0})
    cov = m["coverage"]
    assert cov["segment_analysed"] == "first"
    segs = [s for s in cov["restarts"]["robot_2"] if s["topic"] == "/robot_2/odom"]
    spans = [(s["first_stamp"], s["last_stamp"]) for s in segs]
    np.testing.assert_allclose(spans, [(0.0, 2.0), (0.0, 0.99)], atol=1e-12)
    assert any("robot_2 restarted" in w and "first segment" in w for w in cov["warnings"])
    # not blended: every analysed sample equals the undisturbed run's
    ref_m, ref_ts = _ref(reference)
    assert len(ts) == 201
    np.testing.assert_array_equal(ts, ref_ts[:201])
    assert m["formation_error_final"] == ref_ts[200, 1]
    assert "robot_2" not in " ".join(w for w in cov["warnings"] if "stream stops" in w)


def test_demo_summary_prints_the_warnings(tmp_path, capsys):
    from formation_control.tools.demo import _coverage_lines

    (tmp_path / "metrics.json").write_text(
        json.dumps({"coverage": {"warnings": ["robot_3's stream stops at 1.5 s"]}})
    )
    _coverage_lines(tmp_path)
    assert "[demo] warning: robot_3's stream stops at 1.5 s" in capsys.readouterr().out
