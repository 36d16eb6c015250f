"""Shared pieces of the upload tests: missions built directly, in-process sim vehicles, ports.

Ports of the upload tests lie in 21000-21999 (this engineer's range). Each test file has its
own block (``ports(block)``: vehicles from 21000 + 100 * block, proxies from 21500 + 100 * block)
so that files may run at the same time.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from mavstealth.model.mission_item import Autopilot, MavCmd, Mission, MissionItem  # noqa: E402

VEHICLE_PORT_BASE = 21000
PROXY_PORT_BASE = 21500


def ports(block: int) -> tuple[int, int]:
    """(first vehicle port, first proxy port) of a test file's block 0..4."""
    assert 0 <= block <= 4
    return VEHICLE_PORT_BASE + 100 * block, PROXY_PORT_BASE + 100 * block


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


def sim_vehicles(base_port: int, missions, previous=None, signing_key: bytes | None = None,
                 autopilot=None, request_style: str = "int", retry_timeout_s: float = 0.25):
    """Served sim vehicles (the sim engineer's ``sim.mavlink.endpoint``), one per mission.

    Vehicle k binds ``base_port + k`` with the mission's sysid; ``previous[k]`` (a Mission) is
    the mission it holds before the upload.
    """
    from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
    from sim.mavlink.mission_server import MissionServerConfig, RequestStyle
    from sim.mavlink.serve import SimServer

    vehicles = []
    for k, m in enumerate(missions):
        config = VehicleConfig(system_id=m.sysid, port=base_port + k, component_id=m.compid,
                               autopilot=autopilot or m.autopilot, signing_key=signing_key,
                               mission=MissionServerConfig(request_style=RequestStyle(request_style),
                                                           retry_timeout_s=retry_timeout_s),
                               home_lat_deg=m.home_lat_deg, home_lon_deg=m.home_lon_deg, name=m.name)
        items = previous[k].items if previous is not None else ()
        vehicles.append(MavlinkVehicle(config, items=items))
    return SimServer(vehicles)
