"""Read-back comparison by meaning: exact (sim, PX4) and what ArduPilot does to a mission."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavstealth.model.mission_item import Autopilot, MissionItem
from mavstealth.mavlink.verify import VerifyMode, ardupilot_read_back_cm, ardupilot_stored_alt_cm, compare, f32
from mavstealth.physics.geodesy import quantize_altitude_cm_m
from upload_helpers import make_mission

PX4 = make_mission(2, 5).items
ARDU = make_mission(2, 5, autopilot=Autopilot.ARDUPILOT).items


def ardupilot_z(z):
    """AP_Mission, written out with numpy: alt = int32(z * 100.0f), reported as alt * 0.01f."""
    cm = int(np.float32(z) * np.float32(100.0))  # float32 product, C conversion truncates toward zero
    return float(np.float32(np.float32(cm) * np.float32(0.01)))


def as_wire(items):
    """What a faithful vehicle returns: params and z at float32."""
    return tuple(dataclasses.replace(i, param1=f32(i.param1), param2=f32(i.param2), param3=f32(i.param3),
                                     param4=f32(i.param4), z=f32(i.z)) for i in items)


def as_ardupilot(items):
    """What ArduCopter 4.x returns (docs/design.md section 5): home in 0, non-INT frames, ..."""
    out = []
    for i in as_wire(items):
        position = i.command in (16, 21, 22)
        frame = {6: 3, 5: 0, 11: 10}.get(i.frame, i.frame) if position else 0
        kw = dict(frame=frame, autocontinue=1, current=0)
        if i.command == 16:
            kw.update(param1=float(int(i.param1)), param2=0.0, param3=0.0, param4=0.0)
        if i.command in (21, 22):
            kw.update(param1=0.0, param2=0.0, param3=0.0, param4=0.0)
        if position:
            kw.update(z=ardupilot_z(i.z))
        out.append(dataclasses.replace(i, **kw))
    out[0] = dataclasses.replace(out[0], x=out[0].x + 12345, y=out[0].y - 999, z=488.17, current=1)
    return tuple(out)


def test_exact_accepts_a_float32_round_trip():
    assert compare(PX4, as_wire(PX4)) == []


@pytest.mark.parametrize("field, value", [
    ("x", 1), ("y", -1), ("command", 17), ("frame", 3), ("current", 1), ("autocontinue", 0),
    ("param1", 0.5), ("param2", 1e-3), ("z", 0.01), ("mission_type", 1),
])
def test_exact_catches_any_field(field, value):
    k = 3
    back = list(as_wire(PX4))
    old = getattr(back[k], field)
    new = old + value if field in ("x", "y", "param1", "param2", "z") else value
    if field == "current":
        back[0] = dataclasses.replace(back[0], current=0)
    back[k] = dataclasses.replace(back[k], **{field: new})
    diffs = compare(PX4, back)
    assert any(d.seq == k and d.field == field for d in diffs), diffs
    assert f"item {k} {field}" in str(next(d for d in diffs if d.field == field and d.seq == k))


def test_count_mismatch():
    (d,) = compare(PX4, PX4[:-1])
    assert (d.field, d.sent, d.received) == ("count", len(PX4), len(PX4) - 1)


def test_nan_params_equal_nan():
    a = (dataclasses.replace(PX4[0], param4=math.nan),) + PX4[1:]
    assert compare(a, as_wire(a)) == []


def test_ardupilot_meaning_accepts_what_arducopter_returns():
    back = as_ardupilot(ARDU)
    assert compare(ARDU, back, VerifyMode.EXACT) != []
    assert compare(ARDU, back, VerifyMode.ARDUPILOT) == []


@pytest.mark.parametrize("field, delta", [("x", 1), ("y", 1), ("z", 0.02), ("command", 1)])
def test_ardupilot_meaning_still_catches_moved_waypoints(field, delta):
    back = list(as_ardupilot(ARDU))
    k = 4
    back[k] = dataclasses.replace(back[k], **{field: getattr(back[k], field) + delta})
    assert [d.seq for d in compare(ARDU, back, VerifyMode.ARDUPILOT)] == [k]


def test_ardupilot_meaning_keeps_speed_and_delay_params():
    back = list(as_ardupilot(ARDU))
    k = next(i for i, it in enumerate(ARDU) if it.command == 178)
    back[k] = dataclasses.replace(back[k], param2=back[k].param2 + 0.5)
    assert [(d.seq, d.field) for d in compare(ARDU, back, VerifyMode.ARDUPILOT)] == [(k, "param2")]


@given(x=st.integers(-(2**31), 2**31 - 1), y=st.integers(-(2**31), 2**31 - 1),
       z=st.floats(-500, 5000, allow_nan=False), p=st.floats(-1e6, 1e6, allow_nan=False))
def test_exact_round_trip_property(x, y, z, p):
    item = MissionItem(seq=0, command=16, current=1, x=x, y=y, z=z, param2=p)
    assert compare([item], as_wire([item])) == []
    assert compare([item], [dataclasses.replace(item, x=x ^ 1)]) != []


def _with_z(items, k, z_sent, z_back):
    sent = list(items)
    sent[k] = dataclasses.replace(sent[k], z=z_sent)
    back = list(as_ardupilot(sent))
    back[k] = dataclasses.replace(back[k], z=z_back)
    return sent, back


ALT_CASES = [  # z sent, z read back, verified: ArduPilot truncates float32(z) * 100.0f to int32 cm
    (96.7454605102539, 96.73999786376953, True),   # issue 12: 9674.546 cm kept as 9674
    (96.7454605102539, 96.75, False),              # rounded, not what ArduPilot keeps
    (96.7454605102539, 96.745, False),             # not a whole centimetre
    (0.53, 0.52, True),                            # float32(0.53) * 100 = 52.999998: 1 cm low
    (0.53, 0.54, False),                           # the centimetre above
    (-0.735, -0.73, True),                         # toward zero below home
    (-0.735, -0.74, False),
    (20.005, 20.0, True),                          # the guarded encoding
    (0.0, 0.0, True),
    (20.005, 20.005, True),                        # kept as float32 (the built-in sim)
]


@pytest.mark.parametrize("z_sent, z_back, ok", ALT_CASES)
def test_ardupilot_altitude_is_compared_with_what_it_stores(z_sent, z_back, ok):
    k = next(i for i, it in enumerate(ARDU) if it.command == 16 and i > 0)
    sent, back = _with_z(ARDU, k, z_sent, f32(z_back))
    diffs = compare(sent, back, VerifyMode.ARDUPILOT)
    assert (diffs == []) is ok, diffs
    if not ok:
        assert "ArduPilot stores" in str(diffs[0])


def test_ardupilot_stored_alt_reads_both_firmware_spellings():
    for cm in (0, 1, 53, 9674, -73, 1234567):
        assert ardupilot_read_back_cm(float(np.float32(np.float32(cm) * np.float32(0.01)))) == cm
        assert ardupilot_read_back_cm(float(np.float32(cm) / np.float32(100.0))) == cm


@given(z=st.floats(-1000, 10000, allow_nan=False))
def test_ardupilot_stored_alt_matches_numpy_float32(z):
    assert ardupilot_stored_alt_cm(z) == int(np.float32(z) * np.float32(100.0))


def test_guarded_altitude_encoding_is_kept_exactly():
    """Whole centimetres as float32 are kept 1 cm low ~5 % of the time; with the guard never."""
    z = np.arange(-50_000, 1_000_000) / 100.0  # -500 m .. 10 km, every centimetre
    plain = np.trunc(z.astype(np.float32) * np.float32(100.0)).astype(np.int64)
    assert (plain != np.round(z * 100)).mean() > 0.01
    wire, kept = quantize_altitude_cm_m(z)
    stored = np.trunc(wire.astype(np.float32) * np.float32(100.0)).astype(np.int64)
    assert np.array_equal(stored, np.round(kept * 100).astype(np.int64))
    assert np.array_equal(np.round(kept * 100), np.round(z * 100))
    assert np.abs(kept - z).max() < 1e-9
    w, k = quantize_altitude_cm_m(np.array([1.23456, -1.23456]))
    assert np.allclose(k, [1.23, -1.23]) and np.allclose(w, [1.235, -1.235], atol=1e-6)
