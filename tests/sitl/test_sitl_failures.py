"""One vehicle's fault in the middle of a held segment on ArduCopter SITL (issue 20 part 4, issue 19 part 3).

Three vehicles of the flyable scenario (uav-01..03, each other's nearest neighbours in cell 0,
3.3-3.5 m apart), flown with their time-keeping, abort bounds and planned escapes on the shared
SITL clock, cut after cell 1 (the others fly on through the change and into cell 1); the fault hits uav-02 (between the other two along the track, 3.1 m
above uav-01) inside the held segment. The flights and the analysis are
``tests/bench/bench_failures.py`` (its docstring: the faults, the time axis, the truth); every test
asserts on the dataflash truth that every pair still flying stays >= 3.0 m apart from the
injection on (uav-02's pairs to the end of the flight, the other pair to the end of the held
segment: after it the two fly the plan's formation change, the nominal flight), and what uav-02 did (its modes, its script's events, its height).
Every test also checks the nominal flight before the fault, from the take-off through cell 0 (the
victim's pairs to the injection): every pair >= 3.0 m, and the three took off within 300 ms of GPS
time (the time-keeping's start gate; issue 19: the settle-leg blend and a skewed start brought
pairs to 2.5 m and 0.7 m before the fixes, docs/sitl.md). One plan per
module (~20 s), one flight per test (32-58 s wall at x10 at load average 8-9, 42-73 s at 12-14: boot 1 s,
the shared clock's alignment 6-49 s (3-4 s since it aligns to 0.3 s: the start gate; the module 111 s), upload 3-4 s, ~130 s of vehicle time to the fault and 25-30 s
after it, 15-21 s; the module 212-240 s). Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names
the binary; every instance is stopped by its PID.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))
SPEEDUP = 10.0
MIN_SEPARATION_M = 3.0
FIRST_INSTANCE = 40  # search free instances from here (the other SITL files start lower)
NOMINAL_EVENTS = ["epoch", "start", "take-over", "entry", "exit"]  # the time-keeping's events through cell 0
GATE_SPREAD_S = 0.3  # the gate's take-offs on the GPS axis: 1-150 ms (the scripts see the epoch late under load); 0.6-2.9 s before it


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    import bench_failures as bench

    missions, abort_plan = bench.plan(tmp_path_factory.mktemp("plan") / "job")
    return missions, abort_plan, bench.faults(bench.track_heading_deg(missions[0]))


def _fly(planned, name, tmp_path, watch_s):
    import bench_failures as bench

    missions, abort_plan, faults = planned
    flight = bench.fly(missions, abort_plan, faults[name], tmp_path, SPEEDUP, watch_s, FIRST_INSTANCE)
    res = bench.analyse(missions, flight.logs, bench.VICTIM, flight.injected_boot_s)
    print(bench.summary(name, flight, res, missions))
    return res, abort_plan


def _separated(res):
    assert len(res["after"]) == 3, res["after"]  # every pair flew after the injection
    short = {k: v for k, v in res["after"].items() if v[0] < MIN_SEPARATION_M}
    assert not short, f"pairs under {MIN_SEPARATION_M} m after the injection (m, s after it): {short}"


def _nominal_separated(res):
    """The nominal flight, before any fault: every pair >= 3.0 m on the truth from the take-off to
    the end of cell 0's held segment (the victim's pairs to the injection), and the fleet took off
    at one GPS instant (the start gate)."""
    assert len(res["nominal"]) == 3, res["nominal"]
    short = {k: v for k, v in res["nominal"].items() if v[0] < MIN_SEPARATION_M}
    assert not short, f"pairs under {MIN_SEPARATION_M} m in the nominal flight (m, s after AUTO): {short}"
    assert res["gate_s"] is not None and max(res["gate_s"]) <= GATE_SPREAD_S, res["gate_s"]


def _others_flew_on(res):
    for modes, events in zip(res["others_modes"], res["others_mstk"]):
        assert set(modes) <= {"GUIDED", "AUTO"}, modes
        assert events[:5] == NOMINAL_EVENTS, events


def _events(res, name):
    return [t for t, _c, e, *_ in res["mstk"] if e == name]


def test_gps_loss_escapes_and_holds_its_height(planned, tmp_path):
    res, plan = _fly(planned, "gps", tmp_path, 25.0)
    _nominal_separated(res)
    _separated(res)
    _others_flew_on(res)
    escape = _events(res, "escape")
    assert escape and 0.0 <= escape[0] <= 2.0, res["mstk"]  # the fix drops below 3D: at once
    modes = [m for t, m in res["modes"] if t > 0]
    assert "ALT_HOLD" in modes, res["modes"]  # the EKF failsafe (FS_EKF_ACTION 2) after the escape
    start = res["victim_start_height"]
    assert res["victim_height"][0] >= start - 1.0, (start, res["victim_height"])  # no descent into the formation
    assert res["victim_flying_at_end"]


def test_low_battery_warns_then_lands(planned, tmp_path):
    res, plan = _fly(planned, "battery", tmp_path, 28.0)
    _nominal_separated(res)
    _separated(res)
    _others_flew_on(res)
    texts = [(t, s) for t, s in res["msgs"] if t > 0]
    low = [t for t, s in texts if "Battery" in s and " low " in s]
    critical = [t for t, s in texts if "Battery" in s and "critical" in s]
    assert low and critical and low[0] < critical[0], texts
    land = [t for t, m in res["modes"] if t > 0 and m == "LAND"]
    assert land and land[0] >= critical[0] - 0.5, (res["modes"], texts)  # BATT_FS_CRT_ACT 1: Land
    assert [m for t, m in res["modes"] if low[0] <= t < critical[0]] == [], res["modes"]  # low: warn, go on
    assert res["victim_height"][0] < res["victim_start_height"] - 5.0, res["victim_height"]  # it descends


def test_link_loss_flies_on(planned, tmp_path):
    res, plan = _fly(planned, "link", tmp_path, 25.0)
    _nominal_separated(res)
    _separated(res)
    _others_flew_on(res)
    victim_modes = [m for t, m in res["modes"] if t > 0]
    assert set(victim_modes) <= {"GUIDED", "AUTO"}, res["modes"]  # no RTL, no Land
    assert [e for _t, _c, e, *_ in res["mstk"]][:5] == NOMINAL_EVENTS, res["mstk"]


def test_held_back_past_its_bound_escapes(planned, tmp_path):
    res, plan = _fly(planned, "held-back", tmp_path, 30.0)
    _nominal_separated(res)
    _separated(res)
    _others_flew_on(res)
    escape = _events(res, "escape")
    assert escape and 0.0 <= escape[0] <= 4.0, res["mstk"]  # the wind builds with SIM_WIND_TC 5 s
    err_m = next(err for _t, _c, e, _tau, err in res["mstk"] if e == "escape")
    assert -err_m > plan.bound_s[1] * 10.0, (err_m, plan.bound_s[1])  # late past its bound (10 m/s)
    assert "RTL" in [m for t, m in res["modes"] if t > escape[0]], res["modes"]  # at its layer: home
    assert res["victim_height"][1] >= plan.layers_m[1] - 0.5, (res["victim_height"], plan.layers_m[1])
