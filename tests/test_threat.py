"""Threat geometry against hand-computed cases (cell [0, 5] x [0, 5] km, swarm at 100 m)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
