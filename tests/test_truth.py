"""The independent truth (sim/core/truth.py) against the geometry module and hand cases.

The two are built from different constructions (geodetic2aer + circular-arc refraction +
Vincenty horizon, against ECEF rotation + equivalent earth + tangent horizon): they must agree
to the size of what their models neglect, which is far below the elevation spans nulls need.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.physics import detection, geometry
from sim.core import truth

SHIPPED = Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"


def _scenario(lat_deg: float = 35.0):
    text = SHIPPED.read_text().replace("lat_deg = 35.0", f"lat_deg = {lat_deg!r}", 1)
    return parse_scenario_toml(text)


@pytest.mark.parametrize("lat0", [35.0, 62.0, -45.0])
def test_truth_and_geometry_agree(lat0):
    s = _scenario(lat0)
    o = s.origin
    rng = np.random.default_rng(5)
    e, n = rng.uniform(0, 200e3, 300), rng.uniform(0, 200e3, 300)
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, o.lat_deg, o.lon_deg, 0.0)
    h = o.alt_m + s.swarm.altitude_m
    radars = truth.radar_geodetic(s)
    t = truth.sight(lat, lon, np.full_like(lat, h), radars, o.alt_m)
    g = geometry.look_plan(e[:, None], n[:, None], s.swarm.altitude_m,
                           np.array([r.position_m[0] for r in s.radars]), np.array([r.position_m[1] for r in s.radars]),
                           np.array([r.position_m[2] for r in s.radars]),
                           origin_lat_deg=o.lat_deg, origin_lon_deg=o.lon_deg, origin_h_m=o.alt_m)
    daz = np.abs(np.angle(np.exp(1j * (t.az_rad - g.az_rad))))
    assert daz.max() < 1e-9  # both the WGS84 straight line, pymap3d's 1 mm rounding aside
    assert np.allclose(t.range_m, g.range_m, rtol=0, atol=1e-6)
    # refraction: circular arc vs equivalent earth differ at second order, ~4e-7 rad at 280 km
    # (1.5e-8 rad inside the 54 km radar horizon)
    assert np.abs(t.el_rad - g.el_rad).max() < 6e-7
    horizon = geometry.smooth_earth_horizon_m(s.swarm.altitude_m, 10.0, 6.371e6)
    clear = np.abs(g.ground_range_m - horizon) > 0.01 * horizon
    assert np.array_equal(t.visible[clear], g.visible[clear])


def test_track_of_one_uav_is_the_radar_equation_at_the_true_range():
    s = _scenario()
    radars = truth.radar_geodetic(s)
    lat, lon, _ = pymap3d.enu2geodetic(40e3, 20e3, 0.0, s.origin.lat_deg, s.origin.lon_deg, 0.0)
    pos = np.array([[[float(lat), float(lon), s.origin.alt_m + 100.0]]])
    tt = truth.track(pos, [0], s, radars)
    vis = tt.visible[0]
    assert vis.any() and not vis.all()
    assert np.allclose(tt.power[0, vis], 1.0)
    for r in np.flatnonzero(vis):
        expect = detection.pd_radar(s.radars[r], s.swarm.wavelength_m, tt.range_m[0, r], s.swarm.uav_rcs_m2)
        assert float(tt.pd[0, r]) == pytest.approx(float(expect), rel=1e-12)
    assert np.all(tt.pd[0, ~vis] == 0.0)


def test_held_segment_box_bounds_the_track():
    s = _scenario(62.0)
    radars = truth.radar_geodetic(s)
    rng = np.random.default_rng(2)
    offsets = rng.uniform(-15, 15, (31, 3)) * [1, 1, 1 / 3]
    o = s.origin
    ends = []
    for e0 in (60e3, 65e3):
        rlat, rlon, rh = pymap3d.enu2geodetic(e0, 60e3, 0.0, o.lat_deg, o.lon_deg, 0.0)
        lat, lon, h = pymap3d.enu2geodetic(offsets[:, 0], offsets[:, 1], offsets[:, 2], float(rlat), float(rlon),
                                           o.alt_m + 100.0)
        ends.append(np.stack([lat, lon, h], axis=-1))
    seg = truth.held_segment(ends[0], ends[1], np.zeros(31), s, radars, grid_deg=0.01, track_samples=21)
    vis = seg.visible
    assert vis.any()
    assert np.all(seg.power_box[vis] >= seg.power_track[vis] * (1 - 1e-9))
    assert np.all(seg.pd_box >= seg.pd_track - 1e-12)
    assert np.all(np.isnan(seg.power_box[~vis])) and np.all(seg.pd_box[~vis] == 0)
    assert math.isfinite(seg.pd_box_combined) and 0 <= seg.pd_track_combined <= seg.pd_box_combined
