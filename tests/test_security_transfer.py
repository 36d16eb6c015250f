"""Forged items and foreign cancels (issue 13, security 2, vehicle side): a sim vehicle binds an
upload to the sender's address as well as its ids, so a second client with the same ids on
another port can neither inject items, restart, cancel nor clear a running upload, and the
transfer's replies go to its owner's address only."""

from __future__ import annotations

import os
import threading
from dataclasses import replace

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavstealth.model.mission_item import MissionItem  # noqa: E402
from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig  # noqa: E402
from sim.mavlink.mission_server import (  # noqa: E402
    MissionCleared, MissionCommitted, MissionResult, MissionServer, Send, UploadFailed,
)
from sim.mavlink.serve import SimServer  # noqa: E402

from sim_serve_helpers import Client, square_mission  # noqa: E402

VEHICLE = 3
HONEST, FORGER = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def _msg(name: str, **fields):
    """A decoded frame from 255/190 (the ids both clients use)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    raw = getattr(mav, name.lower() + "_encode")(**fields).pack(mav)
    return mavlink.MAVLink(None).parse_buffer(raw)[0]


def _item_msg(item: MissionItem):
    return _msg("MISSION_ITEM_INT", target_system=VEHICLE, target_component=1, seq=item.seq, frame=item.frame,
                command=item.command, current=item.current, autocontinue=item.autocontinue,
                param1=item.param1, param2=item.param2, param3=item.param3, param4=item.param4,
                x=item.x, y=item.y, z=item.z, mission_type=item.mission_type)


def _forged(item: MissionItem) -> MissionItem:
    return replace(item, x=-item.x) if item.command != 178 else item


def _acks(out):
    return [(o.fields["type"], o.to.address) for o in out if isinstance(o, Send) and o.msg_name == "MISSION_ACK"]


# (what the forger sends during the honest upload, what it must get back)
FORGERIES = [
    ("item", lambda items: _item_msg(_forged(items[1])), []),
    ("count", lambda items: _msg("MISSION_COUNT", target_system=VEHICLE, target_component=1, count=3,
                                 mission_type=0), [(MissionResult.DENIED, FORGER)]),
    ("same count", lambda items: _msg("MISSION_COUNT", target_system=VEHICLE, target_component=1,
                                      count=len(items), mission_type=0), [(MissionResult.DENIED, FORGER)]),
    ("clear all", lambda items: _msg("MISSION_CLEAR_ALL", target_system=VEHICLE, target_component=1,
                                     mission_type=0), [(MissionResult.DENIED, FORGER)]),
    ("cancel ack", lambda items: _msg("MISSION_ACK", target_system=VEHICLE, target_component=1, type=15,
                                      mission_type=0), []),
]


@pytest.mark.parametrize("name,forgery,answer", FORGERIES, ids=[f[0] for f in FORGERIES])
def test_another_address_cannot_touch_a_running_upload(name, forgery, answer):
    old, new = square_mission(3, lat0_e7=100_000_000), square_mission(5)
    server = MissionServer(VEHICLE, items=old)
    out = server.handle(_msg("MISSION_COUNT", target_system=VEHICLE, target_component=1, count=len(new),
                             mission_type=0), 0.0, address=HONEST)
    assert [o.to.address for o in out if isinstance(o, Send)] == [HONEST]
    t = 0.0
    for item in new:
        t += 0.01
        forged = server.handle(forgery(new), t, address=FORGER)
        assert _acks(forged) == answer, name
        assert not any(isinstance(o, (MissionCommitted, MissionCleared, UploadFailed)) for o in forged)
        assert server.mission == old and server.upload_in_progress
        out = server.handle(_item_msg(item), t, address=HONEST)
    assert _acks(out) == [(MissionResult.ACCEPTED, HONEST)]
    assert server.mission == new


def test_the_owner_may_still_clear_its_own_upload():
    server = MissionServer(VEHICLE, items=square_mission(3))
    server.handle(_msg("MISSION_COUNT", target_system=VEHICLE, target_component=1, count=4, mission_type=0), 0.0,
                  address=HONEST)
    out = server.handle(_msg("MISSION_CLEAR_ALL", target_system=VEHICLE, target_component=1, mission_type=0),
                        0.1, address=HONEST)
    assert (MissionResult.OPERATION_CANCELLED, HONEST) in _acks(out) and server.mission == ()
    # and once no upload runs, anyone (authenticated) may clear
    server2 = MissionServer(VEHICLE, items=square_mission(3))
    out = server2.handle(_msg("MISSION_CLEAR_ALL", target_system=VEHICLE, target_component=1, mission_type=0),
                         0.0, address=FORGER)
    assert _acks(out) == [(MissionResult.ACCEPTED, FORGER)] and server2.mission == ()


def test_forger_on_another_port_injects_nothing_over_udp():
    """The issue's attack: a second client with ids 255/190 answers every item request it hears
    with a forged item, and sends MISSION_CLEAR_ALL. The honest upload commits exactly its items."""
    old = square_mission(3, lat0_e7=100_000_000)
    vehicle = MavlinkVehicle(VehicleConfig(system_id=VEHICLE, port=0), items=old)
    new = square_mission(40)
    with SimServer([vehicle]):
        honest = Client(vehicle.address[1])
        forger = Client(vehicle.address[1])
        assert honest.wait_heartbeat(VEHICLE) is not None and forger.wait_heartbeat(VEHICLE) is not None
        stop = threading.Event()
        heard = []

        def forge():
            forger.mav.mission_clear_all_send(VEHICLE, 1, 0)
            while not stop.is_set():
                msg = forger.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 0.05)
                if msg is not None:
                    heard.append(msg.get_type())
                    if msg.get_type() != "MISSION_ACK":
                        forger.send_item(VEHICLE, _forged(new[msg.seq]))
                for seq in range(1, 4):  # and blind guesses at the next requests
                    forger.send_item(VEHICLE, _forged(new[seq]))

        thread = threading.Thread(target=forge, daemon=True)
        thread.start()
        ack = honest.upload(VEHICLE, new, timeout_s=3.0)
        stop.set()
        thread.join(5.0)
        assert ack is not None and ack.type == MissionResult.ACCEPTED
        assert vehicle.missions.mission == new
        assert honest.download(VEHICLE) == new
        assert "MISSION_REQUEST_INT" not in heard  # the honest transfer's requests went to its owner only
        honest.close()
        forger.close()
