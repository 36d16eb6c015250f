"""One plan, one figure (issue 21, part 4).

`mavstealth missions PLAN_DIR` rebuilt from plan.json gives, bit for bit, the missions `run` built
from the plan in memory, prints the same named figures, and never rewrites plan.json (it did:
the plan as flown was scheduled again, so a second run printed "31 of 40 cells the planner's"
where the first printed 23, and the flight max Pd went 0.0553 -> 0.0758; offsets were also
rounded to 1 um in the file). `plan`, `run`, `missions`, `check` and `review` print the same
named figures line.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.missions.build import build_missions
from mavstealth.model.figures import NamedFigures, figures_text, named_figures
from mavstealth.model.plan import PlanSchedule, plan_from_dict, plan_to_dict

from paths import SHIPPED_SCENARIO
from test_run import SMALL

WIDE = {"COLUMNS": "2000"}  # rich prints the figures line unwrapped


def _cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "mavstealth", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=os.environ | WIDE)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    return done


def _figures_line(stdout: str) -> str:
    lines = [ln.strip() for ln in stdout.splitlines() if ln.strip().startswith("Pd of the ")]
    assert len(lines) == 1, stdout[-3000:]
    return lines[0]


def _tree_digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def test_offsets_round_trip_exactly_through_plan_json():
    rng = np.random.default_rng(4)
    from missions_support import make_plan

    scenario = parse_scenario_toml(SMALL)
    plan = make_plan(scenario, moves="DD")
    cells = tuple(type(c)(**{**c.__dict__, "offsets_m": c.offsets_m + rng.uniform(-1e-7, 1e-7, c.offsets_m.shape)})
                  for c in plan.cells)
    plan = type(plan)(**{**plan.__dict__, "cells": cells, "scenario_toml": SMALL,
                         "schedule": PlanSchedule(("planner", "forward", "forward"), 0.25, 0.5, 0.75)})
    back = plan_from_dict(json.loads(json.dumps(plan_to_dict(plan))))
    for a, b in zip(plan.cells, back.cells):
        assert np.array_equal(a.offsets_m, b.offsets_m)  # bit for bit: no rounding in the file
    assert back.schedule == plan.schedule
    bad = plan_to_dict(plan)
    bad["schedule"]["sources"] = ["planner"]
    with pytest.raises(ValueError, match="schedule.sources: 1 entries for 3 cells"):
        plan_from_dict(bad)


def test_a_scheduled_plan_is_flown_as_it_is():
    """build_missions does not choose the formations of a plan that records its schedule again."""
    from missions_support import make_plan

    scenario = parse_scenario_toml(SMALL)
    plan = make_plan(scenario, moves="DD")
    plan = type(plan)(**{**plan.__dict__, "scenario_toml": SMALL,
                         "schedule": PlanSchedule(("planner",) * 3, 0.0, 0.0, 0.0)})
    report = build_missions(plan, scenario)
    assert report.schedule is None and report.plan is plan


def test_named_figures_round_trip_and_name_each_figure():
    f = NamedFigures("stealth", "expected", True, 0.0015, 0.0553, 0.1003, 0.677, True, 39, 0.342, 0.848, 0.1003)
    assert NamedFigures.from_dict(json.loads(json.dumps(f.to_dict()))) == f
    text = figures_text(f)
    for words in ("as flown", "expected RCS", "ideal max 0.0015", "expected max 0.0553", "flight max 0.1003",
                  "held max as encoded 0.1003",
                  "39 changes", "cumulative 0.677", "baseline max 0.342"):
        assert words in text, words
    unpriced = NamedFigures("stealth", "ideal", False, 0.1, 0.2, float("nan"), 0.3, False, 0, 0.4, 0.5)
    assert "flight max not priced" in figures_text(unpriced) and "held cells only" in figures_text(unpriced)
    assert NamedFigures.from_dict(unpriced.to_dict()).flight_max_pd != NamedFigures.from_dict(
        unpriced.to_dict()).flight_max_pd  # nan survives as nan


@pytest.mark.slow
def test_missions_reproduce_run_and_every_command_prints_the_same_figures(tmp_path):
    """The shipped scenario: run, then missions twice; plan into another directory; review the log."""
    out = tmp_path / "run"
    run = _cli("run", SHIPPED_SCENARIO, "--out", out, "--no-sim", "--no-progress")
    plan_bytes = (out / "plan.json").read_bytes()
    missions_before = _tree_digest(out / "missions")
    line = _figures_line(run.stdout)
    plan = plan_from_dict(json.loads(plan_bytes))
    assert plan.schedule is not None and plan.changes is not None
    assert figures_text(plan) == re.sub(r"\s+", " ", line)
    f = named_figures(plan)
    assert f.flight_max_pd == plan.changes.flight_max_pd and f.as_flown
    assert f.baseline_max_pd == plan.metrics.other.max_pd and f.cumulative_pd == plan.changes.cumulative_pd
    assert f.ideal_max_pd == plan.metrics.pd["ideal"].max_pd and f.expected_max_pd == plan.metrics.pd["expected"].max_pd
    assert f"baseline max {plan.metrics.other.max_pd:.4g}" in line and f.held_encoded_max_pd == plan.changes.held_max_pd
    for _ in range(2):  # and again: the rebuilt plan must not drift
        m = _cli("missions", out)
        assert (out / "plan.json").read_bytes() == plan_bytes  # never rewritten
        assert _tree_digest(out / "missions") == missions_before  # the same missions, bit for bit
        assert _figures_line(m.stdout) == line
        assert "exactly as plan.json records them" in m.stdout
        planner_cells = f"formations: {plan.schedule.planner_cells} of {len(plan.cells)} cells the planner's"
        assert planner_cells in re.sub(r"\s+", " ", m.stdout)
    p = _cli("plan", SHIPPED_SCENARIO, "--out", tmp_path / "plan", "--no-png")
    assert _figures_line(p.stdout) == line  # the same plan, the same figures
    assert "max Pd, planner's formations, held cells" in p.stdout  # the planner's headline says which it is
    r = _cli("review", out / "run.mcap")
    assert _figures_line(r.stdout) == line


@pytest.mark.slow
def test_check_prints_the_plans_figures(tmp_path):
    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL, encoding="utf-8")
    out = tmp_path / "run"
    line = _figures_line(_cli("run", scenario, "--out", out, "--no-sim", "--no-progress").stdout)
    c = _cli("check", out, "--rate-hz", "10", "--no-png")
    assert _figures_line(c.stdout) == line
