"""The built-in sim's autopilot guards (sim.core.guards): the fence and the battery act in flight.

The flights are the built-in sim's (FleetSim, its executor's geodesy); what is checked is read
from the flown positions and events, not from the guards' own figures alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from paths import SHIPPED_SCENARIO


@pytest.fixture(scope="module")
def flight():
    from missions_support import make_plan

    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.missions.build import build_missions

    scenario = read_scenario(SHIPPED_SCENARIO)
    plan = make_plan(scenario, "E")
    return scenario, plan, build_missions(plan, scenario).missions[:3]


def _sim(scenario, missions):
    from sim.core.params import VehicleParams
    from sim.core.runner import FleetSim

    o = scenario.origin
    sim = FleetSim(len(missions), VehicleParams.from_scenario(scenario), (o.lat_deg, o.lon_deg, o.alt_m))
    for i, m in enumerate(missions):
        sim.load_mission(i, m)
    return sim


def test_guard_defaults_are_the_failsafe_table():
    from mavstealth.missions.autopilot_params import FAILSAFES
    from sim.core.guards import BatteryGuard, FenceGuard
    import inspect

    chosen = {f.parameter: f.value for f in FAILSAFES}
    assert inspect.signature(FenceGuard).parameters["action"].default == chosen["FENCE_ACTION"]
    battery = inspect.signature(BatteryGuard).parameters
    assert battery["low_action"].default == chosen["BATT_FS_LOW_ACT"]
    assert battery["critical_action"].default == chosen["BATT_FS_CRT_ACT"]


def test_fence_breach_brakes_the_vehicle_where_it_left_the_polygon(flight):
    """A fence that holds the pads only: each vehicle breaches on its way out and holds there."""
    from mavstealth.missions.fence import fence_for_missions
    from sim.core.guards import FenceGuard
    from sim.core.runner import Recorder

    scenario, _plan, missions = flight
    pads = [dataclasses.replace(m, items=m.items[:3]) for m in missions]  # home, take-off, first waypoint
    small = dataclasses.replace(fence_for_missions(pads, buffer_m=20.0), alt_max_m=500.0)  # the polygon alone
    sim = _sim(scenario, missions)
    home_h = [h for _la, _lo, h in sim.executor.home_geodetic]
    guard = FenceGuard(small, sim.executor.enu_to_geodetic, home_h)
    rec = Recorder(50.0, 10.0)
    sim.start()
    sim.run(400.0, [rec], guards=[guard])
    assert sorted(e.vehicle for e in guard.events) == [0, 1, 2]
    t, p = rec.t_s, rec.positions_m
    for e in guard.events:
        assert "polygon breached" in e.detail
        k = int(np.searchsorted(t, e.t_s))
        after = p[:, e.vehicle, k:]
        lat, lon, _h = sim.executor.enu_to_geodetic(after[:, -1])
        assert not small.contains(float(lat), float(lon))  # it stays outside, where it braked
        drift = np.linalg.norm(after[:2, -1] - after[:2, 0])
        assert drift < 25.0, drift  # braked within a second of the breach at < 15 m/s, then held
    assert not sim.executor.done()  # the braked vehicles hold: no mission finishes


def test_critical_battery_lands_the_vehicle_where_it_is(flight):
    from sim.core.executor import EventKind
    from sim.core.guards import BatteryGuard

    scenario, _plan, missions = flight
    sim = _sim(scenario, missions)
    guard = BatteryGuard(len(missions), endurance_s=300.0, reserve_fraction=0.2)
    sim.start()
    sim.run(900.0, guards=[guard])
    kinds = [(e.kind, e.vehicle) for e in guard.events]
    assert kinds.count(("battery_low", 0)) == 1 and kinds.count(("battery_critical", 0)) == 1
    crit = next(e for e in guard.events if e.kind == "battery_critical" and e.vehicle == 0)
    assert crit.t_s == pytest.approx(0.9 * 300.0, abs=1.5)  # 10 % left: half the reserve
    landed = [e for e in sim.executor.events if e.kind is EventKind.LANDED and e.vehicle == 0]
    assert landed and landed[0].t_s > crit.t_s
    lat, lon, rel, _h = sim.position_geodetic(0)
    pad = missions[0].items[1]
    assert abs(rel) < 0.5 and np.hypot((lat - pad.x * 1e-7) * 111e3, (lon - pad.y * 1e-7) * 91e3) > 100.0  # not its pad


def test_check_reports_fence_and_battery(flight):
    from sim.core.checks import run_check

    scenario, plan, missions = flight
    short = dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, endurance_min=60.0))
    report, _ = run_check(plan, short, missions)
    d = report.to_dict()
    assert d["fence_ok"] and d["fence"]["breaches"] == [] and d["fence"]["highest_m"] < d["fence"]["alt_max_m"]
    assert d["battery_ok"] and 0.2 < d["battery"]["min_remaining_fraction"] < 1.0
    tight = dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, endurance_min=10.0))
    report, _ = run_check(plan, tight, missions)
    assert not report.battery_ok and report.status == 1
    assert {e["kind"] for e in report.battery["events"]} >= {"battery_low"}
