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
    return Scenario.from_dict(data, source=source, source_text=text)
