"""The formation schedule (missions.schedule; issue 11 item 5): which formation each path cell flies,
priced as the planner prices a held cell, chosen with the changes between cells."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavstealth.missions import build, schedule
from mavstealth.model.plan import ChangePd, Plan, PlanChanges, PlannedCell
from mavstealth.physics import cell_figures, formation, precision
from mavstealth.physics.formation import FormationSpec, SynthesisRequest
from mavstealth.physics.threat import threat_map
from mavstealth.planning import planner

PATH = ((9, 9), (10, 10), (11, 11))  # R1 and R2 see these cells of the shipped scenario


def _spans_and_cells(sc):
    cell_m = sc.region.cell_size_km * 1e3
    cells = [PlannedCell(ix=ix, iy=iy, center_m=((ix + 0.5) * cell_m, (iy + 0.5) * cell_m),
                         offsets_m=np.zeros((sc.swarm.uav_count, 3)), phase_bits=np.zeros(sc.swarm.uav_count),
                         pd_stealth=0.0, pd_stealth_expected=0.0, pd_baseline=0.0) for ix, iy in PATH]
    plan = Plan("t", "", "stealth", tuple(cells))
    return schedule.path_spans(plan, sc), plan


def _synthesized(sc, spans, k: int, seed: int):
    """A formation of path cell k synthesized from a cold start (as the planner's chunks begin)."""
    radars = np.flatnonzero(spans.visible[k])
    sectors = [precision.quantized_sector(s, math.radians(schedule.QUANTUM_DEG)) for s in cell_figures.cell_sectors(spans, k, radars)[0]]
    res = formation.synthesize(FormationSpec.from_swarm(sc.swarm), sectors,
                               SynthesisRequest(starts=1, iterations=100, objective=formation.Objective.PEAK),
                               rng=np.random.default_rng(seed))
    return res.offsets_m, res.phase_bits, tuple(int(r) for r in radars)


def test_held_figures_are_the_planners(shipped_scenario):
    """A path cell's spans are its grid cell's, so a formation is priced in a path cell (the
    shared cell evaluator on the path spans) exactly as the planner prices it in its grid cell."""
    sc = shipped_scenario
    spans, plan = _spans_and_cells(sc)
    grid = planner.validate(sc)
    full = threat_map(grid, sc)
    spec = FormationSpec.from_swarm(sc.swarm)
    for k, (ix, iy) in enumerate(PATH):
        node = iy * grid.nx + ix
        vis = np.flatnonzero(full.visible[node])
        assert vis.size and np.array_equal(vis, np.flatnonzero(spans.visible[k]))
        (grid_sectors, grid_groups), (path_sectors, path_groups) = (
            cell_figures.cell_sectors(full, node, vis), cell_figures.cell_sectors(spans, k, vis))
        assert grid_groups == path_groups
        def bounds(sectors):
            return np.array([(x.az_min_rad, x.az_max_rad, x.el_min_rad, x.el_max_rad) for x in sectors])
        np.testing.assert_allclose(bounds(path_sectors), bounds(grid_sectors), rtol=0, atol=4 * np.spacing(2 * np.pi))
        for field in ("range_min_m", "el_min_rad", "el_max_rad"):
            np.testing.assert_allclose(getattr(spans, field)[k, vis], getattr(full, field)[node, vis], rtol=4 * np.spacing(1.0))
        offsets, bits, _ = _synthesized(sc, spans, k, seed=k)
        peak, *_ = cell_figures.sector_figures(spec, offsets, bits, grid_sectors, groups=grid_groups)
        peak_db = np.full(full.shape[1], np.nan)
        peak_db[vis] = peak
        pd_i, pd_e, _ = cell_figures.held_pd(sc, cell_figures.CellRows.of(full, [node]), peak_db[None])
        fig = schedule.held_figures(sc, spans, k, offsets, bits)
        tol = 4 * np.spacing(1.0)
        np.testing.assert_allclose(fig.pd_ideal, pd_i[0], rtol=0, atol=tol)
        np.testing.assert_allclose(fig.pd_expected, pd_e[0], rtol=0, atol=tol)
        assert fig.pd_expected.max() > fig.pd_ideal.max() > 0


@pytest.fixture(scope="module")
def unrelated_plan(shipped_scenario):
    """Three cells near R1/R2, each formation from its own cold start (a chunk boundary at every change)."""
    sc = shipped_scenario
    spans, plan = _spans_and_cells(sc)
    cells = []
    for k, cell in enumerate(plan.cells):
        offsets, bits, radars = _synthesized(sc, spans, k, seed=10 + k)
        fig = schedule.held_figures(sc, spans, k, offsets, bits)
        cells.append(PlannedCell(ix=cell.ix, iy=cell.iy, center_m=cell.center_m, offsets_m=offsets, phase_bits=bits,
                                 pd_stealth=fig.pd(schedule.PdKind.IDEAL), pd_stealth_expected=fig.pd(schedule.PdKind.EXPECTED),
                                 pd_baseline=0.0, pd_per_radar=tuple(fig.pd_ideal), radars=radars))
    return Plan(sc.name, sc.source_text, "stealth", tuple(cells))


@pytest.fixture(scope="module")
def both_reports(unrelated_plan, shipped_scenario):
    return (build.build_missions(unrelated_plan, shipped_scenario, formation_schedule=False),
            build.build_missions(unrelated_plan, shipped_scenario))


def test_schedule_keeps_changes_below_the_held_cells(unrelated_plan, both_reports):
    """Unrelated formations in consecutive cells are seen during the change far more than held;
    the scheduled flight (ideal figures: the plan has no metrics) is seen ten times less."""
    without, with_ = both_reports
    held_before = max(c.pd_stealth for c in unrelated_plan.cells)
    assert max(c.pd_ideal for c in without.cell_changes) > 10 * held_before
    flown = with_.plan
    held_after = max(c.pd_stealth for c in flown.cells)
    assert with_.schedule is not None and with_.schedule.sources[0] == "planner"
    assert "forward" in with_.schedule.sources
    flight_after = max(max(c.pd_ideal for c in with_.cell_changes), held_after)
    assert flight_after < 0.1 * max(max(c.pd_ideal for c in without.cell_changes), held_before)
    assert flight_after == pytest.approx(with_.schedule.max_pd, rel=0.5)  # the choice's estimate, laid out as flown


def test_flown_cells_are_priced_as_flown(unrelated_plan, both_reports, shipped_scenario):
    """Every cell of the flown plan carries the figures of the formation it flies, and the
    missions fly those formations."""
    sc = shipped_scenario
    flown = both_reports[1].plan
    spans = schedule.path_spans(flown, sc)
    changed = 0
    for k, (cell, source) in enumerate(zip(flown.cells, both_reports[1].schedule.sources)):
        fig = schedule.held_figures(sc, spans, k, cell.offsets_m, cell.phase_bits)
        assert cell.pd_stealth == fig.pd(schedule.PdKind.IDEAL)
        assert cell.pd_stealth_expected == fig.pd(schedule.PdKind.EXPECTED)
        same = np.array_equal(cell.offsets_m, unrelated_plan.cells[k].offsets_m)
        assert same == (source == "planner")
        changed += not same
    assert changed >= 1


def test_plan_changes_state_the_flight_max():
    rec = PlanChanges("balanced", (ChangePd(0, 1, 10.0, 0.2, 0.3),), max_pd=0.3, held_max_pd=0.1, cumulative_pd=0.4)
    assert rec.flight_max_pd == 0.3 and rec.to_dict()["flight_max_pd"] == 0.3
    low = PlanChanges("balanced", (), max_pd=0.01, held_max_pd=0.1, cumulative_pd=0.2)
    assert low.to_dict()["flight_max_pd"] == 0.1


def test_run_summary_states_the_flight_max(both_reports):
    """The run summary's row: the changes in the plan's Pd kind, and the flight's max beside the held one."""
    from mavstealth.cli.mission_report import change_summary

    report = both_reports[1]
    held = max(c.pd_stealth for c in report.plan.cells)  # no metrics: ideal
    worst = max(c.pd_ideal for c in report.cell_changes)
    text = change_summary(report, report.plan)
    assert f"max Pd {worst:.3g} ideal" in text and f"held segments' max Pd {held:.3g}" in text
    assert f"flight max Pd {max(worst, held):.3g} (held and changes)" in text
    assert f"{report.schedule.sources.count('planner')} of 3 cells the planner's" in text


def test_balanced_change_seen_only_off_its_middle(shipped_scenario):
    """A change that a radar sees along its track but not where its move is flown (nothing to
    order toward there) is still built (it raised on an empty set of directions)."""
    from missions_support import make_plan

    plan = make_plan(shipped_scenario, "EEED", seed=0)
    report = build.build_missions(plan, shipped_scenario)
    assert len(report.cell_changes) == 4


def test_flown_metrics_in_the_plans_expected_pd(unrelated_plan, shipped_scenario):
    """A plan planned with the expected RCS (the default): the schedule chooses in that kind and
    the flown plan's metrics are its cells' figures; the plan.json record states the flight max."""
    from dataclasses import replace

    from mavstealth.missions.exposure import plan_changes
    from mavstealth.model.plan import CostWeights, GridShape, PathPd, PlanMetrics, RadarPd

    sc = shipped_scenario
    names = [r.name for r in sc.radars]
    pd = PathPd(1.0, 1.0, 1.0)
    metrics = PlanMetrics(
        mode="stealth", planned_with="expected", length_km=15.0, straight_line_km=15.0, cells=3, max_pd=1.0,
        mean_pd=1.0, cumulative_pd=1.0, pd={k: pd for k in ("ideal", "expected", "baseline")},
        pd_per_radar={n: RadarPd(1.0, 1.0) for n in names}, cost=1.0, optimum_cost=1.0, aco_gap=0.0,
        optimum_length_km=15.0, optimum_max_pd=1.0, aco_seconds=0.0, dijkstra_seconds=0.0,
        weights=CostWeights(0.5, 0.5, 5.0), grid=GridShape(40, 40, 5.0), cell_status_on_path={"synthesized": 3},
        worst_peak_suppression_db=0.0, tightest_required_tolerance_m=None, tolerance_m=sc.swarm.tolerance_m)
    cells = tuple(replace(c, pd_per_radar=tuple(float(x) for x in schedule.held_figures(
        sc, schedule.path_spans(unrelated_plan, sc), k, c.offsets_m, c.phase_bits).pd_expected))
        for k, c in enumerate(unrelated_plan.cells))
    plan = replace(unrelated_plan, cells=cells, metrics=metrics)
    without = build.build_missions(plan, sc, formation_schedule=False)
    report = build.build_missions(plan, sc)
    flown = report.plan
    m = flown.metrics
    held = [c.pd_stealth_expected for c in flown.cells]
    assert m.max_pd == max(held) and m.pd["expected"].max_pd == max(held)
    assert m.pd["ideal"].max_pd == max(c.pd_stealth for c in flown.cells)
    assert m.mean_pd == pytest.approx(np.mean(held), rel=4 * np.spacing(1.0))
    for r, name in enumerate(names):
        assert m.pd_per_radar[name].max_pd == max(c.pd_per_radar[r] for c in flown.cells)
    rec = plan_changes(flown, sc, report.changes, report.change_path)
    assert rec.held_max_pd == max(held)
    assert rec.max_pd == max(c.pd_expected for c in report.cell_changes)
    before = plan_changes(plan, sc, without.changes, without.change_path)
    assert rec.flight_max_pd < 0.5 * before.flight_max_pd
