"""Contract test with the built-in sim: the missions fly in step, in formation and separated."""

from __future__ import annotations

import pytest

from mavstealth.missions.build import build_missions
from mavstealth.io.scenario_file import read_scenario
from sim.core import checks

from missions_support import SCENARIO_PATH, make_plan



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


@pytest.mark.slow
@pytest.mark.parametrize("moves, seed", [("ED", 4), ("NDE", 4)])
def test_a_budget_the_sim_would_fail_is_refused_at_plan_time(moves, seed):
    """3 GHz copy of the shipped scenario: the encoding alone (8.4 mm) fits the 10 mm tolerance,
    the expected tracking error of the formation changes does not; the sim confirms it."""
    from mavstealth.io.scenario_file import parse_scenario_toml
    from mavstealth.model.errors import MissionError

    text = open(SCENARIO_PATH, encoding="utf-8").read().replace("freq_hz = 1.0e9", "freq_hz = 3.0e9")
    scenario = parse_scenario_toml(text, source="3ghz.toml")
    plan = make_plan(scenario, moves, seed=seed)
    with pytest.raises(MissionError) as info:
        build_missions(plan, scenario)
    msg = str(info.value)
    assert "precision budget" in msg and "tolerance 10.0 mm" in msg and "tracking error" in msg
    held = float(msg.split("allow_precision_m >= ")[1].split()[0])
    report = build_missions(plan, scenario, allow_precision_m=held)  # lowered explicitly: accepted
    tol = scenario.swarm.tolerance_m
    assert report.encoding_error_rel_m < tol < report.encoding_error_rel_m + report.tracking_error_m <= held
    check, _ = checks.run_check(plan, scenario, report.missions, rate_hz=50.0)
    assert check.completed and not check.formation_ok  # what the refusal predicted
    assert tol < check.max_error_m <= report.encoding_error_rel_m + report.tracking_error_m


def test_tracking_model_is_the_sim_controller():
    """The budget's step response: the sim's default gains, and the loop integrated step by step."""
    import numpy as np

    from mavstealth.missions.build import MissionOptions, velocity_step_response
    from sim.core.params import VehicleParams

    p = VehicleParams()
    assert MissionOptions().tracking_gains == (p.position_gain_per_s, p.integral_gain_per_s2)
    tau, kp, ki = p.velocity_time_constant_s, p.position_gain_per_s, p.integral_gain_per_s2
    g = velocity_step_response(tau, kp, ki)
    dt, n = 1e-4, 200_000  # 20 s: reference velocity 1 m/s from t = 0, vehicle at rest
    e = q = v = 0.0
    want = {}
    for k in range(1, n + 1):
        v_cmd = 1.0 + kp * e + ki * q
        v += dt * (v_cmd - v) / tau
        e += dt * (1.0 - v)
        q += dt * e
        if k % 20_000 == 0:
            want[k * dt] = e
    t = np.array(list(want))
    np.testing.assert_allclose(g(t), np.array(list(want.values())), atol=2e-5)
    assert g(np.array([-1.0, 0.0]))[0] == 0.0
