"""Robust sectors (issue 11 item 2): the threat spans padded for what is not known exactly, and
the four-path ground reflection's image and mixed directions inside the sectors.

The margins are checked against their stated closed forms and for growing with each
uncertainty; the padded spans against radars actually displaced within their uncertainty,
seen through :mod:`mavstealth.physics.geometry` from random points of the cell with a random
refraction factor and heading error (the spans sample the cell's boundary only).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.propagation import Propagation
from mavstealth.physics import geometry
from mavstealth.physics.threat import R_MIN_M, ThreatMap, Uncertainty, spans

ORIGINS = [(35.0, -117.0, 700.0), (62.0, 25.0, 0.0), (-45.0, 179.9, 50.0), (78.0, 15.0, 0.0)]
CELL = ([0.0], [5.0], [0.0], [5.0])
ALT_M = 100.0
RADAR = (30e3, 2500.0, 10.0)  # 25 km east of the cell, level with its middle
D = math.degrees


def _spans(unc=None, radar=RADAR, propagation=Propagation(), origin=ORIGINS[0], cell=CELL):
    return spans(*cell, ALT_M, [radar], origin=origin, propagation=propagation, uncertainty=unc)


def _width(t):
    return float(t.az_max_rad[0, 0] - t.az_min_rad[0, 0]), float(t.el_max_rad[0, 0] - t.el_min_rad[0, 0])


# ---- each term: its stated size, and margins that grow with it -------------------------------------


def test_no_uncertainty_leaves_the_spans_as_they_were():
    plain = _spans()
    zero = _spans(Uncertainty())
    for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "visible"):
        assert np.array_equal(getattr(plain, name), getattr(zero, name))
    assert zero.margin_az_rad[0, 0] == 0.0 and zero.margin_el_rad[0, 0] == 0.0


def test_heading_error_pads_the_azimuth_by_itself_only():
    psi = math.radians(0.3)
    plain, t = _spans(), _spans(Uncertainty(heading_error_rad=psi))
    assert t.az_min_rad[0, 0] == pytest.approx(plain.az_min_rad[0, 0] - psi, abs=1e-12)
    assert t.az_max_rad[0, 0] == pytest.approx(plain.az_max_rad[0, 0] + psi, abs=1e-12)
    assert t.margin_az_rad[0, 0] == pytest.approx(psi, abs=1e-12)
    assert t.el_min_rad[0, 0] == plain.el_min_rad[0, 0] and t.margin_el_rad[0, 0] == 0.0


def test_position_margin_is_asin_delta_over_d_and_the_mean_value_bound():
    delta = 200.0
    t = _spans(Uncertainty(radar_position_m=delta))
    d_min = 25e3  # the cell's closest point to the radar, (5 km, 2.5 km)
    # the azimuth span's edges are the near corners (5 km, 0) and (5 km, 5 km)
    assert t.margin_az_rad[0, 0] == pytest.approx(math.asin(delta / math.hypot(25e3, 2.5e3)), rel=2e-3)
    want_el = delta * (abs(RADAR[2] - ALT_M) / (d_min - delta) ** 2 + 1 / (2 * 1.0 * R_MIN_M))
    # the pad of the sample that sets the span's edge: at most the closest point's
    assert 0 < t.margin_el_rad[0, 0] <= want_el * (1 + 1e-3)


def test_mast_height_margin_is_delta_h_over_d():
    t = _spans(Uncertainty(radar_alt_m=20.0))
    assert t.margin_az_rad[0, 0] == 0.0
    assert t.margin_el_rad[0, 0] == pytest.approx(20.0 / 25e3, rel=2e-3)


def test_refraction_range_is_the_hull_of_both_ends():
    k = 4.0 / 3.0
    plain = _spans()
    t = _spans(Uncertainty(k_factor_min=1.0, k_factor_max=k))
    straight = _spans(propagation=Propagation(k_factor=1.0, k_factor_min=1.0, k_factor_max=1.0))
    assert t.el_min_rad[0, 0] == pytest.approx(min(straight.el_min_rad[0, 0], plain.el_min_rad[0, 0]), abs=1e-12)
    assert t.el_max_rad[0, 0] == pytest.approx(plain.el_max_rad[0, 0], abs=1e-12)
    # (1/k_min - 1/k) d / (2 R) at the sample of the lowest elevation, the closest point (25 km)
    d = 25e3
    assert t.margin_el_rad[0, 0] == pytest.approx((1 - 1 / k) * d / (2 * 6.37e6), rel=0.02)
    assert t.margin_az_rad[0, 0] == 0.0


TERMS = [
    ("k_factor_min", [4 / 3, 1.2, 1.0, 0.8], "el"),
    ("k_factor_max", [4 / 3, 1.6, 2.0, 4.0], "el"),
    ("radar_position_m", [0.0, 50.0, 200.0, 1000.0], "both"),
    ("radar_alt_m", [0.0, 5.0, 20.0, 100.0], "el"),
    ("heading_error_rad", [0.0, 1e-3, 5e-3, 2e-2], "az"),
]


@pytest.mark.parametrize("origin", ORIGINS)
@pytest.mark.parametrize("name, values, grows", TERMS)
def test_margins_grow_with_each_uncertainty(name, values, grows, origin):
    base = dict(k_factor_min=4 / 3, k_factor_max=4 / 3)
    margins = []
    for v in values:
        t = _spans(Uncertainty(**{**base, name: v}), origin=origin)
        margins.append((float(t.margin_az_rad[0, 0]), float(t.margin_el_rad[0, 0]), *_width(t)))
    m = np.array(margins)
    steps = np.diff(m, axis=0)
    assert (steps >= -1e-15).all()  # never shrinks
    if grows in ("az", "both"):
        assert (steps[:, 0] > 0).all() and (steps[:, 2] > 0).all()
    else:
        assert (m[:, 0] == 0).all()
    if grows in ("el", "both"):
        assert (steps[:, 1] > 0).all() and (steps[:, 3] > 0).all()
    else:
        assert (m[:, 1] == 0).all()


def test_a_radar_within_its_uncertainty_of_the_cell_is_seen_at_every_azimuth():
    t = _spans(Uncertainty(radar_position_m=600.0), radar=(5500.0, 2500.0, 10.0))
    assert t.az_min_rad[0, 0] == 0.0 and t.az_max_rad[0, 0] == pytest.approx(2 * math.pi)
    assert t.el_min_rad[0, 0] == pytest.approx(-math.pi / 2)


def test_visibility_takes_the_largest_horizon():
    """10 m mast, swarm at 100 m: ~54 km horizon at 4/3 earth, ~57 km for a 15 m mast at k = 1.5."""
    far = (60.5e3, 2500.0, 10.0)  # 55.5 km from the cell
    assert not _spans(radar=far).visible[0, 0]
    assert _spans(Uncertainty(k_factor_max=1.5, radar_alt_m=5.0), radar=far).visible[0, 0]


def test_uncertainty_rejects_negative_values():
    with pytest.raises(ValueError, match="radar_position_m"):
        Uncertainty(radar_position_m=-1.0)
    with pytest.raises(ValueError, match="k_factor_min"):
        Uncertainty(k_factor_min=0.0)


# ---- property: a radar displaced within its uncertainty stays inside the padded spans -------------


UNC = Uncertainty(k_factor_min=1.0, k_factor_max=1.6, radar_position_m=(300.0,), radar_alt_m=(8.0,),
                  heading_error_rad=math.radians(0.1))
TOL = 3e-7  # the boundary is sampled (see test_threat.test_earth_spans_cover_every_point_of_the_cell)


def _displaced(cx, cy, dx, dy, rz, rho, theta, dh):
    delta = UNC.radar_position_m[0] * rho
    return (cx + dx + delta * math.cos(theta), cy + dy + delta * math.sin(theta), rz + UNC.radar_alt_m[0] * dh)


def _inside_az(az, lo, hi):
    """Azimuth ``az`` (any turn) inside the span ``[lo, hi]`` (``hi - lo <= 2 pi``), within TOL: a
    full-circle span holds every azimuth, also one past 2 pi (a heading error added to ~2 pi)."""
    return (az - lo + TOL) % (2 * math.pi) - TOL <= hi - lo + TOL


@settings(max_examples=120, deadline=None)
@given(
    origin=st.sampled_from(ORIGINS), cx=st.floats(0, 195e3), cy=st.floats(0, 195e3),
    dx=st.floats(-60e3, 60e3), dy=st.floats(-60e3, 60e3), rz=st.floats(10, 300),
    u=st.floats(0, 1), v=st.floats(0, 1), alt=st.floats(20, 2000),
    rho=st.floats(0, 1), theta=st.floats(0, 2 * math.pi), dh=st.floats(-1, 1),
    k=st.floats(1.0, 1.6), yaw=st.floats(-1, 1), reflect=st.booleans(),
)
def test_displaced_radar_stays_inside_the_padded_spans(origin, cx, cy, dx, dy, rz, u, v, alt, rho, theta, dh, k,
                                                       yaw, reflect):
    stated = (cx + dx, cy + dy, rz)
    prop = Propagation(k_factor=4 / 3, k_factor_min=1.0, k_factor_max=1.6, ground_reflection=reflect)
    cell = ([cx / 1e3], [cx / 1e3 + 5], [cy / 1e3], [cy / 1e3 + 5])
    t = spans(*cell, alt, [stated], origin=origin, propagation=prop, uncertainty=UNC)
    true = _displaced(cx, cy, dx, dy, rz, rho, theta, dh)
    look = geometry.look_plan(cx + 5000 * u, cy + 5000 * v, alt, *true, origin_lat_deg=origin[0],
                              origin_lon_deg=origin[1], origin_h_m=origin[2], k_factor=k, image=reflect)
    if look.visible:
        assert t.visible[0, 0]
    lo, hi = t.az_min_rad[0, 0], t.az_max_rad[0, 0]
    assert 0 <= lo < 2 * math.pi and hi - lo <= 2 * math.pi + 1e-12
    assert _inside_az(float(look.az_rad) + yaw * UNC.heading_error_rad, lo, hi)
    assert t.el_min_rad[0, 0] - TOL <= float(look.el_rad) <= t.el_max_rad[0, 0] + TOL
    if reflect and np.isfinite(look.image_el_rad):
        bands = t.elevation_bands(0, 0)
        el_i = float(look.image_el_rad)
        for el in (el_i, 0.5 * (float(look.el_rad) + el_i)):  # the image and the mixed direction
            assert any(b0 - TOL <= el <= b1 + TOL for b0, b1 in bands), (el, bands)


# ---- ground reflection: the image and mixed directions in the sectors -------------------------------


def test_ground_reflection_adds_the_image_span_below_the_direct_one():
    t = _spans(propagation=Propagation(ground_reflection=True))
    plain = _spans()
    assert np.isnan(plain.image_el_min_rad[0, 0]) and plain.elevation_bands(0, 0) == (
        (plain.el_min_rad[0, 0], plain.el_max_rad[0, 0]),)
    # the image lies below the direct ray by 2 h_r / d on a flat earth, a little less on the
    # curved one (the heights over the specular point's tangent plane are lower)
    assert t.image_el_max_rad[0, 0] < t.el_max_rad[0, 0]
    assert t.image_el_min_rad[0, 0] < t.el_min_rad[0, 0]
    d_far = math.hypot(30e3, 2.5e3)
    assert 0.85 < (t.el_max_rad[0, 0] - t.image_el_max_rad[0, 0]) / (2 * RADAR[2] / d_far) < 1.0
    assert t.elevation_bands(0, 0)[0][0] == t.image_el_min_rad[0, 0]


def test_image_direction_is_seen_from_every_point_of_the_cell():
    """Dense points of the cell (not the boundary samples the spans come from)."""
    o = ORIGINS[1]
    prop = Propagation(ground_reflection=True)
    radar = (12e3, -4e3, 30.0)  # a tall mast, close: bands far apart
    t = _spans(propagation=prop, radar=radar, origin=o)
    u, v = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    look = geometry.look_plan(5000 * u, 5000 * v, ALT_M, *radar, origin_lat_deg=o[0], origin_lon_deg=o[1],
                              origin_h_m=o[2], image=True)
    bands = t.elevation_bands(0, 0)
    for el in (look.image_el_rad.ravel(), 0.5 * (look.el_rad + look.image_el_rad).ravel(), look.el_rad.ravel()):
        assert np.isfinite(el).all()
        inside = np.zeros(el.shape, dtype=bool)
        for b0, b1 in bands:
            inside |= (el >= b0 - TOL) & (el <= b1 + TOL)
        assert inside.all()


def _threat(el, image):
    one = lambda x: np.array([[x]], dtype=float)  # noqa: E731
    return ThreatMap(az_min_rad=one(0.1), az_max_rad=one(0.2), el_min_rad=one(el[0]), el_max_rad=one(el[1]),
                     range_min_m=one(1e4), range_max_m=one(2e4), visible=np.array([[True]]),
                     image_el_min_rad=one(image[0]), image_el_max_rad=one(image[1]))


@pytest.mark.parametrize("direct, image, bands", [
    ((-0.010, -0.008), (-0.030, -0.028), ((-0.030, -0.028), (-0.020, -0.018), (-0.010, -0.008))),
    ((-0.010, -0.006), (-0.014, -0.010), ((-0.014, -0.006),)),  # overlapping: one band
    ((-0.010, -0.002), (-0.020, -0.016), ((-0.020, -0.016), (-0.015, -0.002))),  # mixed overlaps direct
    ((-0.010, -0.008), (np.nan, np.nan), ((-0.010, -0.008),)),  # no reflected ray
])
def test_elevation_bands_are_direct_mixed_and_image_merged(direct, image, bands):
    got = _threat(direct, image).elevation_bands(0, 0)
    np.testing.assert_allclose(np.array(got), np.array(bands), atol=1e-15)


def test_cost_map_synthesizes_and_evaluates_every_band():
    from mavstealth.physics.formation import FormationSpec, random_formation
    from mavstealth.physics import cell_figures

    t = _threat((-0.010, -0.008), (-0.030, -0.028))
    sectors, groups = cell_figures.cell_sectors(t, 0, [0])
    assert groups == (3,)
    np.testing.assert_allclose([(s.el_min_rad, s.el_max_rad) for s in sectors],
                               [(-0.030, -0.028), (-0.020, -0.018), (-0.010, -0.008)], atol=1e-15)
    assert all((s.az_min_rad, s.az_max_rad) == (0.1, 0.2) for s in sectors)
    spec = FormationSpec(uav_count=8, wavelength_m=0.3, box_m=(20.0, 20.0, 5.0), min_separation_m=2.0,
                         tolerance_m=0.03)
    offsets = random_formation(spec, np.random.default_rng(3))
    bits = np.zeros(8, dtype=np.int8)
    each = cell_figures.sector_figures(spec, offsets, bits, sectors)
    grouped = cell_figures.sector_figures(spec, offsets, bits, sectors, groups=groups)
    assert grouped[0] == (max(each[0]),) and grouped[1] == (max(each[1]),)
    assert grouped[2:] == each[2:]


SMALL_REFLECTING = """
[scenario]
name = "small, over the sea"
[origin]
lat_deg = 35.0
lon_deg = -117.0
alt_m = 0.0
[region]
width_km = 30.0
height_km = 30.0
cell_size_km = 5.0
[start]
x_km = 2.5
y_km = 2.5
[goal]
x_km = 27.5
y_km = 27.5
[swarm]
uav_count = 8
uav_rcs_m2 = 0.05
freq_hz = 1.0e9
min_separation_m = 2.0
box_m = [10.0, 10.0, 4.0]
altitude_m = 100.0
cruise_speed_m_s = 15.0
[formation]
starts = 1
iterations = 30
[propagation]
ground_reflection = true
[[radars]]
name = "R1"
x_km = 14.0
y_km = 24.0
alt_m = 60.0
tx_power_w = 150.0
gain_db = 34.0
bandwidth_hz = 10.0e6
"""


def test_cell_map_nulls_every_band_and_reports_the_worst():
    """A 60 m mast over the sea: the direct, mixed and image bands apart; each radar's figure in
    the map is the worst band's bound, measured here band by band."""
    from mavstealth.io.scenario_file import parse_scenario_toml
    from mavstealth.physics import formation
    from mavstealth.physics.threat import threat_map
    from mavstealth.physics.cell_figures import radar_sectors
    from mavstealth.planning.cost_map import SynthesisSettings, build_cell_map
    from mavstealth.planning.grid import grid_from_scenario

    s = parse_scenario_toml(SMALL_REFLECTING, source="small.toml")
    grid = grid_from_scenario(s)
    threat = threat_map(grid, s)
    settings_ = SynthesisSettings(cold_iterations=30, warm_iterations=10)
    cm = build_cell_map(s, grid, threat, settings_)
    split = [(c, r) for c, r in zip(*np.nonzero(threat.visible)) if len(threat.elevation_bands(c, r)) > 1]
    assert len(split) >= 5
    lam = s.swarm.wavelength_m
    for c, r in split[:6]:
        sectors = radar_sectors(threat, int(c), int(r))
        b = formation.sector_bounds(cm.offsets_m[c], lam, cm.phase_bits[c], sectors, s.swarm.box_m,
                                    oversample=settings_.evaluate_oversample, refine=settings_.peak_refine)
        assert cm.peak_rel_db[c, r] == pytest.approx(10 * np.log10(b.peak_rel.max()), abs=1e-9)
