"""The vehicle-side mission state machine (sans-IO) under scripted and random link faults.

Messages cross a simulated link as real MAVLink 2 bytes (pymavlink encodes and parses them on
both sides); the ground station is a small scripted client following the MAVLink guide's
retries. Properties: whatever the loss, duplication and reordering, the vehicle's mission is
always exactly the old or exactly the new one, never a mix; with a lossy but live link the
new one arrives; with a dead link the old one stays.
"""

from __future__ import annotations

import heapq
import os
import random

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.mavlink.mission_server import (  # noqa: E402
    MissionCommitted, MissionResult, MissionServer, MissionServerConfig, RequestStyle, Send,
    UploadFailed,
)

from sim_serve_helpers import square_mission  # noqa: E402

VEHICLE, GCS = 3, 255


class Wire:
    """Encode on one side, parse on the other: real MAVLink 2 frames."""

    def __init__(self, src_system: int, src_component: int):
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.parser = mavlink.MAVLink(None)

    def frame(self, name: str, **fields) -> bytes:
        return getattr(self.mav, name.lower() + "_encode")(**fields).pack(self.mav)

    def parse(self, raw: bytes):
        return self.parser.parse_buffer(raw)[0]


def item_fields(item) -> dict:
    return dict(target_system=VEHICLE, target_component=1, seq=item.seq, frame=item.frame,
                command=item.command, current=item.current, autocontinue=item.autocontinue,
                param1=item.param1, param2=item.param2, param3=item.param3, param4=item.param4,
                x=item.x, y=item.y, z=item.z, mission_type=item.mission_type)


class LossyLink:
    """Frames in flight with delivery times; drops, duplicates and delays from a seeded rng."""

    def __init__(self, rng: random.Random, loss: float, dup: float, max_delay_s: float):
        self.rng, self.loss, self.dup, self.max_delay_s = rng, loss, dup, max_delay_s
        self.flight: list[tuple[float, int, bytes]] = []
        self.n = 0

    # A link holds this many frames in flight at most (a socket buffer); more are dropped. Without
    # a bound, duplicates answered by requests answered by items grow the flight geometrically at
    # high duplication and one example ran for minutes.
    MAX_IN_FLIGHT = 64

    def put(self, raw: bytes, now_s: float) -> None:
        copies = 0 if self.rng.random() < self.loss else (2 if self.rng.random() < self.dup else 1)
        for _ in range(min(copies, self.MAX_IN_FLIGHT - len(self.flight))):
            self.n += 1
            heapq.heappush(self.flight, (now_s + self.rng.uniform(0, self.max_delay_s), self.n, raw))

    def due(self, now_s: float) -> list[bytes]:
        ready = []
        while self.flight and self.flight[0][0] <= now_s:
            ready.append(heapq.heappop(self.flight)[2])
        return ready


def run_upload(items, old, loss_up, loss_down, dup, max_delay_s, seed, style=RequestStyle.INT,
               gcs_retries=5, horizon_s=30.0):
    """A GCS uploading ``items`` to a vehicle holding ``old`` over a lossy link, 10 ms ticks.

    Returns (server, gcs_result) with gcs_result the ACK type the GCS saw or None."""
    rng = random.Random(seed)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(request_style=style, retry_timeout_s=0.25,
                                                          transfer_timeout_s=5.0), old)
    veh_wire, gcs_wire = Wire(VEHICLE, 1), Wire(GCS, 190)
    up, down = LossyLink(rng, loss_up, dup, max_delay_s), LossyLink(rng, loss_down, dup, max_delay_s)
    now = 0.0
    gcs_result = None
    last_tx, retries, expected = 0.0, 0, None  # GCS state: expected = last requested seq

    def gcs_send(name, **fields):
        nonlocal last_tx
        up.put(gcs_wire.frame(name, **fields), now)
        last_tx = now

    gcs_send("MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(items), mission_type=0)
    while now < horizon_s:
        now = round(now + 0.01, 6)
        for raw in up.due(now):
            for out in server.handle(veh_wire.parse(raw), now):
                if isinstance(out, Send):
                    down.put(veh_wire.frame(out.msg_name, **out.fields), now)
        for out in server.poll(now):
            if isinstance(out, Send):
                down.put(veh_wire.frame(out.msg_name, **out.fields), now)
        for raw in down.due(now):
            msg = gcs_wire.parse(raw)
            name = msg.get_type()
            if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                expected = msg.seq
                retries = 0
                gcs_send("MISSION_ITEM_INT", **item_fields(items[msg.seq]))
            elif name == "MISSION_ACK" and gcs_result is None:
                gcs_result = msg.type
        if gcs_result is not None and not server.upload_in_progress:
            break
        timeout = 1.5 if expected is None else 0.25
        if gcs_result is None and now - last_tx >= timeout:
            retries += 1
            if retries > gcs_retries:
                break
            if expected is None:
                gcs_send("MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(items),
                         mission_type=0)
            else:
                gcs_send("MISSION_ITEM_INT", **item_fields(items[expected]))
    # let the vehicle finish its own timeouts
    for t in range(700):
        server.poll(now + t * 0.01)
    return server, gcs_result


OLD = square_mission(5)
NEW = square_mission(12, lat0_e7=-123_456_789)

FAULTS = [
    # (loss up, loss down, duplicate, max delay s, expect new mission)
    (0.0, 0.0, 0.0, 0.0, True),
    (0.0, 0.0, 0.5, 0.05, True),
    (0.3, 0.3, 0.1, 0.05, True),
    (0.0, 0.0, 0.0, 0.3, True),  # reordering: delays longer than the retry timeout
    (1.0, 0.0, 0.0, 0.0, False),
    (0.0, 1.0, 0.0, 0.0, False),
]


@pytest.mark.parametrize("loss_up,loss_down,dup,delay,arrives", FAULTS)
@pytest.mark.parametrize("style", list(RequestStyle))
def test_upload_under_faults(loss_up, loss_down, dup, delay, arrives, style):
    for seed in range(4):
        server, result = run_upload(NEW, OLD, loss_up, loss_down, dup, delay, seed, style)
        assert server.mission in (OLD, NEW)
        if arrives:
            assert server.mission == NEW, (seed, server.last_failure)
            assert result == MissionResult.ACCEPTED
        else:
            assert server.mission == OLD
            assert not server.upload_in_progress


@settings(max_examples=30, deadline=None)
@given(loss_up=st.floats(0, 0.6), loss_down=st.floats(0, 0.6), dup=st.floats(0, 0.5),
       delay=st.floats(0, 0.4), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30))
def test_never_a_mix(loss_up, loss_down, dup, delay, seed, n):
    new = square_mission(max(n, 2), lat0_e7=-50_000_000)[:n]
    server, result = run_upload(new, OLD, loss_up, loss_down, dup, delay, seed, gcs_retries=3)
    assert server.mission in (OLD, new)
    if result == MissionResult.ACCEPTED:
        assert server.mission == new
    if server.mission == OLD:
        assert server.uploads_accepted == 0


def _msg(wire: Wire, name: str, **fields):
    return wire.parse(wire.frame(name, **fields))


def test_scripted_edges():
    """Duplicate COUNT re-requests; duplicate items are ignored; a lost final ACK is resent;
    the client's cancel ends the upload with the old mission in place; count 0 clears."""
    gcs = Wire(GCS, 190)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(), OLD)
    count = _msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=3, mission_type=0)
    (req,) = server.handle(count, 0.0)
    assert (req.msg_name, req.fields["seq"]) == ("MISSION_REQUEST_INT", 0)
    (req,) = server.handle(count, 0.1)
    assert req.fields["seq"] == 0
    items = NEW[:3]
    item0 = _msg(gcs, "MISSION_ITEM_INT", **item_fields(items[0]))
    assert server.handle(item0, 0.2)[0].fields["seq"] == 1
    assert server.handle(item0, 0.3)[0].fields["seq"] == 1  # duplicate: ask for 1 again
    server.handle(_msg(gcs, "MISSION_ITEM_INT", **item_fields(items[1])), 0.4)
    last = _msg(gcs, "MISSION_ITEM_INT", **item_fields(items[2]))
    outs = server.handle(last, 0.5)
    assert outs[0].msg_name == "MISSION_ACK" and outs[0].fields["type"] == 0
    assert any(isinstance(o, MissionCommitted) for o in outs)
    assert server.mission == items
    (ack,) = server.handle(last, 0.9)  # our ACK was lost: the client resent the last item
    assert ack.fields["type"] == 0 and server.uploads_accepted == 1

    server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=4,
                       mission_type=0), 1.0)
    outs = server.handle(_msg(gcs, "MISSION_ACK", target_system=VEHICLE, target_component=1, type=15,
                              mission_type=0), 1.1)
    assert isinstance(outs[0], UploadFailed) and server.mission == items and not server.upload_in_progress

    outs = server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=0,
                              mission_type=0), 2.0)
    assert outs[0].fields["type"] == 0 and server.mission == ()


def test_count_limits_and_types():
    gcs = Wire(GCS, 190)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(max_items=10), OLD)
    (ack,) = server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=11,
                                mission_type=0), 0.0)
    assert ack.fields["type"] == MissionResult.NO_SPACE
    (ack,) = server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=2,
                                mission_type=2), 0.0)
    assert ack.fields["type"] == MissionResult.UNSUPPORTED and ack.fields["mission_type"] == 2  # no rally points
    (request,) = server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=3,
                                    mission_type=1), 0.0)
    assert request.msg_name == "MISSION_REQUEST_INT" and request.fields["mission_type"] == 1  # fences are stored
    (count,) = server.handle(_msg(gcs, "MISSION_REQUEST_LIST", target_system=VEHICLE, target_component=1,
                                  mission_type=2), 0.0)
    assert count.fields["count"] == 0  # no rally points
    assert server.mission == OLD


def test_float_mission_item_refused():
    gcs = Wire(GCS, 190)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(), OLD)
    server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=1,
                       mission_type=0), 0.0)
    fields = item_fields(NEW[0])
    fields.update(x=NEW[0].x * 1e-7, y=NEW[0].y * 1e-7)
    outs = server.handle(_msg(gcs, "MISSION_ITEM", **fields), 0.1)
    assert outs[0].fields["type"] == MissionResult.UNSUPPORTED and server.mission == OLD


def test_download_snapshot():
    """A download started before an upload committed returns the mission it started on."""
    gcs, other = Wire(GCS, 190), Wire(254, 190)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(), OLD)
    (count,) = server.handle(_msg(gcs, "MISSION_REQUEST_LIST", target_system=VEHICLE, target_component=1,
                                  mission_type=0), 0.0)
    assert count.fields["count"] == len(OLD)
    # another client's upload commits meanwhile
    server.handle(_msg(other, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(NEW),
                       mission_type=0), 0.05)
    for item in NEW:
        server.handle(_msg(other, "MISSION_ITEM_INT", **item_fields(item)), 0.05)
    assert server.mission == NEW
    (item,) = server.handle(_msg(gcs, "MISSION_REQUEST_INT", target_system=VEHICLE, target_component=1,
                                 seq=2, mission_type=0), 0.1)
    assert item.fields["x"] == OLD[2].x
    (item,) = server.handle(_msg(other, "MISSION_REQUEST", target_system=VEHICLE, target_component=1,
                                 seq=2, mission_type=0), 0.1)
    assert item.msg_name == "MISSION_ITEM_INT" and item.fields["x"] == NEW[2].x
    (ack,) = server.handle(_msg(gcs, "MISSION_REQUEST_INT", target_system=VEHICLE, target_component=1,
                                seq=99, mission_type=0), 0.2)
    assert ack.fields["type"] == MissionResult.INVALID_SEQUENCE


def test_ardupilot_quirks():
    """Opt-in ArduPilot behaviours: NO_SPACE right after boot, item 0 replaced by home."""
    gcs = Wire(GCS, 190)
    config = MissionServerConfig(no_space_after_boot_s=2.0, replace_home_item=True)
    home = (-350_000_000, 1_490_000_000, 584.25)
    server = MissionServer(VEHICLE, 1, config, OLD, boot_s=10.0, home=home)
    count = _msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(NEW), mission_type=0)
    (ack,) = server.handle(count, 11.9)
    assert ack.fields["type"] == MissionResult.NO_SPACE and server.mission == OLD
    server.handle(count, 12.0)
    for item in NEW:
        outs = server.handle(_msg(gcs, "MISSION_ITEM_INT", **item_fields(item)), 12.1)
    assert outs[0].fields["type"] == MissionResult.ACCEPTED
    assert server.mission[1:] == NEW[1:]
    h = server.mission[0]
    assert (h.frame, h.command, h.x, h.y, h.z, h.current) == (0, 16, home[0], home[1], home[2], NEW[0].current)


float32s = st.floats(width=32, allow_nan=True, allow_infinity=True)
int32s = st.integers(-(2**31), 2**31 - 1)


small = st.floats(0, 100, width=32)
valid_items = st.one_of(
    st.fixed_dictionaries(dict(command=st.sampled_from([16, 21, 22]), frame=st.sampled_from([0, 3, 5, 6]),
                               current=st.just(0), autocontinue=st.just(1), param1=small, param2=small,
                               param3=small, param4=float32s, x=st.integers(-900_000_000, 900_000_000),
                               y=st.integers(-1_800_000_000, 1_800_000_000), z=st.floats(-100, 1000, width=32),
                               mission_type=st.just(0))),
    st.fixed_dictionaries(dict(command=st.just(178), frame=st.just(2), current=st.just(0), autocontinue=st.just(1),
                               param1=st.sampled_from([0.0, 1.0, 2.0, 3.0]), param2=st.floats(0.5, 30, width=32),
                               param3=st.just(-1.0), param4=st.just(0.0), x=st.just(0), y=st.just(0),
                               z=st.just(0.0), mission_type=st.just(0))))
random_items = st.fixed_dictionaries(dict(
    command=st.sampled_from([16, 20, 21, 22, 93, 178, 177, 31000]), frame=st.sampled_from([0, 2, 3, 4, 5, 6, 10]),
    current=st.integers(0, 2), autocontinue=st.integers(0, 2), param1=float32s, param2=float32s,
    param3=float32s, param4=float32s, x=int32s, y=int32s, z=float32s, mission_type=st.sampled_from([0, 1])))


@pytest.mark.slow  # 150 uploads
@settings(max_examples=150, deadline=None)
@given(items=st.lists(st.one_of(valid_items, valid_items, valid_items, random_items), min_size=1, max_size=5))
def test_any_upload_is_all_or_nothing(items):
    """Arbitrary item fields: the vehicle never crashes; it either takes the whole upload (and
    gives it back bit for bit, and the sim executor can fly it) or answers one documented
    refusal and keeps the old mission."""
    import math as _m

    from mavstealth.model.mission_item import Autopilot
    from sim.core.params import VehicleParams
    from sim.core.runner import FleetSim

    gcs = Wire(GCS, 190)
    server = MissionServer(VEHICLE, 1, MissionServerConfig(), OLD)
    server.handle(_msg(gcs, "MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(items),
                       mission_type=0), 0.0)
    ack = None
    for seq, fields in enumerate(items):
        outs = server.handle(_msg(gcs, "MISSION_ITEM_INT", target_system=VEHICLE, target_component=1, seq=seq,
                                  **fields), 0.01 * seq)
        acks = [o for o in outs if isinstance(o, Send) and o.msg_name == "MISSION_ACK"]
        if acks:
            ack = acks[0].fields["type"]
            break
    assert ack is not None and not server.upload_in_progress
    event(f"ack {MissionResult(ack).name}")
    if ack == MissionResult.ACCEPTED:
        assert len(server.mission) == len(items)
        for got, sent in zip(server.mission, items):
            for k, v in sent.items():
                g = getattr(got, k)
                assert (_m.isnan(g) and _m.isnan(v)) if isinstance(v, float) and _m.isnan(v) else g == v
        for autopilot in Autopilot:
            FleetSim(1, VehicleParams(), (47.0, 8.0, 400.0)).load_mission(0, server.mission, autopilot)
    else:
        assert ack in {2, 3, 5, 6, 7, 8, 10, 11, 12}
        assert server.mission == OLD
