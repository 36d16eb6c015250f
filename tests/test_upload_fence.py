"""The geofence and the failsafes chosen for a swarm (issue 20 parts 1 and 2), over real UDP sockets.

Built missions (the missions stage: a fence and the failsafe table on every mission) go to
the built-in sim vehicles (`sim serve`'s MavlinkVehicle), which store MISSION_TYPE_FENCE and
serve it back; the read-back is parsed by pymavlink here, independently of the uploader.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import pytest

os.environ.setdefault("MAVLINK20", "1")

from paths import SHIPPED_SCENARIO  # noqa: E402
from upload_helpers import fleet_for, sim_vehicles  # noqa: E402

from mavstealth.missions.autopilot_params import FAILSAFES, check_safety, flight_params, mission_params  # noqa: E402
from mavstealth.model.geofence import MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # noqa: E402
from mavstealth.model.mission_item import MissionType  # noqa: E402


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(directory, missions) of a 2-cell plan of the shipped scenario, first 3 UAVs."""
    from missions_support import make_plan

    from mavstealth.io.mission_files import read_mission_dir, write_mission_dir
    from mavstealth.missions.build import build_missions
    from mavstealth.io.scenario_file import read_scenario

    scenario = read_scenario(SHIPPED_SCENARIO)
    report = build_missions(make_plan(scenario, "E"), scenario)
    d = tmp_path_factory.mktemp("fence")
    write_mission_dir(d, report.missions[:3])
    return d, read_mission_dir(d)


def _wanted(missions):
    return tuple((p.name, p.value) for p in mission_params(missions))


def test_every_planned_position_is_inside_the_fence_with_its_buffer(built):
    from mavstealth.missions.fence import planned_positions
    from mavstealth.physics.geodesy import local_delta_enu

    _d, missions = built
    fence = missions[0].fence
    assert fence is not None and all(m.fence == fence for m in missions)
    lat, lon, alt = planned_positions(missions)
    assert all(fence.contains(a, b) for a, b in zip(lat, lon))
    assert fence.alt_max_m > float(max(a for a in alt if a == a))
    # each planned position is at least buffer_m from every polygon edge (pymap3d's ENU, not the fence's frame)
    v = fence.vertices_e7
    pts = local_delta_enu([p[0] * 1e-7 for p in v], [p[1] * 1e-7 for p in v], 0.0, lat[0], lon[0], 0.0)[:, :2]
    own = local_delta_enu(lat, lon, 0.0, lat[0], lon[0], 0.0)[:, :2]
    import numpy as np

    worst = np.inf
    for k in range(len(pts)):
        a, b = pts[k], pts[(k + 1) % len(pts)]
        ab = b - a
        t = np.clip(((own - a) @ ab) / (ab @ ab), 0, 1)
        worst = min(worst, float(np.min(np.linalg.norm(own - (a + t[:, None] * ab), axis=1))))
    assert worst >= fence.buffer_m - 0.02  # 2 cm: deg*1e7 rounding of the vertices


def test_plan_file_carries_the_fence_in_qgc_format(built):
    d, missions = built
    doc = json.loads((d / "missions" / "uav-01.plan").read_text())
    fence = doc["geoFence"]
    assert fence["version"] == 2 and fence["circles"] == [] and len(fence["polygons"]) == 1
    poly = fence["polygons"][0]
    assert poly["inclusion"] is True
    assert [[round(a * 1e7), round(b * 1e7)] for a, b in poly["polygon"]] == [list(v) for v in missions[0].fence.vertices_e7]
    assert json.loads((d / "missions" / "uav-01.json").read_text())["metadata"]["failsafes"][0]["parameter"] == "FS_GCS_ENABLE"


def test_moved_plan_fence_is_refused(built, tmp_path):
    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.model.errors import MissionFileError

    d = tmp_path / "job"
    shutil.copytree(built[0], d)
    f = d / "missions" / "uav-02.plan"
    doc = json.loads(f.read_text())
    doc["geoFence"]["polygons"][0]["polygon"][0][0] += 1e-6
    f.write_text(json.dumps(doc))
    with pytest.raises(MissionFileError, match="uav-02.plan: geoFence differs"):
        read_mission_dir(d)


def _fence_read_back(port: int, sysid: int):
    """MISSION_TYPE_FENCE read back by a pymavlink client of our own (not the uploader)."""
    from sim_serve_helpers import Client

    gcs = Client(port)
    try:
        gcs.wait_heartbeat(sysid)
        gcs.mav.mission_request_list_send(sysid, 1, MissionType.FENCE)
        count = gcs.recv(["MISSION_COUNT"]).count
        items = []
        for seq in range(count):
            gcs.mav.mission_request_int_send(sysid, 1, seq, MissionType.FENCE)
            items.append(gcs.recv(["MISSION_ITEM_INT"]))
        gcs.mav.mission_ack_send(sysid, 1, 0, MissionType.FENCE)
        return items
    finally:
        gcs.close()


def test_fence_and_failsafes_uploaded_set_and_verified_on_sim_vehicles(built):
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet

    _d, missions = built
    with sim_vehicles(missions) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions(set_params=_wanted(missions)))
        assert report.ok, [r.error for r in report.failed]
        for v, m, port in zip(server.vehicles, missions, server.ports):
            got = _fence_read_back(port, m.sysid)
            assert [(it.command, it.x, it.y, int(it.param1)) for it in got] == [
                (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, a, b, len(m.fence.vertices_e7)) for a, b in m.fence.vertices_e7]
            assert v.params.values["FENCE_ENABLE"] == 1.0 and v.params.values["FS_EKF_ACTION"] == 2.0
            assert v.missions.mission  # the mission is still there, fence stored beside it
    for r in report.results:
        assert r.fence_items == len(missions[0].fence.vertices_e7) and r.verified and r.params_set
        assert any("geofence uploaded" in n for n in r.notes)


def test_defaults_are_refused_naming_each_failsafe(built):
    """ArduCopter's defaults (no --set-params): refused before any upload, each failsafe named."""
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet

    _d, missions = built
    flight = tuple((p.name, p.value) for p in flight_params(missions))  # the flight limits only
    with sim_vehicles(missions[:1]) as server:
        report = upload_fleet(missions[:1], fleet_for(missions[:1], server.ports), UploadOptions(set_params=flight))
        assert not server.vehicles[0].missions.mission  # nothing uploaded
    r = report.results[0]
    assert not r.ok and r.error_type == "VehicleLimits" and not r.uploaded
    for needle in ("FS_EKF_ACTION = 1 would fly it through the formation", "FENCE_ENABLE = 0",
                   "FS_THR_ENABLE = 1 without FS_OPTIONS bit 0", "FENCE_ACTION = 1 would fly it"):
        assert needle in r.error, r.error


@pytest.mark.parametrize("name, value, needle", [
    ("FS_EKF_ACTION", 1.0, "FS_EKF_ACTION = 1 would fly it through the formation on a EKF / GPS failsafe"),
    ("BATT_FS_LOW_ACT", 2.0, "BATT_FS_LOW_ACT = 2"),
    ("BATT_FS_CRT_ACT", 3.0, "BATT_FS_CRT_ACT = 3"),
    ("FENCE_ACTION", 0.0, "FENCE_ACTION = 0"),
    ("FENCE_TYPE", 7.0, "the circle bit (2)"),
    ("FENCE_ALT_MAX", 50.0, "FENCE_ALT_MAX = 50 m"),
    ("FS_OPTIONS", 16.0, "FS_THR_ENABLE = 1 without FS_OPTIONS bit 0"),
    # the earlier swarm value (27): the time-keeping's held segments are flown in GUIDED, where an RC
    # loss without bit 2 was an RTL on SITL (tests/sitl/test_sitl_failures.py)
    ("FS_OPTIONS", 27.0, "FS_THR_ENABLE = 1 without FS_OPTIONS bit 2 (continue in Guided"),
])
def test_check_safety_refuses_each_dangerous_value(built, name, value, needle):
    _d, missions = built
    good = dict(_wanted(missions))
    assert check_safety("uav-01", good, missions[0]) == []
    assert any(needle in line for line in check_safety("uav-01", {**good, name: value}, missions[0]))
    missing = {k: v for k, v in good.items() if k != name}
    assert any(f"{name} not read" in line for line in check_safety("uav-01", missing, missions[0]))


def test_failsafe_table_chooses_allowed_values():
    for f in FAILSAFES:
        assert not f.allowed or f.value in f.allowed, f
        assert f.why and f.action


def test_failed_fence_verify_restores_previous_fence_and_mission(built):
    """A vehicle that keeps a different fence than it was sent: verify fails, both are rolled back."""
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    import sim.mavlink.mission_server as ms

    _d, missions = built
    m = missions[0]
    old_fence = tuple(dataclasses.replace(it, x=it.x + 10) for it in m.fence.items())
    with sim_vehicles([m]) as server:
        v = server.vehicles[0]
        v.missions._fence = old_fence
        real_commit = ms.MissionServer._commit

        def forging_commit(self, up, now_s):
            out = real_commit(self, up, now_s)
            if up.mission_type == MissionType.FENCE and len(up.items) == len(m.fence.vertices_e7) and up.items[0].x == m.fence.vertices_e7[0][0]:
                self._fence = tuple(dataclasses.replace(it, y=it.y + 1) if it.seq == 2 else it for it in self._fence)
            return out

        ms.MissionServer._commit = forging_commit
        try:
            report = upload_fleet([m], fleet_for([m], server.ports), UploadOptions(set_params=_wanted([m])))
        finally:
            ms.MissionServer._commit = real_commit
        assert v.missions.fence == old_fence  # the previous fence is back
        assert v.missions.mission == ()  # and the previous (empty) mission
    r = report.results[0]
    assert not r.ok and r.verified is False and "geofence" in r.error and "item 2 y" in r.error
    assert r.restored is True
    assert any("previous fence (" in n and "restored" in n for n in r.notes)


def test_fence_uploaded_and_verified_through_mavsdk_geofence_plugin(built):
    from mavstealth.mavlink.upload import Backend, ParamCheck, UploadOptions, upload_fleet

    _d, missions = built
    with sim_vehicles(missions) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(backend=Backend.MAVSDK, param_check=ParamCheck.OFF))
        stored = [v.missions.fence for v in server.vehicles]
    assert report.ok, [r.error for r in report.failed]
    for m, fence_items, r in zip(missions, stored, report.results):
        assert [(it.command, it.x, it.y) for it in fence_items] == [
            (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, a, b) for a, b in m.fence.vertices_e7]
        assert r.fence_items == len(m.fence.vertices_e7) and any("geofence plugin" in n for n in r.notes)


def test_sim_serve_vehicle_enforces_its_fence():
    """`sim serve`'s vehicle flies north out of a 40 m fence it was sent over MAVLink: it reports
    the breach (STATUSTEXT) and brakes (LOITER) outside the polygon, short of its next waypoint."""
    import math

    from mavstealth.model.geofence import Geofence
    from mavstealth.model.mission_item import Autopilot
    from sim.mavlink.serve import FleetOptions, build_server

    from sim_serve_helpers import HOME, Client, flight_mission
    from waits import wait_sim_time

    lat0, lon0 = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
    d_lat, d_lon = 3600, 5300  # ~40 m either way
    fence = Geofence(((lat0 - d_lat, lon0 - d_lon), (lat0 - d_lat, lon0 + d_lon), (lat0 + d_lat, lon0 + d_lon),
                      (lat0 + d_lat, lon0 - d_lon)), alt_max_m=50.0, alt_min_m=0.0, buffer_m=0.0)
    server = build_server(FleetOptions(count=1, sysid_base=44, autopilot=Autopilot.ARDUPILOT, time_factor=20.0,
                                       home=HOME, telemetry_hz=10.0), ports=[0])
    vehicle = server.vehicles[0]
    with server:
        c = Client(server.ports[0])
        assert c.wait_heartbeat(44)
        assert c.upload(44, flight_mission(Autopilot.ARDUPILOT, legs=4)).type == 0
        items = fence.items()
        c.mav.mission_count_send(44, 1, len(items), MissionType.FENCE)
        while True:
            m = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 2.0, where=lambda m: c.for_me(m, 44))
            assert m is not None
            if m.get_type() == "MISSION_ACK":
                assert m.type == 0 and m.mission_type == MissionType.FENCE
                break
            c.send_item(44, items[m.seq])
        for name, value in (("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 5.0), ("FENCE_ACTION", 4.0)):
            c.mav.param_set_send(44, 1, name.encode(), value, 9)
            assert c.recv(["PARAM_VALUE"], 2.0, where=lambda m, n=name: m.param_id == n).param_value == value
        assert c.command(44, 400, 1).result == 0
        assert c.command(44, 176, 1, 3).result == 0  # AUTO
        breach = c.recv(["STATUSTEXT"], 10.0, where=lambda m: "Fence" in m.text)
        assert breach is not None and "polygon" in breach.text
        wait_sim_time(server, 3.0)  # braked to a stop
        a = vehicle.flight.state()
        wait_sim_time(server, 5.0)
        b = vehicle.flight.state()
    north_m = (b.lat_deg - HOME[0]) * 111_132.0
    assert 40.0 < north_m < 70.0, north_m  # out of the fence, short of the 3rd waypoint (~90 m north)
    assert math.hypot((b.lat_deg - a.lat_deg) * 111e3, (b.lon_deg - a.lon_deg) * 75e3) < 0.5  # holding
    assert vehicle.fence_breaches and "FENCE_ACTION 4" in vehicle.fence_breaches[0][1]
    assert not b.landed and b.alt_rel_m > 5


def test_cli_no_fence_uploads_the_mission_alone(built, tmp_path):
    from mavstealth.cli.main import main

    d, missions = built
    with sim_vehicles(missions) as server:
        fleet = tmp_path / "fleet.toml"
        fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                                 for m, p in zip(missions, server.ports)))
        common = [str(d), "--fleet", str(fleet), "--no-progress", "--set-params"]
        assert main(["upload", *common, "--no-fence", "--json", str(tmp_path / "a.json")]) == 0
        assert all(v.missions.mission and not v.missions.fence for v in server.vehicles)
        assert main(["upload", *common, "--json", str(tmp_path / "b.json")]) == 0
        assert all(len(v.missions.fence) == len(missions[0].fence.vertices_e7) for v in server.vehicles)
    assert [v["fence_items"] for v in json.loads((tmp_path / "a.json").read_text())["vehicles"]] == [None] * 3
    assert {v["fence_items"] for v in json.loads((tmp_path / "b.json").read_text())["vehicles"]} == {len(missions[0].fence.vertices_e7)}
