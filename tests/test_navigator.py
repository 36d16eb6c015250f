"""The ArduCopter navigator model (sim/core/navigator.py) and the sim flying with it.

References: the limits the S-curve must keep (speed, acceleration, jerk, ends at rest), figures
measured on ArduCopter 4.8 SITL (issue 12, ``shared/ardupilot-sitl/README.md``,
``tests/bench/bench_navigator.py``), and the formation check, which the ideal navigator passes
and the ArduCopter one must fail, as SITL does.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sim_fixtures as F  # noqa: E402
from paths import SHIPPED_SCENARIO  # noqa: E402

from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from sim.core.checks import run_check  # noqa: E402
from sim.core.executor import EventKind  # noqa: E402
from sim.core.navigator import (ArduCopterParams, NavLeg, Navigator, chain_trajectory,  # noqa: E402
                                lean_limited_speed_m_s, plan_leg)
from sim.core.params import VehicleParams  # noqa: E402
from sim.core.runner import run_missions  # noqa: E402

SC = F.scenario()  # the scenario of the hand-built missions
SHIPPED = read_scenario(SHIPPED_SCENARIO)
DEFAULTS = ArduCopterParams()  # ArduCopter 4.8's defaults: WP_SPD_UP 2.5, ATC_ANGLE_MAX 30, ...
DERIVED = ArduCopterParams.from_autopilot({"WP_SPD": 16, "WP_SPD_UP": 5, "WP_SPD_DN": 1.5, "ATC_ANGLE_MAX": 48})


def _leg(length_m, speed=15.0, ap=DEFAULTS, direction=(1.0, 0.0, 0.0)):
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    c, _ = plan_leg(np.zeros(3), length_m * u, speed, ap.wp_speed_up_m_s, ap.wp_speed_dn_m_s, ap)
    return c


@pytest.mark.parametrize("length_m, speed, ap", [
    (0.3, 15.0, DEFAULTS), (24.0, 15.0, DEFAULTS), (29.0, 15.0, DERIVED), (120.0, 15.0, DERIVED),
    (800.0, 15.0, DEFAULTS), (3452.0, 15.0, DERIVED), (60.0, 3.75, DERIVED),
])
def test_scurve_keeps_its_limits_and_ends_at_rest(length_m, speed, ap):
    c = _leg(length_m, speed, ap)
    t = np.linspace(0.0, c.t_total_s, 20001)
    s, v, a = c.state(t)
    assert s[0] == 0.0 and v[0] == 0.0
    assert s[-1] == pytest.approx(length_m, abs=1e-6) and abs(v[-1]) < 1e-6
    assert np.all(np.diff(s) >= -1e-9)
    assert v.max() <= min(speed, ap.speed_cap_m_s) + 1e-6
    assert np.abs(a).max() <= ap.wp_accel_m_s2 + 1e-6
    jerk = np.diff(a) / np.diff(t)
    assert np.abs(jerk).max() <= ap.wp_jerk_m_s3 * 1.02
    # the acceleration block covers at most half the leg
    assert c.state([c.t_accel_s])[0][0] <= 0.5 * length_m + 1e-6


@pytest.mark.parametrize("length_m, ap, peak_sitl_m_s, tol", [
    # peak speeds of single legs flown on SITL (SIM2, uav-01/02, two flights): 24 m formation-change
    # legs 4.96-5.04 m/s; the 120 m lead-in at 15 m/s commanded 14.13-14.24 m/s
    (24.0, DERIVED, 5.0, 0.1),
    (120.0, DERIVED, 14.18, 0.1),
])
def test_short_legs_peak_below_the_commanded_speed_as_on_sitl(length_m, ap, peak_sitl_m_s, tol):
    assert _leg(length_m, 15.0, ap).v_peak_m_s == pytest.approx(peak_sitl_m_s, abs=tol)


@pytest.mark.parametrize("angle_deg, speed_m_s", [(30.0, 10.36), (45.0, 15.0)])
def test_the_lean_limit_caps_the_speed(angle_deg, speed_m_s):
    assert lean_limited_speed_m_s(angle_deg) == pytest.approx(speed_m_s)
    ap = ArduCopterParams(angle_max_deg=angle_deg)
    assert _leg(3000.0, 15.0, ap).v_peak_m_s == pytest.approx(speed_m_s)


def test_climb_is_limited_by_wp_spd_up():
    # straight up: WP_SPD_UP; 80 m up and 75 m across at 3.75 m/s: the horizontal limit binds at 48 deg
    assert _leg(200.0, 15.0, DEFAULTS, (0, 0, 1)).v_peak_m_s == pytest.approx(2.5)
    assert _leg(400.0, 15.0, DEFAULTS, (0, 0, -1)).v_peak_m_s == pytest.approx(1.5)
    c = _leg(np.hypot(80.0, 75.0), 3.75, DERIVED, (75.0, 0.0, 80.0))
    assert c.v_peak_m_s == pytest.approx(3.75 * np.hypot(80, 75) / 75, rel=1e-3)


def _formation_change_chain(ap):
    """A held leg, three 24-29 m formation-change legs, the next held leg (all at 15 m/s)."""
    pts = [(800.0, 0.0, 0.0), (824.0, 2.0, 0.0), (850.0, 6.0, 0.0), (879.0, 8.0, 0.0), (1700.0, 8.0, 0.0)]
    legs = [NavLeg(np.array(p), k + 1, 15.0, ap.wp_speed_up_m_s, ap.wp_speed_dn_m_s) for k, p in enumerate(pts)]
    return chain_trajectory(np.zeros(3), legs, ap)


@pytest.mark.parametrize("ap", [DEFAULTS, DERIVED])
def test_formation_change_legs_take_about_five_seconds(ap):
    # issue 12: 24-29 m legs planned at 1.6-2.0 s are flown in 4.8-5.2 s at 4.7-5.5 m/s
    r = _formation_change_chain(ap)
    short = np.diff(r.reached_s)[:3]
    assert np.all((short > 4.6) & (short < 5.4)), short
    assert np.all(short > 2.3 * 2.0)  # 2.4-3x the planned 1.6-2.0 s
    # the fast waypoints are corners, not stops: the target never comes to rest in the change
    t = np.linspace(r.reached_s[0], r.reached_s[3], 400)
    v = np.linalg.norm(np.diff(np.column_stack([np.interp(t, r.t_s, r.p_m[:, a]) for a in range(3)]), axis=0),
                       axis=1) / np.diff(t)
    assert v.min() > 3.0 and v.max() < 6.5


def test_corners_start_the_next_leg_later_than_straight_continuations():
    ap = DEFAULTS
    c0 = _leg(500.0, 10.0, ap)

    def chain(second):
        legs = [NavLeg(np.array([500.0, 0, 0]), 1, 10.0, 2.5, 1.5), NavLeg(np.array(second), 2, 10.0, 2.5, 1.5)]
        return chain_trajectory(np.zeros(3), legs, ap)

    straight, corner = chain([1000.0, 0, 0]), chain([500.0, 500.0, 0])
    overlap_straight = straight.start_s[0] + c0.t_total_s - straight.start_s[1]
    overlap_corner = corner.start_s[0] + c0.t_total_s - corner.start_s[1]
    # straight on: the next leg starts as this one starts to decelerate; a right angle: only once
    # the blended target stays within WP_RADIUS_M of the corner
    assert overlap_straight > 0.9 * c0.t_accel_s
    assert 0.0 < overlap_corner < overlap_straight - 2.0
    t = np.linspace(corner.start_s[1], corner.reached_s[0] + 2.0, 200)
    p = np.column_stack([np.interp(t, corner.t_s, corner.p_m[:, a]) for a in range(3)])
    off_polyline = np.minimum(np.abs(p[:, 1]), np.abs(p[:, 0] - 500.0))
    assert off_polyline.max() < ap.wp_radius_m


def test_params_validate_and_read_autopilot_names():
    assert VehicleParams(navigator="arducopter").navigator is Navigator.ARDUCOPTER
    assert VehicleParams().navigator is Navigator.IDEAL
    with pytest.raises(ValueError, match="navigator = 'px4': allowed ideal, arducopter"):
        VehicleParams(navigator="px4")
    with pytest.raises(ValueError, match="wp_jerk_m_s3 = -1"):
        ArduCopterParams(wp_jerk_m_s3=-1)
    # finite but absurd values gave a check that never ended (WP_SPD=1e308, WP_ACC=1e-9)
    with pytest.raises(ValueError, match=r"wp_speed_m_s = 1e\+308: allowed <= 50"):
        ArduCopterParams.from_autopilot({"WP_SPD": 1e308})
    with pytest.raises(ValueError, match=r"wp_accel_m_s2 = 1e-09: allowed >= 0.5"):
        ArduCopterParams.from_autopilot({"WP_ACC": 1e-9})
    ap = ArduCopterParams.from_autopilot({"ATC_ANGLE_MAX": 45, "WP_SPD_UP": 5, "SOMETHING_ELSE": 3})
    assert (ap.angle_max_deg, ap.wp_speed_up_m_s, ap.wp_accel_m_s2) == (45.0, 5.0, 2.5)


def _reached(result, vehicle):
    out = {}
    for e in result.events:
        if e.vehicle == vehicle and e.kind is EventKind.REACHED:
            out.setdefault(e.seq, e.t_s)
    return out


def test_the_sim_flies_later_than_planned_and_in_order():
    missions, plan = F.build()
    vp = VehicleParams.from_scenario(SC, navigator=Navigator.ARDUCOPTER, arducopter=DEFAULTS)
    res = run_missions(missions, vp, F.ORIGIN, epoch_utc=F.EPOCH)
    ideal = run_missions(missions, VehicleParams.from_scenario(SC), F.ORIGIN, epoch_utc=F.EPOCH)
    assert res.completed and ideal.completed
    for i in range(len(missions)):
        nav, idl = _reached(res, i), _reached(ideal, i)
        assert sorted(nav) == sorted(idl)
        seqs = sorted(nav)
        assert all(nav[a] < nav[b] for a, b in zip(seqs, seqs[1:]))
        # the take-off alone (spool-up, WP_SPD_UP 2.5 with a jerk-limited start and stop) is late
        assert nav[seqs[0]] > idl[seqs[0]] + 2.0


def test_the_formation_check_fails_with_the_arducopter_navigator():
    # equal leg times on paper, unequal lengths: the S-curves differ, the formation does not hold
    missions, plan = F.build()
    ok, _ = run_check(plan, SC, missions, epoch_utc=F.EPOCH)
    vp = VehicleParams.from_scenario(SC, navigator=Navigator.ARDUCOPTER)
    bad, _ = run_check(plan, SC, missions, epoch_utc=F.EPOCH, params=vp)
    assert ok.formation_ok and ok.status == 0
    assert not bad.formation_ok and bad.status == 1
    assert bad.max_error_m > 2 * bad.tolerance_m


def test_cli_check_navigator_option(tmp_path, cli):
    from test_sim_checks import _plan_dir

    missions, plan = F.build()
    d = _plan_dir(tmp_path, missions, plan)
    r = cli("check", d, "--no-png", "--navigator", "arducopter", "--autopilot-param", "ATC_ANGLE_MAX=45",
            env={"COLUMNS": "200"})
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL" in r.stdout
    assert not json.loads((d / "check.json").read_text())["formation_ok"]
    r = cli("check", d, "--no-png", "--navigator", "arducopter", "--autopilot-param", "WP_SPEED=3")
    assert r.returncode == 2 and "expected NAME=VALUE with NAME one of WP_SPD" in r.stderr
    r = cli("check", d, "--no-png", "--autopilot-param", "WP_SPD=3")
    assert r.returncode == 2 and "needs --navigator arducopter" in r.stderr


@pytest.fixture(scope="module")
def shipped_pair(shipped_job):
    """uav-01 and uav-02 of the shipped job."""
    from mavstealth.io.mission_files import read_mission_dir

    return read_mission_dir(shipped_job)[:2]


@pytest.mark.slow
def test_shipped_missions_fail_the_formation_check_with_the_arducopter_navigator(shipped_job):
    # SITL, defaults: 7.5-9.4 m along-track relative error in the held segments, no sample within
    # 30 mm (issue 12). uav-01..03 of the shipped job, the whole mission (~1.5 min)
    from mavstealth.cli.commands.check import _read_inputs

    plan, scenario, missions = _read_inputs(shipped_job)
    vp = VehicleParams.from_scenario(scenario, navigator=Navigator.ARDUCOPTER)
    report, _ = run_check(plan, scenario, missions[:3], params=vp)
    assert report.completed
    assert not report.formation_ok and report.status == 1
    assert report.max_error_m > 1.0  # metres, against a 30 mm tolerance


@pytest.mark.slow
# the climb to staging (80 m up, 75 m across, 20 s on paper), flown on SITL (bench_navigator,
# plan of 362 items): 36.7 s with ArduCopter's defaults (WP_SPD_UP 2.5; the issue quotes 41.7 s,
# measured differently), 26.2 s with the derived parameters (WP_SPD_UP 5, ATC_ANGLE_MAX 48)
@pytest.mark.slow
@pytest.mark.parametrize("ap, climb_s", [(DEFAULTS, (34.0, 40.0)), (DERIVED, (24.0, 29.0))])
def test_shipped_missions_fly_as_on_sitl(shipped_pair, ap, climb_s):
    m = shipped_pair[0]
    origin = (m.home_lat_deg, m.home_lon_deg, m.home_alt_m)
    vp = VehicleParams.from_scenario(SHIPPED, navigator=Navigator.ARDUCOPTER, arducopter=ap)
    cells = 3
    horizon = m.segments[cells - 1].t_exit_s
    res = run_missions(shipped_pair, vp, origin, max_time_s=2.0 * horizon + 300.0)
    seqs = m.metadata["waypoint_seqs"]
    arr, dep = m.metadata["arrival_s"], m.metadata["departure_s"]
    r = [_reached(res, i) for i in range(2)]
    climb = r[0][seqs[1]] - (r[0][seqs[0]] + m.items[seqs[0]].param1)
    assert climb_s[0] < climb < climb_s[1]
    # every short formation-change leg takes 2.4-3.5x its planned time
    held = {s.exit_seq for s in m.segments} | {s.entry_seq for s in m.segments}
    n_short = 0
    for j in range(len(seqs) - 1):
        a, b = seqs[j], seqs[j + 1]
        planned = arr[j + 1] - dep[j]
        if b in r[0] and planned < 2.5 and b not in held and b <= m.segments[cells - 1].exit_seq:
            flown = r[0][b] - r[0][a]
            assert 2.0 * planned < flown < 3.6 * planned, (j, planned, flown)
            n_short += 1
    assert n_short >= 4
    # the two UAVs enter their held segments at different times: the formation is not held
    for seg0, seg1 in zip(m.segments[:cells], shipped_pair[1].segments[:cells]):
        assert r[0][seg0.entry_seq] > seg0.t_entry_s + 20.0
        assert abs(r[0][seg0.entry_seq] - r[1][seg1.entry_seq]) > 0.002  # 30 mm at 15 m/s
