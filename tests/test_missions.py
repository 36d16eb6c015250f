"""Per-UAV missions: structure, synchronization, speed limits, held segments, precision budget."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavstealth.model.errors import MissionError
from mavstealth.physics.geodesy import decode_deg_e7, local_delta_enu, reference_to_geodetic
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, validate_items
from mavstealth.missions.build import FinalAction, build_missions
from mavstealth.io.scenario_file import parse_scenario_toml

from missions_support import SCENARIO_PATH, make_plan

MOVES = "EDNDEEDN"  # 9 cells: straight, diagonal and 90-degree turns


@pytest.fixture(scope="module")
def scenario(shipped_scenario):
    return shipped_scenario


@pytest.fixture(scope="module")
def plan(scenario):
    return make_plan(scenario, MOVES, seed=5)


@pytest.fixture(scope="module")
def report(plan, scenario):
    return build_missions(plan, scenario)


def _positions(mission):
    """Decoded (lat, lon, alt above home) of the mission's NAV_WAYPOINTs in order."""
    wps = [mission.items[s] for s in mission.metadata["waypoint_seqs"]]
    return np.array([[decode_deg_e7(w.x), decode_deg_e7(w.y), w.z] for w in wps])


def _leg_speeds(mission):
    """Ground speed in force on each leg after t = 0: the last DO_CHANGE_SPEED before its waypoint."""
    seqs = mission.metadata["waypoint_seqs"]
    speeds, current = [], None
    for a, b in zip(seqs[:-1], seqs[1:]):
        for it in mission.items[a + 1:b]:
            if it.command == MavCmd.DO_CHANGE_SPEED:
                assert it.param1 == 1.0 and it.param3 == -1.0
                current = it.param2
        speeds.append(current)
    return np.array(speeds)


def test_structure_ardupilot(report, scenario):
    for i, m in enumerate(report.missions):
        validate_items(m.items)
        assert m.sysid == 1 + i and m.uav == i and m.autopilot is Autopilot.ARDUPILOT
        home = m.items[0]
        assert home.command == MavCmd.NAV_WAYPOINT and home.frame == MavFrame.GLOBAL_INT and home.current == 0
        assert home.z == scenario.origin.alt_m
        assert m.items[1].command == MavCmd.NAV_TAKEOFF and m.items[1].current == 1
        assert m.items[1].z == pytest.approx(scenario.vehicle.takeoff_altitude_m, abs=6e-3)  # whole cm + 5 mm guard
        assert m.items[-1].command == MavCmd.NAV_LAND
        assert (m.items[-1].x, m.items[-1].y) == (m.items[-2].x, m.items[-2].y)  # lands where it hovers
        assert {it.mission_type for it in m.items} == {0}
        # after t = 0: waypoints, each leg flown at the ground speed of the last DO_CHANGE_SPEED
        seqs = m.metadata["waypoint_seqs"]
        assert m.items[seqs[0] + 1].command == MavCmd.DO_CHANGE_SPEED  # the first leg sets its speed
        for s in seqs:
            assert m.items[s].command == MavCmd.NAV_WAYPOINT and m.items[s].frame == MavFrame.GLOBAL_RELATIVE_ALT_INT
        between = {it.command for it in m.items[seqs[0] + 1:seqs[-1]]}
        assert between == {MavCmd.NAV_WAYPOINT, MavCmd.DO_CHANGE_SPEED}
        np.testing.assert_array_equal(_leg_speeds(m), m.metadata["leg_speeds_m_s"])


@pytest.mark.slow
def test_structure_px4_sysid_base_and_rtl(scenario):
    # RTL lands every UAV on its own launch pad, a fixed assignment; for some final formations
    # (seeds 5 and 7 of 12 here) that move cannot be separated and RTL is refused (next test).
    rtl_plan = make_plan(scenario, MOVES, seed=6)
    r = build_missions(rtl_plan, scenario, autopilot="px4", sysid_base=101, final=FinalAction.RTL)
    for i, m in enumerate(r.missions):
        validate_items(m.items)
        assert m.sysid == 101 + i
        assert m.items[0].command == MavCmd.NAV_TAKEOFF and m.items[0].current == 1
        assert m.items[-1].command == MavCmd.NAV_RETURN_TO_LAUNCH
    with pytest.raises(MissionError, match="sysid_base = 230"):
        build_missions(rtl_plan, scenario, sysid_base=230)


def test_rtl_that_cannot_be_separated_is_refused_with_names(plan, scenario):
    with pytest.raises(MissionError, match=r"RTL: same pad as at launch.*uav-\d\d and uav-\d\d"):
        build_missions(plan, scenario, autopilot="px4", final=FinalAction.RTL)


def test_start_utc_inserts_nav_delay(plan, scenario):
    r = build_missions(plan, scenario, start_utc=dt.time(9, 30, 15))
    m = r.missions[0]
    delay = m.items[m.metadata["waypoint_seqs"][0] + 1]
    assert delay.command == MavCmd.NAV_DELAY and delay.params == (-1.0, 9.0, 30.0, 15.0)


def test_legs_take_the_same_time_for_all_uavs(report):
    times = np.array([m.leg_times_s for m in report.missions])  # (N, legs)
    planned = np.array(report.leg_times_s)
    assert np.abs(times - planned).max() <= 2e-3  # a kept speed is off by < 1 ms, then corrected
    assert (times.max(axis=0) - times.min(axis=0)).max() <= 0.010
    assert report.max_leg_spread_s <= 0.010
    # arrivals never drift: the cumulative times stay within 1 ms of the plan
    holds = np.array(report.missions[0].metadata["departure_s"]) - np.array(report.missions[0].metadata["arrival_s"])
    arrival = np.concatenate([np.zeros((times.shape[0], 1)), np.cumsum(times + holds[None, 1:], axis=1)], axis=1)
    plan_arrival = np.array(report.missions[0].metadata["arrival_s"]) + holds  # departure times
    assert np.abs(arrival - plan_arrival[None, :]).max() <= 1e-3


def test_leg_times_recomputed_from_decoded_positions(report, scenario):
    """Independent recomputation: distance between decoded waypoints / commanded speed."""
    for m in report.missions[:5]:
        pos = _positions(m)
        h = scenario.origin.alt_m + pos[:, 2]
        d = local_delta_enu(pos[1:, 0], pos[1:, 1], h[1:], pos[:-1, 0], pos[:-1, 1], h[:-1])
        t = np.hypot(d[:, 0], d[:, 1]) / _leg_speeds(m)
        np.testing.assert_allclose(t, m.leg_times_s, rtol=0, atol=1e-6)


def test_speeds_and_climb_rates_within_vehicle_limits(report, scenario):
    v = scenario.vehicle
    for m in report.missions:
        pos = _positions(m)
        speeds = _leg_speeds(m)
        assert speeds.max() <= v.max_horizontal_speed_m_s and speeds.min() > 0.05
        climb = np.abs(np.diff(pos[:, 2])) / np.array(m.leg_times_s)
        assert climb.max() <= v.max_vertical_speed_m_s


def test_held_segments_hold_the_formation(report, plan, scenario):
    """Entry/exit waypoints of every held segment sit at reference + the cell's slot offset."""
    origin = scenario.origin
    k_cells = len(plan.cells)
    for m in report.missions:
        assert len(m.segments) == k_cells and [s.cell for s in m.segments] == list(range(k_cells))
        assert tuple(s.slot for s in m.segments) == m.slots
    for k in range(k_cells):
        slots = [m.slots[k] for m in report.missions]
        assert sorted(slots) == list(range(scenario.swarm.uav_count))  # a permutation of the slots
        t_in = {m.segments[k].t_entry_s for m in report.missions}
        t_out = {m.segments[k].t_exit_s for m in report.missions}
        assert len(t_in) == 1 and len(t_out) == 1  # the same times for all UAVs
        seg0 = report.missions[0].segments[k]
        assert seg0.t_exit_s - seg0.t_entry_s > 100  # most of a 5 km cell at 15 m/s
        for which in ("entry_seq", "exit_seq"):
            pts = []
            for m in report.missions:
                it = m.items[getattr(m.segments[k], which)]
                assert it.command == MavCmd.NAV_WAYPOINT
                pts.append((decode_deg_e7(it.x), decode_deg_e7(it.y), origin.alt_m + it.z))
            pts = np.array(pts)
            # express in the local frame at UAV 0's position minus its offset: the formation shape
            offsets = np.array([plan.cells[k].offsets_m[m.slots[k]] for m in report.missions])
            local = local_delta_enu(pts[:, 0], pts[:, 1], pts[:, 2], pts[0, 0], pts[0, 1], pts[0, 2])
            np.testing.assert_allclose(local - local[0], offsets - offsets[0], atol=0.02)


def test_held_segment_is_inside_its_cell_and_on_the_path(report, plan, scenario):
    cell_m = scenario.region.cell_size_km * 1e3
    m = report.missions[0]
    for k, seg in enumerate(m.segments):
        c = plan.cells[k]
        off = c.offsets_m[m.slots[k]]
        for seq in (seg.entry_seq, seg.exit_seq):
            it = m.items[seq]
            lat0, lon0 = reference_to_geodetic(np.array(c.center_m[0]), np.array(c.center_m[1]),
                                               scenario.origin.lat_deg, scenario.origin.lon_deg)
            d = local_delta_enu(decode_deg_e7(it.x), decode_deg_e7(it.y), 0.0, lat0, lon0, 0.0) - off
            assert abs(d[0]) <= cell_m / 2 + 1 and abs(d[1]) <= cell_m / 2 + 1


def test_transition_lengths_follow_the_limits(report, scenario):
    v = scenario.swarm.cruise_speed_m_s
    veh = scenario.vehicle
    linear_m_s = veh.max_accel_m_s2 * veh.velocity_time_constant_s  # 0.9 m/s
    for t in report.transitions:
        assert t.length_m == pytest.approx(v * t.duration_s)
        # linear tracking regime (triangle inequality over the legs of an expanded move) + settling
        assert t.duration_s >= t.largest_move_m / linear_m_s + 8.0 - 1e-9
        assert t.length_m < 1500  # a small part of a 5 km cell


def test_speeds_keep_headroom_for_the_controller(report, scenario):
    limit = 0.8 * scenario.vehicle.max_horizontal_speed_m_s * (1 + 1e-3)
    for m in report.missions:
        assert max(m.metadata["leg_speeds_m_s"]) <= limit


def test_precision_budget_at_1ghz(report, scenario):
    assert report.tolerance_m == pytest.approx(scenario.swarm.tolerance_m)
    assert 0.003 < report.encoding_error_abs_m < 0.0088  # 1e-7 deg: 7.1 mm at 35 deg; ArduPilot's whole cm: 5 mm
    assert 0.0 < report.altitude_error_m <= 0.005 + 1e-6
    assert report.encoding_error_rel_m <= report.encoding_bound_m
    assert report.encoding_error_rel_m < report.tolerance_m


def test_ten_ghz_refused_with_the_tolerance_the_encoding_holds(scenario):
    text = open(SCENARIO_PATH, encoding="utf-8").read().replace("freq_hz = 1.0e9", "freq_hz = 1.0e10")
    sc10 = parse_scenario_toml(text, source="10ghz.toml")
    plan = make_plan(sc10, "ED", seed=2)
    with pytest.raises(MissionError) as info:
        build_missions(plan, sc10)
    msg = str(info.value)
    assert "precision budget" in msg and "tolerance 3.0 mm" in msg
    assert "lambda 30.0 mm" in msg
    assert "The encoding can hold a tolerance of" in msg and "allow_precision_m >=" in msg
    held = float(msg.split("allow_precision_m >= ")[1].split()[0])
    # the encoding (at most its 14.3 mm bound) plus the tracking error the flight is expected to add (issue 11)
    tracking = float(msg.split("expected to add ")[1].split(" mm")[0]) / 1e3
    assert 0.003 < held < 0.0143 + tracking + 1e-4 and tracking > 0
    r = build_missions(plan, sc10, allow_precision_m=held)  # lowered explicitly: accepted
    assert r.tolerance_m == held and "allow_precision_m" in r.tolerance_source
    with pytest.raises(MissionError, match="precision budget"):
        build_missions(plan, sc10, allow_precision_m=held / 2)


def test_plan_scenario_mismatch_refused(scenario):
    text = open(SCENARIO_PATH, encoding="utf-8").read().replace("uav_count = 31", "uav_count = 30")
    sc = parse_scenario_toml(text)
    with pytest.raises(MissionError, match="31 UAV slots .* swarm.uav_count = 30"):
        build_missions(make_plan(scenario, "E"), sc)


def test_formation_violating_separation_refused(scenario):
    rng = np.random.default_rng(0)
    from missions_support import random_formation

    bad = random_formation(rng, 31, scenario.swarm.box_m, 3.0)
    bad[1] = bad[0] + [0.0, 0.0, 2.5]
    with pytest.raises(MissionError, match=r"cell 1 \(1, 0\): formation slots 0 and 1 are 2.5000 m apart"):
        build_missions(make_plan(scenario, "E", formations=[random_formation(rng, 31, scenario.swarm.box_m, 3.0), bad]), scenario)


def test_deterministic(plan, scenario, report):
    again = build_missions(plan, scenario)
    assert again.missions == report.missions


def _ecef_waypoints(report, scenario):
    """Decoded NAV_WAYPOINT positions of all UAVs in ECEF, shape (waypoints, N, 3)."""
    import pymap3d

    out = []
    for m in report.missions:
        pos = _positions(m)
        x, y, z = pymap3d.geodetic2ecef(pos[:, 0], pos[:, 1], scenario.origin.alt_m + pos[:, 2])
        out.append(np.column_stack([x, y, z]))
    return np.stack(out, axis=1)


def test_separation_of_the_emitted_missions_by_fine_sampling(report, scenario):
    """Independent of the planner's frames: ECEF straight legs sampled 400 times each."""
    p = _ecef_waypoints(report, scenario)
    s = np.linspace(0.0, 1.0, 400)[:, None, None]
    iu, ju = np.triu_indices(p.shape[1], 1)
    worst = np.inf
    for j in range(1, p.shape[0]):
        q = p[j - 1][None] + s * (p[j] - p[j - 1])[None]
        worst = min(worst, float(np.linalg.norm(q[:, iu] - q[:, ju], axis=-1).min()))
    d_min = scenario.swarm.min_separation_m
    assert worst >= d_min - 2 * report.encoding_error_abs_m - 1e-3
    assert worst == pytest.approx(report.min_separation_decoded_m, abs=2e-3)


@given(st.text(alphabet="EDN", min_size=1, max_size=5), st.integers(0, 2**16), st.sampled_from(["ardupilot", "px4"]))
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@pytest.mark.slow
def test_random_plans_give_valid_missions(scenario, moves, seed, autopilot):
    plan = make_plan(scenario, moves, seed=seed)
    r = build_missions(plan, scenario, autopilot=autopilot)
    for m in r.missions:
        validate_items(m.items)
    assert r.max_leg_spread_s <= 0.010
    assert r.min_separation_planned_m >= scenario.swarm.min_separation_m - 1e-6
    assert max(_leg_speeds(m).max() for m in r.missions) <= scenario.vehicle.max_horizontal_speed_m_s


def test_u_turn_refused(scenario):
    with pytest.raises(MissionError, match=r"cell 1 \(0, 1\): the path enters and leaves it through the same point"):
        build_missions(make_plan(scenario, "NS"), scenario)
