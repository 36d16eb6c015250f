"""Fleets of vehicles that all report the same sysid on their own connections: ids from the heartbeat.

ArduCopter's default ``MAV_SYSID`` is 1 for every vehicle; a fleet file's ``sysid = "auto"`` or
``upload --sysid-from-heartbeat`` takes each vehicle's ids from the autopilot heartbeat on its
connection (built-in sim vehicles here).
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from upload_helpers import fleet_for, make_mission, sim_vehicles

from mavstealth.mavlink.fleet import Fleet
from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet
from mavstealth.model.errors import FleetError
from mavstealth.model.mission_item import Autopilot


def _all_sysid_1(missions):
    return [dataclasses.replace(m, sysid=1) for m in missions]


@pytest.mark.slow
def test_sysid_from_heartbeat_uploads_a_fleet_that_all_says_sysid_1():
    missions = [make_mission(i, 4, autopilot=Autopilot.ARDUPILOT) for i in range(3)]
    assert [m.sysid for m in missions] == [1, 2, 3]
    with sim_vehicles(_all_sysid_1(missions), request_style="legacy") as server:
        plain = upload_fleet(missions, fleet_for(missions, server.ports),
                             UploadOptions(heartbeat_timeout_s=1.0))
        auto = upload_fleet(missions, fleet_for(missions, server.ports).with_sysid_from_heartbeat(),
                            UploadOptions())
        held = [v.missions.mission for v in server.vehicles]
    assert [r.ok for r in plain.results] == [True, False, False]
    assert "HEARTBEAT from sysid 2" in plain.results[1].error
    assert auto.ok, [r.error for r in auto.failed]
    assert [r.sysid for r in auto.results] == [1, 1, 1]
    assert all(any(n.startswith("sysid 1 (compid 1) from the heartbeat") for n in r.notes) for r in auto.results)
    for m, items in zip(missions, held):  # each vehicle got its own mission
        assert [it.x for it in items[1:]] == [it.x for it in m.items[1:]]


def test_fleet_file_sysid_auto(tmp_path):
    missions = [make_mission(i, 4, autopilot=Autopilot.ARDUPILOT) for i in range(2)]
    f = tmp_path / "fleet.toml"
    f.write_text('[[vehicle]]\nuav = 1\nconnection = "tcp:127.0.0.1:5760"\nsysid = "auto"\n'
                 '[[vehicle]]\nuav = 2\nconnection = "tcp:127.0.0.1:5770"\nsysid = 7\n')
    fleet = Fleet.from_file(f, missions)
    assert [(e.sysid_auto, e.sysid) for e in fleet.entries] == [(True, 1), (False, 7)]
    f.write_text('[[vehicle]]\nuav = 1\nconnection = "udpin:0.0.0.0:14550"\nsysid = "auto"\n'
                 '[[vehicle]]\nuav = 2\nconnection = "udpin:0.0.0.0:14550"\nsysid = 3\n')
    with pytest.raises(FleetError, match="needs a connection of its own"):
        Fleet.from_file(f, missions)
    with pytest.raises(FleetError, match="pymavlink"):
        upload_fleet(missions, fleet.with_sysid_from_heartbeat(), UploadOptions(backend=Backend.MAVSDK))


def test_cli_upload_sysid_from_heartbeat(tmp_path, capsys):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import write_mission_dir

    missions = [make_mission(i, 4) for i in range(2)]
    write_mission_dir(tmp_path / "plan", missions)
    with sim_vehicles(_all_sysid_1(missions), block=True) as server:
        rc = main(["upload", str(tmp_path / "plan"), "--endpoint", f"udpout:127.0.0.1:{{{server.ports[0]}+i}}",
                   "--sysid-from-heartbeat", "--json", str(tmp_path / "r.json"), "--no-progress"])
    assert rc == 0, capsys.readouterr()
    doc = json.loads((tmp_path / "r.json").read_text())
    assert [v["sysid"] for v in doc["vehicles"]] == [1, 1]


def test_sysid_from_heartbeat_on_a_link_with_two_autopilots_is_refused():
    """Behind one router port both vehicles heartbeat: the ids cannot be guessed, nothing is uploaded."""
    from faultproxy import FaultProxy, Route

    from mavstealth.mavlink.fleet import ConnectionString, FleetEntry

    missions = [make_mission(0, 4, sysid=11)]
    vehicles = [make_mission(0, 4, sysid=11), make_mission(1, 4, sysid=12)]
    with sim_vehicles(vehicles) as server, FaultProxy([Route(0, tuple(server.ports))], seed=1) as proxy:
        (port,) = proxy.listen_ports
        fleet = Fleet((FleetEntry("uav-01", ConnectionString.parse(f"udpout:127.0.0.1:{port}"), 11,
                                  sysid_auto=True),), source="tests")
        report = upload_fleet(missions, fleet, UploadOptions(heartbeat_timeout_s=3.0))
        assert len(server.vehicles[0].missions.mission) == 0
    (r,) = report.results
    assert not r.ok and "heartbeats of 2 autopilots (sysid 11, 12)" in r.error, r.error


def test_cli_record_needs_start_and_log(tmp_path, capsys):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import write_mission_dir

    write_mission_dir(tmp_path / "plan", [make_mission(0, 4)])
    assert main(["upload", str(tmp_path / "plan"), "--record", "10", "--no-progress"]) == 2
    assert "--record needs --start and --log" in capsys.readouterr().err
