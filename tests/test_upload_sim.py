"""Uploads over real UDP sockets on loopback to the served sim vehicles, on both backends.

The vehicles are the sim engineer's ``sim.mavlink.endpoint.MavlinkVehicle`` in a
``sim.mavlink.serve.SimServer`` (one thread); each holds a previous mission before the upload.
"""

from __future__ import annotations

import json

import pytest

from faultproxy import FaultProxy, Route
from mavstealth.cli.main import main as cli_main
from mavstealth.mavlink.fleet import Fleet
from mavstealth.model.mission_item import Autopilot
from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet
from mavstealth.mavlink.verify import VerifyMode, compare
from upload_helpers import fleet_for, make_mission, sim_vehicles

BACKENDS = [Backend.PYMAVLINK, Backend.MAVSDK]


def holds(vehicle, mission) -> bool:
    return compare(mission.items, vehicle.missions.mission) == []


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
@pytest.mark.slow
def test_31_vehicles_upload_and_verify(backend):
    missions = [make_mission(i, 12) for i in range(31)]
    old = [make_mission(i, 3, salt=9) for i in range(31)]
    with sim_vehicles(missions, previous=old, block=True) as server:
        fleet = Fleet.from_pattern(f"udpout:127.0.0.1:{{{server.ports[0]}+i}}", missions)
        calls = []
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend),
                              progress=lambda *a: calls.append(a))
        assert report.ok, [r.error for r in report.failed]
        assert all(holds(v, m) for v, m in zip(server.vehicles, missions))
    assert [r.vehicle for r in report.results] == [m.name for m in missions]
    assert all(r.verified and r.uploaded and r.items == len(m.items)
               for r, m in zip(report.results, missions))
    assert all(r.verify_mode == "exact" and r.autopilot == "px4" for r in report.results)
    assert {c[0] for c in calls} == {m.name for m in missions}
    doc = json.loads(json.dumps(report.to_dict()))
    assert doc["ok"] and doc["vehicles_ok"] == 31 and doc["backend"] == backend.value


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
def test_two_vehicles_behind_one_link_get_their_own_missions(backend, tmp_path):
    """One router port that both vehicles hear: every frame reaches both (the MAVProxy#422 setup)."""
    missions = [make_mission(0, 6, sysid=11), make_mission(1, 9, sysid=12)]
    old = [make_mission(0, 2, sysid=11, salt=3), make_mission(1, 2, sysid=12, salt=3)]
    fleet_file = tmp_path / "fleet.toml"
    with sim_vehicles(missions, previous=old) as server, \
            FaultProxy([Route(0, tuple(server.ports))], seed=1) as proxy:
        (port,) = proxy.listen_ports
        fleet_file.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{port}"\n'
                                      for m in missions))
        fleet = Fleet.from_file(fleet_file, missions)
        assert len(fleet.links()) == 1
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend))
        assert report.ok, [r.error for r in report.failed]
        a, b = server.vehicles
        assert holds(a, missions[0]) and holds(b, missions[1])
        assert not holds(a, missions[1]) and not holds(b, missions[0])
        assert len(a.missions.mission) == len(missions[0].items) != len(b.missions.mission)


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT], ids=lambda a: a.value)
def test_start_arms_and_starts_all_together(autopilot, backend):
    missions = [make_mission(i, 4, autopilot=autopilot) for i in range(6)]
    with sim_vehicles(missions) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions(backend=backend, start=True))
        assert report.ok and all(r.started for r in report.results)
        assert all(v.armed and v.mission_running for v in server.vehicles)
    assert report.start_spread_s is not None and report.start_spread_s < 0.5


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
@pytest.mark.slow
def test_start_is_refused_for_all_when_one_vehicle_is_missing(backend):
    missions = [make_mission(i, 4) for i in range(3)]
    with sim_vehicles(missions[:2], block=True, silent=1) as server:  # no vehicle for uav-03
        fleet = Fleet.from_pattern(f"udpout:127.0.0.1:{{{server.ports[0]}+i}}", missions)
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend, start=True,
                                                             heartbeat_timeout_s=1.5))
        assert not report.ok
        assert [r.ok for r in report.results] == [False, False, False]
        assert "uav-03" in report.results[2].error
        assert not any(v.armed and v.mission_running for v in server.vehicles)


def test_ardupilot_flavour_with_legacy_requests():
    """An ArduPilot-like vehicle asking with MISSION_REQUEST gets MISSION_ITEM_INT and verifies."""
    missions = [make_mission(i, 5, autopilot=Autopilot.ARDUPILOT) for i in range(3)]
    with sim_vehicles(missions, request_style="legacy") as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions())
        assert report.ok, [r.error for r in report.failed]
        assert all(holds(v, m) for v, m in zip(server.vehicles, missions))
    assert all(r.autopilot == "ardupilot" and r.verify_mode == VerifyMode.ARDUPILOT.value
               for r in report.results)
    assert all(any("MISSION_REQUEST" in n for n in r.notes) for r in report.results)


def test_cli_upload_writes_json_and_exit_status(tmp_path, capsys):
    from mavstealth.io.mission_files import write_mission_dir

    missions = [make_mission(i, 4) for i in range(3)]
    write_mission_dir(tmp_path / "plan", missions)
    out = tmp_path / "result.json"
    with sim_vehicles(missions, block=True) as server:
        rc = cli_main(["upload", str(tmp_path / "plan"), "--endpoint",
                       f"udpout:127.0.0.1:{{{server.ports[0]}+i}}", "--json", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["ok"] and [v["vehicle"] for v in doc["vehicles"]] == ["uav-01", "uav-02", "uav-03"]
    text = capsys.readouterr().out
    assert "3/3 vehicles ok" in text and "uav-02" in text
    with sim_vehicles(missions[:1], block=True, silent=2) as server:
        rc = cli_main(["upload", str(tmp_path / "plan"), "--endpoint",
                       f"udpout:127.0.0.1:{{{server.ports[0]}+i}}", "--json", str(out),
                       "--heartbeat-timeout", "1", "--no-progress"])
    assert rc == 1
    doc = json.loads(out.read_text())
    assert not doc["ok"] and doc["vehicles_ok"] == 1
    assert "HEARTBEAT from sysid 2" in doc["vehicles"][1]["error"]


def test_cli_reports_bad_fleet_file_cleanly(tmp_path, capsys):
    from mavstealth.io.mission_files import write_mission_dir

    write_mission_dir(tmp_path / "plan", [make_mission(0, 2)])
    bad = tmp_path / "fleet.toml"
    bad.write_text('[[vehicle]]\nuav = "uav-01"\nconnection = "udpout:127.0.0.1"\n')
    rc = cli_main(["upload", str(tmp_path / "plan"), "--fleet", str(bad)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "fleet.toml" in err and "vehicle[0].connection" in err and "HOST:PORT" in err


@pytest.mark.parametrize("option, says", [("--endpoint", "--endpoint for uav-01 = '': must be a connection string"),
                                          ("--fleet", "fleet file")])
def test_cli_refuses_an_empty_endpoint_or_fleet(tmp_path, capsys, option, says):
    """An empty --endpoint/--fleet is a bad option (exit 2), not the default sim endpoints."""
    from mavstealth.io.mission_files import write_mission_dir

    write_mission_dir(tmp_path / "plan", [make_mission(0, 2)])
    rc = cli_main(["upload", str(tmp_path / "plan"), option, "", "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and says in err and "Traceback" not in err
