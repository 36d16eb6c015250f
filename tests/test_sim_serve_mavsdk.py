"""Served sim vehicles with MAVSDK (4.x, native) as the independent ground station."""

from __future__ import annotations

import asyncio

import pytest

from mavstealth.model.mission_item import Autopilot
from sim.mavlink.endpoint import FlightMode, MavlinkVehicle, VehicleConfig
from sim.mavlink.serve import FleetOptions, SimServer, build_server

from sim_serve_helpers import HOME, flight_mission, position_seqs, square_mission, unused_ports
from waits import wait_until

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem as RawItem  # noqa: E402

FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4",
          "x", "y", "z", "mission_type")


def to_raw(item) -> RawItem:
    return RawItem(**{f: int(getattr(item, f)) if f not in ("param1", "param2", "param3", "param4", "z")
                      else float(getattr(item, f)) for f in FIELDS})


def as_tuple(item) -> tuple:
    return tuple(getattr(item, f) for f in FIELDS)


async def _connect(url: str):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(url)
    system = await m.first_autopilot(timeout_s=5)
    assert system is not None, f"MAVSDK found no autopilot on {url}"
    return m, system


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", list(Autopilot), ids=[a.value for a in Autopilot])
@pytest.mark.parametrize("mode", ["udpout", "udpin"])
def test_mavsdk_upload_download_start_fly(autopilot, mode):
    """MAVSDK uploads, downloads back identical, arms, starts; its telemetry sees the flight."""
    # udpin: MAVSDK binds the port the vehicle sends to, so it must be named before it exists
    (gcs_port,) = unused_ports(1) if mode == "udpin" else (None,)
    server = build_server(FleetOptions(count=1, sysid_base=4, autopilot=autopilot,
                                       time_factor=20.0, home=HOME, telemetry_hz=10.0,
                                       gcs_address=("127.0.0.1", gcs_port) if mode == "udpin" else None),
                          ports=[0])
    vehicle = server.vehicles[0]
    items = flight_mission(autopilot)

    async def scenario():
        url = f"udpout://127.0.0.1:{server.ports[0]}" if mode == "udpout" else f"udpin://127.0.0.1:{gcs_port}"
        m, system = await _connect(url)
        try:
            assert await system.get_system_id() == 4
            raw = MissionRawAsync(system)
            await raw.upload_mission([to_raw(i) for i in items])
            assert vehicle.missions.mission == items
            back = await raw.download_mission()
            assert [as_tuple(i) for i in back] == [as_tuple(i) for i in items]
            await ActionAsync(system).arm()
            await raw.start_mission()
            assert vehicle.armed and vehicle.mode is FlightMode.MISSION
            tel = TelemetryAsync(system)
            max_alt_m = 0.0
            north_m = 0.0
            async for pos in tel.subscribe_position():
                max_alt_m = max(max_alt_m, pos.relative_altitude_m)
                north_m = max(north_m, (pos.latitude_deg - HOME[0]) * 111_320)
                if north_m > 40:
                    break
            assert max_alt_m > 9.0
            async for in_air in tel.subscribe_in_air():
                assert in_air
                break
            async for progress in raw.subscribe_mission_progress():
                if progress.current >= items[-1].seq:
                    break
        finally:
            m.destroy()

    with server:
        asyncio.run(asyncio.wait_for(scenario(), 45))
        wait_until(lambda: not vehicle.armed, 10.0, "disarmed after landing")
    assert vehicle.reached == position_seqs(items)
    assert not vehicle.armed and vehicle.flight.state().landed


@pytest.mark.parametrize("autopilot", list(Autopilot), ids=[a.value for a in Autopilot])
def test_mavsdk_clear_and_set_current(autopilot):
    """PX4: MAVSDK clears with MISSION_CLEAR_ALL. ArduPilot: MAVSDK uploads a lone placeholder
    home item instead (seq 0 is home there), which the vehicle then holds."""
    vehicle = MavlinkVehicle(VehicleConfig(system_id=5, port=0, autopilot=autopilot))
    items = square_mission(6)

    async def scenario():
        m, system = await _connect(f"udpout://127.0.0.1:{vehicle.address[1]}")
        try:
            raw = MissionRawAsync(system)
            await raw.upload_mission([to_raw(i) for i in items])
            await raw.set_current_mission_item(3)
            assert vehicle.missions.current_seq == 3
            await raw.clear_mission()
            left = [as_tuple(i) for i in await raw.download_mission()]
            assert left == [as_tuple(i) for i in vehicle.missions.mission]
            if autopilot is Autopilot.PX4:
                assert left == []
            else:
                assert len(left) == 1 and left[0][:3] == (0, 3, 16) and left[0][9:11] == (0, 0)
        finally:
            m.destroy()

    with SimServer([vehicle]):
        asyncio.run(asyncio.wait_for(scenario(), 30))
