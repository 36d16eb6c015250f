"""Paper reproduction: Table 1 (the shipped layout) and Table 2 (random six-radar layouts).

Table 2 of the paper averages 40 planning runs "with the radar randomly distributed over the
area", the start and the goal unchanged. :func:`random_layouts` draws such layouts: every radar
uniform over the region, at least ``clearance_km`` (50 km, at most a quarter of the start-goal
distance) from the start and the goal: the paper's non-stealth max Pd of 0.21 on average means
its take-off and landing areas were not under a radar (the incoherent swarm of the shipped
scenario is seen with Pd 0.01 at 54 km); the scenario's radars' parameters are reused in order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from mavstealth.planning.cost_map import CellMapCache, ParallelMap, SynthesisSettings
from mavstealth.model.errors import PlanningError, ScenarioError
from mavstealth.model.plan import PlanMetrics
from mavstealth.planning.planner import PlanOutcome, plan_scenario, validate
from mavstealth.model.scenario import Radar, Scenario

# The paper's figures.
PAPER_TABLE1 = {
    "stealth": {"length_km": 262.4, "max_pd": 0.012, "mean_pd": 0.0008},
    "baseline": {"length_km": 303.8, "max_pd": 0.23, "mean_pd": 0.0711},
}
PAPER_TABLE2 = {
    "stealth": {"length_km": 266.7, "max_pd": 0.017},
    "baseline": {"length_km": 347.2, "max_pd": 0.21},
}
PAPER_STRAIGHT_LINE_KM = 282.8

METRIC_KEYS = ("length_km", "max_pd", "mean_pd", "cumulative_pd", "cells", "aco_gap")


def random_layouts(scenario: Scenario, count: int, rng: np.random.Generator,
                   clearance_km: float = 50.0) -> list[tuple[Radar, ...]]:
    """``count`` random layouts of ``len(scenario.radars)`` radars each (see the module docstring).

    Layouts whose blocked radar cells would cut the goal off are redrawn.
    """
    reg = scenario.region
    start = np.array([scenario.start.x_km, scenario.start.y_km])
    goal = np.array([scenario.goal.x_km, scenario.goal.y_km])
    clearance_km = min(clearance_km, 0.25 * float(np.hypot(*(goal - start))))
    layouts = []
    while len(layouts) < count:
        radars = []
        for i, template in enumerate(scenario.radars):
            for _ in range(100000):
                p = rng.uniform([0.0, 0.0], [reg.width_km, reg.height_km])
                if min(np.hypot(*(p - start)), np.hypot(*(p - goal))) >= clearance_km:
                    break
            else:
                raise ScenarioError("region", (reg.width_km, reg.height_km),
                                    f"leaves no room for radars {clearance_km:g} km from start and goal")
            radars.append(replace(template, name=f"R{i + 1}", x_km=round(float(p[0]), 2), y_km=round(float(p[1]), 2)))
        candidate = scenario.with_radars(tuple(radars))
        try:
            validate(candidate)
        except (ScenarioError, PlanningError):
            continue
        layouts.append(tuple(radars))
    return layouts


@dataclass(frozen=True)
class StudyRow:
    """One planning run: the metrics of both modes."""

    label: str
    stealth: dict[str, Any]
    baseline: dict[str, Any]
    seconds: float


@dataclass(frozen=True)
class Study:
    table1: StudyRow
    outcome: PlanOutcome  # the shipped layout's, for the figure
    layouts: tuple[StudyRow, ...]
    seed: int | None
    seconds: float

    def table2_means(self) -> dict[str, dict[str, float]]:
        """Means over the random layouts of every metric, per mode (empty without layouts)."""
        if not self.layouts:
            return {}
        return {
            mode: {k: float(np.mean([getattr(r, mode)[k] for r in self.layouts])) for k in METRIC_KEYS}
            for mode in ("stealth", "baseline")
        }

    def table2_medians(self) -> dict[str, dict[str, float]]:
        if not self.layouts:
            return {}
        return {
            mode: {k: float(np.median([getattr(r, mode)[k] for r in self.layouts])) for k in METRIC_KEYS}
            for mode in ("stealth", "baseline")
        }

    def direction_counts(self) -> dict[str, int]:
        """In how many layouts stealth was shorter, and had the lower max Pd."""
        return {
            "shorter": sum(r.stealth["length_km"] < r.baseline["length_km"] - 1e-9 for r in self.layouts),
            "not_longer": sum(r.stealth["length_km"] <= r.baseline["length_km"] + 1e-9 for r in self.layouts),
            "lower_max_pd": sum(r.stealth["max_pd"] < r.baseline["max_pd"] for r in self.layouts),
            "layouts": len(self.layouts),
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "table1": _row_dict(self.table1),
            "paper_table1": PAPER_TABLE1,
            "layouts": [_row_dict(r) for r in self.layouts],
            "table2_mean": self.table2_means(),
            "table2_median": self.table2_medians(),
            "paper_table2": PAPER_TABLE2,
            "direction": self.direction_counts() if self.layouts else {},
            "seed": self.seed,
            "seconds": self.seconds,
        }


def _row_dict(r: StudyRow) -> dict[str, Any]:
    return {"label": r.label, "stealth": r.stealth, "baseline": r.baseline, "seconds": r.seconds}


def _row(label: str, outcome: PlanOutcome, seconds: float) -> StudyRow:
    def pick(m: PlanMetrics) -> dict[str, Any]:
        return {k: getattr(m, k) for k in METRIC_KEYS} | {"pd": {k: v.to_dict() for k, v in m.pd.items()}}

    return StudyRow(label, pick(outcome.stealth.metrics), pick(outcome.baseline.metrics), seconds)


def run_study(
    scenario: Scenario,
    *,
    random_count: int = 0,
    seed: int | None = None,
    settings: SynthesisSettings = SynthesisSettings(),
    cache: CellMapCache | None = None,
    parallel_map: ParallelMap | None = None,
    colony_seed: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> Study:
    """Table 1 on the scenario's own layout, then ``random_count`` random layouts (Table 2).

    ``cache`` and ``parallel_map`` go to every :func:`~mavstealth.planning.planner.plan_scenario`;
    ``progress(stage, done, total)`` receives the planner's stages and ``"layouts"``.
    """
    t0 = time.perf_counter()
    if random_count and seed is None:
        seed = 0
    base = plan_scenario(scenario, settings=settings, cache=cache, parallel_map=parallel_map,
                         seed=colony_seed, progress=progress)
    table1 = _row(scenario.name, base, time.perf_counter() - t0)
    rows = []
    if random_count:
        rng = np.random.default_rng(seed)
        layouts = random_layouts(scenario, random_count, rng)
        if progress:
            progress("layouts", 0, random_count)
        for i, radars in enumerate(layouts):
            t1 = time.perf_counter()
            sc = scenario.with_radars(radars)
            out = plan_scenario(sc, settings=settings, cache=cache, parallel_map=parallel_map, seed=colony_seed)
            rows.append(_row(f"layout {i + 1}", out, time.perf_counter() - t1))
            if progress:
                progress("layouts", i + 1, random_count)
    return Study(table1=table1, outcome=base, layouts=tuple(rows), seed=seed, seconds=time.perf_counter() - t0)


def fmt_pd(x: float) -> str:
    return f"{x:.4f}" if x >= 1e-3 or x == 0 else f"{x:.2e}"


def straight_line_gap(length_km: float) -> float:
    """Relative difference to the paper's straight line (282.8 km)."""
    return length_km / PAPER_STRAIGHT_LINE_KM - 1.0

