"""Threat geometry against hand-computed cases (cell [0, 5] x [0, 5] km, swarm at 100 m)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.propagation import Propagation, PropagationModel
from mavstealth.physics import geometry
from mavstealth.physics.threat import spans

D = math.degrees
atan2d = lambda y, x: math.degrees(math.atan2(y, x))  # noqa: E731

# radar (x_m, y_m, z_m) -> az_min_deg, az_max_deg, el_min_deg, el_max_deg, range_min_m, range_max_m
CASES = [
    # east of the cell, level with its middle: the span straddles az = 0 and wraps past 360
    ((10000, 2500, 10), 360 - atan2d(2.5, 5), 360 + atan2d(2.5, 5),
     atan2d(-90, 5000), atan2d(-90, math.hypot(10000, 2500)), math.hypot(5000, 90), math.hypot(10000, 2500, 90)),
    # north: corners (0,5) and (5,5) give the extremes
    ((2500, 20000, 10), atan2d(15, 2.5), atan2d(15, -2.5),
     atan2d(-90, 15000), atan2d(-90, math.hypot(2500, 20000)), math.hypot(15000, 90), math.hypot(2500, 20000, 90)),
    # west: the span crosses the atan2 cut at 180 deg
    ((-10000, 2500, 10), atan2d(2.5, -10), 360 - atan2d(2.5, -10),
     atan2d(-90, 10000), atan2d(-90, math.hypot(15000, 2500)), math.hypot(10000, 90), math.hypot(15000, 2500, 90)),
    # south-west, diagonal: closest point is the corner (0, 0)
    ((-3000, -4000, 10), 180 + atan2d(4, 8), 180 + atan2d(9, 3),
     atan2d(-90, 5000), atan2d(-90, math.hypot(8000, 9000)), math.hypot(5000, 90), math.hypot(8000, 9000, 90)),
    # a radar on a 600 m hill looks down on the swarm: positive elevations
    ((10000, 2500, 600), 360 - atan2d(2.5, 5), 360 + atan2d(2.5, 5),
     atan2d(500, math.hypot(10000, 2500)), atan2d(500, 5000), math.hypot(5000, 500), math.hypot(10000, 2500, 500)),
    # radar over the cell: every azimuth, straight down included
    ((1000, 4000, 10), 0.0, 360.0, -90.0, atan2d(-90, math.hypot(4000, 4000)), 90.0, math.hypot(4000, 4000, 90)),
]


@pytest.mark.parametrize("radar, az0, az1, el0, el1, r0, r1", CASES)
def test_hand_computed_spans(radar, az0, az1, el0, el1, r0, r1):
    t = spans([0.0], [5.0], [0.0], [5.0], 100.0, [radar])
    got = [D(t.az_min_rad[0, 0]), D(t.az_max_rad[0, 0]), D(t.el_min_rad[0, 0]), D(t.el_max_rad[0, 0])]
    np.testing.assert_allclose(got, [az0, az1, el0, el1], atol=1e-9)
    np.testing.assert_allclose([t.range_min_m[0, 0], t.range_max_m[0, 0]], [r0, r1], rtol=1e-12)
    assert t.visible[0, 0]


def test_threat_range_hides_far_radars():
    radars = [(125000, 2500, 10), (119000, 2500, 10)]
    t = spans([0.0], [5.0], [0.0], [5.0], 100.0, radars, threat_range_km=115.0)
    assert t.visible.tolist() == [[False, True]]
    assert t.radars_of(0).tolist() == [1]


@settings(max_examples=60, deadline=None)
@given(
    rx=st.floats(-50e3, 50e3), ry=st.floats(-50e3, 50e3), rz=st.floats(0, 800),
    u=st.floats(0, 1), v=st.floats(0, 1), alt=st.floats(20, 2000),
)
def test_every_point_of_the_cell_sees_the_radar_inside_the_spans(rx, ry, rz, u, v, alt):
    t = spans([0.0], [5.0], [0.0], [5.0], alt, [(rx, ry, rz)])
    px, py = 5000 * u, 5000 * v
    az = math.atan2(ry - py, rx - px) % (2 * math.pi)
    lo, hi = t.az_min_rad[0, 0], t.az_max_rad[0, 0]
    assert 0 <= lo < 2 * math.pi and hi - lo <= 2 * math.pi + 1e-12
    if az < lo - 1e-9:
        az += 2 * math.pi
    assert lo - 1e-9 <= az <= hi + 1e-9
    horiz = math.hypot(rx - px, ry - py)
    el = math.atan2(rz - alt, horiz)
    assert t.el_min_rad[0, 0] - 1e-12 <= el <= t.el_max_rad[0, 0] + 1e-12
    r = math.hypot(horiz, rz - alt)
    assert t.range_min_m[0, 0] * (1 - 1e-12) <= r <= t.range_max_m[0, 0] * (1 + 1e-12)


# ---- the earth model (WGS84, 4/3-earth refraction, horizon) -----------------------------------------

EARTH = Propagation()
ORIGINS = [(35.0, -117.0, 700.0), (62.0, 25.0, 0.0), (-45.0, 179.9, 50.0), (78.0, 15.0, 0.0)]


def test_spans_default_to_the_paper_flat_plane():
    radar = [(10000, 2500, 10)]
    flat = spans([0.0], [5.0], [0.0], [5.0], 100.0, radar, propagation=Propagation(PropagationModel.FLAT_PAPER),
                 origin=ORIGINS[0])
    default = spans([0.0], [5.0], [0.0], [5.0], 100.0, radar)
    for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible"):
        assert np.array_equal(getattr(flat, name), getattr(default, name))
    with pytest.raises(ValueError, match="origin"):
        spans([0.0], [5.0], [0.0], [5.0], 100.0, radar, propagation=EARTH)


@settings(max_examples=80, deadline=None)
@given(
    origin=st.sampled_from(ORIGINS), cx=st.floats(0, 195e3), cy=st.floats(0, 195e3),
    dx=st.floats(-60e3, 60e3), dy=st.floats(-60e3, 60e3), rz=st.floats(0, 800),
    u=st.floats(0, 1), v=st.floats(0, 1), alt=st.floats(20, 2000),
)
def test_earth_spans_cover_every_point_of_the_cell(origin, cx, cy, dx, dy, rz, u, v, alt):
    """Seen from any point of the cell, in its own local ENU, the radar lies inside the spans."""
    radar = (cx + dx, cy + dy, rz)
    t = spans([cx / 1e3], [cx / 1e3 + 5], [cy / 1e3], [cy / 1e3 + 5], alt, [radar], origin=origin, propagation=EARTH)
    px, py = cx + 5000 * u, cy + 5000 * v
    look = geometry.look_plan(px, py, alt, *radar, origin_lat_deg=origin[0], origin_lon_deg=origin[1],
                              origin_h_m=origin[2])
    # the boundary is sampled: between samples the elevation may peak (the look-down angle is
    # smallest near sqrt(2 k R dh)) by ~el'' s^2 / 8 < 3e-7 rad for 625 m samples
    tol = 3e-7
    az, lo, hi = float(look.az_rad), t.az_min_rad[0, 0], t.az_max_rad[0, 0]
    assert 0 <= lo < 2 * math.pi and hi - lo <= 2 * math.pi + 1e-12
    if az < lo - tol:
        az += 2 * math.pi
    assert lo - tol <= az <= hi + tol
    assert t.el_min_rad[0, 0] - tol <= float(look.el_rad) <= t.el_max_rad[0, 0] + tol
    assert t.range_min_m[0, 0] * (1 - 1e-9) <= float(look.range_m) <= t.range_max_m[0, 0] * (1 + 1e-9)
    if look.visible:
        assert t.visible[0, 0]


def test_earth_horizon_hides_a_radar_the_flat_plane_sees():
    """10 m mast, swarm at 100 m: the 4/3-earth radar horizon is ~54 km."""
    near, far = (55e3, 2500, 10), (65e3, 2500, 10)  # 50 and 60 km from the cell
    t = spans([0.0], [5.0], [0.0], [5.0], 100.0, [near, far], origin=ORIGINS[0], propagation=EARTH)
    assert t.visible.tolist() == [[True, False]]
    straight = spans([0.0], [5.0], [0.0], [5.0], 100.0, [near, far], origin=ORIGINS[0],
                     propagation=Propagation(k_factor=1.0))
    assert straight.visible.tolist() == [[False, False]]  # without refraction: ~47 km
    assert spans([0.0], [5.0], [0.0], [5.0], 100.0, [near, far]).visible.tolist() == [[True, True]]


def test_earth_spans_turn_with_the_meridian_convergence_and_look_lower():
    """At 62 N, 150 km east of the origin, the local north is rotated by ~dlon sin(lat)."""
    radar = [(152.5e3, 40e3, 10)]
    flat = spans([150.0], [155.0], [0.0], [5.0], 100.0, radar)
    earth = spans([150.0], [155.0], [0.0], [5.0], 100.0, radar, origin=ORIGINS[1], propagation=EARTH)
    dlon = 152.5e3 / (6.39e6 * math.cos(math.radians(62.0)))  # rad
    rot = (earth.az_min_rad[0, 0] + earth.az_max_rad[0, 0] - flat.az_min_rad[0, 0] - flat.az_max_rad[0, 0]) / 2
    assert rot == pytest.approx(-dlon * math.sin(math.radians(62.0)), rel=0.1)
    # at 35-40 km the 4/3-earth look-down angle is about twice the flat one
    assert earth.el_max_rad[0, 0] < 1.8 * flat.el_max_rad[0, 0] < 0


# ---- the scenario's [propagation] table -------------------------------------------------------------


def _shipped(extra: str = ""):
    from pathlib import Path

    from mavstealth.io.scenario_file import parse_scenario_toml

    text = (Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml").read_text()
    return parse_scenario_toml(text + extra)


def test_scenario_propagation_defaults_to_the_4_3_earth():
    s = _shipped()
    assert s.propagation == Propagation(PropagationModel.EARTH, 4.0 / 3.0)
    s = _shipped('\n[propagation]\nmodel = "flat_paper"\nk_factor = 1.0\n')
    assert s.propagation == Propagation(PropagationModel.FLAT_PAPER, 1.0)


@pytest.mark.parametrize("extra, field", [
    ('model = "round"', "propagation.model"), ("k_factor = 0", "propagation.k_factor"),
    ("k_factor = -1.5", "propagation.k_factor"), ("refraction = 1", "propagation.refraction"),
])
def test_scenario_propagation_errors_name_the_field(extra, field):
    from mavstealth.model.errors import ScenarioError

    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        _shipped(f"\n[propagation]\n{extra}\n")


def test_threat_map_follows_the_scenario_propagation():
    from mavstealth.physics.threat import threat_map
    from mavstealth.planning.grid import grid_from_scenario

    earth = _shipped()
    flat = _shipped('\n[propagation]\nmodel = "flat_paper"\n')
    grid = grid_from_scenario(earth)
    te, tf = threat_map(grid, earth), threat_map(grid, flat)
    x0, x1, y0, y1 = grid.extents_km()
    radars = np.array([r.position_m for r in earth.radars])
    old = spans(x0, x1, y0, y1, earth.swarm.altitude_m, radars, earth.planner.threat_range_km)
    assert np.array_equal(tf.az_min_rad, old.az_min_rad) and np.array_equal(tf.visible, old.visible)
    assert te.visible.sum() < tf.visible.sum()  # the radar horizon
