"""Argument checks the command-line tools share: one line per problem, before any work.

:func:`output_dir_problem` says why a path cannot become an output directory
(an existing file, a file among its parents, no write permission, a name the
file system refuses); :func:`bag_path_problem` why a path cannot be a bag.
Both return ``None`` when the path is usable.  :func:`positive_float` is the argparse
type of a rate or a duration.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

__all__ = ["bag_path_problem", "output_dir_problem", "positive_float"]


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return x


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return n


def _exists(p: Path) -> bool:
    try:
        os.stat(p)
    except FileNotFoundError:
        return False
    except NotADirectoryError:
        return False
    return True


def output_dir_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be (created as) an output directory, or ``None``."""
    p = Path(path)
    try:
        if _exists(p):
            if not p.is_dir():
                return f"{p} exists and is not a directory"
            if not os.access(p, os.W_OK | os.X_OK):
                return f"{p} is not writable"
            return None
        parent = p.parent
        while not _exists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            return f"{p}: {parent} is not a directory"
        if not os.access(parent, os.W_OK | os.X_OK):
            return f"{p}: cannot create it, {parent} is not writable"
    except OSError as err:  # e.g. ENAMETOOLONG
        return f"{p}: {err.strerror or err}"
    return None


def bag_path_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be a rosbag2 directory (or an ``.mcap`` file in one), or ``None``."""
    p = Path(path)
    try:
        if not _exists(p):
            return f"bag {p} does not exist"
        if p.is_dir() or p.suffix == ".mcap":
            return None
    except OSError as err:
        return f"bag {p}: {err.strerror or err}"
    return f"bag {p} is not a directory (a rosbag2 bag is a directory with metadata.yaml)"
