"""Helpers of the sim-serve tests: a pymavlink client, small missions.

The vehicles bind port 0 and the tests read the bound ports back (``SimServer.ports``,
``MavlinkVehicle.address``); only a port that another program must bind by number (MAVSDK's
``udpin``, the ``sim serve`` subprocess) comes from :func:`unused_ports`.
"""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavstealth.model.mission_item import MavCmd, MissionItem  # noqa: E402


def unused_ports(count: int) -> list[int]:
    """``count`` distinct loopback UDP ports the OS handed out just now (bound to port 0, then
    released), for a program that must be told a port number before it binds it. Another
    process may take one in between: callers that can, retry on a bind error."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def unused_port_block(count: int) -> int:
    """First of ``count`` consecutive loopback UDP ports that were all free just now (for
    ``sim serve --base-port``, which binds BASE..BASE+count-1); same caveat as :func:`unused_ports`."""
    for _ in range(100):
        (first,) = unused_ports(1)
        if first + count - 1 > 65535:
            continue
        socks = []
        try:
            for port in range(first, first + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return first
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count} consecutive free UDP ports on 127.0.0.1")


def square_mission(n: int = 6, lat0_e7: int = 473_977_420, lon0_e7: int = 85_455_940) -> tuple[MissionItem, ...]:
    """Take-off, a few waypoints 20 m apart, a speed change: a small mission the sim can fly."""
    items = [MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, x=lat0_e7, y=lon0_e7, z=10.0)]
    items.append(MissionItem(seq=1, command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=5.0,
                             param3=-1.0))
    for k in range(2, n):
        items.append(MissionItem(seq=k, command=MavCmd.NAV_WAYPOINT, param2=1.0,
                                 x=lat0_e7 + 1800 * (k - 1), y=lon0_e7 + 900 * (k % 2), z=10.0 + k * 0.25))
    return tuple(items)


class Client:
    """A ground station over pymavlink (the independent peer of the vehicle)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 initial_timestamp: int | None = None, link_id: int = 1):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, initial_timestamp=initial_timestamp,
                                    link_id=link_id)
        self.mav = self.conn.mav
        self.sysid, self.compid = sysid, compid
        self.sent_frames: list[bytes] = []  # every frame as it left, for replay tests
        write = self.conn.write

        def recording_write(buf):
            self.sent_frames.append(bytes(buf))
            return write(buf)

        self.conn.write = recording_write

    def for_me(self, msg, source: int) -> bool:
        """From ``source`` and addressed to this client (as every GCS must check: MAVProxy#422)."""
        return (msg.get_srcSystem() == source and getattr(msg, "target_system", self.sysid) == self.sysid
                and getattr(msg, "target_component", self.compid) in (0, self.compid))

    def close(self) -> None:
        self.conn.close()

    def recv(self, types, timeout_s: float = 2.0, where=None):
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.conn.recv_match(type=types, blocking=True, timeout=left)
            if msg is None:
                return None
            if where is None or where(msg):
                return msg

    def pending(self, types, source: int) -> list:
        """Messages of ``types`` from ``source`` to this client already received (no waiting)."""
        got = []
        while (msg := self.conn.recv_match(type=types, blocking=False)) is not None:
            if self.for_me(msg, source):
                got.append(msg)
        return got

    def round_trip(self, target: int) -> None:
        """A command and its COMMAND_ACK: afterwards the vehicle (one socket, frames handled in
        order, answers sent at once) has handled every frame anyone sent it before, and every
        answer it gave them is in their sockets."""
        assert self.command(target, 512, 148) is not None, "REQUEST_MESSAGE got no COMMAND_ACK"

    def wait_heartbeat(self, sysid: int, timeout_s: float = 3.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.mav.heartbeat_send(6, 8, 0, 0, 0)
            hb = self.recv("HEARTBEAT", 0.3, where=lambda m: m.get_srcSystem() == sysid)
            if hb is not None:
                return hb
        return None

    def send_item(self, target: int, item: MissionItem) -> None:
        self.mav.mission_item_int_send(target, 1, item.seq, item.frame, item.command, item.current,
                                       item.autocontinue, item.param1, item.param2, item.param3,
                                       item.param4, item.x, item.y, item.z, item.mission_type)

    def upload(self, target: int, items, timeout_s: float = 3.0, stop_after: int | None = None,
               mutate=None):
        """Upload ``items``; returns the MISSION_ACK (or None). ``stop_after`` sends only that many
        items and then goes silent (a truncated upload); ``mutate(item)`` alters items on the way."""
        self.mav.mission_count_send(target, 1, len(items), 0)
        sent = 0
        while True:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout_s,
                            where=lambda m: self.for_me(m, target))
            if msg is None or msg.get_type() == "MISSION_ACK":
                return msg
            if stop_after is not None and sent >= stop_after:
                return None
            item = items[msg.seq]
            self.send_item(target, mutate(item) if mutate else item)
            sent += 1

    def download(self, target: int, timeout_s: float = 2.0, legacy: bool = False):
        """Download the mission; returns a tuple of MissionItem or None on timeout."""
        self.mav.mission_request_list_send(target, 1, 0)
        count = self.recv("MISSION_COUNT", timeout_s, where=lambda m: self.for_me(m, target))
        if count is None:
            return None
        items = []
        for seq in range(count.count):
            if legacy:
                self.mav.mission_request_send(target, 1, seq, 0)
            else:
                self.mav.mission_request_int_send(target, 1, seq, 0)
            msg = self.recv("MISSION_ITEM_INT", timeout_s,
                            where=lambda m: self.for_me(m, target) and m.seq == seq)
            if msg is None:
                return None
            items.append(MissionItem(seq=msg.seq, command=msg.command, frame=msg.frame, current=msg.current,
                                     autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
                                     param3=msg.param3, param4=msg.param4, x=msg.x, y=msg.y, z=msg.z,
                                     mission_type=msg.mission_type))
        self.mav.mission_ack_send(target, 1, 0, 0)
        return tuple(items)

    def command(self, target: int, command: int, *params: float, timeout_s: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target, 1, command, 0, *p)
        return self.recv("COMMAND_ACK", timeout_s,
                         where=lambda m: self.for_me(m, target) and m.command == command)


HOME = (47.397742, 8.545594, 488.0)


def flight_mission(autopilot, legs: int = 3, leg_e7: int = 2700, speed_m_s: float = 8.0,
                   home=HOME) -> tuple[MissionItem, ...]:
    """A mission to fly: (ArduPilot home placeholder), take-off to 10 m, speed, ``legs`` waypoints
    about 30 m apart heading north, land. Position items at seq: see ``position_seqs``."""
    from mavstealth.model.mission_item import Autopilot

    lat0, lon0 = round(home[0] * 1e7), round(home[1] * 1e7)
    items: list[MissionItem] = []

    def add(**kw):
        items.append(MissionItem(seq=len(items), **kw))

    if autopilot is Autopilot.ARDUPILOT:
        add(command=MavCmd.NAV_WAYPOINT, frame=5, x=lat0, y=lon0, z=home[2])  # home placeholder (AMSL)
    add(command=MavCmd.NAV_TAKEOFF, current=1, x=lat0, y=lon0, z=10.0)
    add(command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=speed_m_s, param3=-1.0)
    for k in range(1, legs + 1):
        add(command=MavCmd.NAV_WAYPOINT, param2=1.0, x=lat0 + leg_e7 * k, y=lon0, z=10.0)
    add(command=MavCmd.NAV_LAND, x=lat0 + leg_e7 * legs, y=lon0, z=0.0)
    return tuple(items)


def position_seqs(items) -> list[int]:
    return [i.seq for i in items if i.command in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND)
            and not (i.seq == 0 and i.frame == 5)]
