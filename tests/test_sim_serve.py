"""Served sim vehicles over real UDP on loopback, with pymavlink as the ground station."""

from __future__ import annotations

import dataclasses
import math

import pytest

from mavstealth.model.mission_item import Autopilot, MavCmd, MissionItem
from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
from sim.mavlink.mission_server import MissionResult, MissionServerConfig, RequestStyle
from sim.mavlink.serve import SimServer

from sim_serve_helpers import Client, square_mission

SYSID = 7


@pytest.fixture
def served(request, sim_server):
    """One vehicle (sysid 7) on a port the OS picked, a pymavlink client that has heard it."""
    kwargs = getattr(request, "param", {})
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, **kwargs))
    sim_server([vehicle])
    client = Client(vehicle.address[1])
    assert client.wait_heartbeat(SYSID) is not None
    yield vehicle, client
    client.close()


@pytest.mark.slow
def test_heartbeat_flavours():
    """HEARTBEAT: quadrotor, autopilot id per flavour, custom mode enabled; armed flag follows ARM."""
    vehicles = [MavlinkVehicle(VehicleConfig(system_id=10 + i, port=0, autopilot=a))
                for i, a in enumerate((Autopilot.ARDUPILOT, Autopilot.PX4))]
    with SimServer(vehicles):
        for vehicle, expected_autopilot in zip(vehicles, (3, 12)):
            client = Client(vehicle.address[1])
            hb = client.wait_heartbeat(vehicle.config.system_id)
            assert (hb.type, hb.autopilot) == (2, expected_autopilot)
            assert hb.base_mode & 1 and not hb.base_mode & 128
            ack = client.command(vehicle.config.system_id, 400, 1)
            assert ack.result == 0
            hb = client.recv("HEARTBEAT", 3.0, where=lambda m: m.get_srcSystem() == vehicle.config.system_id)
            assert hb.base_mode & 128
            client.close()


def test_upload_download_identical(served):
    vehicle, client = served
    items = square_mission(8)
    ack = client.upload(SYSID, items)
    assert ack is not None and ack.type == MissionResult.ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert vehicle.missions.mission == items
    assert client.download(SYSID) == items
    assert client.download(SYSID, legacy=True) == items  # MISSION_REQUEST answered too


def test_legacy_request_style():
    """ArduPilot-style vehicle: upload items are requested with MISSION_REQUEST (id 40)."""
    config = VehicleConfig(system_id=SYSID, port=0,
                           mission=MissionServerConfig(request_style=RequestStyle.LEGACY))
    vehicle = MavlinkVehicle(config)
    with SimServer([vehicle]):
        client = Client(vehicle.address[1])
        client.wait_heartbeat(SYSID)
        items = square_mission(4)
        client.mav.mission_count_send(SYSID, 1, len(items), 0)
        req = client.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT"], 2.0)
        assert req.get_type() == "MISSION_REQUEST" and req.seq == 0
        client.send_item(SYSID, items[0])
        assert client.upload(SYSID, items).type == MissionResult.ACCEPTED
        assert vehicle.missions.mission == items
        client.close()


BAD_ITEMS = [
    # (what, mutation of item 3, expected MISSION_ACK)
    ("frame 4 (MAV_FRAME_LOCAL_ENU: not supported)", dict(frame=4), MissionResult.UNSUPPORTED_FRAME),
    ("waypoint in MAV_FRAME_MISSION", dict(frame=2), MissionResult.UNSUPPORTED_FRAME),
    ("unknown command 31000", dict(command=31000), MissionResult.UNSUPPORTED),
    ("current = 2", dict(current=2), MissionResult.INVALID),
    ("autocontinue = 3", dict(autocontinue=3), MissionResult.INVALID),
    ("negative hold time", dict(param1=-2.0), MissionResult.INVALID_PARAM1),
    ("negative acceptance radius", dict(param2=-1.0), MissionResult.INVALID_PARAM2),
    ("latitude 95 deg", dict(x=950_000_000), MissionResult.INVALID_PARAM5_X),
    ("longitude -181 deg", dict(y=-1_810_000_000), MissionResult.INVALID_PARAM6_Y),
    ("altitude NaN", dict(z=math.nan), MissionResult.INVALID_PARAM7),
    ("mission_type fence inside a mission upload", dict(mission_type=1), MissionResult.INVALID),
    ("seq beyond count", dict(seq=99), MissionResult.INVALID_SEQUENCE),
]


@pytest.mark.parametrize("what,change,expected", BAD_ITEMS, ids=[b[0] for b in BAD_ITEMS])
def test_corrupted_upload_keeps_old_mission(served, what, change, expected):
    vehicle, client = served
    old = square_mission(5)
    assert client.upload(SYSID, old).type == MissionResult.ACCEPTED
    new = square_mission(7, lat0_e7=10_000_000)

    def mutate(item: MissionItem) -> MissionItem:
        if item.seq != 3:
            return item
        fields = {f.name: getattr(item, f.name) for f in dataclasses.fields(item)}
        fields.update(change)
        return _Raw(**fields)

    ack = client.upload(SYSID, new, mutate=mutate)
    assert ack is not None and ack.type == expected, what
    assert vehicle.missions.mission == old
    assert client.download(SYSID) == old


@dataclasses.dataclass
class _Raw:
    """A mission item without MissionItem's checks (what a broken GCS could send)."""

    seq: int
    command: int
    frame: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    @property
    def params(self):
        return (self.param1, self.param2, self.param3, self.param4)


def test_truncated_upload_times_out_and_keeps_old_mission():
    config = VehicleConfig(system_id=SYSID, port=0,
                           mission=MissionServerConfig(retry_timeout_s=0.1, transfer_timeout_s=0.6))
    vehicle = MavlinkVehicle(config)
    with SimServer([vehicle]):
        client = Client(vehicle.address[1])
        client.wait_heartbeat(SYSID)
        old = square_mission(5)
        assert client.upload(SYSID, old).type == MissionResult.ACCEPTED
        new = square_mission(9, lat0_e7=-10_000_000)
        assert client.upload(SYSID, new, stop_after=4, timeout_s=0.3) is None
        # the vehicle re-requests the missing item, then gives up and says so
        rerequests = []
        while True:
            msg = client.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 2.0)
            if msg is None or msg.get_type() == "MISSION_ACK":
                break
            rerequests.append(msg.seq)
        assert msg is not None and msg.type == MissionResult.OPERATION_CANCELLED
        assert rerequests and set(rerequests) == {4}
        assert vehicle.missions.mission == old
        assert vehicle.missions.last_failure.result == MissionResult.OPERATION_CANCELLED
        assert client.download(SYSID) == old
        client.close()


def test_other_gcs_denied_during_upload(served):
    vehicle, client = served
    other = Client(vehicle.address[1], sysid=254, compid=190)
    items = square_mission(4)
    client.mav.mission_count_send(SYSID, 1, len(items), 0)
    assert client.recv("MISSION_REQUEST_INT", 2.0).seq == 0
    other.mav.mission_count_send(SYSID, 1, 2, 0)
    ack = other.recv("MISSION_ACK", 2.0, where=lambda m: m.target_system == 254)
    assert ack.type == MissionResult.DENIED
    assert client.upload(SYSID, items).type == MissionResult.ACCEPTED
    other.close()


def test_messages_for_other_vehicles_ignored(served):
    """Target ids are checked: a MISSION_COUNT for sysid 8 must not start an upload on sysid 7.

    The vehicle handles a socket's frames in order and answers at once, so the COMMAND_ACK of a
    command sent after the MISSION_COUNT comes before any answer the count could have caused."""
    vehicle, client = served
    for target, component in ((SYSID + 1, 1), (SYSID, 5)):  # another vehicle; a wrong component
        client.mav.mission_count_send(target, component, 3, 0)
        client.mav.command_long_send(SYSID, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE
        first = client.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "COMMAND_ACK"], 2.0,
                            where=lambda m: m.get_srcSystem() == SYSID)
        assert first is not None and first.get_type() == "COMMAND_ACK", (target, component, first)
        assert not vehicle.missions.upload_in_progress


def test_clear_all_and_set_current(served):
    vehicle, client = served
    items = square_mission(6)
    client.upload(SYSID, items)
    client.mav.mission_set_current_send(SYSID, 1, 3)
    cur = client.recv("MISSION_CURRENT", 2.0, where=lambda m: m.seq == 3)
    assert cur is not None and cur.total == 6
    ack = client.command(SYSID, 224, 4)  # MAV_CMD_DO_SET_MISSION_CURRENT
    assert ack.result == 0 and vehicle.missions.current_seq == 4
    assert client.command(SYSID, 224, 40).result == 2  # DENIED: beyond the mission
    client.mav.mission_clear_all_send(SYSID, 1, 0)
    ack = client.recv("MISSION_ACK", 2.0)
    assert ack.type == 0 and vehicle.missions.mission == ()
    assert client.download(SYSID) == ()


COMMANDS = [
    # (command, params, expected MAV_RESULT)
    (MavCmd.NAV_TAKEOFF, (), 3),  # not a command this sim takes outside a mission
    (400, (1,), 0),
    (400, (7,), 2),
    (176, (1, 3), 0),  # ArduCopter AUTO
    (176, (1, 17), 2),  # BRAKE: not implemented by the sim, refused
    (176, (0, 3), 2),  # custom mode flag missing
    (300, (), 2),  # no mission yet
    (512, (148,), 0),
    (512, (242,), 0),
    (512, (9999,), 3),
    (511, (33, 100_000), 0),
    (31010, (), 3),
]


@pytest.mark.parametrize("command,params,expected", COMMANDS)
def test_command_acks(served, command, params, expected):
    vehicle, client = served
    ack = client.command(SYSID, int(command), *params)
    assert ack is not None and ack.result == expected
    assert (ack.target_system, ack.target_component) == (255, 190)


def test_request_message_answers(served):
    vehicle, client = served
    client.command(SYSID, 512, 148)
    av = client.recv("AUTOPILOT_VERSION", 2.0)
    assert av is not None and av.capabilities & 4  # MISSION_INT
    client.command(SYSID, 512, 242)
    assert client.recv("HOME_POSITION", 2.0) is not None


@pytest.mark.slow
def test_set_message_interval_changes_rate(served):
    vehicle, client = served
    import time

    client.command(SYSID, 511, 33, 50_000)  # GLOBAL_POSITION_INT at 20 Hz
    client.recv("GLOBAL_POSITION_INT", 1.0)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 1.0:
        if client.recv("GLOBAL_POSITION_INT", 0.5) is not None:
            n += 1
    assert 14 <= n <= 26


def test_frame_sink_sees_every_frame():
    """The FrameSink hook gets each frame sent and each accepted frame received, decodable."""
    from mavstealth.model.frame_record import Direction
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    records = []
    vehicle = MavlinkVehicle(VehicleConfig(system_id=SYSID, port=0, name="uav-07"), frame_sink=records.append)
    items = square_mission(4)
    with SimServer([vehicle]):
        client = Client(vehicle.address[1])
        client.wait_heartbeat(SYSID)
        assert client.upload(SYSID, items).type == 0
        client.close()
    received = [r for r in records if r.direction is Direction.RECEIVED]
    sent = [r for r in records if r.direction is Direction.SENT]
    assert [r.fields["seq"] for r in received if r.msg_name == "MISSION_ITEM_INT"] == [0, 1, 2, 3]
    assert [r.fields["seq"] for r in sent if r.msg_name == "MISSION_REQUEST_INT"] == [0, 1, 2, 3]
    assert any(r.msg_name == "MISSION_ACK" and r.fields["type"] == 0 for r in sent)
    parser = mavlink.MAVLink(None)
    for r in records:
        assert r.vehicle == "uav-07" and r.time_ns > 0
        msg = parser.parse_buffer(r.raw)[0]
        assert msg.get_type() == r.msg_name and msg.get_msgId() == r.msg_id
        assert (msg.get_srcSystem() == SYSID) == (r.direction is Direction.SENT)


def test_garbage_and_nan_do_not_break_the_vehicle(served):
    """Random bytes, truncated frames and NaN/inf command parameters: refused, never a crash."""
    import random
    import socket

    vehicle, client = served
    rng = random.Random(5)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = client.mav.mission_count_encode(SYSID, 1, 3, 0).pack(client.mav)
    for n in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if n % 3 == 0:
            data = b"\xfd" + data  # looks like a MAVLink 2 start
        elif n % 3 == 1:
            data = frame[:rng.randrange(1, len(frame))]
        raw.sendto(data, ("127.0.0.1", vehicle.address[1]))
    raw.close()
    nan, inf = math.nan, math.inf
    table = [((400, (nan,)), 2), ((176, (nan, inf)), 2), ((300, (nan,)), 2), ((224, (inf,)), 2),
             ((512, (nan,)), 3), ((511, (33, nan)), 2), ((176, (1, nan, nan)), 2),
             ((400, (1, nan)), 0)]  # last: p2 NaN is "unset", the arm is valid
    for (command, params), expected in table:
        ack = client.command(SYSID, command, *params)
        assert ack is not None and ack.result == expected, (command, params, ack)
    assert vehicle.stats.handler_errors == 0, vehicle.stats.last_handler_error
    assert vehicle.stats.bad_datagrams > 0
    items = square_mission(4)
    assert client.upload(SYSID, items).type == 0 and client.download(SYSID) == items


def test_port_zero_binds_are_read_back():
    """Vehicles given port 0 bind free ports the OS picks; the server reports them while running."""
    from sim.mavlink.serve import FleetOptions, build_server

    with pytest.raises(ValueError, match="ports: 1 given for 2 vehicles"):
        build_server(FleetOptions(count=2), ports=[0], fly=False)
    server = build_server(FleetOptions(count=2, sysid_base=60), ports=[0, 0], fly=False)
    assert server.ports == [0, 0]  # not bound yet
    with server:
        ports = server.ports
        assert len(set(ports)) == 2 and all(p > 0 for p in ports)
        assert server.addresses == [("127.0.0.1", p) for p in ports] == [v.address for v in server.vehicles]
        for sysid, port in zip((60, 61), ports):
            client = Client(port)
            assert client.wait_heartbeat(sysid) is not None
            client.close()
    server.stop()  # after the end: a no-op (the wake-up pipe is closed)
