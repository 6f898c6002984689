"""docs/design.md's "Core API" section describes the code as it is.

Every name the section lists as ``module.name`` (a core module) or
``Class.attribute`` (a class listed before) must exist, and where the section
gives arguments in parentheses they must be the callable's parameter names, in
order (parameters left out must have defaults).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = (
    "scenario",
    "sampling",
    "model",
    "graph",
    "exosystem",
    "parametrization",
    "controller",
    "group",
    "kernel",
    "simulation",
    "outputs",
)
TOKEN = re.compile(r"`([A-Za-z_][\w]*(?:\.[A-Za-z_]\w*)+)(?:\(([^)`]*)\))?")


def core_api() -> str:
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    start = text.index("## Core API")
    return text[start : text.index("\n## ", start + 1)]


FILE = re.compile(r"\.(csv|json|png|md|yaml|py|xml)$")


def listed() -> list[tuple[str, str | None]]:
    """``(name, arguments or None)`` of every code name in the section (file names skipped)."""
    return [
        (m.group(1), m.group(2)) for m in TOKEN.finditer(core_api()) if not FILE.search(m.group(1))
    ]


def _has_attribute(cls: type, name: str) -> bool:
    if hasattr(cls, name):
        return True
    if dataclasses.is_dataclass(cls) and name in {f.name for f in dataclasses.fields(cls)}:
        return True
    return re.search(rf"\bself\.{name}\s*[:=]", inspect.getsource(cls)) is not None


def _resolve(name: str, classes: dict[str, type]):
    head, *rest = name.split(".")
    if head in MODULES:
        obj = importlib.import_module(f"formation_control.core.{head}")
    elif head in classes:
        obj = classes[head]
    else:
        return None, f"{name}: {head} is neither a core module nor a class listed before"
    for part in rest:
        if inspect.isclass(obj) and not hasattr(obj, part):
            if not _has_attribute(obj, part):
                return None, f"{name}: {obj.__name__} has no attribute {part}"
            return ..., None  # an instance attribute: exists, nothing to call
        if not hasattr(obj, part):
            return None, f"{name}: no {part}"
        obj = getattr(obj, part)
    if inspect.isclass(obj):
        classes[obj.__name__] = obj
    return obj, None


def _check_args(name: str, obj, args: str) -> str | None:
    want = [a.strip() for a in args.split(",") if a.strip()]
    target = obj.__init__ if inspect.isclass(obj) else obj
    params = list(inspect.signature(target).parameters.values())
    if params and params[0].name == "self":
        params = params[1:]
    params = [p for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    have = [p.name for p in params]
    if have[: len(want)] != want:
        return f"{name}({', '.join(want)}): the code has ({', '.join(have)})"
    missing = [p.name for p in params[len(want) :] if p.default is p.empty]
    if missing:
        return f"{name}({', '.join(want)}): required parameters not listed: {missing}"
    return None


def test_core_api_section_lists_names():
    assert len(listed()) > 40


def test_every_listed_name_exists_with_its_arguments():
    classes: dict[str, type] = {}
    errors = []
    for name, args in listed():
        obj, err = _resolve(name, classes)
        if err:
            errors.append(err)
        elif args is not None and obj is not ... and callable(obj):
            err = _check_args(name, obj, args)
            if err:
                errors.append(err)
    assert not errors, "docs/design.md Core API does not match the code:\n" + "\n".join(errors)


@pytest.mark.parametrize(
    "name, args, ok",
    [
        ("model.plant_step", "q, nu, u, d0, d1, mass, h", True),
        ("model.plant_step", "q, nu, u, d0, d1, mass, inertia, d_ac, h", False),
        ("graph.Graph", None, True),
        ("exosystem.Exosystem", None, False),
    ],
)
def test_checker_catches_drift(name, args, ok):
    obj, err = _resolve(name, {})
    if err is None and args is not None:
        err = _check_args(name, obj, args)
    assert (err is None) == ok, err
