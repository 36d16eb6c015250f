"""Planner orchestration, bad input, corridor pruning, plan files, and smoke runs of `plan` and `study`."""

import json
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.physics import cell_figures
from mavstealth.planning import cost_map
from mavstealth.planning.cost_map import CellStatus, Pruning, SynthesisSettings
from mavstealth.cli.main import main
from mavstealth.model.errors import PlanFileError, PlanningError, ScenarioError
from mavstealth.planning.grid import GraphCost, Grid
from mavstealth.io.plan_file import read_plan, write_plan
from mavstealth.io.cellmap_cache import DiskCellMapCache
from mavstealth.planning.planner import plan_scenario, validate
from mavstealth.planning.dijkstra import shortest_path
from mavstealth.io.scenario_file import parse_scenario_toml

RADAR = """
[[radars]]
name = "{name}"
x_km = {x}
y_km = {y}
alt_m = 10.0
tx_power_w = 150.0
gain_db = 34.0
bandwidth_hz = 10.0e6
noise_figure_db = 3.0
losses_db = 6.0
"""

SMALL = """
[scenario]
name = "small"
[origin]
lat_deg = 35.0
lon_deg = -117.0
alt_m = 700.0
[region]
width_km = 40.0
height_km = 40.0
cell_size_km = 5.0
[start]
x_km = 2.5
y_km = 2.5
[goal]
x_km = 37.5
y_km = 37.5
[swarm]
uav_count = 8
uav_rcs_m2 = 0.05
freq_hz = 1.0e9
min_separation_m = 2.0
box_m = [10.0, 10.0, 4.0]
altitude_m = 100.0
cruise_speed_m_s = 15.0
[planner]
ants = 12
iterations = 20
[formation]
starts = 2
iterations = 40
"""

FAST = SynthesisSettings(cold_iterations=40, warm_iterations=16)


def small_scenario(radars=((14.0, 24.0), (26.0, 13.0)), extra=""):
    text = SMALL + extra + "".join(RADAR.format(name=f"R{i + 1}", x=x, y=y) for i, (x, y) in enumerate(radars))
    return parse_scenario_toml(text, source="small.toml"), text


@pytest.fixture(scope="module")
def outcome(tmp_path_factory):
    s, _ = small_scenario()
    return plan_scenario(s, settings=FAST, cache=DiskCellMapCache(tmp_path_factory.mktemp("cache")))


def test_both_plans_and_their_metrics(outcome):
    st_, bl = outcome.stealth, outcome.baseline
    assert (st_.mode, bl.mode) == ("stealth", "baseline")
    for plan in (st_, bl):
        m = plan.metrics
        assert m["aco_gap"] >= -1e-12 and m["cost"] >= m["optimum_cost"] - 1e-12
        assert m["cells"] == len(plan.cells)
        assert m["length_km"] >= m["straight_line_km"] - 1e-9
        # the stealth plan is costed with the expected RCS by default (issue 11), the baseline incoherent
        pd = np.array([{"ideal": c.pd_stealth, "expected": c.pd_stealth_expected,
                        "baseline": c.pd_baseline}[m["planned_with"]] for c in plan.cells])
        assert m["max_pd"] == pytest.approx(pd.max()) and m["mean_pd"] == pytest.approx(pd.mean())
        assert m["cumulative_pd"] == pytest.approx(1 - np.prod(1 - pd), rel=1e-9)
        assert set(m["pd_per_radar"]) == {"R1", "R2"}
        assert len(plan.convergence) == 20 and np.all(np.diff(plan.convergence) <= 1e-12)
        # consecutive cells are 8-connected moves, from the start cell to the goal cell
        ij = np.array([(c.ix, c.iy) for c in plan.cells])
        assert tuple(ij[0]) == (0, 0) and tuple(ij[-1]) == (7, 7)
        assert np.abs(np.diff(ij, axis=0)).max() == 1
    # the stealth swarm is never worse off on its own path than the incoherent one on it
    assert st_.metrics["max_pd"] <= st_.metrics["pd"]["baseline"]["max_pd"] + 1e-12
    # one formation per cell, the separation honoured
    for c in st_.cells:
        d = np.linalg.norm(c.offsets_m[:, None] - c.offsets_m[None], axis=-1) + np.eye(8) * 1e9
        assert d.min() >= 2.0 - 1e-9
        assert np.all(np.abs(c.offsets_m) <= np.array([5.0, 5.0, 2.0]) + 1e-9)


def test_cell_costs_follow_the_detection_model(outcome):
    s = outcome.scenario
    cm = outcome.cell_map
    th = outcome.threat
    sw = s.swarm
    from mavstealth.physics import detection

    c = int(np.flatnonzero(cm.status == CellStatus.SYNTHESIZED)[0])
    for r, radar in enumerate(s.radars):
        rcs = sw.uav_count * sw.uav_rcs_m2 * 10 ** (cm.peak_rel_db[c, r] / 10)
        assert cm.pd_ideal[c, r] == pytest.approx(float(detection.pd_radar(radar, sw.wavelength_m, th.range_min_m[c, r], rcs)))
        base = float(detection.pd_radar(radar, sw.wavelength_m, th.range_min_m[c, r], sw.uav_count * sw.uav_rcs_m2))
        assert cm.pd_baseline[c, r] == pytest.approx(base)
    # the expected RCS under lambda/10 sits between the ideal one and incoherent
    rel = 10 ** (cm.peak_rel_db[c] / 10)
    exp = cell_figures.expected_rel(rel, sw.uav_count, sw.tolerance_m, sw.wavelength_m)
    assert np.all((exp - np.minimum(rel, 1)) >= -1e-12) and np.all(exp <= np.maximum(rel, 1) + 1e-12)
    assert np.all(cm.pd_ideal[outcome.grid.blocked.reshape(-1)] == 1.0)


@pytest.mark.slow
def test_warm_cache_gives_the_same_map(tmp_path):
    s, _ = small_scenario()
    a = plan_scenario(s, settings=FAST, cache=DiskCellMapCache(tmp_path))
    b = plan_scenario(s, settings=FAST, cache=DiskCellMapCache(tmp_path))
    assert not a.cell_map.from_cache and b.cell_map.from_cache
    np.testing.assert_array_equal(a.cell_map.offsets_m, b.cell_map.offsets_m)
    assert [(c.ix, c.iy) for c in a.stealth.cells] == [(c.ix, c.iy) for c in b.stealth.cells]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), frac=st.floats(0.0, 1.0))
def test_corridor_keeps_every_optimal_path_cell(seed, frac):
    """Cells outside the corridor cannot be on the optimum, whatever their true Pd."""
    rng = np.random.default_rng(seed)
    g = Grid(40, 35, 5, (0, 0), (7, 6), np.zeros((7, 8), bool))
    true = rng.random(g.size) ** 4  # the Pd every cell would have if synthesized
    default = np.minimum(1.0, true + rng.random(g.size))  # the default formation is never better
    done = rng.random(g.size) < frac
    pr = Pruning("ideal", 0.5, 0.5, 5.0)
    now = np.where(done, true, default)
    corridor = cost_map._corridor(g, pr, now, np.where(done, true, 0.0))
    optimum = shortest_path(GraphCost.build(g, true, 0.5, 0.5, 5.0)).path
    assert set(int(c) for c in optimum) <= corridor | set(np.flatnonzero(done))


def test_plan_file_round_trip_and_errors(outcome, tmp_path):
    path = write_plan(tmp_path, outcome.stealth)
    assert path.name == "plan.json"
    back = read_plan(tmp_path)
    assert back.metrics.to_dict() == json.loads(json.dumps(back.metrics.to_dict()))
    assert [(c.ix, c.iy) for c in back.cells] == [(c.ix, c.iy) for c in outcome.stealth.cells]
    for a, b in zip(back.cells, outcome.stealth.cells):
        np.testing.assert_allclose(a.offsets_m, b.offsets_m, atol=1e-6)
        assert a.pd_stealth == b.pd_stealth and a.peak_suppression_db == b.peak_suppression_db
    assert back.metrics["aco_gap"] == outcome.stealth.metrics["aco_gap"]
    (tmp_path / "bad.json").write_text("{nope")
    with pytest.raises(PlanFileError, match="bad.json: not JSON"):
        read_plan(tmp_path / "bad.json")
    (tmp_path / "v9.json").write_text(json.dumps({"format": "mavstealth-plan", "version": 9}))
    with pytest.raises(PlanFileError, match="plan version 9"):
        read_plan(tmp_path / "v9.json")
    with pytest.raises(PlanFileError, match="cannot read"):
        read_plan(tmp_path / "missing.json")


# ---- bad input: a clear error before any long work --------------------------------------------


def bad(mutate):
    s, _ = small_scenario()
    return mutate(s)


@pytest.mark.parametrize("make, error, message", [
    (lambda s: replace(s, start=replace(s.start, x_km=-1.0)), ScenarioError, "start.x_km = -1.0: must lie in the region"),
    (lambda s: replace(s, goal=replace(s.goal, y_km=41.0)), ScenarioError, "goal.y_km = 41.0: must lie in the region"),
    (lambda s: replace(s, region=replace(s.region, cell_size_km=50.0)), ScenarioError, "region.cell_size_km = 50.0"),
    (lambda s: replace(s, planner=replace(s.planner, alpha=0.0, beta=1.0)), ScenarioError, "planner.alpha = 0.0: must be > 0"),
    (lambda s: replace(s, planner=replace(s.planner, alpha=-0.5, beta=1.5)), ScenarioError, "planner.alpha = -0.5"),
    (lambda s: replace(s, planner=replace(s.planner, alpha=0.3, beta=0.3)), ScenarioError, r"alpha \+ beta must equal 1"),
    (lambda s: replace(s, radars=(replace(s.radars[0], x_km=36.0, y_km=38.0),) + s.radars[1:]), ScenarioError,
     r"radars\[0\] = \(36.0, 38.0\): must not lie inside the goal cell"),
    (lambda s: replace(s, radars=(replace(s.radars[0], x_km=1.0, y_km=3.0),) + s.radars[1:]), ScenarioError,
     r"radars\[0\] = \(1.0, 3.0\): must not lie inside the start cell"),
])
def test_bad_input_is_named_before_long_work(make, error, message):
    scenario = bad(make)
    t0 = time.perf_counter()
    with pytest.raises(error, match=message):
        plan_scenario(scenario, settings=FAST)
    assert time.perf_counter() - t0 < 2.0


def test_unreachable_goal_is_reported_before_synthesis():
    # a wall of radar sites across the region (one per cell of row y = 22.5 km)
    wall = tuple((2.5 + 5 * i, 22.5) for i in range(8))
    s, _ = small_scenario(radars=wall)
    with pytest.raises(PlanningError, match="goal = \\(37.5, 37.5\\) km cannot be reached"):
        validate(s)


# ---- smoke runs of the commands -----------------------------------------------------------------


@pytest.mark.slow
def test_plan_command_smoke(tmp_path, capsys):
    _, text = small_scenario()
    scen = tmp_path / "small.toml"
    scen.write_text(text)
    out = tmp_path / "out"
    assert main(["plan", str(scen), "--out", str(out), "--cache", str(tmp_path / "c"), "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    assert "stealth vs baseline" in printed and "colony gap" in printed
    # per cell the ideal and the expected figures and the tolerance the ideal nulls need; the error budget
    assert "ideal vs expected under the error budget" in printed and "nulls need" in printed
    assert "error budget (planned with expected)" in printed and "waypoint encoding (LOS std 3.2 mm)" in printed
    plan = read_plan(out / "plan.json")
    assert plan.metrics.error_budget.encoding_los_std_m == pytest.approx(0.0032, abs=1e-4)
    assert all(np.isfinite(c.expected_peak_suppression_db) for c in plan.cells)
    # the threat sectors' padding (issue 11 item 2): printed, and per cell in plan.json
    assert "robust sectors: k in [1, 1.33333], radar position 50 m, mast 5 m" in printed
    assert "margin" in printed  # the cell table's column (wrapped at 80 columns)
    assert all(c.margin_az_deg >= 0.05 and c.margin_el_deg > 0 for c in plan.cells)
    assert plan.mode == "stealth" and plan.scenario_toml == text
    assert read_plan(out / "plan-baseline.json").mode == "baseline"
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_command_bad_scenario_exits_2(tmp_path, capsys):
    _, text = small_scenario(radars=((36.0, 38.0),))
    scen = tmp_path / "bad.toml"
    scen.write_text(text)
    assert main(["plan", str(scen), "--out", str(tmp_path / "o")]) == 2
    assert "must not lie inside the goal cell" in capsys.readouterr().err


@pytest.mark.slow
def test_study_command_smoke(tmp_path, capsys):
    _, text = small_scenario()
    scen = tmp_path / "small.toml"
    scen.write_text(text)
    out = tmp_path / "study"
    code = main(["study", str(scen), "--random-layouts", "2", "--seed", "5", "--out", str(out), "--no-cache",
                 "--workers", "1"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Table 1" in printed and "Table 2" in printed and "262.4" in printed and "347.2" in printed
    doc = json.loads((out / "study.json").read_text())
    assert len(doc["layouts"]) == 2 and doc["seed"] == 5
    for row in doc["layouts"]:
        assert row["stealth"]["aco_gap"] >= -1e-12
    assert (out / "map.png").exists()


def test_random_layouts_are_seeded_and_clear_of_start_and_goal():
    from mavstealth.planning.study import random_layouts

    s, _ = small_scenario()
    a = random_layouts(s, 5, np.random.default_rng(1), clearance_km=8.0)
    b = random_layouts(s, 5, np.random.default_rng(1), clearance_km=8.0)
    assert a == b and len(a) == 5
    for radars in a:
        assert len(radars) == 2
        for r in radars:
            assert 0 <= r.x_km <= 40 and 0 <= r.y_km <= 40
            assert min(np.hypot(r.x_km - 2.5, r.y_km - 2.5), np.hypot(r.x_km - 37.5, r.y_km - 37.5)) >= 8.0


def test_pruned_map_carries_its_optimality_certificate(outcome):
    """With every pruned cell at Pd 0 (no formation does better) the optimum does not improve."""
    cm, g = outcome.cell_map, outcome.grid
    pd = cm.combined(outcome.stealth.metrics["planned_with"])  # what the pruning certified
    pruned = cm.status == CellStatus.PRUNED
    lower = np.where(pruned, 0.0, pd)
    p = outcome.scenario.planner
    opt = shortest_path(GraphCost.build(g, pd, p.alpha, p.beta, outcome.scenario.length_unit_km))
    bound = shortest_path(GraphCost.build(g, lower, p.alpha, p.beta, outcome.scenario.length_unit_km))
    assert bound.cost == pytest.approx(opt.cost, rel=1e-12)
    assert opt.cost == pytest.approx(outcome.stealth.metrics["optimum_cost"], rel=1e-12)
    assert not pruned[opt.path].any()


@pytest.mark.parametrize("plan_rcs", ["expected", "ideal"])
def test_planning_with_either_rcs_reports_both_figures(tmp_path, plan_rcs):
    s, _ = small_scenario(extra=f'[detection]\nplan_rcs = "{plan_rcs}"\n')
    o = plan_scenario(s, settings=FAST, cache=DiskCellMapCache(tmp_path))
    m = o.stealth.metrics
    assert m["planned_with"] == plan_rcs
    assert m["max_pd"] == pytest.approx(m["pd"][plan_rcs]["max_pd"])
    assert m["pd"]["expected"]["max_pd"] == pytest.approx(max(c.pd_stealth_expected for c in o.stealth.cells))
    assert m["pd"]["ideal"]["max_pd"] == pytest.approx(max(c.pd_stealth for c in o.stealth.cells))


def test_expected_rcs_is_taken_under_the_tolerance_and_the_encoding(outcome):
    """The default plans with E|AF|^2 under the tolerance ball and the int32/centimetre encoding."""
    from mavstealth.physics import detection, geodesy, scattering

    s, cm, th = outcome.scenario, outcome.cell_map, outcome.threat
    sw = s.swarm
    assert outcome.stealth.metrics["planned_with"] == "expected"
    budget = outcome.stealth.metrics.error_budget
    dn, de = geodesy.deg_e7_step_m(s.origin.lat_deg)
    assert budget.encoding_los_std_m == pytest.approx(max(dn, de) / np.sqrt(12), rel=1e-12)  # 3.2 mm
    assert budget.tolerance_los_std_m == pytest.approx(sw.tolerance_m / np.sqrt(5), rel=1e-12)
    assert budget.total_los_std_m == pytest.approx(np.hypot(budget.tolerance_los_std_m, budget.encoding_los_std_m))
    c = int(np.flatnonzero(cm.status == CellStatus.SYNTHESIZED)[0])
    for r, radar in enumerate(s.radars):
        if not th.visible[c, r]:
            continue
        el = max(abs(th.el_min_rad[c, r]), abs(th.el_max_rad[c, r]))
        los = np.hypot(budget.tolerance_los_std_m, np.hypot(max(dn, de) * np.cos(el), 0.01 * np.sin(el)) / np.sqrt(12))
        rel = 10 ** (cm.peak_rel_db[c, r] / 10)
        power = float(scattering.expected_power(rel * sw.uav_count, sw.uav_count, los, sw.wavelength_m))
        want = float(detection.pd_radar(radar, sw.wavelength_m, th.range_min_m[c, r], sw.uav_rcs_m2 * power))
        assert cm.pd_expected[c, r] == pytest.approx(want, rel=1e-9)
        assert cm.pd_expected[c, r] >= cm.pd_ideal[c, r] - 1e-12 or rel > 1
    # per cell: the ideal and the expected figures, the tolerance the ideal nulls need and what is left for flight
    for cell in outcome.stealth.cells:
        assert cell.expected_peak_suppression_db >= min(cell.peak_suppression_db, 0.0) - 1e-9
        if np.isfinite(cell.required_tolerance_m):
            req = cell.required_tolerance_m / np.sqrt(5)
            left = np.sqrt(max(req**2 - budget.encoding_los_std_m**2, 0.0)) * np.sqrt(5)
            assert cell.required_flight_tolerance_m == pytest.approx(left, rel=1e-9)
        else:
            assert cell.required_flight_tolerance_m == np.inf
