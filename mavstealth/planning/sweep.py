"""Parameter sweeps of a study: ``--sweep swarm.freq_hz=1.5e8,4.5e8,1e9,3e9``.

A sweep is a list of :class:`SweepAxis` (a field path and its values); its points are their
Cartesian product, in order (the last axis varies fastest). A point is applied to a scenario by
writing its values into the scenario's tables (:func:`scenario_tables`, the TOML shape) and
reading them back with :meth:`Scenario.from_dict <mavstealth.model.scenario.Scenario.from_dict>`:
a swept value is validated exactly like the same value in a scenario file, and a bad path or
value is a :class:`~mavstealth.model.errors.ScenarioError` naming ``--sweep`` and the field.

Field paths: ``table.field`` (``swarm.uav_count``, ``detection.model``, ``planner.alpha``);
``radars.field`` sets the field of every radar, ``radars[i].field`` of radar ``i``;
``swarm.box_m[i]`` one extent of the formation box. ``swarm.tolerance_m`` is the positioning
tolerance in metres (the scenario holds ``swarm.tolerance_wavelengths``): it is applied after
the other fields, so a tolerance in metres stays the same in every band.

Radar power across bands (:class:`PowerPolicy`): by default (``same-range``) every radar's
``tx_power_w`` is re-derived when a point changes ``swarm.freq_hz``, ``P' = P (f'/f)^2``, so
that eq. (6)'s ``P lambda^2`` and with it the SNR at every range, hence the incoherent swarm's
detection range, stay those of the scenario (antenna gain, bandwidth and losses unchanged);
``fixed`` keeps the powers as written. Swept ``radars.tx_power_w`` values are powers at the
scenario's own band and are scaled the same way.
"""

from __future__ import annotations

import enum
import itertools
import math
import re
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from mavstealth.model.errors import ScenarioError
from mavstealth.model.scenario import Scenario

#: Fields a point may set that the scenario derives: path -> what it sets (see the module docstring).
DERIVED_FIELDS = {"swarm.tolerance_m": "swarm.tolerance_wavelengths"}

_PATH = re.compile(r"^[a-z_]+(\[\d+\])?(\.[a-z_0-9]+(\[\d+\])?)+$")
_INT = re.compile(r"^[+-]?\d+$")


class PowerPolicy(enum.Enum):
    """What happens to the radars' powers when a point changes the band."""

    SAME_RANGE = "same-range"  # P' = P (f'/f)^2: the same incoherent detection range in every band (default)
    FIXED = "fixed"  # the powers as written


Value = int | float | bool | str


@dataclass(frozen=True)
class SweepAxis:
    """One swept field: its dotted path and its values, in order."""

    path: str
    values: tuple[Value, ...]


@dataclass(frozen=True)
class SweepPoint:
    """One combination of swept values: ``((path, value), ...)`` in axis order (empty: no sweep)."""

    items: tuple[tuple[str, Value], ...] = ()

    def as_dict(self) -> dict[str, Value]:
        return dict(self.items)

    @property
    def label(self) -> str:
        return ", ".join(f"{p}={_text(v)}" for p, v in self.items) or "scenario"


@dataclass(frozen=True)
class Sweep:
    axes: tuple[SweepAxis, ...] = ()

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(a.path for a in self.axes)

    def points(self) -> tuple[SweepPoint, ...]:
        """Every combination, the last axis fastest; one empty point without axes."""
        combos = itertools.product(*(a.values for a in self.axes))
        return tuple(SweepPoint(tuple(zip(self.paths, c))) for c in combos)

    def to_dict(self) -> list[dict[str, Any]]:
        return [{"path": a.path, "values": list(a.values)} for a in self.axes]


def _text(v: Value) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v).lower() if isinstance(v, bool) else str(v)


def parse_value(text: str) -> Value:
    """A swept value as TOML would read it: integer, float, true/false, else a string."""
    t = text.strip()
    if _INT.match(t):
        return int(t)
    try:
        return float(t)
    except ValueError:
        pass
    if t in ("true", "false"):
        return t == "true"
    return t


def parse_axis(text: str) -> SweepAxis:
    """``PATH=V1,V2,...`` -> :class:`SweepAxis` (syntax only; :func:`check_sweep` validates).

    Raises
    ------
    ScenarioError
        No ``=``, a malformed path, an empty or repeated value.
    """
    path, sep, values = text.partition("=")
    path = path.strip()
    if not sep:
        raise ScenarioError("--sweep", text, "must be PATH=V1,V2,... (e.g. swarm.freq_hz=1.5e8,1e9)")
    if not _PATH.match(path):
        raise ScenarioError("--sweep", text, "the field path must be a dotted scenario path such as "
                            "swarm.freq_hz, radars.tx_power_w, radars[0].x_km or swarm.box_m[2]")
    parts = [v.strip() for v in values.split(",")]
    if not values.strip() or any(not v for v in parts):
        raise ScenarioError(f"--sweep {path}", values, "must list one or more comma-separated values")
    parsed = tuple(parse_value(v) for v in parts)
    if len(set(map(repr, parsed))) != len(parsed):
        raise ScenarioError(f"--sweep {path}", values, "lists a value twice")
    return SweepAxis(path, parsed)


def parse_sweep(texts) -> Sweep:
    """The :class:`Sweep` of ``--sweep`` option texts (each path at most once)."""
    axes = tuple(parse_axis(t) for t in texts or ())
    paths = [a.path for a in axes]
    for i, p in enumerate(paths):
        if paths.index(p) != i:
            raise ScenarioError("--sweep", p, "is swept twice: give all its values in one --sweep")
    return Sweep(axes)


# ---- the scenario as tables ----------------------------------------------------------------------


def _plain(value: Any) -> Any:
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value) if getattr(value, f.name) is not None}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def scenario_tables(scenario: Scenario) -> dict[str, Any]:
    """The scenario as the tables of its TOML file (``Scenario.from_dict`` reads them back equal)."""
    out: dict[str, Any] = {"scenario": {"name": scenario.name, "description": scenario.description}}
    for f in fields(scenario):
        if f.name in ("name", "description", "source", "source_text"):
            continue
        out[f.name] = _plain(getattr(scenario, f.name))
    return out


_STEP = re.compile(r"^([a-z_0-9]+)(?:\[(\d+)\])?$")


def _targets(data: dict[str, Any], path: str) -> list[tuple[Any, Any]]:
    """``(container, key)`` pairs that ``path`` names in the tables (``radars.x`` names every radar)."""
    steps = path.split(".")
    current: list[Any] = [data]
    for depth, step in enumerate(steps):
        m = _STEP.match(step)
        if not m:
            raise ScenarioError(f"--sweep {path}", step, "is not a field name")
        name, index = m.group(1), m.group(2)
        last = depth == len(steps) - 1
        nxt: list[Any] = []
        for c in current:
            if not isinstance(c, dict):
                raise ScenarioError(f"--sweep {path}", name, "is not a field of a table")
            if name not in c and not (last and index is None):
                raise ScenarioError(f"--sweep {path}", name, "unknown key")
            if index is None:
                if last:
                    nxt.append((c, name))
                elif isinstance(c[name], list) and name == "radars":
                    nxt.extend(c[name])  # radars.field: every radar
                else:
                    nxt.append(c[name])
            else:
                seq = c[name]
                i = int(index)
                if not isinstance(seq, list) or i >= len(seq):
                    size = len(seq) if isinstance(seq, list) else 0
                    raise ScenarioError(f"--sweep {path}", i, f"index out of range ({name} has {size} entries)")
                nxt.append((seq, i) if last else seq[i])
        current = nxt
    for container, key in current:
        existing = container[key] if isinstance(container, list) or key in container else None
        if isinstance(existing, (dict, list)):
            raise ScenarioError(f"--sweep {path}", existing, "is a table or an array: sweep one scalar field "
                                "(e.g. swarm.box_m[0])")
    return current


def _read(tables: dict[str, Any], base: Scenario, what: str, value: Value) -> Scenario:
    try:
        return Scenario.from_dict(tables, source=base.source, source_text=base.source_text)
    except ScenarioError as exc:
        if exc.path == what or exc.path.endswith("." + what.split(".")[-1]) and what.startswith("radars"):
            raise ScenarioError(f"--sweep {what}", value, exc.allowed) from None
        raise ScenarioError(f"--sweep {what}", value, f"makes {exc.path} = {exc.value!r}: {exc.allowed}") from None


def apply_point(base: Scenario, point: SweepPoint, power: PowerPolicy = PowerPolicy.SAME_RANGE) -> Scenario:
    """The scenario at ``point``, validated like a scenario file (see the module docstring).

    Raises
    ------
    ScenarioError
        ``--sweep PATH = value: what is allowed`` for an unknown path or a bad value.
    """
    if not point.items:
        return base
    tables = scenario_tables(base)
    derived = []
    scenario = base
    for path, value in point.items:
        if path in DERIVED_FIELDS:
            derived.append((path, value))
            continue
        for container, key in _targets(tables, path):
            container[key] = value
        scenario = _read(tables, base, path, value)
    for path, value in derived:  # swarm.tolerance_m: in metres, at the point's band
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise ScenarioError(f"--sweep {path}", value, "must be a number > 0 (metres)")
        tables["swarm"]["tolerance_wavelengths"] = float(value) / scenario.swarm.wavelength_m
        scenario = _read(tables, base, path, value)
        if not math.isclose(scenario.swarm.tolerance_m, float(value), rel_tol=1e-9):
            raise ScenarioError(f"--sweep {path}", value, "cannot be represented")
    if power is PowerPolicy.SAME_RANGE and scenario.swarm.freq_hz != base.swarm.freq_hz:
        scale = (scenario.swarm.freq_hz / base.swarm.freq_hz) ** 2  # eq. (6): SNR ~ P lambda^2
        for r in tables["radars"]:
            r["tx_power_w"] = float(r["tx_power_w"]) * scale
        scenario = _read(tables, base, "radars.tx_power_w", f"x{scale:g} (power re-derived for the band)")
    return scenario


def check_sweep(base: Scenario, sweep: Sweep, power: PowerPolicy = PowerPolicy.SAME_RANGE) -> tuple[Scenario, ...]:
    """Every point's scenario, in point order; the first bad value raises (before any work)."""
    for axis in sweep.axes:  # one value at a time first: the error names the value itself
        for v in axis.values:
            apply_point(base, SweepPoint(((axis.path, v),)), PowerPolicy.FIXED)
    return tuple(apply_point(base, p, power) for p in sweep.points())
