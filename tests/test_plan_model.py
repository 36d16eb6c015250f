"""Plan modes are a PlanMode (strings converted, unknown ones refused); PlanMetrics round-trips through
plan.json in its documented key order."""

import json
from dataclasses import replace

import numpy as np
import pytest

from mavstealth.model.plan import (CostWeights, GridShape, ModeSummary, PathPd, PdKind, Plan, PlanMetrics, PlanMode,
                                   PlannedCell, RadarPd, plan_from_dict, plan_to_dict)


def _plan(mode) -> Plan:
    cell = PlannedCell(ix=0, iy=0, center_m=(2500.0, 2500.0), offsets_m=np.zeros((2, 3)),
                       phase_bits=np.zeros(2, dtype=np.int8), pd_stealth=0.0, pd_stealth_expected=0.0,
                       pd_baseline=0.0)
    return Plan(scenario_name="s", scenario_toml="", mode=mode, cells=(cell,))


@pytest.mark.parametrize("mode, expected", [("stealth", PlanMode.STEALTH), ("baseline", PlanMode.BASELINE),
                                            (PlanMode.BASELINE, PlanMode.BASELINE)])
def test_modes_become_plan_modes_and_round_trip_as_strings(mode, expected):
    plan = _plan(mode)
    assert plan.mode is expected and plan.mode == expected.value
    text = json.dumps(plan_to_dict(plan))
    assert json.loads(text)["mode"] == expected.value
    assert plan_from_dict(json.loads(text)).mode is expected


def test_an_unknown_mode_is_refused_by_name():
    with pytest.raises(ValueError, match="mode = 'sneaky': must be one of 'stealth', 'baseline'"):
        _plan("sneaky")


def _metrics() -> PlanMetrics:
    pd = PathPd(0.25, 0.125, 0.5)
    return PlanMetrics(
        mode="stealth", planned_with="ideal", length_km=10.0, straight_line_km=9.0, cells=2, max_pd=0.25,
        mean_pd=0.125, cumulative_pd=0.5, pd={k: pd for k in ("ideal", "expected", "baseline")},
        pd_per_radar={"R1": RadarPd(0.25, 0.5)}, cost=1.5, optimum_cost=1.25, aco_gap=0.2, optimum_length_km=9.5,
        optimum_max_pd=0.5, aco_seconds=0.1, dijkstra_seconds=0.01, weights=CostWeights(0.5, 0.5, 5.0),
        grid=GridShape(4, 4, 5.0), cell_status_on_path={"synthesized": 2}, worst_peak_suppression_db=-3.0,
        tightest_required_tolerance_m=None, tolerance_m=0.03,
        other=ModeSummary(12.0, 0.5, 0.25, 0.75, 3, 0.0), seconds={"total": 1.0})


def test_metrics_round_trip_in_plan_json_order():
    m = _metrics()
    d = json.loads(json.dumps(m.to_dict()))
    assert list(d)[:5] == ["mode", "planned_with", "length_km", "straight_line_km", "cells"]
    assert list(d)[-3:] == ["tolerance_m", "baseline_summary", "seconds"]
    assert d["normalization"]["step_cost"] == "alpha * P_cell + beta * d_km / length_unit_km"
    assert PlanMetrics.from_dict(d) == m
    assert m.mode is PlanMode.STEALTH and m.planned_with is PdKind.IDEAL
    assert m["pd"]["expected"] == {"max_pd": 0.25, "mean_pd": 0.125, "cumulative_pd": 0.5} == dict(m)["pd"]["ideal"]
    plan = replace(_plan("stealth"), metrics=m)
    assert plan_from_dict(json.loads(json.dumps(plan_to_dict(plan)))).metrics == m
    assert plan_from_dict(json.loads(json.dumps(plan_to_dict(_plan("baseline"))))).metrics is None
