"""Signing hardening (issue 13, security 1 and 4).

- One verifier and one key loader (mavstealth.mavlink.signing) for the ground station's link and
  the sim vehicles, hash checked before the timestamp on both.
- A signed frame captured before a vehicle restart is refused after it: the vehicle keeps its
  signing streams and clock in a state file and starts from them.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavstealth.model.errors import LinkError  # noqa: E402
from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig  # noqa: E402
from sim.mavlink.mission_server import MissionResult  # noqa: E402
from sim.mavlink.serve import SimServer  # noqa: E402

from sim_serve_helpers import Client, square_mission  # noqa: E402

SYSID = 7


def _signing():
    from mavstealth.mavlink import signing

    return signing


def _key(text: str = "replay after restart") -> bytes:
    return _signing().key_from_passphrase(text)


# ------------------------------------------------------------------ one verifier (security 4)
def test_one_verifier_and_key_loader_for_link_and_vehicle(tmp_path):
    signing = _signing()
    from mavstealth.mavlink import link
    from sim.mavlink import endpoint

    assert importlib.util.find_spec("sim.mavlink.signing") is None, "the sim's copy is gone"
    assert endpoint.SignatureVerifier is signing.SignatureVerifier
    assert link.SigningKey is signing.SigningKey
    key = _key()
    path = tmp_path / "k.hex"
    path.write_text(key.hex())
    assert signing.SigningKey.from_file(path).secret == signing.key_from_file(path) == key
    assert signing.SigningKey.from_passphrase("replay after restart").secret == key


def _frame(key, ts, link_id=1, sysid=200):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.link_id, mav.signing.timestamp = link_id, ts
    return mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)


def test_link_hook_and_vehicle_verifier_agree_hash_first():
    """The same frames through the link's pymavlink hook and the vehicle's verifier: the same
    verdicts, and a forged frame with a huge timestamp locks neither out."""
    signing = _signing()
    from mavstealth.mavlink.link import check_signature_hash_first

    key, wrong = _key(), _key("other")
    now = signing.timestamp_now()
    frames = [(_frame(key, now), True), (_frame(wrong, now + 10**9), False), (_frame(key, now + 5), True),
              (_frame(key, now + 5), False), (_frame(key, now - 61 * 100_000, link_id=4), False),
              (_frame(key, now - 59 * 100_000, link_id=5), True)]
    verifier = signing.SignatureVerifier(key)
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key, mav.signing.timestamp = key, now
    for raw, expected in frames:
        assert check_signature_hash_first(mav, bytearray(raw), 200, 1) is expected
        assert (verifier.check(raw, 0, 200, 1) is signing.SignatureCheck.OK) is expected
    assert mav.signing.stream_timestamps == verifier.streams


# ------------------------------------------------------------------ replay after restart (security 1)
def _serve(key, state, items=()):
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=key, signing_state=state),
                             items=items)
    return vehicle, SimServer([vehicle])


def test_replay_after_restart_is_refused(tmp_path):
    """A signed MISSION_CLEAR_ALL captured before a restart does not clear the mission after it."""
    key, state = _key(), tmp_path / "state" / "vehicle-7.json"
    vehicle, server = _serve(key, state)
    with server:
        gcs = Client(vehicle.address[1], key=key, link_id=1)
        assert gcs.wait_heartbeat(SYSID) is not None
        gcs.mav.mission_clear_all_send(SYSID, 1, 0)
        clear_frame = gcs.sent_frames[-1]
        assert gcs.recv("MISSION_ACK", where=lambda m: gcs.for_me(m, SYSID)).type == MissionResult.ACCEPTED
        mission = square_mission(5)
        assert gcs.upload(SYSID, mission).type == MissionResult.ACCEPTED
        sent_ts = vehicle._mav.signing.timestamp
        gcs.close()
    saved = json.loads(state.read_text())
    assert saved["format"] == "mavstealth-signing-state" and saved["streams"]
    assert oct(state.stat().st_mode & 0o777) == "0o600"
    assert key.hex() not in state.read_text()

    vehicle, server = _serve(key, state, items=mission)  # restarted, with the mission it had
    with server:
        assert vehicle._mav.signing.timestamp >= sent_ts  # its clock starts from the saved one
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.sendto(clear_frame, vehicle.address)
        attacker.close()
        gcs = Client(vehicle.address[1], sysid=254, key=key, link_id=2)  # a genuine newcomer
        assert gcs.wait_heartbeat(SYSID) is not None
        gcs.round_trip(SYSID)  # the replay was handled before this
        from mavstealth.mavlink.signing import SignatureCheck

        assert vehicle.verifier.counts[SignatureCheck.REPLAYED] == 1
        assert vehicle.missions.mission == mission
        assert gcs.download(SYSID) == mission
        gcs.close()


def test_a_genuine_stream_goes_on_after_the_restart(tmp_path):
    """pymavlink counts its timestamp up by one per frame: the saved stream must not lock out the
    same client, still running, after the vehicle restarted."""
    key, state = _key(), tmp_path / "vehicle.json"
    vehicle, server = _serve(key, state)
    with server:
        port = vehicle.address[1]
        gcs = Client(port, key=key, link_id=3)
        assert gcs.wait_heartbeat(SYSID) is not None
        first = square_mission(4)
        assert gcs.upload(SYSID, first).type == MissionResult.ACCEPTED
    # the same port again (just released), so that the same client, socket and stream go on
    vehicle2 = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=port, signing_key=key,
                                            signing_state=state))
    with SimServer([vehicle2]):
        second = square_mission(5, lat0_e7=100_000_000)
        assert gcs.upload(SYSID, second).type == MissionResult.ACCEPTED
        assert vehicle2.missions.mission == second
    gcs.close()


def test_state_of_another_key_or_damaged_is_refused(tmp_path):
    signing = _signing()
    state = tmp_path / "s.json"
    signing.SigningState(state, _key("a")).save({(1, 255, 190): 5}, 9)
    assert signing.SigningState(state, _key("a")).load() == ({(1, 255, 190): 5}, 9)
    with pytest.raises(LinkError, match="signing state of another key"):
        signing.SigningState(state, _key("b")).load()
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, signing_key=_key("b"), signing_state=state))
    with pytest.raises(LinkError, match="another key"):
        vehicle.open()
    vehicle.close()
    for text in ("{", '{"format": "mavstealth-signing-state", "version": 1, "key_id": "%s", "timestamp": -1,'
                 ' "streams": []}' % signing.key_id(_key("a"))):
        state.write_text(text)
        with pytest.raises(LinkError, match="damaged signing state"):
            signing.SigningState(state, _key("a")).load()
    assert signing.SigningState(tmp_path / "missing.json", _key("a")).load() == ({}, 0)


def test_default_state_location_follows_xdg(monkeypatch, tmp_path):
    from mavstealth.mavlink.signing import default_state_dir, key_id

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    key = _key()
    assert default_state_dir(key) == tmp_path / "mavstealth" / "signing" / key_id(key)
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_state_dir(key) == tmp_path / "home" / ".local" / "state" / "mavstealth" / "signing" / key_id(key)


def test_serve_options_put_one_state_file_per_vehicle(tmp_path):
    from sim.mavlink.serve import FleetOptions, build_server

    server = build_server(FleetOptions(count=2, signing_key=_key(), signing_state_dir=tmp_path, sysid_base=3),
                          fly=False, ports=[0, 0])
    assert [v.config.signing_state for v in server.vehicles] == [tmp_path / "vehicle-3.json",
                                                                 tmp_path / "vehicle-4.json"]


@pytest.mark.parametrize("explicit", [True, False], ids=["--signing-state", "default"])
def test_serve_command_keeps_the_state(cli, tmp_path, explicit):
    from sim_serve_helpers import unused_port_block

    from mavstealth.mavlink.signing import key_id

    where = tmp_path / "dir" if explicit else tmp_path / "xdg" / "mavstealth" / "signing" / key_id(_key("p"))
    args = ["sim", "serve", "--count", "2", "--signing-key", "p", "--duration", "0.2",
            "--base-port", unused_port_block(2)] + (["--signing-state", where] if explicit else [])
    result = cli(*args, env={"XDG_STATE_HOME": str(tmp_path / "xdg")})
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in where.iterdir()) == ["vehicle-1.json", "vehicle-2.json"]


def test_signing_state_without_a_key_is_refused(cli, tmp_path):
    result = cli("sim", "serve", "--signing-state", tmp_path, "--duration", "0.1")
    assert result.returncode == 2
    assert "error: --signing-state: only with --signing-key or --signing-key-file" in result.stderr


def test_serve_command_refuses_the_state_of_another_key(cli, tmp_path):
    from sim_serve_helpers import unused_port_block

    _signing().SigningState(tmp_path / "vehicle-1.json", _key("old key")).save({}, 0)
    result = cli("sim", "serve", "--signing-key", "new key", "--signing-state", tmp_path, "--duration", "0.1",
                 "--base-port", unused_port_block(1))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "vehicle-1.json: signing state of another key" in result.stderr


# ------------------------------------------------------------------ the ground station's side across restarts
def _gcs_link(port, key, state_dir):
    from mavstealth.mavlink.fleet import ConnectionString
    from mavstealth.mavlink.link import Link
    from mavstealth.mavlink.signing import SigningKey

    return Link(ConnectionString.parse(f"udpout:127.0.0.1:{port}"), signing_key=SigningKey(key, "test"),
                signing_state_dir=state_dir, heartbeat_period_s=3600.0)


def _received_stamps(sock, n):
    """The signing timestamps of the next ``n`` frames on ``sock`` (and the sender's address)."""
    signing = _signing()
    stamps, addr = [], None
    while len(stamps) < n:
        data, addr = sock.recvfrom(4096)
        assert signing.is_signed(data)
        stamps.append(signing.frame_timestamp(data))
    return stamps, addr


def test_gcs_restart_never_reuses_a_signing_timestamp(tmp_path, udp_socket):
    """MAVLink signing spec: a sender starts from max(its clock, the stored timestamp). A link whose
    timestamp ran ahead of the wall clock (it follows a vehicle's newer frames, or the clock was
    stepped back since) must not send timestamps below its earlier ones after a restart: the
    vehicle would take them as replays (and they are reused signatures)."""
    key = _key()
    vehicle = udp_socket()
    vehicle.settimeout(10.0)
    port = vehicle.getsockname()[1]
    link = _gcs_link(port, key, tmp_path / "state").open()
    try:
        link.conn.mav.signing.timestamp += 3600 * 100_000  # an hour ahead of the wall clock
        for _ in range(5):
            link._send_heartbeat()
        before, _ = _received_stamps(vehicle, 6)  # (and the heartbeat sent when the link opened)
    finally:
        link.close()
    link = _gcs_link(port, key, tmp_path / "state").open()  # restarted
    try:
        for _ in range(3):
            link._send_heartbeat()
        after, _ = _received_stamps(vehicle, 4)
    finally:
        link.close()
    assert max(before) > _signing().timestamp_now() + 3000 * 100_000  # the first run was ahead
    assert min(after) > max(before), (min(after) - max(before))
    assert after == sorted(set(after))


def test_gcs_restart_refuses_a_vehicle_frame_captured_before_it(tmp_path, udp_socket):
    """The link's received streams survive its restart: a vehicle frame captured before is a replay after."""
    from waits import wait_until

    signing = _signing()
    key = _key()
    vehicle = udp_socket()
    vehicle.settimeout(10.0)
    port = vehicle.getsockname()[1]
    captured = _frame(key, signing.timestamp_now(), link_id=0, sysid=SYSID)
    link = _gcs_link(port, key, tmp_path / "state").open()
    try:
        _, gcs_addr = _received_stamps(vehicle, 1)  # its heartbeat: where it listens
        vehicle.sendto(captured, gcs_addr)
        wait_until(lambda: link.frames_received == 1, 10.0, "the genuine frame received")
    finally:
        link.close()
    link = _gcs_link(port, key, tmp_path / "state").open()  # restarted
    try:
        _, gcs_addr = _received_stamps(vehicle, 1)
        vehicle.sendto(captured, gcs_addr)  # replayed by an attacker
        vehicle.sendto(_frame(key, signing.timestamp_now() + 10, link_id=0, sysid=SYSID), gcs_addr)  # genuine, newer
        wait_until(lambda: link.frames_received + link.bad_signatures == 2, 10.0, "both frames handled")
        assert (link.frames_received, link.bad_signatures) == (1, 1)  # was (2, 0): the replay accepted
    finally:
        link.close()


def test_gcs_state_is_one_file_per_key_ids_and_connection(monkeypatch, tmp_path):
    from mavstealth.mavlink.fleet import ConnectionString
    from mavstealth.mavlink.link import gcs_state_path

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    key = _key()
    a = gcs_state_path(None, key, ConnectionString.parse("udpout:127.0.0.1:14550"), 255, 190)
    assert a.parent == _signing().default_state_dir(key) and a.parent.parent.parent == tmp_path / "mavstealth"
    assert a.name.startswith("gcs-255-190-") and a.suffix == ".json"
    others = {gcs_state_path(None, key, ConnectionString.parse("udpout:127.0.0.1:14551"), 255, 190),
              gcs_state_path(None, key, ConnectionString.parse("udpout:127.0.0.1:14550"), 254, 190),
              gcs_state_path(None, _key("other"), ConnectionString.parse("udpout:127.0.0.1:14550"), 255, 190)}
    assert a not in others and len(others) == 3
    assert gcs_state_path(tmp_path / "s", key, "x", 1, 2).parent == tmp_path / "s"
