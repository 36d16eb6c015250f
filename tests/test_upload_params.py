"""The flight parameters a mission depends on: read before the upload, refused when short, --set-params.

Against the built-in sim vehicles (``sim.mavlink.param_server``), which answer PARAM_REQUEST_READ
and PARAM_SET by ArduCopter 4.8 name consistently with their ``VehicleParams``.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from upload_helpers import fleet_for, make_mission, sim_vehicles

from mavstealth.mavlink.upload import ParamCheck, UploadOptions, upload_fleet
from mavstealth.missions.autopilot_params import (check_limits, mission_limits, mission_params,
                                                   speed_cap_m_s)
from mavstealth.model.mission_item import Autopilot, MavCmd
from sim.core.navigator import ArduCopterParams, Navigator
from sim.core.params import VehicleParams
from sim.mavlink.param_server import vehicle_parameters


def fast_climbing_mission(uav: int, speed_m_s: float = 15.9, climb_m: float = 80.0, leg_s: float = 20.0):
    """``make_mission`` with a fast DO_CHANGE_SPEED and a timed climb from the take-off to the first waypoint."""
    m = make_mission(uav, 5, autopilot=Autopilot.ARDUPILOT)
    items = list(m.items)
    speed_seq = next(it.seq for it in items if int(it.command) == int(MavCmd.DO_CHANGE_SPEED))
    items[speed_seq] = dataclasses.replace(items[speed_seq], param2=speed_m_s)
    takeoff = next(it for it in items if int(it.command) == int(MavCmd.NAV_TAKEOFF))
    first = items[speed_seq + 1]
    items[speed_seq + 1] = dataclasses.replace(first, z=takeoff.z + climb_m)
    items[0] = dataclasses.replace(items[0], current=0, frame=5)  # as a .plan file has home
    items[1] = dataclasses.replace(items[1], current=1)
    return dataclasses.replace(m, items=tuple(items), leg_times_s=(leg_s,),
                               metadata={"waypoint_seqs": [takeoff.seq, speed_seq + 1]})


# (parameter values, expected refusal fragments); the mission: 15.9 m/s, 80 m climb in 20 s
LIMIT_CASES = [
    ({"ATC_ANGLE_MAX": 30.0, "WP_SPD_UP": 5.0, "WP_SPD_DN": 1.5},
     ["uav-02: ATC_ANGLE_MAX = 30 deg caps the speed near 10.4 m/s, the mission commands 15.9 m/s"]),
    ({"ATC_ANGLE_MAX": 48.0, "WP_SPD_UP": 2.5, "WP_SPD_DN": 1.5},
     ["uav-02: WP_SPD_UP = 2.5 m/s caps the climb, the mission needs a climb of 4.00 m/s"]),
    ({"ATC_ANGLE_MAX": 45.0, "WP_SPD_UP": 2.5},
     ["ATC_ANGLE_MAX = 45 deg caps the speed near 15.0 m/s", "WP_SPD_UP = 2.5 m/s"]),
    ({"ATC_ANGLE_MAX": 48.0, "WP_SPD_UP": 4.0}, []),
    ({"WP_SPD_UP": 4.0}, ["ATC_ANGLE_MAX not read"]),
]


@pytest.mark.parametrize("values, says", LIMIT_CASES)
def test_check_limits_names_parameter_value_and_need(values, says):
    m = fast_climbing_mission(1)
    refusals = check_limits(m.name, values, mission_limits([m]))
    assert len(refusals) == len(says), refusals
    for fragment, text in zip(says, refusals):
        assert fragment in text


def test_derived_parameters_pass_their_own_check():
    """What --set-params writes (mission_params, with margins) always passes the check (no margin)."""
    ms = [fast_climbing_mission(i, speed_m_s=12.0 + i, climb_m=40.0 + 10 * i) for i in range(3)]
    values = {p.name: p.value for p in mission_params(ms)}
    assert check_limits("uav-xx", values, mission_limits(ms)) == []
    assert speed_cap_m_s(values["ATC_ANGLE_MAX"]) >= 14.0


def test_sim_vehicle_parameters_follow_vehicle_params():
    ideal = vehicle_parameters(VehicleParams(climb_speed_m_s=4.5, max_horizontal_speed_m_s=15.0), 7)
    assert ideal["WP_SPD_UP"] == 4.5 and ideal["MAV_SYSID"] == 7
    assert speed_cap_m_s(ideal["ATC_ANGLE_MAX"]) == pytest.approx(15.0, abs=1e-4)
    nav = VehicleParams(navigator=Navigator.ARDUCOPTER, arducopter=ArduCopterParams(angle_max_deg=42.0))
    assert vehicle_parameters(nav)["ATC_ANGLE_MAX"] == 42.0
    assert vehicle_parameters(nav)["WP_JERK"] == ArduCopterParams().wp_jerk_m_s3


def _with_values(server, **values):
    for v in server.vehicles:
        v.params.values.update({k: float(x) for k, x in values.items()})


def test_upload_refuses_a_mission_the_vehicle_cannot_fly_and_leaves_it_untouched():
    missions = [fast_climbing_mission(i) for i in range(2)]
    with sim_vehicles(missions, request_style="legacy") as server:
        _with_values(server, ATC_ANGLE_MAX=30, WP_SPD_UP=5)
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions())
        assert not report.ok
        for r in report.results:
            assert r.error_type == "VehicleLimits"
            assert f"{r.vehicle}: ATC_ANGLE_MAX = 30 deg caps the speed near 10.4 m/s" in r.error
            assert not r.uploaded
            assert dict(r.params)["ATC_ANGLE_MAX"] == 30.0
        assert all(len(v.missions.mission) <= 1 for v in server.vehicles)  # nothing uploaded
        # the same vehicles, check off: uploaded as before
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions(param_check=ParamCheck.OFF))
        assert report.ok, [r.error for r in report.failed]


def test_set_params_writes_verifies_and_then_passes():
    missions = [fast_climbing_mission(i) for i in range(2)]
    wanted = tuple((p.name, p.value) for p in mission_params(missions))
    with sim_vehicles(missions, request_style="legacy") as server:
        _with_values(server, ATC_ANGLE_MAX=30, WP_SPD_UP=2.5)
        report = upload_fleet(missions, fleet_for(missions, server.ports), UploadOptions(set_params=wanted))
        assert report.ok, [r.error for r in report.failed]
        for v in server.vehicles:
            for name, value in wanted:
                assert v.params.values[name] == pytest.approx(value)
    for r in report.results:
        assert r.params_set is True and r.verified
        assert dict(r.params)["ATC_ANGLE_MAX"] == dict(wanted)["ATC_ANGLE_MAX"]
        assert any(n.startswith("set ATC_ANGLE_MAX") for n in r.notes)
    assert report.to_dict()["vehicles"][0]["params"]["WP_SPD_UP"] == dict(wanted)["WP_SPD_UP"]


def test_set_params_of_an_unknown_name_fails_the_vehicle():
    missions = [fast_climbing_mission(0)]
    with sim_vehicles(missions) as server:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(set_params=(("NO_SUCH_PARAM", 1.0),),
                                            timing=dataclasses.replace(UploadOptions().timing, ack_timeout_s=0.2,
                                                                       retries=1)))
    r = report.results[0]
    assert not r.ok and r.params_set is False and "NO_SUCH_PARAM" in r.error


def test_cli_upload_set_params_and_refusal(tmp_path, capsys):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import write_mission_dir

    missions = [fast_climbing_mission(i) for i in range(2)]
    write_mission_dir(tmp_path / "job", missions)
    with sim_vehicles(missions, request_style="legacy") as server:
        _with_values(server, ATC_ANGLE_MAX=30)
        fleet = tmp_path / "fleet.toml"
        fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                                 for m, p in zip(missions, server.ports)))
        common = [str(tmp_path / "job"), "--fleet", str(fleet), "--no-progress"]
        assert main(["upload", *common, "--json", str(tmp_path / "a.json")]) == 1
        out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines
        assert "ATC_ANGLE_MAX = 30 deg caps the speed near 10.4 m/s, the mission commands 15.9 m/s" in out
        assert main(["upload", *common, "--set-params", "--json", str(tmp_path / "b.json")]) == 0
    doc = json.loads((tmp_path / "b.json").read_text())
    assert all(v["params_set"] and v["params"]["ATC_ANGLE_MAX"] == 48.0 for v in doc["vehicles"])
