"""Sim vehicles that require MAVLink 2 signing: signed accepted; unsigned, wrong-key, replayed and
stale (old timestamp) frames rejected, the mission unchanged. pymavlink is the signing peer."""

from __future__ import annotations

import socket

import pytest

from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
from sim.mavlink.mission_server import MissionResult
from sim.mavlink.serve import SimServer
from mavstealth.mavlink.signing import (SignatureCheck, SignatureVerifier, key_from_file, key_from_passphrase,
                                       timestamp_now)

from sim_serve_helpers import Client, square_mission
from waits import wait_until

ANSWERS = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "COMMAND_ACK"]

SYSID = 9
KEY = key_from_passphrase("correct horse battery staple")
WRONG = key_from_passphrase("correct horse battery stapler")


@pytest.fixture
def signed_vehicle(sim_server):
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=KEY))
    sim_server([vehicle])
    good = Client(vehicle.address[1], key=KEY, link_id=1)
    assert good.wait_heartbeat(SYSID) is not None, "signed client hears the signed vehicle"
    old = square_mission(5)
    assert good.upload(SYSID, old).type == MissionResult.ACCEPTED
    yield vehicle, good, old
    good.close()


def test_key_derivation(tmp_path):
    import hashlib

    assert KEY == hashlib.sha256(b"correct horse battery staple").digest()
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    text = tmp_path / "hex.key"
    text.write_text(KEY.hex() + "\n")
    assert key_from_file(raw) == KEY == key_from_file(text)
    bad = tmp_path / "bad.key"
    bad.write_text("too short")
    from mavstealth.model.errors import LinkError

    with pytest.raises(LinkError, match="32 raw bytes or 64 hex digits"):
        key_from_file(bad)


def test_signed_upload_and_download(signed_vehicle):
    vehicle, good, old = signed_vehicle
    assert good.download(SYSID) == old
    assert vehicle.verifier.counts[SignatureCheck.OK] > 0
    # the vehicle signs what it sends: the client (which rejects unsigned input) heard it
    assert good.mav.signing.goodsig_count > 0 and good.mav.signing.badsig_count == 0


@pytest.mark.parametrize("key,verdict", [(None, SignatureCheck.UNSIGNED), (WRONG, SignatureCheck.BAD_SIGNATURE)],
                         ids=["unsigned", "wrong-key"])
@pytest.mark.slow
def test_rejected_clients_change_nothing(signed_vehicle, key, verdict):
    vehicle, good, old = signed_vehicle
    bad = Client(vehicle.address[1], sysid=250, key=key, link_id=2)
    # an address that sent no valid (signed) frame hears nothing, not even a heartbeat
    # (issue 13, amplification: tests/test_security_amplification.py)
    assert bad.wait_heartbeat(SYSID, timeout_s=1.5) is None
    before = vehicle.verifier.counts[verdict]
    bad.mav.mission_count_send(SYSID, 1, 7, 0)  # an upload
    bad.mav.mission_clear_all_send(SYSID, 1, 0)
    bad.mav.command_long_send(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # ARM
    good.round_trip(SYSID)
    assert bad.pending(ANSWERS, SYSID) == []  # no request, ack or command ack: nothing obeyed
    assert vehicle.verifier.counts[verdict] >= before + 3
    assert vehicle.missions.mission == old and not vehicle.armed
    assert good.download(SYSID) == old
    bad.close()


def test_replayed_frames_rejected(signed_vehicle):
    """Frames of an earlier genuine upload, sent again verbatim, must not bring that mission back."""
    vehicle, good, old = signed_vehicle
    captured = list(good.sent_frames)
    new = square_mission(6, lat0_e7=200_000_000)
    assert good.upload(SYSID, new).type == MissionResult.ACCEPTED
    before = vehicle.verifier.counts[SignatureCheck.REPLAYED]
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for frame in captured:
        attacker.sendto(frame, vehicle.address)
    attacker.close()
    good.round_trip(SYSID)  # every replayed frame handled
    assert vehicle.verifier.counts[SignatureCheck.REPLAYED] - before == len(captured)
    assert vehicle.missions.mission == new
    assert good.download(SYSID) == new


def test_stale_timestamp_rejected(signed_vehicle):
    """A new stream signed with the right key but a timestamp 2 minutes old is refused."""
    vehicle, good, old = signed_vehicle
    stale = Client(vehicle.address[1], sysid=251, key=KEY, link_id=3,
                   initial_timestamp=timestamp_now() - 120 * 100_000)
    stale.mav.mission_count_send(SYSID, 1, 3, 0)
    good.round_trip(SYSID)
    assert stale.pending(ANSWERS, SYSID) == []
    assert vehicle.verifier.counts[SignatureCheck.STALE] >= 1
    assert vehicle.missions.mission == old
    fresh = Client(vehicle.address[1], sysid=251, key=KEY, link_id=4)
    assert fresh.upload(SYSID, square_mission(3)).type == MissionResult.ACCEPTED
    stale.close()
    fresh.close()


def test_forged_future_timestamp_does_not_lock_out_genuine_stream(signed_vehicle):
    """pymavlink records a stream's timestamp before checking the hash; the vehicle must not: a
    wrong-key frame with a huge timestamp on the genuine client's stream changes nothing."""
    vehicle, good, old = signed_vehicle
    forger = Client(vehicle.address[1], sysid=good.sysid, compid=good.compid, key=WRONG,
                    link_id=good.mav.signing.link_id, initial_timestamp=timestamp_now() + 10**9)
    before = vehicle.verifier.counts[SignatureCheck.BAD_SIGNATURE]
    forger.mav.heartbeat_send(6, 8, 0, 0, 0)
    wait_until(lambda: vehicle.verifier.counts[SignatureCheck.BAD_SIGNATURE] > before, 5.0,
               "the forged heartbeat handled")
    new = square_mission(4, lat0_e7=-300_000_000)
    assert good.upload(SYSID, new).type == MissionResult.ACCEPTED
    assert vehicle.missions.mission == new
    forger.close()


def test_verifier_table():
    """Verdicts in order on one verifier: hash first, then per-stream monotonic timestamps."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    def frame(key, ts, link=0, msg=None):
        mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        if key is not None:
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.link_id, mav.signing.timestamp = link, ts
        m = msg or mav.heartbeat_encode(6, 8, 0, 0, 0)
        return m.pack(mav), m.get_msgId()

    v = SignatureVerifier(KEY)
    now = timestamp_now()
    rows = [
        (frame(KEY, now), SignatureCheck.OK),
        (frame(KEY, now), SignatureCheck.REPLAYED),  # same stream, same timestamp
        (frame(KEY, now - 5), SignatureCheck.REPLAYED),
        (frame(KEY, now + 7), SignatureCheck.OK),
        (frame(None, 0), SignatureCheck.UNSIGNED),
        (frame(WRONG, now + 100), SignatureCheck.BAD_SIGNATURE),
        (frame(KEY, now + 50), SignatureCheck.OK),  # the forged frame above did not advance the stream
        (frame(KEY, now - 61 * 100_000, link=9), SignatureCheck.STALE),
        (frame(KEY, now - 59 * 100_000, link=8), SignatureCheck.OK),
    ]
    radio = mavlink.MAVLink_radio_status_message(0, 0, 0, 0, 0, 0, 0)
    rows.append((frame(None, 0, msg=radio), SignatureCheck.UNSIGNED_ALLOWED))
    for (raw, msg_id), expected in rows:
        assert v.check(raw, msg_id, 200, 1) == expected


def test_signing_optional_still_refuses_bad_signatures():
    """require_signing=False: unsigned frames are obeyed, but a wrongly signed one never is."""
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=KEY, require_signing=False))
    with SimServer([vehicle]):
        port = vehicle.address[1]
        unsigned = Client(port, sysid=240)
        assert unsigned.wait_heartbeat(SYSID) is not None
        items = square_mission(4)
        assert unsigned.upload(SYSID, items).type == MissionResult.ACCEPTED
        wrong = Client(port, sysid=241, key=WRONG, link_id=7)
        wrong.mav.mission_count_send(SYSID, 1, 6, 0)
        unsigned.round_trip(SYSID)
        assert wrong.pending(ANSWERS, SYSID) == []
        assert vehicle.verifier.counts[SignatureCheck.BAD_SIGNATURE] > 0
        assert vehicle.missions.mission == items
        unsigned.close()
        wrong.close()
