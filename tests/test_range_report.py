"""The detection range the formations take from each radar (``planning.range_report``): the range ratio is the
radar equation's, cells a radar does not see do not count, the per-radar peaks round-trip through plan.json
(older plans read back as not recorded), the planner and the schedule fill them, and ``run`` prints the table."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from mavstealth.model.plan import PlannedCell, Plan, plan_from_dict, plan_to_dict
from mavstealth.model.scenario import DetectionModel
from mavstealth.physics import detection
from mavstealth.planning.range_report import detection_ranges, range_ratio

NAN = math.nan


def _cell(k: int, ideal=(), expected=()) -> PlannedCell:
    return PlannedCell(ix=k, iy=k, center_m=(2500.0 + 5e3 * k, 2500.0 + 5e3 * k), offsets_m=np.zeros((2, 3)),
                       phase_bits=np.zeros(2, dtype=np.int8), pd_stealth=0.0, pd_stealth_expected=0.0,
                       pd_baseline=0.0, peak_db_per_radar=tuple(ideal), expected_peak_db_per_radar=tuple(expected))


def _plan(cells) -> Plan:
    return Plan(scenario_name="s", scenario_toml="", mode="stealth", cells=tuple(cells))


@pytest.mark.parametrize("model", list(DetectionModel))
@pytest.mark.parametrize("rel_db", [-30.0, -11.8, -4.5, 0.0, 3.0])
def test_range_ratio_is_the_radar_equation(shipped_scenario, model, rel_db):
    radar, lam = shipped_scenario.radars[0], shipped_scenario.swarm.wavelength_m
    sigma = shipped_scenario.swarm.uav_count * shipped_scenario.swarm.uav_rcs_m2
    rel = 10 ** (rel_db / 10)
    ratio = float(range_ratio(rel_db))
    # eq. (6) in closed form: the same SNR at sigma and sigma * rel, within a few float spacings.
    snr = 20.0
    closed = detection.range_for_snr(radar, lam, snr, sigma * rel) / detection.range_for_snr(radar, lam, snr, sigma)
    assert abs(closed - ratio) <= 4 * np.spacing(ratio)
    # range_for_pd at sigma and at sigma * rel, in the Pd model: within its bisection's tolerance (1e-10 in log R).
    plain = detection.range_for_pd(radar, lam, sigma, 0.5, model)
    formation = detection.range_for_pd(radar, lam, sigma * rel, 0.5, model)
    assert formation / plain == pytest.approx(ratio, rel=1e-9)


def test_cells_a_radar_does_not_see_do_not_count(shipped_scenario):
    sc = replace(shipped_scenario, radars=shipped_scenario.radars[:3])
    plan = _plan([
        _cell(0, (-10.0, NAN, NAN), (-5.0, NAN, NAN)),
        _cell(1, (-20.0, -3.0, NAN), (-6.0, -2.0, NAN)),  # R1's worst is cell 0; R2 sees only cell 1
        _cell(2, (NAN, NAN, NAN), (NAN, NAN, NAN)),
    ])
    r1, r2, r3 = detection_ranges(plan, sc)
    plain = detection.range_for_pd(sc.radars[0], sc.swarm.wavelength_m, 31 * 0.05, 0.5)
    assert r1.cells == (0, 1) and r1.worst_cell_ideal == 0 and r1.rel_db_ideal == -10.0
    assert r1.worst_cell_expected == 0 and r1.rel_db_expected == -5.0
    assert r1.plain_range_m == plain and r1.range_ideal_m == pytest.approx(plain * 10 ** (-10 / 40), rel=1e-15)
    assert r1.reduction_m(expected=True) == pytest.approx(plain * (1 - 10 ** (-5 / 40)), rel=1e-12)
    assert r1.reduction_fraction(expected=False) == pytest.approx(1 - 10 ** (-10 / 40), rel=1e-12)
    assert r2.cells == (1,) and r2.worst_cell_ideal == 1 and r2.rel_db_ideal == -3.0
    assert not r3.seen and r3.recorded and r3.worst_cell_ideal == -1 and math.isnan(r3.range_ideal_m)
    # a huge figure toward a radar in a cell it does not see changes nothing
    hidden = _plan([plan.cells[0], _cell(1, (-20.0, -3.0, NAN), (-6.0, -2.0, NAN)), _cell(2, (NAN,) * 3, (NAN,) * 3)])
    assert detection_ranges(hidden, sc) == (r1, r2, r3)


def test_several_pd_and_plans_without_the_figures(shipped_scenario):
    sc = replace(shipped_scenario, radars=shipped_scenario.radars[:2])
    rows = detection_ranges(_plan([_cell(0, (-10.0, NAN), (-5.0, NAN))]), sc, pds=(0.5, 0.9))
    assert [(x.radar, x.pd) for x in rows] == [("R1", 0.5), ("R1", 0.9), ("R2", 0.5), ("R2", 0.9)]
    assert rows[1].plain_range_m < rows[0].plain_range_m
    old = detection_ranges(_plan([_cell(0)]), sc)
    assert all(not x.recorded and not x.seen for x in old)


def test_per_radar_peaks_round_trip_in_plan_json():
    plan = _plan([_cell(0, (-10.25, NAN), (-4.5, NAN)), _cell(1, (NAN, -3.0), (NAN, -1.5))])
    d = json.loads(json.dumps(plan_to_dict(plan)))
    assert d["cells"][0]["peak_db_per_radar"] == [-10.25, None]
    back = plan_from_dict(d)
    for a, b in zip(plan.cells, back.cells):
        np.testing.assert_array_equal(a.peak_db_per_radar, b.peak_db_per_radar)
        np.testing.assert_array_equal(a.expected_peak_db_per_radar, b.expected_peak_db_per_radar)
    # a plan written before the field: left out, read back as not recorded
    old = plan_to_dict(_plan([_cell(0)]))
    assert "peak_db_per_radar" not in old["cells"][0]
    assert plan_from_dict(old).cells[0].peak_db_per_radar == ()


def test_the_planner_and_the_schedule_fill_the_per_radar_peaks(scenario_small):
    from mavstealth.missions import schedule
    from mavstealth.planning.planner import plan_scenario

    out = plan_scenario(scenario_small)
    plan = out.stealth
    n_r = len(scenario_small.radars)
    path = [out.grid.node(c.ix, c.iy) for c in plan.cells]
    for c, node in zip(plan.cells, path):
        assert len(c.peak_db_per_radar) == n_r == len(c.expected_peak_db_per_radar)
        seen = out.threat.visible[node]
        assert np.array_equal(np.isfinite(c.peak_db_per_radar), seen)
        if seen.any():  # the worst radar's peak is the cell's worst peak; the expected one lies toward 0 dB
            assert np.nanmax(c.peak_db_per_radar) == pytest.approx(c.peak_suppression_db, abs=1e-12)
            ideal, expected = np.array(c.peak_db_per_radar)[seen], np.array(c.expected_peak_db_per_radar)[seen]
            assert np.all(expected >= np.minimum(ideal, 0.0) - 1e-12)
            assert np.all(expected <= np.maximum(ideal, 0.0) + 1e-12)
            sw = scenario_small.swarm  # the cell's planned (expected) Pd is taken from these peaks, or from
            for r in np.flatnonzero(seen):  # the incoherent swarm's N sigma where the formation is seen more
                rel_db = 0.0 if c.fallback else c.expected_peak_db_per_radar[r]
                pd = detection.pd_radar(scenario_small.radars[r], sw.wavelength_m, out.threat.range_min_m[node, r],
                                        sw.uav_count * sw.uav_rcs_m2 * 10 ** (rel_db / 10))
                assert float(pd) == pytest.approx(c.pd_per_radar[r], rel=1e-9, abs=1e-15)
    spans = schedule.path_spans(plan, scenario_small)
    for k, c in enumerate(plan.cells):
        held = schedule.held_figures(scenario_small, spans, k, c.offsets_m, c.phase_bits)
        chosen = schedule._cell(c, schedule.Candidate("forward", c.offsets_m, c.phase_bits, held), scenario_small,
                                schedule.plan_kind(plan))
        np.testing.assert_array_equal(chosen.peak_db_per_radar, held.peak_rel_db)
        np.testing.assert_array_equal(chosen.expected_peak_db_per_radar, held.expected_peak_rel_db)
        assert np.array_equal(np.isfinite(chosen.expected_peak_db_per_radar), spans.visible[k])


@pytest.fixture(scope="module")
def small_path(tmp_path_factory):
    from test_run import SMALL

    path = tmp_path_factory.mktemp("scenario") / "small.toml"
    path.write_text(SMALL, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def scenario_small(small_path):
    from mavstealth.io.scenario_file import read_scenario

    return read_scenario(small_path)


def test_run_prints_the_range_table(small_path, tmp_path, cli):
    res = cli("run", small_path, "--out", tmp_path / "out", "--no-sim", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "detection range the formations take from each radar" in res.stdout
    assert "plain km" in res.stdout and "R1" in res.stdout
    # the figures printed are those of the plan as flown, written to plan.json
    from mavstealth.io.plan_file import read_plan
    from mavstealth.io.scenario_file import read_scenario

    flown = read_plan(tmp_path / "out" / "plan.json")
    (row,) = detection_ranges(flown, read_scenario(small_path))
    assert f"{row.plain_range_m / 1e3:.1f}" in res.stdout
    if row.seen:
        assert f"{row.range_ideal_m / 1e3:.1f}/{row.range_expected_m / 1e3:.1f}" in res.stdout


def test_plan_prints_the_range_table(small_path, tmp_path, cli):
    res = cli("plan", small_path, "--out", tmp_path / "out", "--no-png")
    assert res.returncode == 0, res.stderr
    assert "detection range the formations take from each radar" in res.stdout and "plain km" in res.stdout
