"""``formation_sim``: the reference simulation of a scenario, no ROS needed.

    formation_sim --scenario FILE --out DIR [--time continuous|sampled]
                  [--rate HZ] [--duration S] [--no-adaptation]

Writes ``DIR/timeseries.csv``, ``DIR/metrics.json`` and ``DIR/figure2.png``
(:mod:`formation_control.core.outputs`).  Errors in the scenario or the
arguments print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from ..core.outputs import write_outputs
from ..core.scenario import ScenarioError, check_run_bounds, load_scenario
from ..core.simulation import simulate
from .checks import output_dir_problem, positive_float
from .progress import ProgressBar


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="formation_sim",
        description="Reference simulation of the adaptive internal-model formation controller.",
    )
    ap.add_argument("--scenario", required=True, help="scenario YAML (docs/scenario.md)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument(
        "--time",
        choices=("continuous", "sampled"),
        default="continuous",
        help="continuous-time closed loop (adaptive ODE solver) or the sampled scheme "
        "the ROS nodes run (default: continuous)",
    )
    ap.add_argument(
        "--rate", type=positive_float, default=None, help="control rate in Hz (sampled)"
    )
    ap.add_argument("--duration", type=positive_float, default=None, help="seconds to simulate")
    ap.add_argument(
        "--no-adaptation",
        action="store_true",
        help="keep the estimates frozen at their initial value (ξ̂̇ = 0) after the switch time",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.rate is not None and args.time == "continuous":
        print("formation_sim: error: --rate applies to --time sampled only", file=sys.stderr)
        return 2
    problem = output_dir_problem(args.out)
    if problem is not None:
        print(f"formation_sim: error: argument --out: {problem}", file=sys.stderr)
        return 2
    try:
        check_run_bounds(args.rate, args.duration)
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f"formation_sim: error: {err}", file=sys.stderr)
        return 2
    duration = args.duration or scenario.schedule.duration
    progress = ProgressBar(duration, f"formation_sim ({args.time})", enabled=None)
    if args.quiet:
        progress.enabled = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            result = simulate(
                scenario,
                time=args.time,
                rate=args.rate,
                duration=duration,
                adaptation=not args.no_adaptation,
                progress=progress,
            )
    except (ValueError, RuntimeError, FloatingPointError, RuntimeWarning) as err:
        progress.close()
        print(f"formation_sim: error: {err}", file=sys.stderr)
        return 1
    progress.close()
    try:
        m = write_outputs(result, args.out)
    except OSError as err:
        print(f"formation_sim: error: cannot write to {args.out}: {err.strerror}", file=sys.stderr)
        return 1
    before = m.get("formation_error_before_mismatch")
    rec = m.get("recovery", {})
    print(
        f"formation_sim: {scenario.name}, {args.time}"
        + (f" at {result.rate:g} Hz" if result.rate else "")
        + f", {duration:g} s simulated in {result.wall_time:.2f} s wall; "
        f"‖z̃‖ before mismatch {before:.3g}, final {m['formation_error_final']:.3g}"
        + (
            f", 1% recovery after {rec['time_to_1_percent_s']:.2f} s"
            if rec.get("time_to_1_percent_s") is not None
            else ""
        )
        + f" -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
