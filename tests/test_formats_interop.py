"""Issue 13, formats and interop: what other programs read from our files and connection strings.

- PX4 ``.waypoints`` carry a home line: QGroundControl and Mission Planner read line 0 as home,
  and took the take-off for it;
- ``.plan`` ``hoverSpeed`` is the scenario's cruise speed (was 5.0);
- connection strings: ``/dev/ttyACM0:115200`` (was the device ``/dev/ttyACM0:115200`` at 57600),
  ``udp://:14540``, ``udpbcast:``, ``mcast:`` as pymavlink spells them; MAVSDK refuses the two
  it lacks.
"""

from __future__ import annotations

import json

import pytest

from mavstealth.io.mission_files import parse_waypoints_text, plan_file_text, waypoints_text
from mavstealth.mavlink.fleet import ConnectionString, Transport
from mavstealth.model.errors import FleetError
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, Mission, MissionItem

PX4 = Mission(uav=0, sysid=1, autopilot=Autopilot.PX4, home_lat_deg=35.0, home_lon_deg=-117.0, home_alt_m=700.0,
              items=(MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, x=350000100, y=-1170000100, z=20.0),
                     MissionItem(seq=1, command=MavCmd.NAV_WAYPOINT, x=350001000, y=-1170001000, z=20.0),
                     MissionItem(seq=2, command=MavCmd.NAV_LAND, x=350001000, y=-1170001000, z=0.0)))


def qgc_wpl_items(text: str) -> list[list[str]]:
    """The mission items as QGroundControl's and Mission Planner's WPL 110 loaders see them:
    line 0 is home (QGC drops it when it is a NAV_WAYPOINT), the rest are the items."""
    rows = [line.split("\t") for line in text.splitlines()[1:] if line.strip()]
    assert rows[0][3] == str(int(MavCmd.NAV_WAYPOINT)), "line 0 must be home"
    return rows[1:]


def test_px4_waypoints_have_a_home_line_and_keep_the_takeoff():
    text = waypoints_text(PX4)
    home = text.splitlines()[1].split("\t")
    assert home[:4] == ["0", "0", str(int(MavFrame.GLOBAL)), str(int(MavCmd.NAV_WAYPOINT))]
    assert (float(home[8]), float(home[9]), float(home[10])) == (35.0, -117.0, 700.0)
    items = qgc_wpl_items(text)
    assert [int(r[3]) for r in items] == [MavCmd.NAV_TAKEOFF, MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND]
    assert [int(r[0]) for r in items] == [1, 2, 3]
    assert parse_waypoints_text(text, autopilot=Autopilot.PX4) == PX4.items


def test_px4_waypoints_through_mavwploader(tmp_path):
    from pymavlink import mavwp

    f = tmp_path / "uav-01.waypoints"
    f.write_text(waypoints_text(PX4))
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(f)) == len(PX4.items) + 1
    assert loader.wp(0).command == MavCmd.NAV_WAYPOINT and loader.wp(1).command == MavCmd.NAV_TAKEOFF


def test_px4_reader_refuses_a_file_without_home():
    from mavstealth.model.errors import MissionFileError

    old = "QGC WPL 110\n" + "\n".join(  # the layout written before: the take-off on line 0
        "\t".join([str(it.seq), str(it.current), "3", str(int(it.command)), "0", "0", "0", "0",
                   f"{it.x / 1e7:.8f}", f"{it.y / 1e7:.8f}", repr(it.z), "1"]) for it in PX4.items) + "\n"
    with pytest.raises(MissionFileError, match="home line"):
        parse_waypoints_text(old, "old.waypoints", autopilot=Autopilot.PX4)


def test_ardupilot_waypoints_unchanged():
    ap = Mission(uav=0, sysid=1, autopilot=Autopilot.ARDUPILOT, items=(
        MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=350000000, y=-1170000000, z=700.0),
        *(MissionItem(seq=it.seq + 1, command=it.command, current=it.current, x=it.x, y=it.y, z=it.z)
          for it in PX4.items)))
    text = waypoints_text(ap)
    assert len(text.splitlines()) == 1 + len(ap.items)
    assert parse_waypoints_text(text) == ap.items


def test_plan_hover_speed_is_the_cruise_speed(tmp_path, shipped_scenario):
    from missions_support import make_plan

    from mavstealth.io.mission_files import write_missions_for_plan

    assert json.loads(plan_file_text(PX4, cruise_speed_m_s=12.5))["mission"]["hoverSpeed"] == 12.5
    plan = make_plan(shipped_scenario, "E")
    write_missions_for_plan(tmp_path, plan, shipped_scenario)
    mission = json.loads((tmp_path / "missions" / "uav-01.plan").read_text())["mission"]
    assert mission["hoverSpeed"] == mission["cruiseSpeed"] == shipped_scenario.swarm.cruise_speed_m_s


@pytest.mark.parametrize("text, transport, where, baud_or_port", [
    ("/dev/ttyACM0:115200", Transport.SERIAL, "/dev/ttyACM0", 115200),
    ("/dev/ttyACM0,115200", Transport.SERIAL, "/dev/ttyACM0", 115200),
    ("/dev/ttyACM0", Transport.SERIAL, "/dev/ttyACM0", 57600),
    ("serial:/dev/ttyACM0:921600", Transport.SERIAL, "/dev/ttyACM0", 921600),
    ("serial:///dev/ttyACM0:115200", Transport.SERIAL, "/dev/ttyACM0", 115200),
    ("COM3:115200", Transport.SERIAL, "COM3", 115200),
    ("udp://:14540", Transport.UDPIN, "0.0.0.0", 14540),  # PX4 SITL's classic URL: listen
    ("udp://127.0.0.1:14540", Transport.UDPIN, "127.0.0.1", 14540),
    ("udpbcast:192.168.1.255:14550", Transport.UDPBCAST, "192.168.1.255", 14550),
    ("mcast:", Transport.MCAST, "239.255.145.50", 14550),
    ("mcast:14551", Transport.MCAST, "239.255.145.50", 14551),
    ("mcast:239.1.2.3:14552", Transport.MCAST, "239.1.2.3", 14552),
])
def test_connection_forms(text, transport, where, baud_or_port):
    c = ConnectionString.parse(text)
    assert c.transport is transport
    if transport is Transport.SERIAL:
        assert (c.device, c.baud) == (where, baud_or_port)
    else:
        assert (c.host, c.port) == (where, baud_or_port)
        assert c.pymavlink_device == f"{transport.value}:{where}:{baud_or_port}"
        assert ConnectionString.parse(str(c)) == c


@pytest.mark.parametrize("text", ["udpbcast:192.168.1.255:14550", "mcast:"])
def test_mavsdk_refuses_pymavlink_only_forms(text):
    with pytest.raises(FleetError, match="pymavlink"):
        ConnectionString.parse(text).mavsdk_url


@pytest.mark.parametrize("text, needle", [
    ("/dev/ttyACM0:0", "baud rate"),
    ("/dev/ttyACM0," + "9" * 5000, "baud rate"),
    ("udp://:", "port"),
    ("mcast:239.1.2.3:", "port"),
    ("udpbcast:", "HOST:PORT"),
])
def test_bad_connection_forms_say_what_is_wrong(text, needle):
    with pytest.raises(FleetError, match=needle):
        ConnectionString.parse(text)


def test_pymavlink_opens_a_udpbcast_connection():
    """pymavlink itself accepts the device string (it binds nothing for udpbcast)."""
    from pymavlink import mavutil

    c = ConnectionString.parse("udpbcast:127.255.255.255:14599")
    conn = mavutil.mavlink_connection(c.pymavlink_device)
    try:
        assert conn.broadcast
    finally:
        conn.close()


def test_zstandard_is_what_compresses_the_run_log(tmp_path):
    """``zstandard`` is declared for mcap: its writer imports it only if installed and refuses
    ZSTD chunks (the run log's default) without it. Kept for that, not imported by us."""
    import mcap.writer
    from mcap.reader import make_reader

    from mavstealth.runlog.messages import mission_messages
    from mavstealth.runlog.writer import RunLog

    assert mcap.writer.zstandard is not None
    with RunLog(tmp_path / "run.mcap") as log:
        log.write_run_metadata(command="test", argv=["test"])
        log.write_messages(mission_messages([PX4], log.now_ns()))
    with open(tmp_path / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}


def test_mavsdk_mission_planner_importer_prepends_home(tmp_path):
    """What docs/missions.md says: MAVSDK's Mission Planner importer puts a home item first,
    in front of the file's line 0 for ArduPilot, keeping our home line as item 0 for PX4."""
    import time

    from pymavlink.dialects.v20 import common as mav
    from mavsdk.component_type import ComponentType
    from mavsdk.mavsdk import Configuration, Mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection("raw://")

        class _Sink:
            def write(self, _b):
                pass

        for sysid, autopilot in ((1, mav.MAV_AUTOPILOT_ARDUPILOTMEGA), (2, mav.MAV_AUTOPILOT_PX4)):
            link = mav.MAVLink(_Sink(), srcSystem=sysid, srcComponent=1)
            sdk.pass_received_raw_bytes(bytes(link.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0).pack(link)))
        deadline = time.monotonic() + 3.0
        while len(sdk.get_systems()) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        systems = {s.get_system_id(): s for s in sdk.get_systems()}
        f = tmp_path / "uav-01.waypoints"
        f.write_text(waypoints_text(PX4))
        ours = [int(it.command) for it in PX4.items]
        got = {sid: [int(i.command) for i in MissionRaw(systems[sid]).import_mission_planner_mission(str(f)).mission_items]
               for sid in (1, 2)}
        assert got[2] == [MavCmd.NAV_WAYPOINT] + ours  # PX4: our home line kept as item 0
        assert got[1] == [MavCmd.NAV_WAYPOINT, MavCmd.NAV_WAYPOINT] + ours  # ArduPilot: one more in front
    finally:
        sdk.destroy()
