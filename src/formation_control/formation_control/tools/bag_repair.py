"""``formation_bag_repair``: make an unfinished or truncated MCAP bag whole, in place.

    formation_bag_repair BAG [BAG ...] [--dry-run]

Like ``ros2 bag reindex``, for the bags ``formation_recorder`` writes: a bag
directory without ``metadata.yaml`` (the recorder was killed) gets one, and an
MCAP file without summary and footer (killed, disk full, copy cut short) is
rewritten with every message that reached the disk
(:mod:`formation_control.bag.recovery`).  A finished bag is left alone.
One line per bag: what was recovered (messages, topics, log-time range).
``--dry-run`` reads and reports without writing.  Exit 0 on success, 2 when a
bag cannot be read or repaired (one error line).
"""

from __future__ import annotations

import argparse
import sys

from ..bag.recovery import RecoveryError, bag_problem, find_mcap, repair_bag, scan_mcap

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="formation_bag_repair",
        description="Repair unfinished or truncated rosbag2 MCAP bags in place "
        "(metadata.yaml, MCAP summary and footer).",
    )
    ap.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 directory (MCAP storage)")
    ap.add_argument("--dry-run", action="store_true", help="report only, write nothing")
    args = ap.parse_args(argv)
    status = 0
    for bag in args.bags:
        try:
            problem = bag_problem(bag)
            mcap = find_mcap(bag)
            if problem is None:
                sal = scan_mcap(mcap)
                print(f"formation_bag_repair: {bag}: finished, nothing to do ({sal.summary()})")
                continue
            if args.dry_run:
                sal = scan_mcap(mcap)
                print(f"formation_bag_repair: {bag}: {problem}; would recover {sal.summary()}")
                continue
            sal = repair_bag(bag)
        except (RecoveryError, OSError) as err:
            print(f"formation_bag_repair: error: {err}", file=sys.stderr)
            status = 2
            continue
        print(f"formation_bag_repair: {bag}: repaired ({problem}): {sal.summary()}")
    return status


if __name__ == "__main__":
    sys.exit(main())
