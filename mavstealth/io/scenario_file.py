"""Reading scenario TOML files into a validated :class:`~mavstealth.model.scenario.Scenario`.

:func:`read_scenario` reads a file, :func:`parse_scenario_toml` a string; both validate
everything (:meth:`Scenario.from_dict <mavstealth.model.scenario.Scenario.from_dict>`) before
returning and keep the verbatim text in ``Scenario.source_text`` (written into ``plan.json``).
A missing, unreadable or binary file, bad TOML and a bad field all raise
:class:`~mavstealth.model.errors.ScenarioError` naming the file. The format is documented in
the README ("Scenario format").
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from mavstealth.model.errors import ScenarioError
from mavstealth.model.scenario import Scenario


def read_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError("", str(path), f"cannot read scenario file: {exc.strerror}", str(path)) from exc
    except UnicodeDecodeError:
        raise ScenarioError("", str(path), "not a scenario TOML file (not UTF-8 text)", str(path)) from None
    return parse_scenario_toml(text, source=str(path))


def parse_scenario_toml(text: str, source: str | None = None) -> Scenario:
    """Parse and validate scenario TOML text; ``source`` names it in errors (``None``: ``<string>``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", source or "<string>", f"not valid TOML: {exc}", source) from exc
    except RecursionError:  # tomllib recurses per nested array or inline table
        raise ScenarioError("", source or "<string>", "not a scenario: arrays or tables nested too deeply",
                            source) from None
    depth = _depth(data)
    if depth > MAX_DEPTH:
        raise ScenarioError("", source or "<string>", f"not a scenario: values nested {depth} deep "
                            f"(a scenario nests at most {MAX_DEPTH})", source)
    return Scenario.from_dict(data, source=source, source_text=text)


MAX_DEPTH = 8  # tables and arrays within each other: a scenario needs 3 ([[radars]] -> array -> value)


def _depth(value, limit: int = MAX_DEPTH + 1) -> int:
    """How deeply ``value``'s dicts and lists nest (counted up to ``limit``, without recursion)."""
    deepest = 0
    stack = [(value, 0)]
    while stack:
        v, d = stack.pop()
        if d > deepest:
            deepest = d
            if deepest >= limit:
                return deepest
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
    return deepest
