"""Formation changes as the radars see them (missions.exposure, truth.transition; issue 11 item 5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.missions.exposure import (Leg, balanced_configurations, change_exposure, estimate_peak,
                                         lifted_configurations)
from mavstealth.missions.separation import pair_approaches
from mavstealth.model.plan import ChangePd, PlanChanges
from mavstealth.physics import detection, geometry, scattering
from mavstealth.physics.geodesy import local_enu_to_geodetic, reference_to_geodetic
from sim.core import truth

SCENARIO = Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"


@pytest.fixture(scope="module")
def scenario():
    return parse_scenario_toml(SCENARIO.read_text())


def _grid(n: int, spacing: float) -> np.ndarray:
    side = int(np.ceil(np.sqrt(n)))
    ij = np.array([(i, j) for i in range(side) for j in range(side)][:n], dtype=float)
    return np.column_stack([spacing * ij - spacing * (side - 1) / 2, np.zeros(n)])


def _near_r1(scenario, km: float = 40.0) -> np.ndarray:
    r = np.array(scenario.radars[0].position_m[:2])
    return np.array([r[0] - km * 1e3, r[1], scenario.swarm.altitude_m])


def test_held_leg_is_the_static_formation(scenario):
    """A leg without a move (one point) gives the Pd of |AF|^2 toward the radar at its range."""
    rng = np.random.default_rng(3)
    a = _grid(9, 3.5) + rng.normal(0, 0.3, (9, 3))
    here = _near_r1(scenario)
    ex = change_exposure([Leg(here, here, a, a, 1.0, np.zeros(9))], scenario)
    o, rx = scenario.origin, np.array([r.position_m for r in scenario.radars])
    look = geometry.look_plan(here[0], here[1], here[2], rx[:, 0], rx[:, 1], rx[:, 2], origin_lat_deg=o.lat_deg,
                              origin_lon_deg=o.lon_deg, origin_h_m=o.alt_m, k_factor=scenario.propagation.k_factor)
    seen = look.visible  # every radar above the horizon (issue 21: not only those within the threat range)
    pd = np.zeros(len(rx))
    for r in np.flatnonzero(seen):
        p = scattering.power_pattern(a, scattering.directions(look.az_rad[r], look.el_rad[r])[None],
                                     scenario.swarm.wavelength_m)[0]
        pd[r] = detection.pd_radar(scenario.radars[r], scenario.swarm.wavelength_m, look.range_m[r],
                                   scenario.swarm.uav_rcs_m2 * p, scenario.detection.model)
    assert ex.pd_ideal == pytest.approx(float(detection.combine(pd)), rel=1e-9)


def test_expected_figure_of_a_change_is_never_below_the_ideal(scenario):
    """A coherent lobe (every UAV in phase toward the radar: |AF|^2 = N^2 > N) is lowered by the
    expectation under the tolerance, q N^2 + N (1 - q); the printed expected figure keeps the ideal
    one, which a fleet holding its waypoints shows (the truth tool flies them exactly)."""
    n = 9
    a = np.zeros((n, 3))  # every UAV at the reference: in phase toward every direction (no separation here)
    here = _near_r1(scenario, km=45.0)
    ex = change_exposure([Leg(here, here, a, a, 1.0, np.zeros(n))], scenario)
    sw = scenario.swarm  # |AF|^2 = n^2, relative to the scenario's swarm of sw.uav_count
    assert ex.peak_rel_db == pytest.approx(10 * np.log10(n * n / sw.uav_count), abs=1e-9)
    q_floor = scattering.expected_power(float(n * n), sw.uav_count,
                                        float(scattering.los_std_from_tolerance(sw.tolerance_m)), sw.wavelength_m)
    assert q_floor < 0.9 * n * n  # the expectation alone would print it lower
    assert 0.0 < ex.pd_ideal < 0.99  # not saturated: a lower power would print a lower Pd
    assert ex.pd_expected == ex.pd_ideal


def test_truth_agrees_on_a_move(scenario):
    """Planner-side exposure and the independent truth (pymap3d) agree along the same move."""
    rng = np.random.default_rng(5)
    a = _grid(9, 3.5)
    b = a + rng.normal(0, 0.5, a.shape) * [1, 1, 0.2]
    here = _near_r1(scenario)
    ex = change_exposure([Leg(here, here, a, b, 4.0, np.zeros(9))], scenario)
    o = scenario.origin
    lat, lon = reference_to_geodetic(here[0], here[1], o.lat_deg, o.lon_deg)
    wps = np.array([np.stack(local_enu_to_geodetic(c, lat, lon, o.alt_m + here[2]), axis=-1) for c in (a, b)])
    t = truth.transition(wps, np.zeros(9), scenario, truth.radar_geodetic(scenario))
    assert t.samples > 100
    assert 10 * np.log10(t.pd_combined / ex.pd_ideal) == pytest.approx(0.0, abs=0.3)


def test_balanced_keeps_separation_and_lowers_the_sweep(scenario):
    rng = np.random.default_rng(11)
    n = 16
    a = np.column_stack([_grid(n, 3.4), rng.uniform(-1, 1, n)])[:, [0, 1, 3]]
    b = a + rng.normal(0, 0.15, a.shape)
    here = _near_r1(scenario)
    est = estimate_peak((a, b), here[:2], scenario)
    lam = scenario.swarm.wavelength_m
    path = balanced_configurations(a, b, est.dirs, lam, 3.0, 0.0, steps=n)
    assert path is not None and np.array_equal(path[0], a) and np.array_equal(path[-1], b)
    for x, y in zip(path[:-1], path[1:]):
        assert pair_approaches(x, y)[0].min() >= min(3.0, pair_approaches(a, b)[0].min()) - 1e-9
    linear = change_exposure([Leg(here, here, a, b, 1.0, np.zeros(n))], scenario)
    legs = [Leg(here, here, x, y, 1.0, np.zeros(n)) for x, y in zip(path[:-1], path[1:])]
    balanced = change_exposure(legs, scenario)
    assert balanced.peak_rel_db <= linear.peak_rel_db + 1e-9


def _path_min_m(path) -> float:
    return min(float(pair_approaches(x, y)[0].min()) for x, y in zip(path[:-1], path[1:]))


@pytest.mark.parametrize("n_ring", [0, 6])
def test_parking_resolves_a_swap(n_ring):
    """Two UAVs trading places (each flies to where the other is; straight, they collide) among
    others that stay: without parking no safe order exists, with it one waits in a layer."""
    d = np.array([[1.0, 0.0, 0.0]])
    pair = np.array([[0.0, 0.0, 0.0], [3.5, 0.0, 0.0]])
    ring = np.column_stack([1.75 + 7.0 * np.cos(np.linspace(0, 2 * np.pi, n_ring, endpoint=False)),
                            7.0 * np.sin(np.linspace(0, 2 * np.pi, n_ring, endpoint=False)), np.zeros(n_ring)])
    a = np.concatenate([pair, ring])
    b = np.concatenate([pair[::-1], ring])
    assert balanced_configurations(a, b, d, 0.3, 3.0, 0.2, steps=len(a)) is None
    path = balanced_configurations(a, b, d, 0.3, 3.0, 0.2, steps=len(a), park=True)
    assert path is not None and np.array_equal(path[0], a) and np.array_equal(path[-1], b)
    assert _path_min_m(path) >= 3.2 - 1e-6
    assert np.abs(np.concatenate(path)[:, 2]).max() > 3.0  # someone left the plane


@pytest.mark.parametrize("up", [True, False])
def test_lifted_change_ends_with_a_rigid_translation(up):
    rng = np.random.default_rng(3)  # a sparse grid shuffled (denser ones may find no order: None)
    a = np.column_stack([_grid(9, 5.0), rng.uniform(-0.5, 0.5, 9)])[:, [0, 1, 3]]
    b = a[rng.permutation(9)] + rng.normal(0, 0.1, a.shape)
    d = scattering.directions(np.array([0.3]), np.array([-0.005]))
    path = lifted_configurations(a, b, d, 0.3, 3.0, 0.2, steps=9, up=up)
    assert path is not None and np.array_equal(path[0], a) and np.array_equal(path[-1], b)
    assert _path_min_m(path) >= min(3.2, _path_min_m((a, a)), _path_min_m((b, b))) - 1e-6
    shift = path[-2] - path[-1]
    assert np.allclose(shift, shift[0]) and np.allclose(shift[:, :2], 0.0) and (shift[0, 2] > 0) == up
    af = [abs(np.exp(1j * 4 * np.pi / 0.3 * (c @ d.T)).sum()) for c in path[-2:]]
    assert af[0] == pytest.approx(af[1], rel=1e-9)


def test_plan_changes_round_trip():
    rec = PlanChanges("balanced", (ChangePd(-1, 0, 80.0, 0.0, 0.0), ChangePd(0, 1, 11.2, 0.25, 0.3, "R1")),
                      max_pd=0.25, held_max_pd=0.01, cumulative_pd=0.3)
    assert PlanChanges.from_dict(rec.to_dict()) == rec


def test_plan_json_carries_the_changes_compatibly():
    from dataclasses import replace

    from mavstealth.model.plan import Plan, PlannedCell, plan_from_dict, plan_to_dict

    cell = PlannedCell(0, 0, (0.0, 0.0), np.zeros((2, 3)) + [[0, 0, 0], [4, 0, 0]], np.zeros(2), 0.01, 0.02, 0.3)
    plan = Plan("s", "", "stealth", (cell,))
    assert "changes" not in plan_to_dict(plan) and plan_from_dict(plan_to_dict(plan)).changes is None
    rec = PlanChanges("linear", (ChangePd(-1, 0, 80.0, 0.0, 0.0),), 0.0, 0.01, 0.01)
    assert plan_from_dict(plan_to_dict(replace(plan, changes=rec))).changes == rec
