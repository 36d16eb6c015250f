"""Shared pieces of the upload tests: missions built directly, in-process sim vehicles, fleets.

Ports: the sim vehicles bind port 0 and the tests read the bound ports back
(``server.ports``), so test files and test runs never clash; ``fleet_for`` names them.
"""

from __future__ import annotations

import contextlib
import os
import socket

os.environ.setdefault("MAVLINK20", "1")

from mavstealth.mavlink.fleet import DEFAULT_COMPID, ConnectionString, Fleet, FleetEntry  # noqa: E402
from mavstealth.model.errors import LinkError  # noqa: E402
from mavstealth.model.mission_item import Autopilot, MavCmd, Mission, MissionItem  # noqa: E402

BLOCK_TRIES = 5


def fleet_for(missions, ports) -> Fleet:
    """One ``udpout:127.0.0.1:PORT`` entry per mission (its sysid), as ``Fleet.from_pattern`` makes."""
    return Fleet(tuple(FleetEntry(m.name, ConnectionString.parse(f"udpout:127.0.0.1:{p}"), m.sysid, DEFAULT_COMPID)
                       for m, p in zip(missions, ports, strict=True)), source="tests")


def make_mission(uav: int, n_waypoints: int = 8, sysid: int | None = None,
                 autopilot: Autopilot = Autopilot.PX4, lat0_e7: int = 473_977_420,
                 lon0_e7: int = 85_455_940, salt: int = 0) -> Mission:
    """A realistic mission: (home), take-off, speed, waypoints, delay, land; distinct per uav/salt."""
    items: list[MissionItem] = []

    def add(**kw):
        items.append(MissionItem(seq=len(items), **kw))

    if autopilot is Autopilot.ARDUPILOT:
        add(command=MavCmd.NAV_WAYPOINT, frame=0, current=1, x=lat0_e7, y=lon0_e7, z=0.0)  # home
    add(command=MavCmd.NAV_TAKEOFF, current=0 if items else 1, x=lat0_e7 + 37 * uav,
        y=lon0_e7 + 53 * uav, z=20.0 + 0.125 * uav)
    add(command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=5.0 + 0.01 * uav + 0.001 * salt,
        param3=-1.0)
    for k in range(n_waypoints):
        add(command=MavCmd.NAV_WAYPOINT, param1=0.0, param2=0.5,
            x=lat0_e7 + 1000 * k + 37 * uav + salt, y=lon0_e7 + 700 * k + 53 * uav - salt,
            z=30.0 + 0.03 * k + 0.125 * uav)
    add(command=MavCmd.NAV_DELAY, frame=2, param1=-1.0, param2=10.0, param3=20.0, param4=30.0 + uav % 20)
    add(command=MavCmd.NAV_LAND, x=lat0_e7 + 37 * uav, y=lon0_e7 + 53 * uav, z=0.0)
    return Mission(uav=uav, sysid=sysid if sysid is not None else uav + 1, autopilot=autopilot,
                   items=tuple(items), home_lat_deg=lat0_e7 * 1e-7, home_lon_deg=lon0_e7 * 1e-7)


def _vehicles(ports, missions, previous, signing_key, autopilot, request_style, retry_timeout_s):
    from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
    from sim.mavlink.mission_server import MissionServerConfig, RequestStyle

    vehicles = []
    for k, (m, port) in enumerate(zip(missions, ports)):
        config = VehicleConfig(system_id=m.sysid, port=port, component_id=m.compid,
                               autopilot=autopilot or m.autopilot, signing_key=signing_key,
                               mission=MissionServerConfig(request_style=RequestStyle(request_style),
                                                           retry_timeout_s=retry_timeout_s),
                               home_lat_deg=m.home_lat_deg, home_lon_deg=m.home_lon_deg, name=m.name)
        items = previous[k].items if previous is not None else ()
        vehicles.append(MavlinkVehicle(config, items=items))
    return vehicles


@contextlib.contextmanager
def sim_vehicles(missions, previous=None, signing_key: bytes | None = None, autopilot=None,
                 request_style: str = "int", retry_timeout_s: float = 0.25, block: bool = False,
                 silent: int = 0):
    """Served sim vehicles (the sim engineer's ``sim.mavlink.endpoint``), one per mission, running.

    Vehicle k has the mission's sysid and holds ``previous[k]`` (a Mission) before the upload.
    Each binds port 0 (``server.ports``), or with ``block`` port ``server.ports[0] + k`` of a
    block of consecutive ports (for ``{BASE+i}`` patterns), followed by ``silent`` ports held by
    sockets that never answer (vehicles that are missing). If another process took a port of
    the block first, the bind fails and another block is tried; once bound, every port stays
    held until the end of the ``with``.
    """
    from sim.mavlink.serve import SimServer

    from sim_serve_helpers import unused_port_block

    assert block or not silent
    for _ in range(BLOCK_TRIES):
        base = unused_port_block(len(missions) + silent) if block else 0
        ports = [base + k if block else 0 for k in range(len(missions))]
        quiet: list[socket.socket] = []
        server = SimServer(_vehicles(ports, missions, previous, signing_key, autopilot, request_style,
                                     retry_timeout_s))
        try:
            server.start()
            for port in range(base + len(missions), base + len(missions) + silent):
                quiet.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                quiet[-1].bind(("127.0.0.1", port))
        except (LinkError, OSError) as exc:
            server.stop()
            server.join()
            for q in quiet:
                q.close()
            if not block:
                raise
            error = exc
            continue
        try:
            yield server
        finally:
            server.stop()
            server.join()
            for q in quiet:
                q.close()
        return
    raise AssertionError(f"no free block of {len(missions) + silent} ports in {BLOCK_TRIES} tries: {error}")
