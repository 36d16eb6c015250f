"""The radar geometry against pymap3d's geodetic2aer and the closed forms of refraction and horizon.

Straight line (k = 1): every direction and range must match ``pymap3d.geodetic2aer`` (the
reference) to a tolerance scaled by the float spacing of ECEF coordinates (~6.4e6 m) over the
range (plus the 1 mm to which pymap3d's enu2aer rounds small ENU components). Refraction and horizon: against the equivalent-earth law of cosines and the textbook
small-angle forms, with the size of the neglected terms as tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pymap3d.vincenty
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.propagation import Propagation, PropagationModel
from mavstealth.physics import geodesy, geometry

EPS = np.finfo(float).eps
ECEF_M = 6.4e6
R_MEAN_M = 6_371_000.0


def _place(lat0, lon0, h0, bearing_deg, ground_m, h1):
    """A point ``ground_m`` away from ``(lat0, lon0)`` along the compass bearing, at height h1."""
    lat, lon = pymap3d.vincenty.vreckon(lat0, lon0, ground_m, bearing_deg)
    return float(lat), float(np.mod(float(lon) + 180.0, 360.0) - 180.0), h1


def _angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def _check_straight_line(lat, lon, h, rlat, rlon, rh):
    look = geometry.look_geodetic(lat, lon, h, rlat, rlon, rh, k_factor=1.0)
    az_c, el, srange = pymap3d.geodetic2aer(rlat, rlon, rh, lat, lon, h)
    srange = np.asarray(srange, dtype=float)
    # float spacing of the ECEF difference over the range, plus pymap3d's own rounding: enu2aer
    # sets ENU components under 1 mm to zero ("for singularity stability")
    tol_rad = (64 * EPS * ECEF_M + 1e-3) / srange
    az_ref = np.mod(np.pi / 2 - np.radians(az_c), 2 * np.pi)
    assert np.all(_angle_diff(look.az_rad, az_ref) <= tol_rad / np.cos(np.radians(el)))
    assert np.all(np.abs(look.el_rad - np.radians(el)) <= tol_rad)
    assert np.all(np.abs(look.range_m - srange) <= 64 * EPS * ECEF_M)
    assert np.all((look.az_rad >= 0) & (look.az_rad < 2 * np.pi))


# (swarm lat, lon, radar bearing deg, ground distance km): high latitudes, the southern
# hemisphere, across the date line both ways, near the poles, 1-150 km.
TABLE = [
    (35.0, -117.0, 0.0, 40.0),
    (62.0, 25.0, 45.0, 150.0),
    (78.5, 15.0, 270.0, 120.0),
    (89.0, 0.0, 180.0, 100.0),
    (-45.0, 170.0, 135.0, 80.0),
    (-77.8, 166.7, 300.0, 150.0),
    (0.0, 179.9, 90.0, 60.0),  # eastward across the date line
    (10.0, -179.95, 270.0, 30.0),  # westward across the date line
    (-33.9, 18.4, 10.0, 1.0),
    (51.5, -0.1, 200.0, 5.0),
]


@pytest.mark.parametrize("lat, lon, bearing, ground_km", TABLE)
@pytest.mark.parametrize("h, rh", [(800.0, 710.0), (100.0, 3000.0), (0.0, 0.0)])
def test_straight_line_matches_geodetic2aer_table(lat, lon, bearing, ground_km, h, rh):
    rlat, rlon, _ = _place(lat, lon, 0.0, bearing, ground_km * 1e3, rh)
    _check_straight_line(lat, lon, h, rlat, rlon, rh)


@given(
    lat=st.floats(-89.5, 89.5), lon=st.floats(-180.0, 180.0), bearing=st.floats(0.0, 360.0),
    ground_km=st.floats(1.0, 150.0), h=st.floats(-100.0, 5000.0), rh=st.floats(-100.0, 5000.0),
)
@settings(max_examples=300, deadline=None)
def test_straight_line_matches_geodetic2aer_random(lat, lon, bearing, ground_km, h, rh):
    rlat, rlon, _ = _place(lat, lon, 0.0, bearing, ground_km * 1e3, rh)
    _check_straight_line(lat, lon, h, rlat, rlon, rh)


def test_straight_line_broadcasts_over_seeded_points():
    rng = np.random.default_rng(11)
    n = 2000
    lat = rng.uniform(-89.0, 89.0, n)
    lon = rng.uniform(-180.0, 180.0, n)
    ground = 10 ** rng.uniform(3.0, np.log10(150e3), n)
    e, nn = ground * np.cos(rng.uniform(0, 2 * np.pi, n)), ground * np.sin(rng.uniform(0, 2 * np.pi, n))
    rlat, rlon, _ = pymap3d.enu2geodetic(e, nn, 0.0, lat, lon, 0.0)
    _check_straight_line(lat, lon, rng.uniform(0, 3000, n), rlat, rlon, rng.uniform(0, 3000, n))


def test_direction_is_in_the_frame_the_offsets_live_in():
    """A point laid out at local ENU offset b from a reference (as missions do) is seen along b."""
    rng = np.random.default_rng(3)
    for lat0, lon0 in [(35.0, -117.0), (62.0, 25.0), (-45.0, 179.99)]:
        b = rng.normal(size=(50, 3)) * [30e3, 30e3, 300.0]
        lat, lon, h = geodesy.local_enu_to_geodetic(b, lat0, lon0, 800.0)
        look = geometry.look_geodetic(lat0, lon0, 800.0, lat, lon, h, k_factor=1.0)
        az = np.arctan2(b[:, 1], b[:, 0])
        el = np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1]))
        assert np.all(_angle_diff(look.az_rad, az) < 1e-11)
        assert np.all(np.abs(look.el_rad - el) < 1e-11)
        assert np.allclose(look.range_m, np.linalg.norm(b, axis=1), rtol=0, atol=1e-7)


def test_k_near_one_is_continuous_with_the_straight_line():
    lat, lon, h = 35.0, -117.0, 800.0
    rlat, rlon, _ = _place(lat, lon, 0.0, 30.0, 80e3, 710.0)
    straight = geometry.look_geodetic(lat, lon, h, rlat, rlon, 710.0, k_factor=1.0, surface_h_m=700.0)
    near = geometry.look_geodetic(lat, lon, h, rlat, rlon, 710.0, k_factor=1.0 + 1e-9, surface_h_m=700.0)
    radius = float(geometry.radius_of_curvature_m(lat, straight.az_rad)) + 700.0
    expect = (1 - 1 / (1 + 1e-9)) * float(straight.ground_range_m) / (2 * radius)  # 6.3e-12 rad
    assert float(near.el_rad - straight.el_rad) == pytest.approx(expect, abs=1e-14)
    assert float(near.az_rad) == float(straight.az_rad)


# ---- refraction: closed forms -----------------------------------------------------------------


def _law_of_cosines_elevation(d, h1, h2, radius, k):
    """Elevation at point 1 of the chord to point 2 on the sphere k R: sin el = (r2^2 - r1^2 - s^2) / (2 r1 s)."""
    re = k * radius
    r1, r2 = re + h1, re + h2
    s2 = (h2 - h1) ** 2 + 4 * r1 * r2 * np.sin(d / (2 * re)) ** 2  # r1^2 + r2^2 - 2 r1 r2 cos(d/re)
    return np.arcsin(((h2 - h1) * (r1 + r2) - s2) / (2 * r1 * np.sqrt(s2)))


@pytest.mark.parametrize("k", [1.0, 4.0 / 3.0, 0.8, 2.0])
@pytest.mark.parametrize("d_km", [1.0, 10.0, 40.0, 100.0, 150.0])
@pytest.mark.parametrize("h1, h2", [(100.0, 10.0), (10.0, 100.0), (3000.0, 5.0), (100.0, 100.0)])
def test_equivalent_earth_elevation_closed_forms(k, d_km, h1, h2):
    d = d_km * 1e3
    el = float(geometry.equivalent_earth_elevation_rad(d, h1, h2, R_MEAN_M, k))
    # exact: the law of cosines on the sphere k R
    assert el == pytest.approx(float(_law_of_cosines_elevation(d, h1, h2, R_MEAN_M, k)), abs=1e-12)
    # textbook small angle form (h2 - h1)/d - d/(2kR); neglected terms ~ el^3/3 + el h/kR + h d/(kR)^2
    approx = (h2 - h1) / d - d / (2 * k * R_MEAN_M)
    re = k * R_MEAN_M
    assert el == pytest.approx(approx, abs=abs(approx) ** 3 + 2 * abs(approx) * max(h1, h2) / re
                               + max(h1, h2) * d / re**2 + 1e-12)


def test_forty_km_look_down_angles_of_the_design_notes():
    """docs/design.md section 3: at 40 km, swarm 100 m over a 10 m mast, -0.31 deg straight, -0.27 deg at 4/3."""
    lat, lon = 35.0, -117.0
    rlat, rlon, _ = _place(lat, lon, 0.0, 90.0, 40e3, 710.0)
    straight = geometry.look_geodetic(lat, lon, 800.0, rlat, rlon, 710.0, k_factor=1.0, surface_h_m=700.0)
    refracted = geometry.look_geodetic(lat, lon, 800.0, rlat, rlon, 710.0, surface_h_m=700.0)
    flat = math.degrees(math.atan2(-90.0, 40e3))
    assert math.degrees(float(straight.el_rad)) == pytest.approx(-0.308, abs=0.001)
    assert math.degrees(float(refracted.el_rad)) == pytest.approx(-0.263, abs=0.001)
    assert flat == pytest.approx(-0.129, abs=0.001)


@given(lat=st.floats(-85.0, 85.0), bearing=st.floats(0.0, 360.0), ground_km=st.floats(1.0, 150.0),
       h=st.floats(20.0, 3000.0), rh=st.floats(0.0, 500.0), k=st.sampled_from([4.0 / 3.0, 0.9, 1.5]))
@settings(max_examples=200, deadline=None)
def test_refraction_raises_the_ray_by_the_closed_form(lat, bearing, ground_km, h, rh, k):
    """el_k - el_1 ~ (1 - 1/k) d / (2 R) with R the ellipsoid's normal-section radius."""
    rlat, rlon, _ = _place(lat, 10.0, 0.0, bearing, ground_km * 1e3, rh)
    one = geometry.look_geodetic(lat, 10.0, h, rlat, rlon, rh, k_factor=1.0)
    bent = geometry.look_geodetic(lat, 10.0, h, rlat, rlon, rh, k_factor=k)
    radius = geometry.radius_of_curvature_m(lat, one.az_rad)
    expect = (1 - 1 / k) * float(one.ground_range_m) / (2 * radius)
    el, d = abs(float(one.el_rad)), float(one.ground_range_m)
    # neglected: the atan slope (~el^2), the target-height term (dh/d) h_r (1 - 1/k)/R (relative
    # 2 h el / d) and h/R
    rel = 2 * el**2 + 3 * max(h, rh) * el / d + 4 * max(h, rh) / radius + 1e-9
    assert float(bent.el_rad - one.el_rad) == pytest.approx(expect, rel=rel)
    assert float(bent.az_rad) == float(one.az_rad)
    assert float(bent.range_m) == float(one.range_m)


def test_radius_of_curvature_is_meridian_north_and_prime_vertical_east():
    for lat in (0.0, 35.0, -62.0):
        dn, de = geodesy.deg_e7_step_m(lat)
        step = math.radians(1e-7)
        assert float(geometry.radius_of_curvature_m(lat, math.pi / 2)) == pytest.approx(dn / step, rel=1e-12)
        assert float(geometry.radius_of_curvature_m(lat, 0.0)) == pytest.approx(de / step / math.cos(math.radians(lat)), rel=1e-12)


# ---- horizon -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [1.0, 4.0 / 3.0])
@pytest.mark.parametrize("h1, h2", [(100.0, 10.0), (3000.0, 30.0), (10.0, 0.0), (500.0, 500.0)])
def test_horizon_closed_form(k, h1, h2):
    exact = float(geometry.horizon_ground_range_m(h1, h2, R_MEAN_M, k))
    textbook = float(geometry.smooth_earth_horizon_m(h1, h2, R_MEAN_M, k))
    # acos(1/(1+x)) = sqrt(2x) (1 - 5x/12 + ...), x = h / (k R)
    assert exact == pytest.approx(textbook, rel=max(h1, h2) / (k * R_MEAN_M))
    # the tangent distance of h1: seen from the tangent point on the surface, h1 is on the horizon
    re = k * R_MEAN_M
    t1 = re * math.acos(re / (re + h1))
    assert float(geometry.equivalent_earth_elevation_rad(t1, 0.0, h1, R_MEAN_M, k)) == pytest.approx(0.0, abs=1e-12)


def test_design_notes_horizon_of_54_km():
    assert float(geometry.smooth_earth_horizon_m(10.0, 100.0, R_MEAN_M)) == pytest.approx(54.25e3, rel=1e-3)


@pytest.mark.parametrize("lat, bearing", [(35.0, 0.0), (62.0, 90.0), (-45.0, 225.0), (80.0, 300.0)])
@pytest.mark.parametrize("k", [1.0, 4.0 / 3.0])
def test_look_geodetic_visibility_switches_at_the_horizon(lat, bearing, k):
    surface, h, rh = 700.0, 800.0, 710.0
    radius = float(geometry.radius_of_curvature_m(lat, geometry.compass_to_enu_azimuth_rad(math.radians(bearing))))
    horizon = float(geometry.horizon_ground_range_m(h - surface, rh - surface, radius, k))
    for factor, seen in ((0.995, True), (1.005, False)):
        rlat, rlon, _ = _place(lat, 20.0, 0.0, bearing, factor * horizon, rh)
        look = geometry.look_geodetic(lat, 20.0, h, rlat, rlon, rh, k_factor=k, surface_h_m=surface)
        assert bool(look.visible) is seen
        assert float(look.ground_range_m) == pytest.approx(factor * horizon, rel=2e-3)


# ---- plan plane, flat paper ----------------------------------------------------------------------------


def test_flat_paper_is_the_plan_plane():
    look = geometry.look_plan(0.0, 0.0, 100.0, 40e3, 30e3, 10.0, origin_lat_deg=62.0, origin_lon_deg=0.0,
                              origin_h_m=0.0, model=PropagationModel.FLAT_PAPER)
    assert float(look.az_rad) == pytest.approx(math.atan2(30e3, 40e3), abs=1e-15)
    assert float(look.el_rad) == pytest.approx(math.atan2(-90.0, 50e3), abs=1e-15)
    assert float(look.range_m) == pytest.approx(math.hypot(50e3, 90.0))
    assert bool(look.visible)


@pytest.mark.parametrize("lat0", [35.0, 62.0, -45.0])
def test_plan_plane_points_follow_the_mission_layout(lat0):
    """look_plan = look_geodetic at the points missions put the reference and the radar."""
    e, n, up = np.array([150e3, 20e3]), np.array([10e3, 180e3]), 100.0
    re_, rn = np.array([40e3, 70e3]), np.array([120e3, 150e3])
    look = geometry.look_plan(e, n, up, re_, rn, 10.0, origin_lat_deg=lat0, origin_lon_deg=179.0, origin_h_m=700.0)
    lat, lon = geodesy.reference_to_geodetic(e, n, lat0, 179.0)
    rlat, rlon = geodesy.reference_to_geodetic(re_, rn, lat0, 179.0)
    ref = geometry.look_geodetic(lat, lon, 800.0, rlat, rlon, 710.0, surface_h_m=700.0)
    assert np.array_equal(look.az_rad, ref.az_rad) and np.array_equal(look.el_rad, ref.el_rad)


def test_meridian_convergence_rotates_the_plan_plane_azimuth():
    """Away from the origin the true azimuth differs from the plan plane's by about dlon sin(lat)."""
    for lat0 in (35.0, 62.0, -45.0):
        flat = geometry.look_plan(150e3, 0.0, 100.0, 150e3, 100e3, 10.0, origin_lat_deg=lat0, origin_lon_deg=0.0,
                                  origin_h_m=0.0, model=PropagationModel.FLAT_PAPER)
        true = geometry.look_plan(150e3, 0.0, 100.0, 150e3, 100e3, 10.0, origin_lat_deg=lat0, origin_lon_deg=0.0,
                                  origin_h_m=0.0, k_factor=1.0)
        _, lon = geodesy.reference_to_geodetic(150e3, 0.0, lat0, 0.0)
        _, lon_r = geodesy.reference_to_geodetic(150e3, 100e3, lat0, 0.0)
        # the radar is due north in the plan plane; the local meridian at the swarm is rotated
        # by -dlon sin(lat), and the radar's own meridian half as much again over the 100 km
        rot = float(true.az_rad - flat.az_rad)
        expected = -math.radians(float(lon)) * math.sin(math.radians(lat0))
        assert rot == pytest.approx(expected + 0.5 * math.radians(float(lon_r - lon)) * math.sin(math.radians(lat0)),
                                    rel=0.05)


def test_propagation_rejects_bad_k():
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="k_factor"):
            Propagation(k_factor=bad)
        with pytest.raises(ValueError, match="k_factor"):
            geometry.look_geodetic(0.0, 0.0, 100.0, 0.1, 0.0, 0.0, k_factor=bad)


# ---- ground reflection: the specular point and the image direction -----------------------------------


@pytest.mark.parametrize("d, h_s, h_r, k", [
    (30e3, 100.0, 10.0, 4 / 3), (5e3, 100.0, 10.0, 4 / 3), (50e3, 300.0, 30.0, 1.0), (20e3, 1000.0, 5.0, 2.0),
    (1e3, 100.0, 10.0, 4 / 3), (80e3, 2000.0, 50.0, 4 / 3), (10e3, 20.0, 300.0, 4 / 3),
])
def test_image_direction_obeys_the_law_of_reflection(d, h_s, h_r, k):
    """Plane geometry on the equivalent circle, independent of the solver: equal angles at the
    specular point, and the radar mirrored in its tangent lies straight behind it."""
    re = k * R_MEAN_M
    d1, grazing = geometry.specular_ground_range_m(d, h_s, h_r, R_MEAN_M, k)
    d1 = float(d1)
    swarm = np.array([0.0, re + h_s])
    radar = (re + h_r) * np.array([math.sin(d / re), math.cos(d / re)])
    n = np.array([math.sin(d1 / re), math.cos(d1 / re)])
    p = re * n
    to_s, to_r = (swarm - p) / np.linalg.norm(swarm - p), (radar - p) / np.linalg.norm(radar - p)
    assert math.asin(to_s @ n) == pytest.approx(math.asin(to_r @ n), abs=1e-10)
    assert float(grazing) == pytest.approx(math.asin(to_s @ n), abs=1e-10)
    mirrored = radar - 2 * ((radar - p) @ n) * n
    v = mirrored - swarm  # at the swarm, up is +y and the horizontal toward the radar +x
    assert float(geometry.image_elevation_rad(d, h_s, h_r, R_MEAN_M, k)) == pytest.approx(
        math.atan2(v[1], v[0]), abs=1e-10)


@pytest.mark.parametrize("d, h_s, h_r", [(30e3, 100.0, 10.0), (2e3, 500.0, 40.0), (100e3, 50.0, 20.0)])
def test_image_direction_on_a_flat_earth_is_the_mirrored_radar(d, h_s, h_r):
    el = float(geometry.image_elevation_rad(d, h_s, h_r, 1e15, 1.0))
    assert el == pytest.approx(math.atan2(-(h_s + h_r), d), abs=1e-9)


def test_no_reflected_ray_beyond_the_horizon_or_from_under_the_surface():
    r = R_MEAN_M
    far = geometry.horizon_ground_range_m(100.0, 10.0, r, 4 / 3) * 1.01
    assert np.isnan(geometry.image_elevation_rad(far, 100.0, 10.0, r, 4 / 3))
    assert np.isnan(geometry.image_elevation_rad(10e3, 100.0, -5.0, r, 4 / 3))


def test_look_image_has_the_direct_azimuth_and_lies_below_it():
    lat, lon = 35.0, -117.0
    rlat, rlon, _ = _place(lat, lon, 0.0, 60.0, 30e3, 710.0)
    look = geometry.look_geodetic(lat, lon, 800.0, rlat, rlon, 710.0, surface_h_m=700.0, image=True)
    plain = geometry.look_geodetic(lat, lon, 800.0, rlat, rlon, 710.0, surface_h_m=700.0)
    assert np.isnan(plain.image_el_rad) and float(look.el_rad) == float(plain.el_rad)
    assert 0.85 * 20 / 30e3 < float(look.el_rad - look.image_el_rad) < 20 / 30e3


@pytest.mark.parametrize("k", [1.0, 1.2, 1.6])
def test_elevation_at_another_k_is_the_look_made_with_it(k):
    lat, lon = 62.0, 25.0
    rlat, rlon, _ = _place(lat, lon, 0.0, 200.0, 45e3, 30.0)
    base = geometry.look_geodetic(lat, lon, 300.0, rlat, rlon, 30.0, image=True)
    other = geometry.look_geodetic(lat, lon, 300.0, rlat, rlon, 30.0, k_factor=k, image=True)
    assert float(geometry.elevation_at_k(base, k)) == pytest.approx(float(other.el_rad), abs=1e-13)
    assert float(geometry.image_elevation_at_k(base, k)) == pytest.approx(float(other.image_el_rad), abs=1e-12)
    assert bool(geometry.visible_at(base, k)) == bool(other.visible)
