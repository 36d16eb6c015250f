"""Contract test with the built-in sim: the missions fly in step, in formation and separated."""

from __future__ import annotations

import pytest

from mavstealth.missions.build import build_missions
from mavstealth.io.scenario_file import read_scenario

from missions_support import SCENARIO_PATH, make_plan

checks = pytest.importorskip("sim.core.checks")


@pytest.mark.parametrize("moves, seed", [("ED", 4), ("NDE", 4)])
@pytest.mark.slow
def test_missions_fly_in_the_sim(moves, seed):
    scenario = read_scenario(SCENARIO_PATH)
    plan = make_plan(scenario, moves, seed=seed)
    report = build_missions(plan, scenario)
    check, result = checks.run_check(plan, scenario, report.missions, rate_hz=50.0)
    assert check.completed
    assert check.formation_ok, [v for v in check.violations if v.kind != "separation"][:3]
    assert check.separation_ok, [v for v in check.violations if v.kind == "separation"][:3]
    assert check.min_separation_m >= scenario.swarm.min_separation_m
    assert not [e for e in result.events if e.kind.value == "waiting"]  # every waypoint reached on time
    # held windows open exactly as planned, up to the one offset of take-off + hover before t = 0
    offsets = [c.t_open_s - report.missions[0].segments[c.cell].t_entry_s for c in check.cells]
    assert max(offsets) - min(offsets) <= 0.05
    for c in check.cells:
        assert c.entry_spread_s <= 0.05
        assert max(c.max_error_m) <= scenario.swarm.tolerance_m
