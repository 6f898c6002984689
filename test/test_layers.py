"""The package's layers import downwards only: core <- contract <- bag <- nodes <- tools.

Every import statement of every module (also the ones inside functions) is
parsed; an import of a layer above the module's own fails the test, and so does
rclpy (or a ROS message package) in the rclpy-free layers core, contract, bag.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "formation_control" / "formation_control"
LAYERS = ("core", "contract", "bag", "nodes", "tools")
ROS_FREE = {"core", "contract", "bag"}
ROS_MODULES = (
    "rclpy",
    "rcl_interfaces",
    "std_msgs",
    "geometry_msgs",
    "nav_msgs",
    "rosgraph_msgs",
    "builtin_interfaces",
)
MODULES = sorted(p for p in PKG.rglob("*.py") if p.parent != PKG)


def _layer(parts: list[str]) -> str | None:
    if len(parts) >= 2 and parts[0] == "formation_control" and parts[1] in LAYERS:
        return parts[1]
    return None


def imports(rel: Path, source: str) -> list[tuple[int, str]]:
    """``(line, absolute dotted name)`` of every module imported by the module at
    ``rel`` (relative to the package) with text ``source``."""
    package = ["formation_control", *rel.parent.parts]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # ``from . import x`` / ``from ..pkg import mod``: the names may be modules
            out += [(node.lineno, f"{name}.{a.name}") for a in node.names]
    return out


def violations(rel: Path, source: str) -> list[str]:
    own = _layer(["formation_control", *rel.parts])
    assert own is not None, f"{rel} is outside the layers {LAYERS}"
    rank = LAYERS.index(own)
    bad: dict[int, str] = {}  # one finding per import statement
    for line, name in imports(rel, source):
        other = _layer(name.split("."))
        if other is not None and LAYERS.index(other) > rank:
            bad.setdefault(line, f"line {line}: {name} ({other} is above {own})")
        if own in ROS_FREE and name.split(".")[0] in ROS_MODULES:
            bad.setdefault(line, f"line {line}: {name} (the {own} layer is rclpy-free)")
    return list(bad.values())


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_imports_point_downwards(path):
    rel = path.relative_to(PKG)
    bad = violations(rel, path.read_text(encoding="utf-8"))
    assert not bad, f"{rel}: " + "; ".join(bad)


@pytest.mark.parametrize(
    "rel, source, n_bad",
    [
        ("core/model.py", "import numpy as np\nfrom .graph import Graph\n", 0),
        ("core/model.py", "def f():\n    from ..nodes import base\n", 1),
        ("core/model.py", "from .. import tools\n", 1),
        ("contract/topics.py", "from rclpy.qos import QoSProfile\n", 1),
        ("bag/reader.py", "from formation_control.tools.analyze import analyze\n", 1),
        ("nodes/robot.py", "from ..bag.cdr import cdr_stamp\nimport rclpy\n", 0),
        ("nodes/robot.py", "from formation_control.tools import demo\n", 1),
        ("tools/demo.py", "from ..nodes import robot\nfrom ..core import group\n", 0),
    ],
)
def test_checker_flags_upward_imports(rel, source, n_bad):
    assert len(violations(Path(rel), source)) == n_bad
