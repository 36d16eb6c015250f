"""Where the formation brake starts (``mavstealth.mavlink.abort.brake_start``) from real pymavlink
GLOBAL_POSITION_INT messages: the profile begins where the vehicles are when its first target goes
out (``boot_now_s``), not where they were sampled (on ArduCopter SITL at x10 the vehicles flew
30 m past a profile that started at the sample)."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavstealth.mavlink.abort import brake_start  # noqa: E402


def _gpi(boot_ms, lat_deg, lon_deg, rel_alt_m, vn_m_s, ve_m_s):
    """A GLOBAL_POSITION_INT packed and parsed back (integer fields as on the wire)."""
    msg = mavlink.MAVLink_global_position_int_message(boot_ms, round(lat_deg * 1e7), round(lon_deg * 1e7),
                                                       round((700 + rel_alt_m) * 1e3), round(rel_alt_m * 1e3),
                                                       round(vn_m_s * 100), round(ve_m_s * 100), 0, 0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.parse_char(msg.pack(mav))


def test_the_brake_starts_at_the_fleet_clock_of_its_first_target():
    samples = {"a": (0.0, _gpi(100_000, 35.0, -117.0, 60.0, 0.0, 10.0)),
               "b": (0.0, _gpi(100_040, 35.00003, -117.0, 63.0, 0.0, 10.0))}
    at_sample = brake_start(samples, ["a", "b"])
    assert at_sample.boot0_s == 100.04  # the latest stamp of the two (float of 100040 ms)
    later = brake_start(samples, ["a", "b"], boot_now_s=103.04)
    assert later.boot0_s == 103.04
    # both carried 3.0 s further east at their 10 m/s (cm/s on the wire: exact), the spacing kept
    moved = later.p_m - at_sample.p_m
    np.testing.assert_allclose(moved, [[30.0, 0.0, 0.0], [30.0, 0.0, 0.0]], rtol=0, atol=1e-12)  # 30 m: spacing 3.6e-15, the s difference 1.4e-14
    # a clock reading earlier than the samples never moves them back
    assert brake_start(samples, ["a", "b"], boot_now_s=99.0).boot0_s == 100.04
