"""Fly the best path (issue 21 part 7): the plan flies the cheaper of the colony's path and the
exact optimum unless ``planner.path = "colony"``, and says which.

A colony of 2 ants, 1 iteration and a weak heuristic (0.5) misses the optimum of the small scenario; the flown path's
eq. (15) cost is recomputed here from the plan's own cells (their Pd and centers), not read from
either search.
"""

import json
import math

import numpy as np
import pytest

from mavstealth.io.plan_file import read_plan, write_plan
from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.model.errors import ScenarioError
from mavstealth.model.plan import PathSource
from mavstealth.planning.planner import plan_scenario
from test_planner import FAST, RADAR, SMALL

WEAK_COLONY = "ants = 2\niterations = 1\nheuristic_weight = 0.5\nseed = 3\n"


def _scenario(path_line: str = ""):
    text = SMALL.replace("ants = 12\niterations = 20\n", WEAK_COLONY + path_line)
    text += "".join(RADAR.format(name=f"R{i + 1}", x=x, y=y) for i, (x, y) in enumerate(((14.0, 24.0), (26.0, 13.0))))
    return parse_scenario_toml(text, source="weak.toml")


def _eq15_cost(plan, scenario) -> float:
    """alpha sum P_i + beta sum d_i / L over the plan's cells (eq. 15, start cell included)."""
    m = plan.metrics
    pd = np.array([{"ideal": c.pd_stealth, "expected": c.pd_stealth_expected, "baseline": c.pd_baseline}
                   [m.planned_with] for c in plan.cells])
    xy_km = np.array([c.center_m for c in plan.cells]) / 1e3
    steps_km = np.hypot(*np.diff(xy_km, axis=0).T)
    p = scenario.planner
    return p.alpha * float(pd.sum()) + p.beta * float(steps_km.sum()) / scenario.length_unit_km


def _cells(plan) -> list[tuple[int, int]]:
    return [(c.ix, c.iy) for c in plan.cells]


@pytest.fixture(scope="module")
def both():
    best, colony = _scenario(), _scenario('path = "colony"\n')
    return best, plan_scenario(best, settings=FAST), colony, plan_scenario(colony, settings=FAST)


def test_default_flies_the_optimum_where_the_colony_misses_it(both):
    best_sc, best, _, colony = both
    for mode in ("stealth", "baseline"):
        b, c = getattr(best, mode).metrics, getattr(colony, mode).metrics
        assert c.aco_gap > 1e-3, f"{mode}: the weak colony found the optimum; the test needs it to miss"
        assert b.flown_path is PathSource.OPTIMUM and c.flown_path is PathSource.COLONY
        # the same searches either way: the choice changes which path flies, not the costs
        assert (b.cost, b.optimum_cost, b.aco_gap) == (c.cost, c.optimum_cost, c.aco_gap)
        # the plan's cells cost what Dijkstra reported, the colony-only plan's what the colony did
        # (the sums are over ~10-50 terms of ~1: a few ulps of the ~10-40 total)
        flown = getattr(best, mode)
        assert _eq15_cost(flown, best_sc) == pytest.approx(b.optimum_cost, rel=1e-12)
        assert _eq15_cost(getattr(colony, mode), best_sc) == pytest.approx(c.cost, rel=1e-12)
        assert b.flown_cost == b.optimum_cost < c.flown_cost == c.cost
        assert _cells(flown) != _cells(getattr(colony, mode))
        # both paths' length and max Pd are reported whichever flies
        assert b.length_km == pytest.approx(b.optimum_length_km, rel=1e-15)
        assert c.length_km == pytest.approx(c.colony_length_km, rel=1e-15)
        assert (b.colony_length_km, b.optimum_length_km) == (c.colony_length_km, c.optimum_length_km)
        assert (b.colony_max_pd, b.optimum_max_pd) == (c.colony_max_pd, c.optimum_max_pd)


def test_the_choice_survives_plan_json(both, tmp_path):
    _, best, _, _ = both
    path = write_plan(tmp_path / "plan.json", best.stealth)
    d = json.loads(path.read_text())["metrics"]
    assert d["flown_path"] == "optimum" and d["colony_length_km"] > 0 and d["colony_max_pd"] >= 0
    assert read_plan(path).metrics == best.stealth.metrics
    # a plan written before the choice was recorded reads as the colony's
    for k in ("flown_path", "colony_length_km", "colony_max_pd"):
        d.pop(k)
    from mavstealth.model.plan import PlanMetrics

    old = PlanMetrics.from_dict(d)
    assert old.flown_path is PathSource.COLONY and old.colony_length_km is None and math.isfinite(old.cost)


def test_a_colony_that_finds_the_optimum_flies_its_own_path():
    from test_planner import small_scenario

    s, _ = small_scenario()  # 12 ants x 20 iterations find this optimum
    out = plan_scenario(s, settings=FAST)
    for plan in (out.stealth, out.baseline):
        assert plan.metrics.aco_gap <= 1e-12 and plan.metrics.flown_path is PathSource.COLONY


@pytest.mark.parametrize("value, allowed", [("dijkstra", "'best', 'colony'"), (1, "'best', 'colony'")])
def test_a_bad_path_choice_is_named(value, allowed):
    line = f"path = {json.dumps(value)}\n"
    with pytest.raises(ScenarioError, match=rf"planner.path = .*must be one of {allowed}"):
        _scenario(line)
