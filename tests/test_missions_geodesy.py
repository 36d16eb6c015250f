"""Geodesy for missions: pymap3d frames, int32 deg*1e7 encoding, round-trip error bounds."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.physics import geodesy
from mavstealth.model.errors import MissionError

# (lat_deg, north step m, east step m) of 1e-7 deg on WGS84, from the radii of curvature;
# reference values computed with pymap3d below (independent path: geodetic2enu of a step).
LATITUDES = [0.0, 35.0, 60.0, -45.0]


@pytest.mark.parametrize("lat", LATITUDES)
def test_deg_e7_step_matches_pymap3d(lat):
    dn, de = geodesy.deg_e7_step_m(lat)
    e1, n1, _ = pymap3d.geodetic2enu(lat + 1e-7, 10.0, 0.0, lat, 10.0, 0.0)
    e2, n2, _ = pymap3d.geodetic2enu(lat, 10.0 + 1e-7, 0.0, lat, 10.0, 0.0)
    assert dn == pytest.approx(n1, rel=1e-6)
    assert de == pytest.approx(e2, rel=1e-6)


def test_step_at_35_deg_is_about_a_centimetre():
    dn, de = geodesy.deg_e7_step_m(35.0)
    assert 0.0110 < dn < 0.0112 and 0.0090 < de < 0.0093
    assert geodesy.encoding_error_bound_m(35.0) == pytest.approx(0.5 * math.hypot(dn, de))


@given(st.integers(-900_000_000, 900_000_000), st.integers(-1_800_000_000, 1_799_999_999))
@settings(max_examples=300, deadline=None)
def test_encode_decode_exact(x, y):
    assert int(geodesy.encode_deg_e7(geodesy.decode_deg_e7(x))) == x
    assert int(geodesy.encode_deg_e7(geodesy.decode_deg_e7(y))) == y


def test_encode_rejects_out_of_int32():
    with pytest.raises(MissionError, match="int32"):
        geodesy.encode_deg_e7(215.0)


def test_local_frame_round_trip_exact_without_quantization():
    enu = np.array([[12.3, -4.5, 3.25], [0.0, 0.0, 0.0], [-29.9, 17.1, -4.9]])
    lat, lon, h = geodesy.local_enu_to_geodetic(enu, 36.2, -116.4, 820.0)
    back = geodesy.local_delta_enu(lat, lon, h, 36.2, -116.4, 820.0)
    np.testing.assert_allclose(back, enu, atol=1e-6)


@given(st.floats(-15, 15), st.floats(-15, 15), st.floats(-5, 5), st.floats(-60, 60), st.floats(-179, 179))
@settings(max_examples=200, deadline=None)
def test_round_trip_error_within_bound(e, n, u, lat0, lon0):
    err = geodesy.round_trip_error_m(np.array([e, n, u]), lat0, lon0, 700.0)
    horizontal = math.hypot(err[0], err[1])
    assert horizontal <= geodesy.encoding_error_bound_m(lat0) * (1 + 1e-3) + 1e-6
    assert abs(err[2]) < 1e-4  # float32 altitude near 100 m: ~4e-6 m


def test_reference_mapping_keeps_distances_locally():
    # 280 km from the origin a plan-plane step maps to nearly the same distance on the ellipsoid
    lat, lon = geodesy.reference_to_geodetic(np.array([200e3, 200e3 + 5e3]), np.array([200e3, 200e3]), 35.0, -117.0)
    d = geodesy.local_delta_enu(lat[1], lon[1], 0.0, lat[0], lon[0], 0.0)
    assert math.hypot(d[0], d[1]) == pytest.approx(5e3, rel=2e-3)
