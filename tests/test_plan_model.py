"""Plan modes are a PlanMode (strings converted, unknown ones refused); plan.json keeps the strings."""

import json

import numpy as np
import pytest

from mavstealth.model.plan import Plan, PlanMode, PlannedCell, plan_from_dict, plan_to_dict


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
