"""What the sim checks: formation tolerance (synchronized missions pass, unsynchronized ones are
caught), separation, achieved stealth against an independent computation, determinism, the
local-frame formation error far from the origin, and the ``mavstealth check`` command."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402
from paths import SHIPPED_SCENARIO  # noqa: E402

from mavstealth.physics import detection, scattering  # noqa: E402
from mavstealth.model.plan import plan_to_dict  # noqa: E402
from mavstealth.physics.separation import min_pair_distance  # noqa: E402
from sim.core.checks import FormationMonitor, run_check  # noqa: E402
from sim.core.disturbance import MODERATE  # noqa: E402
from sim.core.executor import FleetExecutor  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.core.runner import ExitStatus  # noqa: E402

SC = F.scenario()


@pytest.fixture(scope="module")
def synced():
    missions, plan = F.build()
    report, result = run_check(plan, SC, missions, epoch_utc=F.EPOCH)
    return missions, plan, report, result


def test_synchronized_missions_pass_with_disturbances_off(synced):
    _, _, report, _ = synced
    assert report.completed
    assert report.status == ExitStatus.OK, report.violations[:5]
    assert report.formation_ok and report.separation_ok
    # The only formation error left is the int32 deg*1e7 encoding of the waypoints (< 1 cm).
    assert report.max_error_m < 0.01
    assert report.min_separation_m >= SC.swarm.min_separation_m
    for cell in report.cells:
        assert cell.steps > 2000  # 50 s at 50 Hz, every step checked
        assert cell.entry_spread_s < 1e-3  # everyone enters together
        assert cell.settle_s == 0.0


@pytest.mark.parametrize("uav,leg,factor", [(2, "held1", 1.01), (1, "transition", 1.03), (3, "held0", 0.995)])
def test_unsynchronized_speed_is_caught(uav, leg, factor):
    missions, plan = F.build(speed_factor=(uav, leg, factor))
    report, _ = run_check(plan, SC, missions, epoch_utc=F.EPOCH)
    assert report.status == ExitStatus.VIOLATION
    bad = [v for v in report.violations if v.kind == "formation"]
    assert bad
    worst = max(bad, key=lambda v: v.size_m)
    assert worst.uav == uav
    assert worst.size_m > SC.swarm.tolerance_m
    cell = 1 if leg in ("held1", "transition", "settle") else 0
    first = min(bad, key=lambda v: v.t_start_s)
    assert first.cell == cell  # a late UAV stays late: later cells fail too
    assert report.cells[cell].max_error_m[uav] == max(report.cells[cell].max_error_m)
    for v in bad:
        c = report.cells[v.cell]
        assert c.t_open_s <= v.t_start_s <= v.t_max_s <= v.t_end_s <= c.t_close_s


def test_the_error_grows_as_the_speed_mismatch_predicts():
    # 1 % too fast on a 50 s held leg at 10 m/s: 5 m ahead at its end, so the UAV is
    # 5 m * (1 - 1/N) from its slot relative to the centroid (N = 5).
    missions, plan = F.build(speed_factor=(2, "held1", 1.01))
    report, _ = run_check(plan, SC, missions, epoch_utc=F.EPOCH)
    err = report.cells[1].max_error_m[2]
    assert err == pytest.approx(0.01 * 500.0 * (1 - 1 / 5), rel=0.02)


def test_same_seed_same_flight_other_seed_other_flight():
    missions, plan = F.build(n=4)
    sc = F.scenario(4)
    a, ra = run_check(plan, sc, missions, disturbance=MODERATE, seed=7, epoch_utc=F.EPOCH)
    b, rb = run_check(plan, sc, missions, disturbance=MODERATE, seed=7, epoch_utc=F.EPOCH)
    c, rc = run_check(plan, sc, missions, disturbance=MODERATE, seed=8, epoch_utc=F.EPOCH)
    np.testing.assert_array_equal(ra.recorder.positions_m, rb.recorder.positions_m)
    da, db, dc = (x.to_dict() for x in (a, b, c))
    for d in (da, db, dc):
        d.pop("wall_s"), d.pop("real_time_factor")
    assert da == db
    assert da["cells"] != dc["cells"]
    # the disturbance does move the UAVs off their slots (but a few cm at most)
    assert 1e-3 < a.max_error_m < 0.2


def test_achieved_pd_matches_an_independent_computation(synced):
    missions, plan, report, result = synced
    mon = result.extra["formation"]
    cell = report.cells[0]
    t = result.recorder.t_s
    p = result.recorder.positions_m
    k = int(np.nonzero((t >= cell.t_open_s) & (t < cell.t_close_s))[0][0])
    q = p[..., k].T  # (N, 3): near the origin the ENU frame is the local frame to 1e-6 rad
    centroid = q.mean(axis=0)
    radar = SC.radars[0]
    los = np.array(radar.position_m) - np.array([centroid[0], centroid[1], centroid[2] + F.ORIGIN[2] - F.ORIGIN[2]])
    u = los / np.linalg.norm(los)
    power = scattering.power_pattern(q - centroid, u[None, :], SC.swarm.wavelength_m)[0]
    pd = detection.pd_radar(radar, SC.swarm.wavelength_m, np.linalg.norm(los), SC.swarm.uav_rcs_m2 * power)
    # the cell's achieved max over its samples is at least this sample's Pd
    assert cell.pd_achieved_max >= float(pd) * (1 - 1e-6)
    assert 0.0 <= cell.pd_achieved_mean <= cell.pd_achieved_max <= 1.0
    assert mon is not None


def test_formation_error_is_measured_in_the_local_level_frame_far_from_the_origin():
    # A perfect formation 200 km north-east of the origin: in the origin's ENU frame it is tilted
    # by ~1.8 deg, which is ~1 m over 30 m; in the local frame its error is nil.
    from mavstealth.physics.geodesy import local_enu_to_geodetic, reference_to_geodetic

    f0, _ = F.formations(8, box=(30.0, 30.0, 10.0))
    plan = dataclasses.replace(F.build(n=8)[1], cells=(dataclasses.replace(F.build(n=8)[1].cells[0], offsets_m=f0),))
    missions = F.build(n=8)[0]
    missions = [dataclasses.replace(m, segments=m.segments[:1]) for m in missions]
    exe = FleetExecutor(8, VehicleParams(), *F.ORIGIN, 0.02)
    mon = FormationMonitor(plan, missions, 0.03, exe.enu_to_geodetic, F.ORIGIN)
    lat, lon = reference_to_geodetic(np.array([141e3]), np.array([141e3]), F.ORIGIN[0], F.ORIGIN[1])
    la, lo, h = local_enu_to_geodetic(f0[None], lat[:, None], lon[:, None], np.array([[F.ORIGIN[2] + 100.0]]))
    enu = exe.geodetic_to_enu(la[0], lo[0], h[0])  # (8, 3)
    err = mon.errors(0, enu.T[:, :, None])
    assert np.linalg.norm(err, axis=0).max() < 1e-4
    naive = (enu - enu.mean(axis=0)) - (f0 - f0.mean(axis=0))
    assert np.linalg.norm(naive, axis=1).max() > 0.1  # what a flat-earth check would have claimed


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.integers(1, 200), st.integers(0, 2**31))
def test_min_pair_distance_equals_brute_force(n, m, seed):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 10, (3, n, 1))
    drift = np.cumsum(rng.normal(0, 0.2, (3, n, m)), axis=-1)
    p = base + drift + np.linspace(0, 100, m)  # the whole swarm moves too
    d, i, j, s = min_pair_distance(p)
    diff = p[:, :, None, :] - p[:, None, :, :]
    dist = np.sqrt((diff**2).sum(axis=0))
    dist[np.arange(n), np.arange(n)] = np.inf
    assert d == pytest.approx(dist.min(), rel=1e-12)
    assert dist[i, j, s] == pytest.approx(d, rel=1e-12)


def _plan_dir(tmp_path: Path, missions, plan) -> Path:
    from mavstealth.io.mission_files import write_mission_dir

    tmp_path.mkdir(parents=True, exist_ok=True)
    plan = dataclasses.replace(plan, scenario_toml=F.SCENARIO_TOML.format(n=len(missions)))
    (tmp_path / "plan.json").write_text(json.dumps(plan_to_dict(plan)), encoding="utf-8")
    write_mission_dir(tmp_path, missions)
    return tmp_path


@pytest.fixture
def check_cli(cli):
    """``mavstealth check ARGS`` in-process, 200 columns wide."""
    return lambda *args: cli("check", *args, env={"COLUMNS": "200"})


@pytest.mark.slow
def test_cli_check_passes_and_writes_report_and_figure(tmp_path, check_cli):
    missions, plan = F.build()
    d = _plan_dir(tmp_path, missions, plan)
    r = check_cli(d, "--seed", 1)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS" in r.stdout and "max err mm" in r.stdout
    rep = json.loads((d / "check.json").read_text())
    assert rep["passed"] and rep["status"] == 0 and rep["completed"]
    assert rep["max_formation_error_m"] < 0.01
    assert len(rep["cells"]) == 2 and rep["cells"][0]["steps"] > 2000
    assert (d / "check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_check_exits_1_on_violation_and_2_on_bad_input(tmp_path, check_cli):
    missions, plan = F.build(speed_factor=(2, "held1", 1.01))
    d = _plan_dir(tmp_path / "bad", missions, plan)
    r = check_cli(d, "--no-png", "--wind", "speed=3,gust=0.5")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL" in r.stdout and "formation" in r.stdout
    rep = json.loads((d / "check.json").read_text())
    assert not rep["passed"] and rep["violation_count"] > 0
    assert rep["disturbance"].startswith("wind 3 m/s")
    r = check_cli(tmp_path / "missing")
    assert r.returncode == 2 and "error" in r.stderr
    r = check_cli(d, "--wind", "gusts=2")
    assert r.returncode == 2 and "unknown key 'gusts'" in r.stderr


@pytest.mark.parametrize("argv, expected", [
    ([], "off"),
    (["--disturbance", "moderate"], "wind 3 m/s steady, common gust std 1 m/s (T 3 s), local gust std 0.1 m/s "
                                    "(T 1 s); GNSS error std 5 mm horizontal, 8 mm vertical (T 2 s)"),
    (["--disturbance", "moderate", "--wind", "off", "--gnss-time-s", "5"],
     "GNSS error std 5 mm horizontal, 8 mm vertical (T 5 s)"),
    (["--gnss-noise-m", "0.002"], "GNSS error std 2 mm horizontal, 3 mm vertical (T 2 s)"),
    (["--wind", "speed=2", "--gnss-noise-m", "0.002", "--gnss-vertical-m", "0.001"],
     "wind 2 m/s steady, common gust std 0 m/s (T 3 s), local gust std 0 m/s (T 1 s); "
     "GNSS error std 2 mm horizontal, 1 mm vertical (T 2 s)"),
])
def test_disturbance_options_shared_by_check_and_run(argv, expected):
    import argparse

    from mavstealth.cli.options import add_disturbance_arguments, disturbance_from_args

    p = argparse.ArgumentParser()
    add_disturbance_arguments(p)
    assert disturbance_from_args(p.parse_args(argv)).describe() == expected


@pytest.mark.parametrize("argv, says", [
    (["--gnss-noise-m", "-0.1"], "--gnss-noise-m = -0.1: must be a finite number >= 0"),
    (["--gnss-vertical-m", "nan"], "--gnss-vertical-m = nan: must be a finite number >= 0"),
    (["--gnss-time-s", "0"], "--gnss-time-s = 0.0: must be a finite number > 0"),
    (["--wind", "speed=1,gust=-1"], "gust_std_m_s = -1.0: must be >= 0"),
])
def test_bad_disturbance_options_name_the_option(argv, says):
    import argparse

    from mavstealth.cli.options import add_disturbance_arguments, disturbance_from_args
    from mavstealth.model.errors import MissionFileError

    p = argparse.ArgumentParser()
    add_disturbance_arguments(p)
    with pytest.raises(MissionFileError) as info:
        disturbance_from_args(p.parse_args(argv))
    assert says in str(info.value)


@pytest.mark.slow
def test_missions_from_mavstealth_missions_pass_with_disturbances_off():
    # The shipped scenario (31 UAVs, 1 GHz: tolerance 30 mm, 3 m separation) on a small plan
    # with 45-degree turns: random 3D formations per cell, missions from mavstealth.missions.build,
    # flown from take-off to landing.
    from mavstealth.missions.build import build_missions
    from mavstealth.model.plan import Plan, PlannedCell
    from mavstealth.io.scenario_file import read_scenario

    sc = read_scenario(SHIPPED_SCENARIO)
    sw = sc.swarm
    rng = np.random.default_rng(0)

    def formation():
        pts = []
        while len(pts) < sw.uav_count:
            p = rng.uniform(-np.array(sw.box_m) / 2, np.array(sw.box_m) / 2)
            if all(np.linalg.norm(p - q) >= 1.05 * sw.min_separation_m for q in pts):
                pts.append(p)
        return np.array(pts)

    path = [(0, 0), (1, 1), (2, 1), (3, 2)]
    cells = tuple(PlannedCell(ix=i, iy=j, center_m=((i + 0.5) * 5e3, (j + 0.5) * 5e3), offsets_m=formation(),
                              phase_bits=np.zeros(sw.uav_count, dtype=np.int8), pd_stealth=0.01,
                              pd_stealth_expected=0.01, pd_baseline=0.5) for i, j in path)
    plan = Plan(scenario_name=sc.name, scenario_toml="", mode="stealth", cells=cells)
    missions = build_missions(plan, sc).missions
    report, _ = run_check(plan, sc, missions)
    assert report.completed
    assert report.status == ExitStatus.OK, report.violations[:5]
    assert report.max_error_m < sc.swarm.tolerance_m
    assert report.min_separation_m >= sc.swarm.min_separation_m
    assert max(c.entry_spread_s for c in report.cells) < 1e-3


def test_separation_below_the_requirement_is_a_violation():
    # The same synchronized flight against a 4.5 m requirement: the pads and formations are
    # 3.87 m apart at their closest, so the check must fail on separation alone.
    missions, plan = F.build()
    sc = dataclasses.replace(SC, swarm=dataclasses.replace(SC.swarm, min_separation_m=4.5))
    report, _ = run_check(plan, sc, missions, epoch_utc=F.EPOCH)
    assert report.formation_ok and not report.separation_ok
    assert report.status == ExitStatus.VIOLATION
    seps = [v for v in report.violations if v.kind == "separation"]
    assert min(v.size_m for v in seps) == pytest.approx(report.min_separation_m)
    assert report.min_separation_m == pytest.approx(3.875, abs=0.01)
    closest = min(seps, key=lambda v: v.size_m)
    assert "UAVs" in closest.detail and ("held window of cell" in closest.detail or "outside the held windows" in closest.detail)
    assert closest.t_start_s <= report.min_separation_t_s <= closest.t_end_s


# A planner frame rotated by 1 deg (issue 11 item 6): four UAVs in two pairs, each pair's offset
# (41 lambda/4 east, 4.3 m north) cancelling toward a radar 19.5 km due east (two-way phase
# 41 pi). Turned by 1 deg about the vertical, the pair's path difference changes by
# 4.3 m * sin(1 deg) = lambda/4 (pi two-way): the pairs add up instead of cancelling. The plan
# claims the same Pd for both; the check's truth (pymap3d, the radar's geodetic position) sees
# the nulls of the true frame hold and those of the rotated one miss.
_PAIR_EAST_M = 41 * 299792458.0 / 1e9 / 4
_NULL_TOML = F.SCENARIO_TOML.format(n=4).replace("x_km = 6.0\ny_km = 3.0", "x_km = 19.5\ny_km = 0.0")


def _null_formation(rotation_deg: float) -> np.ndarray:
    f = np.array([[0.0, 0.0, 0.0], [_PAIR_EAST_M, 4.3, 0.0], [0.0, -6.0, 1.0], [_PAIR_EAST_M, -1.7, 1.0]])
    f -= f.mean(axis=0)
    a = np.radians(rotation_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return f @ rot.T


@pytest.mark.parametrize("rotation_deg,exceeded", [(0.0, False), (1.0, True), (-1.0, True)])
def test_a_planner_frame_rotated_by_one_degree_fails_the_achieved_stealth(monkeypatch, rotation_deg, exceeded):
    from mavstealth.io.scenario_file import parse_scenario_toml

    sc = parse_scenario_toml(_NULL_TOML, source="rotated-frame")
    f = _null_formation(rotation_deg)
    monkeypatch.setattr(F, "formations", lambda n, seed=0, **kw: [f, f])
    missions, plan = F.build(n=4)
    plan = dataclasses.replace(plan, cells=tuple(dataclasses.replace(c, pd_stealth=0.1, pd_stealth_expected=0.1)
                                                 for c in plan.cells))
    report, _ = run_check(plan, sc, missions, epoch_utc=F.EPOCH)
    assert report.status == ExitStatus.OK  # formation and separation hold either way
    achieved = [c.pd_achieved_max for c in report.cells]
    if exceeded:
        assert min(achieved) > 0.9  # the radar sees the pairs add up
        assert not report.stealth_ok and report.stealth_exceeded_cells == [0, 1]
        assert report.to_dict()["stealth_ok"] is False
    else:
        # the ideal nulls hold (Pd < 1e-4) on the true track; the flown ones lose depth only to the
        # int32 deg*1e7 encoding (about 5 mm, -13 dB relative to incoherent at worst)
        assert max(c.pd_ideal_track_max for c in report.cells) < 1e-4
        assert max(achieved) < 0.08
        assert report.stealth_ok and report.to_dict()["stealth_exceeded_cells"] == []


def _pairs_toward(az_rad: float, mirror: float) -> np.ndarray:
    """The two cancelling pairs of :func:`_null_formation`, nulled toward the ENU azimuth ``az_rad``
    (``mirror = -1``: the north offsets flipped, the same null, another formation)."""
    f = _null_formation(0.0) * np.array([1.0, mirror, 1.0])
    rot = np.array([[np.cos(az_rad), -np.sin(az_rad), 0.0], [np.sin(az_rad), np.cos(az_rad), 0.0], [0.0, 0.0, 1.0]])
    return f @ rot.T


@pytest.mark.parametrize("frame", ["flat_plane", "true"])
def test_nulls_planned_in_the_flat_plane_at_62_north_fail_the_check(frame):
    # The paper's planner frame, measured: 55 km east of an origin at 62 N the plan plane's
    # east is turned by the meridian convergence (dlon sin(lat), 0.93-0.96 deg here) against
    # the local ENU in which missions lay the offsets out. A radar due east in the plan plane
    # is therefore at azimuth 0 for a flat-plane planner and at about -0.95 deg in truth
    # (pymap3d.geodetic2aer). Real missions (mavstealth.missions.build) fly both plans; the
    # check's truth must refuse the flat-plane nulls and accept the true ones.
    import pymap3d

    from mavstealth.io.scenario_file import parse_scenario_toml
    from mavstealth.missions.build import build_missions
    from mavstealth.model.plan import Plan, PlannedCell
    from mavstealth.physics.geodesy import reference_to_geodetic
    from sim.core import truth

    toml = (F.SCENARIO_TOML.format(n=4).replace("lat_deg = 35.0", "lat_deg = 62.0")
            .replace("width_km = 20.0", "width_km = 100.0").replace("cell_size_km = 5.0", "cell_size_km = 2.0")
            .replace("x_km = 6.0\ny_km = 3.0", "x_km = 75.0\ny_km = 1.0"))
    sc = parse_scenario_toml(toml, source="flat-plane-62N")
    o = sc.origin
    radar = truth.radar_geodetic(sc)[0]
    cells = []
    for ix in (27, 28):
        centre = ((ix + 0.5) * 2e3, 1e3)
        lat, lon = reference_to_geodetic(*centre, o.lat_deg, o.lon_deg)
        compass, _, _ = pymap3d.geodetic2aer(*radar, float(lat), float(lon), o.alt_m + sc.swarm.altitude_m)
        true_az = np.radians(90.0 - float(compass))
        assert -1.0 < np.degrees(true_az) < -0.9
        az = 0.0 if frame == "flat_plane" else true_az
        cells.append(PlannedCell(ix=ix, iy=0, center_m=centre, offsets_m=_pairs_toward(az, 1.0 if ix % 2 else -1.0),
                                 phase_bits=np.zeros(4, dtype=np.int8), pd_stealth=0.1, pd_stealth_expected=0.1,
                                 pd_baseline=0.5))
    plan = Plan(scenario_name=sc.name, scenario_toml="", mode="stealth", cells=tuple(cells))
    report, _ = run_check(plan, sc, build_missions(plan, sc).missions)
    assert report.status == ExitStatus.OK
    achieved = [c.pd_achieved_max for c in report.cells]
    if frame == "flat_plane":
        assert min(achieved) > 0.9 and not report.stealth_ok
    else:
        assert max(c.pd_ideal_track_max for c in report.cells) < 1e-4
        assert max(achieved) < 0.11 and report.stealth_ok
