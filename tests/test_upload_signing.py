"""MAVLink 2 signing against sim vehicles that require it.

Signed uploads succeed; unsigned, wrongly signed and replayed uploads are rejected by the
vehicle and its mission stays as it was.
"""

from __future__ import annotations

import hashlib
import time

import pytest

from faultproxy import FaultProxy, Route
from mavstealth.model.errors import LinkError
from mavstealth.mavlink.link import SigningKey
from mavstealth.mavlink.protocol import ProtocolTiming
from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet
from mavstealth.mavlink.verify import compare
from sim_serve_helpers import unused_ports
from upload_helpers import fleet_for, make_mission, sim_vehicles
from waits import wait_until

PASSPHRASE = "formation-stealth-2026"
KEY = SigningKey.from_passphrase(PASSPHRASE)
QUICK = ProtocolTiming(ack_timeout_s=0.25, item_timeout_s=0.1, retries=2)


def holds(vehicle, mission) -> bool:
    return compare(mission.items, vehicle.missions.mission) == []


def test_key_derivation_matches_the_vehicle_side_and_mavproxy(tmp_path):
    from mavstealth.mavlink.signing import key_from_file, key_from_passphrase

    assert KEY.secret == hashlib.sha256(PASSPHRASE.encode()).digest() == key_from_passphrase(PASSPHRASE)
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY.secret)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.secret.hex() + "\n")
    assert SigningKey.from_file(raw).secret == SigningKey.from_file(hexed).secret == key_from_file(hexed)
    bad = tmp_path / "bad.key"
    bad.write_text("short")
    with pytest.raises(LinkError, match="must be 32 raw bytes or 64 hex digits"):
        SigningKey.from_file(bad)
    with pytest.raises(LinkError, match="passphrase is empty"):
        SigningKey.from_passphrase("")
    assert PASSPHRASE not in repr(KEY) and KEY.secret.hex() not in repr(KEY)


def test_signed_upload_succeeds_and_every_frame_is_signed():
    missions = [make_mission(i, 6) for i in range(3)]
    frames = []
    with sim_vehicles(missions, signing_key=KEY.secret) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(signing_key=KEY, frame_sink=frames.append))
        assert report.ok, [r.error for r in report.failed]
        assert all(holds(v, m) for v, m in zip(server.vehicles, missions))
        assert all(v.stats.frames_rejected == 0 for v in server.vehicles)
    sent = [f for f in frames if f.direction.value == "sent"]
    received = [f for f in frames if f.direction.value == "received"]
    assert sent and received
    assert all(f.raw[0] == 0xFD and f.raw[2] & 0x01 for f in sent + received)  # signed flag
    assert {f.msg_name for f in sent} >= {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST"}


def test_signed_upload_with_a_key_file(tmp_path):
    missions = [make_mission(0, 3)]
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.secret.hex())
    with sim_vehicles(missions, signing_key=KEY.secret) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(signing_key=SigningKey.from_file(key_file)))
        assert report.ok and holds(server.vehicles[0], missions[0])


@pytest.mark.slow
def test_unsigned_upload_is_rejected_and_the_mission_unchanged():
    from mavstealth.mavlink.signing import SignatureCheck

    missions = [make_mission(i, 6) for i in range(2)]
    old = [make_mission(i, 2, salt=4) for i in range(2)]
    with sim_vehicles(missions, previous=old, signing_key=KEY.secret) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(timing=QUICK, attempts=1, heartbeat_timeout_s=1.5))
        assert all(holds(v, o) for v, o in zip(server.vehicles, old))
        assert all(v.verifier.counts[SignatureCheck.UNSIGNED] > 0 for v in server.vehicles)
    for r in report.results:  # an unsigned sender is never answered, not even with a heartbeat
        assert not r.ok and r.error_type == "MissionTimeout" and "HEARTBEAT" in r.error


@pytest.mark.slow
def test_wrong_key_is_rejected_both_ways_and_the_mission_unchanged():
    from mavstealth.mavlink.signing import SignatureCheck

    missions = [make_mission(i, 6) for i in range(2)]
    old = [make_mission(i, 2, salt=4) for i in range(2)]
    wrong = SigningKey.from_passphrase(PASSPHRASE + "x")
    with sim_vehicles(missions, previous=old, signing_key=KEY.secret) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(signing_key=wrong, timing=QUICK, attempts=1,
                                            heartbeat_timeout_s=1.5))
        assert all(holds(v, o) for v, o in zip(server.vehicles, old))
        assert all(v.verifier.counts[SignatureCheck.BAD_SIGNATURE] > 0 for v in server.vehicles)
    for r in report.results:  # the vehicle never accepted a frame of ours, so it never answered
        assert not r.ok and r.error_type == "MissionTimeout" and "HEARTBEAT" in r.error


def test_link_accepts_only_frames_signed_with_its_key():
    """Our receive side: a frame signed with another key is counted and never delivered, and a
    forged frame cannot lock the stream for the genuine one with the same timestamp."""
    import socket

    from pymavlink.dialects.v20 import all as mavlink

    from mavstealth.mavlink.fleet import ConnectionString
    from mavstealth.mavlink.link import Link

    (port,) = unused_ports(1)  # a udpin link binds the port its connection string names
    with Link(ConnectionString.parse(f"udpin:127.0.0.1:{port}"), signing_key=KEY) as link:
        ch = link.channel(9, 1, "uav-09")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stamp = int((time.time() - 1420070400) * 100_000)  # 10 us since 2015: now
        try:
            for key, expect_heartbeat in ((SigningKey.from_passphrase("other").secret, False), (None, False),
                                          (KEY.secret, True)):
                enc = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
                if key is not None:
                    enc.signing.secret_key, enc.signing.sign_outgoing = key, True
                    enc.signing.link_id, enc.signing.timestamp = 3, stamp
                hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
                bad_before = link.bad_signatures
                sock.sendto(hb.pack(enc), ("127.0.0.1", port))
                if expect_heartbeat:
                    assert ch._heartbeat_event.wait(5.0), key
                else:  # counted as refused, and never delivered
                    wait_until(lambda: link.bad_signatures > bad_before, 5.0, "the frame refused")
                    assert not ch._heartbeat_event.is_set(), key
        finally:
            sock.close()
        assert link.bad_signatures == 2


def test_replayed_upload_is_rejected_and_the_mission_unchanged():
    from mavstealth.mavlink.signing import SignatureCheck

    a, b = make_mission(0, 6, salt=1), make_mission(0, 9, salt=2)
    with sim_vehicles([a], signing_key=KEY.secret) as server, \
            FaultProxy([Route(0, tuple(server.ports))], seed=1, capture=True) as proxy:
        first = upload_fleet([a], fleet_for([a], proxy.listen_ports), UploadOptions(signing_key=KEY))
        assert first.ok and holds(server.vehicles[0], a)
        recorded = proxy.captured(0)
        assert len(recorded) > len(a.items)
        second = upload_fleet([b], fleet_for([b], server.ports), UploadOptions(signing_key=KEY))
        assert second.ok and holds(server.vehicles[0], b)
        vehicle = server.vehicles[0]
        before = vehicle.verifier.counts[SignatureCheck.REPLAYED]
        for datagram in recorded:  # an attacker replays the recorded upload of mission a
            proxy.inject(0, datagram)
        wait_until(lambda: vehicle.verifier.counts[SignatureCheck.REPLAYED] - before >= len(recorded), 3.0,
                   "every replayed datagram handled")
        assert vehicle.verifier.counts[SignatureCheck.REPLAYED] - before == len(recorded)
        assert holds(vehicle, b) and not holds(vehicle, a)


def test_mavsdk_backend_refuses_signing_clearly(udp_socket):
    missions = [make_mission(0, 2)]
    silent = udp_socket().getsockname()[1]  # refused before any link opens; nothing answers there anyway
    with pytest.raises(LinkError, match="mavsdk backend cannot sign"):
        upload_fleet(missions, fleet_for(missions, [silent]), UploadOptions(backend=Backend.MAVSDK, signing_key=KEY))
