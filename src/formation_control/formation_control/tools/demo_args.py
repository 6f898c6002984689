"""``formation_demo``'s command line: the arguments and their checks, before anything starts.

:func:`parse_args` parses; :func:`validate` loads the scenario and checks the
rate (on the scenario's log grid), the duration, ``ROS_DOMAIN_ID`` and the
output directory.  Every problem is a :class:`DemoError` with exit code 2.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from formation_control.contract.processes import DISCOVERY, run_processes, select_processes
from formation_control.contract.topics import EDGE_SENSING

from .checks import positive_float, positive_int

__all__ = ["DemoError", "MAX_DOMAIN_ID", "default_scenario", "parse_args", "validate"]

PKG = "formation_control"


class DemoError(Exception):
    """A failure reported as one line (``formation_demo: <message>``)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage block
        raise DemoError(message, 2)


# ------------------------------------------------------------------ arguments
def default_scenario() -> Path:
    """The installed ``share/formation_control/config/paper_scenario.yaml`` (or the repo's)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            p = Path(get_package_share_directory(PKG)) / "config" / "paper_scenario.yaml"
            if p.is_file():
                return p
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    here = Path(__file__).resolve()
    for cand in (
        here.parents[2] / "config",
        here.parents[3] / "config" if len(here.parents) > 3 else None,
    ):
        if cand is not None and (cand / "paper_scenario.yaml").is_file():
            return cand / "paper_scenario.yaml"
    return Path("config") / "paper_scenario.yaml"


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(
        prog="formation_demo",
        description="Run the whole formation as separate ROS 2 processes, record, analyze.",
    )
    p.add_argument(
        "--scenario", type=Path, default=None, help="scenario YAML (default: the paper scenario)"
    )
    p.add_argument("--mode", default="lockstep", help="lockstep (deterministic) or realtime")
    p.add_argument(
        "--rate", type=positive_float, default=None, help="control rate [Hz] (default: scenario's)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: runs/<timestamp>/)"
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="simulated seconds (default: scenario's)",
    )
    p.add_argument("--no-record", action="store_true", help="no recorder, no bag, no analysis")
    p.add_argument(
        "--only",
        default=None,
        metavar="NAMES",
        help="start only these processes of the run, separated by commas (this host's "
        "share: recorder, exosystem, the robots' names, visualizer, supervisor); every "
        "host passes the same other arguments",
    )
    p.add_argument(
        "--robots-per-process",
        type=positive_int,
        default=1,
        metavar="K",
        help="robots per robot process (default 1: one process per robot); K > 1 runs "
        "K robots' node pairs in one process each, named robot_1+robot_2, on the same topics",
    )
    p.add_argument(
        "--edge-sensing",
        default="positive_end",
        choices=EDGE_SENSING,
        help="who computes the relative positions z_l for the controllers: the edge's "
        "positive end for both (default), or each end for its own controller (one "
        "network hop per lockstep step instead of two: for links with delay)",
    )
    p.add_argument(
        "--discovery",
        default=None,
        choices=tuple(DISCOVERY),
        help="DDS discovery: this machine only, or the local network (other hosts); "
        "default: ROS_AUTOMATIC_DISCOVERY_RANGE, else localhost",
    )
    p.add_argument(
        "--exec",
        action="store_true",
        help="start each node process with an exec of its installed executable, as "
        "ros2 run does (default: as a fork of the demo, which loads the node modules "
        "once for all of them: a shorter start-up)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    args = p.parse_args(argv)
    if args.mode not in ("lockstep", "realtime"):
        raise DemoError(
            f"argument --mode: invalid choice {args.mode!r} (choose lockstep or realtime)", 2
        )
    return args


MAX_DOMAIN_ID = 232  # the largest domain id whose RTPS ports fit (ROS 2 docs, Fast DDS)


def validate(args: argparse.Namespace):
    """Load the scenario and check rate/duration/out; returns the Scenario."""
    from formation_control.contract.timing import log_every
    from formation_control.core.scenario import ScenarioError, check_run_bounds, load_scenario

    from .checks import output_dir_problem

    path = args.scenario if args.scenario is not None else default_scenario()
    path = Path(path).expanduser()
    if path.is_dir():
        raise DemoError(f"scenario {path} is a directory, not a file", 2)
    if not path.is_file():
        raise DemoError(f"scenario file {path} does not exist", 2)
    try:
        check_run_bounds(args.rate, args.duration)
    except ScenarioError as exc:
        raise DemoError(f"argument --{exc}", 2) from None
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        raise DemoError(f"bad scenario {path}: {exc}", 2) from None
    except Exception as exc:  # unreadable file, YAML error, ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DemoError(f"cannot load scenario {path}: {first}", 2) from None
    args.scenario = path.resolve()
    if args.rate is None:
        args.rate = float(scenario.rate)
    try:
        log_every(args.rate, scenario.log_rate)
    except ValueError as exc:
        raise DemoError(f"argument --rate: {exc} (the scenario's)", 2) from None
    if args.duration is None:
        args.duration = float(scenario.schedule.duration)
    domain = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and int(domain) <= MAX_DOMAIN_ID):
        # rcl would start the children anyway; Fast DDS then fails on its port numbers
        raise DemoError(
            f"ROS_DOMAIN_ID={domain!r} is not a usable domain id (an integer "
            f"0-{MAX_DOMAIN_ID}; Fast DDS derives its UDP ports from it)",
            2,
        )
    if args.out is None:
        args.out = Path.cwd() / "runs" / time.strftime("%Y%m%d-%H%M%S")
    args.out = Path(args.out).expanduser().resolve()
    problem = output_dir_problem(args.out)
    if problem is not None:
        raise DemoError(f"argument --out: {problem}", 2)
    try:
        every = run_processes(
            path,
            [r.name for r in scenario.robots],
            bag=args.out / "bag",
            robots_per_process=args.robots_per_process,
            edge_sensing=args.edge_sensing,
        )
        args.only = [p.name for p in select_processes(every, args.only)] if args.only else None
    except ValueError as exc:
        raise DemoError(f"argument --only: {exc}", 2) from None
    if args.only is not None and args.no_record and "recorder" in args.only:
        raise DemoError("argument --only: names the recorder, but --no-record has none", 2)
    recording_here = not args.no_record and (args.only is None or "recorder" in args.only)
    if recording_here and (args.out / "bag").exists():
        raise DemoError(f"output {args.out / 'bag'} exists already; choose another --out", 2)
    return scenario
