#!/usr/bin/env python3
"""Write a random valid scenario (core/generator.py) to a YAML file, or to stdout.

Usage: python scripts/generate_scenario.py --seed S [--robots N] [--graph KIND]
                                          [--harmonics K] [--out FILE]
The scenario has ``Gamma: auto`` (no Γ in the file) and the paper's schedule;
run it with ``formation_sim --scenario FILE --out DIR``.  ``--robots``, ``--graph``
(tree, ring, chords, complete) and ``--harmonics`` replace the seed's own draws
(``bench/bench_scaling.py`` uses ``--robots N --graph chords``).
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True, help="integer seed (same seed, same file)")
    ap.add_argument("--robots", type=int, default=None, help="fleet size (>= 3; default: drawn)")
    ap.add_argument("--graph", default=None, help="graph kind (default: drawn)")
    ap.add_argument("--harmonics", type=int, default=None, help="k, 1-3 (default: drawn)")
    ap.add_argument("--out", default="-", help="output file (default: stdout)")
    args = ap.parse_args(argv)
    from formation_control.core.generator import GRAPH_KINDS, generate_scenario, scenario_yaml
    from formation_control.core.scenario import ScenarioError, parse_scenario

    if args.graph is not None and args.graph not in GRAPH_KINDS:
        ap.error(f"--graph must be one of {', '.join(GRAPH_KINDS)}, not {args.graph!r}")
    try:
        doc = generate_scenario(args.seed, args.robots, args.graph, args.harmonics)
    except ValueError as err:
        print(f"generate_scenario: error: {err}", file=sys.stderr)
        return 2
    try:
        parse_scenario(doc, f"generated_{args.seed}")  # never write an invalid file
    except ScenarioError as err:  # pragma: no cover - the generator checks A0-A2 itself
        print(f"generate_scenario: error: seed {args.seed}: {err}", file=sys.stderr)
        return 1
    text = scenario_yaml(doc)
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    try:
        with open(args.out, "w") as fh:
            fh.write(text)
    except OSError as err:
        print(f"generate_scenario: error: cannot write {args.out}: {err.strerror}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
