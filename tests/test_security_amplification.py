"""Amplification (issue 13, security 3): stream rates are clamped, and a sim vehicle sends nothing
to an address until it sent a valid frame (signed, where signing is on)."""

from __future__ import annotations

import math
import socket
import time

import pytest

from mavstealth.mavlink.signing import key_from_passphrase
from sim.mavlink.endpoint import MAX_STREAM_RATE_HZ, MIN_STREAM_RATE_HZ, MavlinkVehicle, VehicleConfig
from sim.mavlink.serve import SimServer

from sim_serve_helpers import Client

SYSID = 5
KEY = key_from_passphrase("amplification")


def _received(sock: socket.socket, wait_s: float = 0.3) -> int:
    """Datagrams that reach ``sock`` within ``wait_s``."""
    sock.settimeout(0.05)
    got, deadline = 0, time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            sock.recv(65535)
            got += 1
        except TimeoutError:
            pass
    return got


@pytest.mark.parametrize("interval_us,expected_s", [
    (1, 1 / MAX_STREAM_RATE_HZ),  # 1 us would be 1 MHz: clamped to the fastest rate
    (10_000, 1 / MAX_STREAM_RATE_HZ),
    (20_000, 0.02),
    (250_000, 0.25),
    (1e9, 1 / MIN_STREAM_RATE_HZ),  # 1000 s: clamped to the slowest rate
], ids=["1us", "10ms", "20ms", "250ms", "1000s"])
def test_set_message_interval_is_clamped(interval_us, expected_s):
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0))
    with SimServer([vehicle]):
        gcs = Client(vehicle.address[1])
        assert gcs.wait_heartbeat(SYSID) is not None
        ack = gcs.command(SYSID, 511, 33, interval_us)
        assert ack is not None and ack.result == 0
        assert math.isclose(vehicle._intervals_s["GLOBAL_POSITION_INT"], expected_s)
        gcs.close()


def test_configured_rates_outside_the_range_are_refused():
    with pytest.raises(ValueError, match=r"rates_hz\['GLOBAL_POSITION_INT'\] = 1000000000.0: must be 0 \(off\) or in \[0.01, 50\] Hz"):
        VehicleConfig(system_id=SYSID, port=0, rates_hz={"GLOBAL_POSITION_INT": 1e9})
    VehicleConfig(system_id=SYSID, port=0, rates_hz={"GLOBAL_POSITION_INT": 0.0})  # off
    VehicleConfig(system_id=SYSID, port=0, rates_hz={"GLOBAL_POSITION_INT": MAX_STREAM_RATE_HZ})


def test_one_microsecond_interval_does_not_flood():
    """What the issue measured: 1 us gave about 14k datagrams/s; now at most the clamped rate."""
    rates = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 0.0, "MISSION_CURRENT": 0.0, "EXTENDED_SYS_STATE": 0.0}
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, rates_hz=rates))
    with SimServer([vehicle]):
        gcs = Client(vehicle.address[1])
        assert gcs.wait_heartbeat(SYSID) is not None
        sent0 = vehicle.stats.frames_sent
        gcs.command(SYSID, 511, 33, 1)
        time.sleep(0.5)
        rate = (vehicle.stats.frames_sent - sent0) / 0.5
        assert rate < 2 * MAX_STREAM_RATE_HZ + 10, rate
        gcs.close()


@pytest.mark.parametrize("sender", ["unsigned", "wrong-key", "garbage"])
def test_a_signing_vehicle_sends_nothing_to_an_unauthenticated_address(sender):
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=KEY))
    with SimServer([vehicle]):
        good = Client(vehicle.address[1], key=KEY)
        assert good.wait_heartbeat(SYSID) is not None
        bad = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bad.bind(("127.0.0.1", 0))
        if sender == "garbage":
            frames = [b"\xfd\x09garbage"]
        else:
            client = Client(vehicle.address[1], sysid=77, key=None if sender == "unsigned" else
                            key_from_passphrase("wrong"))
            frames = []
            for encode in (lambda m: m.heartbeat_encode(6, 8, 0, 0, 0),
                           lambda m: m.command_long_encode(SYSID, 1, 511, 0, 33, 1, 0, 0, 0, 0, 0),
                           lambda m: m.mission_request_list_encode(SYSID, 1, 0)):
                frames.append(encode(client.mav).pack(client.mav))
            client.close()
        for _ in range(5):
            for frame in frames:
                bad.sendto(frame, vehicle.address)
        good.round_trip(SYSID)  # the vehicle handled them all
        assert _received(bad, 1.2) == 0  # not even a heartbeat (1 Hz)
        assert vehicle._intervals_s["GLOBAL_POSITION_INT"] == 0.25  # the 1 us request was not obeyed
        bad.close()
        good.close()


@pytest.mark.slow
def test_without_signing_a_valid_frame_makes_a_peer():
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0))
    with SimServer([vehicle]):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.sendto(b"\xfd\x09 not a frame", vehicle.address)
        assert _received(sock, 1.2) == 0
        client = Client(vehicle.address[1])
        sock.sendto(client.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(client.mav), vehicle.address)
        client.close()
        assert _received(sock, 1.2) > 0
        sock.close()


def test_radio_status_alone_makes_no_peer():
    """RADIO_STATUS is accepted unsigned (as ArduPilot does), but it authenticates nobody."""
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=KEY))
    with SimServer([vehicle]):
        good = Client(vehicle.address[1], key=KEY)
        assert good.wait_heartbeat(SYSID) is not None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        client = Client(vehicle.address[1], sysid=78)
        sock.sendto(client.mav.radio_status_encode(0, 0, 0, 0, 0, 0, 0).pack(client.mav), vehicle.address)
        client.close()
        good.round_trip(SYSID)
        from mavstealth.mavlink.signing import SignatureCheck

        assert vehicle.verifier.counts[SignatureCheck.UNSIGNED_ALLOWED] == 1
        assert _received(sock, 1.2) == 0
        sock.close()
        good.close()
