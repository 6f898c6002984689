"""``formation_analyze``: redraw Figure 2 from a recorded bag, without re-running.

    formation_analyze BAG --out DIR [--scenario FILE]

Reads the bag (MCAP or sqlite3) with ``rosbags``, takes the robots' states,
inputs and disturbances at the logged samples (every ``rate/log_rate`` steps,
by header stamp), rebuilds ``‖Z‖``, ``‖z̃‖`` and ``‖u + d‖`` with the same
core functions as ``formation_sim``, and writes ``timeseries.csv``,
``metrics.json``, ``figure2.png`` and ``paths.png`` into DIR.

The scenario comes from the bag itself (the supervisor's ``/formation/schedule``
message carries the scenario file's text) unless ``--scenario`` is given.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..bag.reader import BagError, foreign_publishers, read_run
from ..bag.recovery import RecoveryError, bag_problem, recover_bag
from ..contract.timing import step_indices
from ..core.outputs import write_outputs
from ..core.scenario import Scenario, ScenarioError, load_scenario, parse_scenario_text
from ..core.simulation import Result
from .checks import bag_path_problem, output_dir_problem
from .coverage import coverage, first_segment

__all__ = ["analyze", "result_from_run", "main"]


def _schedule(run: dict) -> dict:
    if not run.get("schedule"):
        return {}
    try:
        return json.loads(run["schedule"][-1][1])
    except (TypeError, ValueError):
        raise BagError("the bag's /formation/schedule message is not valid JSON") from None


def scenario_from_run(run: dict) -> Scenario:
    sched = _schedule(run)
    text = sched.get("scenario_yaml")
    if not text:
        raise BagError(
            f"bag {run['path']} lacks the scenario (no /formation/schedule with scenario_yaml); "
            "pass --scenario FILE"
        )
    try:
        return parse_scenario_text(text, sched.get("scenario_path", "<bag>"))
    except ScenarioError as err:
        raise BagError(f"the scenario stored in bag {run['path']} is invalid: {err}") from None


def _at_steps(t: np.ndarray, values: np.ndarray, steps: np.ndarray, rate: float, what: str):
    k = step_indices(t, rate)
    index = {int(s): j for j, s in enumerate(k)}
    missing = [int(s) for s in steps if int(s) not in index]
    if missing:
        raise BagError(
            f"{what}: {len(missing)} logged samples missing (first at t = {missing[0] / rate:g} s)"
        )
    return values[[index[int(s)] for s in steps]]


def _held(t: np.ndarray, values: np.ndarray, t_grid: np.ndarray, what: str):
    """Zero-order hold: the latest sample at or before each grid time (real-time runs)."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        raise BagError(f"{what}: no messages")
    order = np.argsort(t, kind="stable")
    t, values = t[order], np.asarray(values)[order]
    idx = np.searchsorted(t, t_grid + 1e-12, side="right") - 1
    return values[np.clip(idx, 0, t.size - 1)]


def result_from_run(run: dict, scenario: Scenario) -> Result:
    """Build a :class:`Result` at the logged samples from :func:`read_run`'s output.

    Lockstep bags hold every step, so each logged sample is taken at exactly its
    step (a missing one is an error).  Real-time bags are sampled on their own
    timers; there every logged sample holds the latest message at or before it.
    """
    sched = _schedule(run)
    if sched.get("mode") == "realtime":
        return _result_realtime(run, scenario, sched)
    rate = float(sched.get("rate", scenario.rate))
    every = int(round(rate / scenario.log_rate))
    names = [r.name for r in scenario.robots]
    robots = run["robot"]
    # the last step every robot's odom, control and disturbance reached (a run that
    # ended early, e.g. a robot killed between its odom and its control, ends there)
    t_end = min(
        float(robots[n][key].max()) if robots[n][key].size else 0.0
        for n in names
        for key in ("t_odom", "t_u", "t_d")
    )
    n_log = int(np.floor(t_end * scenario.log_rate + 1e-9))
    # ... and the last logged step whose estimates every controller published (a robot
    # killed between its control and its estimates of a logged step)
    n_log = min([n_log, *(max(len(robots[n]["xi_hat"]) - 1, 0) for n in names)])
    steps = np.arange(n_log + 1) * every
    t = steps / rate

    def sample(name, r, key_t, key_v, topic):
        return _at_steps(r[key_t], r[key_v], steps, rate, f"/{name}/{topic}")

    def estimates(name, spec, r):
        est = np.asarray(r["xi_hat"])
        p = spec.parametrization.size
        if est.ndim != 2 or est.shape[1] != p:
            raise BagError(f"/{name}/estimates: expected {p} estimates per message")
        if est.shape[0] < n_log + 1:
            raise BagError(
                f"/{name}/estimates: {est.shape[0]} messages, {n_log + 1} logged samples expected"
            )
        return est[: n_log + 1]

    return _build(run, scenario, sched, t, rate, sample, estimates)


def _result_realtime(run: dict, scenario: Scenario, sched: dict) -> Result:
    rate = float(sched.get("rate", scenario.rate))
    robots = run["robot"]
    t_end = min(float(robots[r.name]["t_odom"].max()) for r in scenario.robots)
    t = np.arange(int(np.floor(t_end * scenario.log_rate + 1e-9)) + 1) / scenario.log_rate

    def sample(name, r, key_t, key_v, topic):
        return _held(r[key_t], r[key_v], t, f"/{name}/{topic}")

    def estimates(name, spec, r):
        return _held(r["t_est"], r["xi_hat"], t, f"/{name}/estimates")

    return _build(run, scenario, sched, t, rate, sample, estimates)


def _build(run, scenario, sched, t, rate, sample, estimates) -> Result:
    """Assemble the :class:`Result`; ``sample``/``estimates`` pick the logged samples."""
    q, nu, u, d, xi_hat, freq, xi_true = [], [], [], [], [], [], []
    mis = t >= scenario.schedule.mismatch_time - 1e-12
    for spec in scenario.robots:
        n, r = spec.name, run["robot"][spec.name]
        qi = np.array(sample(n, r, "t_odom", "q", "odom"))
        # the odometry carries φ as a quaternion (yaw in (-π, π]); the plant's φ is
        # continuous, so unwrap it along the samples (only cos φ, sin φ enter the math)
        qi[:, 2] = np.unwrap(qi[:, 2], period=2 * np.pi)
        q.append(qi)
        nu.append(sample(n, r, "t_odom", "nu", "odom"))
        u.append(sample(n, r, "t_u", "u", "control"))
        d.append(sample(n, r, "t_d", "d", "disturbance"))
        xi_hat.append(estimates(n, spec, r))
        f_nom, f_true = spec.true_frequencies(False), spec.true_frequencies(True)
        freq.append(np.where(mis[:, None], f_true, f_nom))
        xi_true.append(
            np.where(mis[:, None], spec.true_parameters(True), spec.true_parameters(False))
        )
    stack = lambda xs: np.stack(xs, axis=1)  # noqa: E731  (K, N, ·)
    return Result(
        scenario=scenario,
        t=t,
        q=stack(q),
        nu=stack(nu),
        u=stack(u),
        d=stack(d),
        xi_hat=xi_hat,
        frequency=freq,
        xi_true=xi_true,
        mode=f"bag ({sched.get('mode', 'lockstep')})",
        rate=rate,
        adaptation=bool(sched.get("adaptation", True)),
        meta={"bag": str(run["path"]), "message_counts": run["counts"]},
    )


def _read_recovering(bag, out_dir, **kwargs) -> tuple[dict, dict | None]:
    """:func:`read_run`; an unfinished or truncated MCAP bag is first recovered into a
    temporary complete copy under ``out_dir`` (:mod:`formation_control.bag.recovery`).

    Returns ``(run, recovery)``, ``recovery`` ``None`` for a finished bag, else
    what was recovered (it goes into metrics.json as ``bag_recovery``).
    """
    problem = bag_problem(bag)
    if problem is None:
        return read_run(bag, **kwargs), None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".recovered-", dir=out) as tmp:
        try:
            sal = recover_bag(bag, Path(tmp) / "bag")
        except RecoveryError as err:
            raise BagError(
                f"bag {bag} is unfinished ({problem}) and unrecoverable: {err}"
            ) from None
        run = read_run(Path(tmp) / "bag", **kwargs)
    run["path"] = str(bag)
    recovery = {
        "problem": problem,
        "messages": sal.messages,
        "first_log_time_s": None if sal.first_ns is None else sal.first_ns * 1e-9,
        "last_log_time_s": None if sal.last_ns is None else sal.last_ns * 1e-9,
        "summary": sal.summary(),
    }
    return run, recovery


def analyze(bag: str | Path, out_dir: str | Path, scenario: Scenario | None = None) -> Result:
    """Read ``bag``, rebuild the run's norms and write the outputs into ``out_dir``.

    An unfinished bag is read through a recovered copy; what could be
    analysed and what not (early end, a stream that stops, a restart) is in
    ``result.meta["coverage"]`` and metrics.json (:mod:`.coverage`).
    """
    names = [r.name for r in scenario.robots] if scenario is not None else None
    m_edges = scenario.graph.n_edges if scenario is not None else None
    run, recovery = _read_recovering(
        bag, out_dir, robot_names=names, n_edges=m_edges, log_steps_only=True
    )
    if scenario is None:
        scenario = scenario_from_run(run)
        missing = [r.name for r in scenario.robots if r.name not in run["robot"]]
        if missing:
            from formation_control.contract.topics import topic_odom

            raise BagError(f"bag {bag} lacks topic {topic_odom(missing[0])}")
    report = first_segment(run, scenario)
    result = result_from_run(run, scenario)
    result.meta["coverage"] = coverage(
        run, scenario, _schedule(run), result.t, report, recovery, foreign_publishers(bag)
    )
    if recovery is not None:
        result.meta["bag_recovery"] = recovery
    write_outputs(result, out_dir, paths=True)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="formation_analyze",
        description="Rebuild timeseries.csv, metrics.json, figure2.png and paths.png from a bag.",
    )
    ap.add_argument("bag", help="rosbag2 directory (MCAP or sqlite3)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: the one in the bag)")
    args = ap.parse_args(argv)
    problem = bag_path_problem(args.bag) or output_dir_problem(args.out)
    if problem is not None:
        print(f"formation_analyze: error: {problem}", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        result = analyze(args.bag, args.out, scenario)
    except (BagError, ScenarioError) as err:
        print(f"formation_analyze: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"formation_analyze: error: {err}", file=sys.stderr)
        return 1
    out = Path(args.out)
    rec = result.meta.get("bag_recovery")
    if rec is not None:
        print(
            f"formation_analyze: bag {args.bag} is unfinished ({rec['problem']}): recovered "
            f"{rec['summary']}; `formation_bag_repair {args.bag}` repairs it in place"
        )
    for line in result.meta["coverage"]["warnings"]:
        print(f"formation_analyze: warning: {line}")
    print(
        f"formation_analyze: {result.t.size} samples from {args.bag} -> "
        f"{out / 'figure2.png'}, {out / 'paths.png'}, {out / 'timeseries.csv'}, "
        f"{out / 'metrics.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
