"""The plan: the swarm's cell path with one formation per cell, and its metrics.

This is the contract between the planner and everything downstream (missions, sim, logs).
:func:`plan_to_dict` / :func:`plan_from_dict` define the versioned ``plan.json`` format
documented in the README ("Plan file"); reading and writing files lives in ``plan_file``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

PLAN_FORMAT = "mavstealth-plan"
PLAN_FORMAT_VERSION = 1


class PlanMode(enum.StrEnum):
    """Which cost a plan's path was planned with (``plan.json``'s ``mode``)."""

    STEALTH = "stealth"  # the formation map's Pd (ideal or expected: metrics["planned_with"])
    BASELINE = "baseline"  # the incoherent swarm's Pd


@dataclass(frozen=True)
class PlannedCell:
    """One grid cell the swarm crosses, with the formation it holds there.

    ``offsets_m`` (N, 3) are ENU offsets of the formation slots from the swarm reference point,
    ``phase_bits`` (N,) the paper's ``C_n`` per slot. Pd values are the cell's combined Pd over
    all radars (``1 - prod(1 - P_r)``): ``pd_stealth`` with the ideal formation,
    ``pd_stealth_expected`` with its expected RCS under the positioning tolerance,
    ``pd_baseline`` with the incoherent swarm.
    """

    ix: int
    iy: int
    center_m: tuple[float, float]
    offsets_m: np.ndarray
    phase_bits: np.ndarray
    pd_stealth: float
    pd_stealth_expected: float
    pd_baseline: float
    pd_per_radar: tuple[float, ...] = ()  # stealth (planned mode), one per scenario radar
    suppression_db: float = 0.0  # worst sector mean |AF|^2/N over the cell's radars, dB
    expected_suppression_db: float = 0.0  # the same under the tolerance (DESIGN.md section 2)
    required_tolerance_m: float = float("inf")  # ball radius that keeps it within 1 dB
    radars: tuple[int, ...] = ()  # indices of the radars synthesized against in this cell
    peak_suppression_db: float = 0.0  # worst |AF|^2/N over every radar's whole span, dB (what the cost uses)

    def __post_init__(self):
        offsets = np.array(self.offsets_m, dtype=float)
        bits = np.array(self.phase_bits, dtype=np.int8)
        if offsets.ndim != 2 or offsets.shape[1] != 3:
            raise ValueError(f"offsets_m has shape {offsets.shape}: must be (N, 3)")
        if bits.shape != (offsets.shape[0],):
            raise ValueError(f"phase_bits has shape {bits.shape}: must be ({offsets.shape[0]},)")
        offsets.setflags(write=False)
        bits.setflags(write=False)
        object.__setattr__(self, "offsets_m", offsets)
        object.__setattr__(self, "phase_bits", bits)


@dataclass(frozen=True)
class Plan:
    """A planned swarm trajectory.

    ``mode`` (a :class:`PlanMode`, a string is converted) says which cost the path was planned with;
    ``metrics`` holds path metrics in both modes and the ant colony's optimality gap;
    ``scenario_toml`` is the scenario file verbatim, so a plan directory is self-contained.
    """

    scenario_name: str
    scenario_toml: str
    mode: PlanMode
    cells: tuple[PlannedCell, ...]
    metrics: dict[str, Any] = field(default_factory=dict)
    convergence: tuple[float, ...] = ()  # ant colony best cost per iteration

    def __post_init__(self):
        try:
            object.__setattr__(self, "mode", PlanMode(self.mode))
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in PlanMode)
            raise ValueError(f"mode = {self.mode!r}: must be one of {allowed}") from None

    @property
    def uav_count(self) -> int:
        return self.cells[0].offsets_m.shape[0]


def _cell_to_dict(c: PlannedCell) -> dict[str, Any]:
    return {
        "ix": c.ix,
        "iy": c.iy,
        "center_m": list(c.center_m),
        "offsets_m": c.offsets_m.round(6).tolist(),
        "phase_bits": c.phase_bits.tolist(),
        "pd_stealth": c.pd_stealth,
        "pd_stealth_expected": c.pd_stealth_expected,
        "pd_baseline": c.pd_baseline,
        "pd_per_radar": list(c.pd_per_radar),
        "suppression_db": c.suppression_db,
        "expected_suppression_db": c.expected_suppression_db,
        "required_tolerance_m": c.required_tolerance_m if np.isfinite(c.required_tolerance_m) else None,
        "radars": list(c.radars),
        "peak_suppression_db": c.peak_suppression_db,
    }


def _cell_from_dict(d: dict[str, Any]) -> PlannedCell:
    tol = d.get("required_tolerance_m")
    return PlannedCell(
        ix=int(d["ix"]),
        iy=int(d["iy"]),
        center_m=(float(d["center_m"][0]), float(d["center_m"][1])),
        offsets_m=np.array(d["offsets_m"], dtype=float),
        phase_bits=np.array(d["phase_bits"], dtype=np.int8),
        pd_stealth=float(d["pd_stealth"]),
        pd_stealth_expected=float(d["pd_stealth_expected"]),
        pd_baseline=float(d["pd_baseline"]),
        pd_per_radar=tuple(float(p) for p in d.get("pd_per_radar", ())),
        suppression_db=float(d.get("suppression_db", 0.0)),
        expected_suppression_db=float(d.get("expected_suppression_db", 0.0)),
        required_tolerance_m=float("inf") if tol is None else float(tol),
        radars=tuple(int(r) for r in d.get("radars", ())),
        peak_suppression_db=float(d.get("peak_suppression_db", 0.0)),
    )


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    return {
        "format": PLAN_FORMAT,
        "version": PLAN_FORMAT_VERSION,
        "scenario_name": plan.scenario_name,
        "mode": plan.mode,
        "metrics": plan.metrics,
        "convergence": list(plan.convergence),
        "cells": [_cell_to_dict(c) for c in plan.cells],
        "scenario_toml": plan.scenario_toml,
    }


def plan_from_dict(d: dict[str, Any]) -> Plan:
    """Inverse of :func:`plan_to_dict`; raises ``ValueError`` naming what is wrong."""
    if not isinstance(d, dict) or d.get("format") != PLAN_FORMAT:
        raise ValueError(f"not a mavstealth plan (format must be {PLAN_FORMAT!r})")
    if d.get("version") != PLAN_FORMAT_VERSION:
        raise ValueError(f"plan version {d.get('version')!r}: this mavstealth reads version {PLAN_FORMAT_VERSION}")
    try:
        cells = tuple(_cell_from_dict(c) for c in d["cells"])
        if not cells:
            raise ValueError("cells: a plan needs at least one cell")
        return Plan(
            scenario_name=str(d["scenario_name"]),
            scenario_toml=str(d["scenario_toml"]),
            mode=str(d["mode"]),
            cells=cells,
            metrics=dict(d.get("metrics", {})),
            convergence=tuple(float(x) for x in d.get("convergence", ())),
        )
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"malformed plan: {exc!r}") from exc
