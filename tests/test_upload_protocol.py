"""The GCS mission protocol state machines, with scripted message sequences.

Every message crosses pymavlink's own encoder and parser (MAVLink 2 frames), so ids and fields
are what a real link would deliver. The property tests run the machines against the sim
engineer's vehicle-side :class:`sim.mavlink.mission_server.MissionServer` over a seeded lossy,
duplicating, reordering in-memory channel with a simulated clock.
"""

from __future__ import annotations

import heapq
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402

from mavstealth.model.errors import LinkError, MissionRejected, MissionTimeout  # noqa: E402
from mavstealth.mavlink.protocol import (  # noqa: E402
    MISSION_RESULTS, Ids, MissionDownload, MissionUpload, ProtocolTiming, item_to_message,
)
from mavstealth.mavlink.verify import compare  # noqa: E402
from upload_helpers import make_mission  # noqa: E402

GCS = (255, 190)
VEHICLE = (7, 1)
IDS = Ids(GCS[0], GCS[1], VEHICLE[0], VEHICLE[1])
ITEMS = make_mission(6, 4, sysid=7).items
FAST = ProtocolTiming(ack_timeout_s=1.5, item_timeout_s=0.25, retries=5)


def wire(msg, src=VEHICLE):
    """``msg`` packed by an encoder with source ``src`` and parsed back by a fresh parser."""
    enc = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = msg.pack(enc)
    parsed = mavlink.MAVLink(None).parse_buffer(buf)
    assert parsed and len(parsed) == 1
    return parsed[0]


def request(seq, src=VEHICLE, target=GCS, legacy=False, mission_type=0):
    cls = mavlink.MAVLink_mission_request_message if legacy else mavlink.MAVLink_mission_request_int_message
    return wire(cls(target[0], target[1], seq, mission_type), src)


def ack(code, src=VEHICLE, target=GCS, mission_type=0):
    return wire(mavlink.MAVLink_mission_ack_message(target[0], target[1], code, mission_type), src)


def sent(outs, src=GCS):
    """Our outputs as the vehicle would parse them."""
    return [wire(m, src) for m in outs]


def test_upload_answers_int_and_legacy_requests_with_item_int():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    (count,) = sent(up.start(0.0))
    assert count.get_type() == "MISSION_COUNT"
    assert (count.target_system, count.target_component, count.count) == (7, 1, len(ITEMS))
    for seq in range(len(ITEMS)):
        (item,) = sent(up.handle(request(seq, legacy=seq % 2 == 1), 0.1 * seq))
        assert item.get_type() == "MISSION_ITEM_INT"
        assert (item.target_system, item.target_component, item.seq) == (7, 1, seq)
        assert (item.x, item.y, item.command) == (ITEMS[seq].x, ITEMS[seq].y, ITEMS[seq].command)
    assert not up.done
    assert up.handle(ack(0), 5.0) == [] and up.done and up.error is None
    assert up.float_requests == len(ITEMS) // 2
    assert up.retries == 0 and up.ignored == 0


@pytest.mark.parametrize("src, target, why", [
    ((8, 1), GCS, "another vehicle (MAVProxy#422)"),
    ((7, 2), GCS, "another component of the vehicle"),
    (VEHICLE, (254, 190), "addressed to another ground station"),
    (VEHICLE, (255, 1), "addressed to another component of ours"),
])
def test_upload_ignores_replies_not_from_its_vehicle_to_us(src, target, why):
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    assert up.handle(request(0, src=src, target=target), 0.1) == [], why
    for seq in range(len(ITEMS)):
        up.handle(request(seq), 0.2)
    assert up.handle(ack(0, src=src, target=target), 0.3) == [] and not up.done, why
    assert up.handle(ack(3, src=src, target=target), 0.3) == [] and up.error is None, why
    assert up.ignored == 3
    up.handle(ack(0), 0.4)
    assert up.done


def test_upload_ignores_stale_accept_and_out_of_range_requests():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    assert up.handle(ack(0), 0.1) == [] and not up.done  # an earlier transfer's ACK
    assert up.handle(request(len(ITEMS) + 3), 0.1) == []  # an earlier, longer mission's request
    assert up.handle(request(0, mission_type=1), 0.1) == []  # a fence transfer
    assert up.ignored == 3
    for seq in range(len(ITEMS)):
        up.handle(request(seq), 0.2)
    up.handle(ack(0), 0.3)
    assert up.done


@pytest.mark.parametrize("code", sorted(c for c in MISSION_RESULTS if c != 0))
def test_every_mission_ack_error_code_becomes_a_clear_error(code):
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    up.handle(request(0), 0.1)
    up.handle(ack(code), 0.2)
    err = up.error
    assert isinstance(err, MissionRejected) and isinstance(err, LinkError)
    name, _ = MISSION_RESULTS[code]
    assert (err.code, err.code_name, err.vehicle, err.phase) == (code, name, "uav-07", "upload")
    assert f"{name} ({code})" in str(err) and "uav-07" in str(err)


def test_unknown_ack_code_is_named_as_unknown():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    up.handle(ack(42), 0.1)
    assert up.error.code_name == "UNKNOWN_42"


def test_no_space_right_after_boot_is_retried_then_refused_after_the_window():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST, no_space_until_s=2.0)
    up.start(0.0)
    assert up.handle(ack(4), 0.1) == [] and up.error is None
    assert up.deadline_s == pytest.approx(0.1 + FAST.no_space_backoff_s)
    (again,) = sent(up.poll(0.6))
    assert again.get_type() == "MISSION_COUNT"
    assert up.handle(ack(4), 2.5) == []  # past the window: a real NO_SPACE
    assert isinstance(up.error, MissionRejected) and up.error.code_name == "NO_SPACE"
    assert up.no_space_retries == 1


def test_upload_timeouts_follow_the_guide_then_fail_with_the_count():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    resent_at = []
    t = 0.0
    while up.error is None:
        t = up.deadline_s
        outs = sent(up.poll(t))
        if outs:
            assert outs[0].get_type() == "MISSION_COUNT"
            resent_at.append(t)
    assert resent_at == pytest.approx([1.5 * k for k in range(1, 6)], abs=1e-9)
    assert isinstance(up.error, MissionTimeout)
    assert up.error.tries == 5 and up.error.elapsed_s == pytest.approx(9.0)
    assert "MISSION_REQUEST after MISSION_COUNT" in str(up.error) and not up.error.all_items_sent


def test_upload_resends_the_last_requested_item_and_flags_a_lost_final_ack():
    up = MissionUpload(ITEMS, IDS, "uav-07", FAST)
    up.start(0.0)
    for seq in range(len(ITEMS)):
        up.handle(request(seq), 0.1)
    (again,) = sent(up.poll(0.1 + 1.5))
    assert again.get_type() == "MISSION_ITEM_INT" and again.seq == len(ITEMS) - 1
    while up.error is None:
        up.poll(up.deadline_s)
    assert isinstance(up.error, MissionTimeout) and up.error.all_items_sent


def test_download_reads_items_ignores_duplicates_and_strangers():
    down = MissionDownload(IDS, "uav-07", FAST)
    (rl,) = sent(down.start(0.0))
    assert rl.get_type() == "MISSION_REQUEST_LIST" and (rl.target_system, rl.target_component) == (7, 1)
    count = wire(mavlink.MAVLink_mission_count_message(255, 190, len(ITEMS), 0))
    stranger = wire(mavlink.MAVLink_mission_count_message(255, 190, 99, 0), src=(8, 1))
    assert down.handle(stranger, 0.05) == []
    (req,) = sent(down.handle(count, 0.1))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0
    assert down.handle(count, 0.1) == []  # duplicate COUNT
    for seq, item in enumerate(ITEMS):
        msg = wire(item_to_message(item, Ids(7, 1, 255, 190)))
        other = wire(item_to_message(ITEMS[-1 - seq], Ids(8, 1, 255, 190)), src=(8, 1))
        assert down.handle(other, 0.2) == []
        outs = sent(down.handle(msg, 0.2))
        assert down.handle(msg, 0.2) == []  # duplicate item
        if seq < len(ITEMS) - 1:
            assert outs[0].get_type() == "MISSION_REQUEST_INT" and outs[0].seq == seq + 1
        else:
            assert outs[0].get_type() == "MISSION_ACK" and outs[0].type == 0
    assert down.done and compare(ITEMS, down.items) == []
    # stranger COUNT, duplicate COUNT, each stranger item and each duplicate but the last (done by then)
    assert down.ignored == 1 + 1 + len(ITEMS) + (len(ITEMS) - 1)


def test_download_item_timeout_is_250_ms_and_counts_tries():
    down = MissionDownload(IDS, "uav-07", FAST)
    down.start(0.0)
    down.handle(wire(mavlink.MAVLink_mission_count_message(255, 190, 3, 0)), 0.0)
    assert down.deadline_s == pytest.approx(0.25)
    times = []
    while down.error is None:
        t = down.deadline_s
        if down.poll(t):
            times.append(t)
    assert times == pytest.approx([0.25 * k for k in range(1, 6)])
    assert isinstance(down.error, MissionTimeout) and "MISSION_ITEM_INT 0" in str(down.error)


def test_empty_mission_download_is_acknowledged():
    down = MissionDownload(IDS, "uav-07", FAST)
    down.start(0.0)
    (a,) = sent(down.handle(wire(mavlink.MAVLink_mission_count_message(255, 190, 0, 0)), 0.1))
    assert a.get_type() == "MISSION_ACK" and down.done and down.items == ()


def test_timing_is_validated():
    with pytest.raises(ValueError, match="retries"):
        ProtocolTiming(retries=-1)
    with pytest.raises(ValueError, match="ack_timeout_s"):
        ProtocolTiming(ack_timeout_s=0)


# ---------------------------------------------------------------------------------------------
# Against the real vehicle-side state machine, through a seeded faulty in-memory channel.


class LossyChannel:
    """Datagrams between the GCS machines and a MissionServer, on a simulated clock."""

    def __init__(self, rng, drop, duplicate, reorder):
        from sim.mavlink.mission_server import MissionServerConfig, MissionServer

        self.rng = rng
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self.heap = []
        self.n = 0
        self.server = MissionServer(VEHICLE[0], VEHICLE[1], MissionServerConfig(),
                                    items=make_mission(6, 2, sysid=7, salt=5).items)
        self.vmav = mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1])
        self.gmav = mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])

    def push(self, now, to, buf):
        if self.rng.random() < self.drop:
            return
        for _ in range(2 if self.rng.random() < self.duplicate else 1):
            delay = 0.001 + (0.05 if self.rng.random() < self.reorder else 0.0) * self.rng.random()
            self.n += 1
            heapq.heappush(self.heap, (now + delay, self.n, to, bytes(buf)))

    def vehicle_outputs(self, outs, now):
        from sim.mavlink.mission_server import Send

        for out in outs:
            if isinstance(out, Send):
                msg = getattr(self.vmav, out.msg_name.lower() + "_encode")(**out.fields)
                self.push(now, "gcs", msg.pack(self.vmav))

    def run(self, transfer, t0=0.0, limit_s=600.0):
        now = t0
        for m in transfer.start(now):
            self.push(now, "vehicle", m.pack(self.gmav))
        next_poll = now
        while not transfer.finished and now < t0 + limit_s:
            candidates = [transfer.deadline_s or now + 1.0, next_poll]
            if self.heap:
                candidates.append(self.heap[0][0])
            now = max(now, min(candidates))
            while self.heap and self.heap[0][0] <= now:
                _, _, to, buf = heapq.heappop(self.heap)
                parser = mavlink.MAVLink(None)
                for msg in parser.parse_buffer(buf) or []:
                    if to == "vehicle":
                        self.vehicle_outputs(self.server.handle(msg, now), now)
                    else:
                        for m in transfer.handle(msg, now):
                            self.push(now, "vehicle", m.pack(self.gmav))
            for m in transfer.poll(now):
                self.push(now, "vehicle", m.pack(self.gmav))
            if now >= next_poll:
                self.vehicle_outputs(self.server.poll(now), now)
                next_poll = now + 0.05
        return now


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), drop=st.floats(0.0, 0.3), duplicate=st.floats(0.0, 0.2),
       reorder=st.floats(0.0, 0.3), n_wp=st.integers(1, 12))
def test_upload_and_readback_survive_loss_duplication_reordering(seed, drop, duplicate, reorder, n_wp):
    rng = np.random.default_rng(seed)
    ch = LossyChannel(rng, drop, duplicate, reorder)
    items = make_mission(6, n_wp, sysid=7).items
    timing = ProtocolTiming(retries=25)
    up = MissionUpload(items, IDS, "uav-07", timing)
    now = ch.run(up)
    if up.error is not None:
        # only a lost final ACK may end the upload; then the vehicle must hold the new mission
        assert isinstance(up.error, MissionTimeout) and up.error.all_items_sent
    assert compare(items, ch.server.mission) == []
    down = MissionDownload(IDS, "uav-07", timing)
    ch.run(down, now + 1.0)
    assert down.done and compare(items, down.items) == []


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cut=st.integers(0, 8))
def test_a_link_that_dies_mid_upload_leaves_a_timeout_and_the_old_mission(seed, cut):
    rng = np.random.default_rng(seed)
    ch = LossyChannel(rng, 0.0, 0.0, 0.0)
    before = ch.server.mission
    items = make_mission(6, 8, sysid=7).items
    up = MissionUpload(items, IDS, "uav-07", ProtocolTiming(ack_timeout_s=0.5, retries=2))
    sent_frames = [0]
    push = ch.push

    def dying_push(now, to, buf):
        if to == "vehicle":
            sent_frames[0] += 1
            if sent_frames[0] > cut:
                return  # the link is dead from here on
        push(now, to, buf)

    ch.push = dying_push
    ch.run(up)
    ch.vehicle_outputs(ch.server.poll(1e6), 1e6)  # let the vehicle give up on the upload
    if sent_frames[0] > cut and cut < len(items) + 1:
        # our timeout, or the vehicle's OPERATION_CANCELLED when its re-requests kept us waiting
        assert isinstance(up.error, MissionTimeout) or (
            isinstance(up.error, MissionRejected) and up.error.code_name == "OPERATION_CANCELLED")
        assert ch.server.mission == before
