"""Read-back comparison by meaning: exact (sim, PX4) and what ArduPilot does to a mission."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavstealth.model.mission_item import Autopilot, MissionItem
from mavstealth.mavlink.verify import VerifyMode, compare, f32
from upload_helpers import make_mission

PX4 = make_mission(2, 5).items
ARDU = make_mission(2, 5, autopilot=Autopilot.ARDUPILOT).items


def as_wire(items):
    """What a faithful vehicle returns: params and z at float32."""
    return tuple(dataclasses.replace(i, param1=f32(i.param1), param2=f32(i.param2), param3=f32(i.param3),
                                     param4=f32(i.param4), z=f32(i.z)) for i in items)


def as_ardupilot(items):
    """What ArduCopter 4.x returns (DESIGN.md section 4): home in 0, non-INT frames, ..."""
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
            kw.update(z=round(i.z * 100) / 100)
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
