"""Bounded YAML reading of a scenario file: no aliases, no duplicate keys, no
nesting deeper than :data:`MAX_YAML_DEPTH`, at most :data:`MAX_FILE_BYTES`.

Also home of :class:`ScenarioError`, the one-line error every scenario check
raises (a leaf here so that :mod:`.scenario` and this module share it);
:mod:`.scenario` re-exports it and the limits.
"""

from __future__ import annotations

from typing import Any

import yaml

# Limits that keep a hostile or mistyped file from exhausting memory or time
# before validation can say what is wrong (the other limits are in .scenario).
MAX_FILE_BYTES = 1 << 20  # scenario file size
MAX_YAML_DEPTH = 32  # nesting of YAML collections


class ScenarioError(ValueError):
    """Invalid scenario; ``str(err)`` is one line that names the key."""


def _short(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters (error lines stay one short line)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Refused(yaml.MarkedYAMLError):
    """A YAML feature a scenario may not use (alias, duplicate key, deep nesting)."""


class _ScenarioLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` without aliases, duplicate keys or deep nesting.

    Aliases are refused rather than expanded: a few lines of nested aliases
    expand to gigabytes ("billion laughs"), and a scenario has no use for them.
    A duplicate key would silently keep only the last value.
    """

    _depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise _Refused(problem="YAML aliases (*name) are not allowed", problem_mark=mark)
        if self._depth >= MAX_YAML_DEPTH:
            mark = self.peek_event().start_mark
            raise _Refused(problem=f"nested deeper than {MAX_YAML_DEPTH} levels", problem_mark=mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:
                duplicate = False  # unhashable: PyYAML reports it below
            if duplicate:
                raise _Refused(
                    problem=f"duplicate key {_short(key)}", problem_mark=key_node.start_mark
                )
            if not isinstance(key, (list, dict)):
                seen.add(key)
        return super().construct_mapping(node, deep)


def _yaml_document(text: str, source: str) -> Any:
    """Parse ``text`` with :class:`_ScenarioLoader`; errors are one-line ScenarioErrors."""
    try:
        doc = yaml.load(text, Loader=_ScenarioLoader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "invalid YAML"
        kind = "refused YAML" if isinstance(err, _Refused) else "broken YAML"
        raise ScenarioError(f"{source}: {kind}{where}: {problem}") from None
    except (ValueError, RecursionError, MemoryError) as err:  # e.g. an int of 5000 digits
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ScenarioError(f"{source}: unreadable YAML value: {first}") from None
    if doc is None:
        raise ScenarioError(f"{source}: the file is empty")
    return doc
