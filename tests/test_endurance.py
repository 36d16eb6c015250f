"""Endurance (issue 20 part 5): the scenario states it, the missions are timed against it,
``upload --start`` refuses what the battery cannot fly with its reserve (before any packet, and
with the vehicle's own BATT_CAPACITY), and the flyable scenario plans, builds and checks."""

from __future__ import annotations

import dataclasses
import json
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from paths import ROOT, SHIPPED_SCENARIO  # noqa: E402

from mavstealth.model.errors import ScenarioError  # noqa: E402

FLYABLE = ROOT / "missions" / "flyable-5km.toml"
# measured (tests/bench/bench_sitl_flyable.py --uavs 3 --speedup 10, 2026-12-25, shared host): the flyable
# scenario's uav-01..03 on ArduCopter SITL from take-off to landing, without the time-keeping, flew
# 16.6-16.7 min against the planned 14.7 min (flight_time_s): the navigator's own lateness
SITL_FLOWN_MIN, SITL_PLANNED_MIN = 16.6, 14.7


def _scenario_text(vehicle_extra: str) -> str:
    text = SHIPPED_SCENARIO.read_text()
    return text.replace("takeoff_altitude_m = 20.0", "takeoff_altitude_m = 20.0\n" + vehicle_extra)


@pytest.mark.parametrize("extra, needle", [
    ("endurance_min = 0", "vehicle.endurance_min"),
    ("endurance_min = 25\nhover_power_w = 400", "not both"),
    ("battery_capacity_mah = 10000\nbattery_voltage_v = 22.2", "vehicle.hover_power_w"),
    ("battery_reserve_fraction = 1.0", "vehicle.battery_reserve_fraction"),
    ("endurance_min = 'long'", "must be a number"),
])
def test_bad_endurance_fields_are_named(tmp_path, extra, needle):
    from mavstealth.io.scenario_file import read_scenario

    f = tmp_path / "s.toml"
    f.write_text(_scenario_text(extra))
    with pytest.raises(ScenarioError, match=needle.replace("(", r"\(")):
        read_scenario(f)


def test_endurance_from_the_battery(tmp_path):
    from mavstealth.io.scenario_file import read_scenario

    f = tmp_path / "s.toml"
    f.write_text(_scenario_text("battery_capacity_mah = 10000\nbattery_voltage_v = 22.2\nhover_power_w = 444"))
    v = read_scenario(f).vehicle
    assert v.endurance_s == pytest.approx(10.0 * 22.2 * 3600 / 444, rel=1e-12)  # 222 Wh / 444 W = 30 min
    assert v.usable_s == pytest.approx(0.8 * 1800.0, rel=1e-12)
    assert read_scenario(SHIPPED_SCENARIO).vehicle.endurance_s is None


@pytest.fixture(scope="module")
def short_job(tmp_path_factory):
    """Missions of a 2-cell plan of the shipped scenario on a vehicle that flies 5 min."""
    from missions_support import make_plan

    from mavstealth.io.mission_files import write_mission_dir
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.missions.build import build_missions

    scenario = read_scenario(SHIPPED_SCENARIO)
    scenario = dataclasses.replace(scenario, vehicle=dataclasses.replace(
        scenario.vehicle, battery_capacity_mah=2000.0, battery_voltage_v=22.2, hover_power_w=444.0))  # 6 min
    report = build_missions(make_plan(scenario, "E"), scenario)
    d = tmp_path_factory.mktemp("short")
    write_mission_dir(d, report.missions[:2])
    return d, report, scenario


def test_flight_time_matches_the_built_in_sim(short_job):
    """The estimate (take-off climb, hold, legs, landing) against the sim flying the missions from the
    ground to the ground (the LANDED event): an independent timing."""
    from mavstealth.missions.endurance import flight_time_s
    from sim.core.executor import EventKind
    from sim.core.params import VehicleParams
    from sim.core.runner import run_missions

    _d, report, scenario = short_job
    missions = report.missions[:2]
    o = scenario.origin
    result = run_missions(missions, VehicleParams.from_scenario(scenario), (o.lat_deg, o.lon_deg, o.alt_m))
    landed = {e.vehicle: e.t_s for e in result.events if e.kind is EventKind.LANDED}
    for i, m in enumerate(missions):
        assert flight_time_s(m, scenario.vehicle) == pytest.approx(landed[i], rel=0.02), m.name
    assert report.endurance.ok is False and "DOES NOT FIT" in report.endurance.text()


def test_arducopter_lateness_counts_against_the_battery(short_job):
    """ArduPilot missions carry the time-keeping's lateness budget on top of the planned flight; a
    PX4 mission none."""
    from mavstealth.missions.endurance import autopilot_late_s
    from mavstealth.model.mission_item import Autopilot

    _d, report, _scenario = short_job
    for m in report.missions:
        e = m.metadata["endurance"]
        assert e["autopilot_late_s"] > 0 and e["flight_s"] == e["planned_flight_s"] + e["autopilot_late_s"]
        assert autopilot_late_s(dataclasses.replace(m, autopilot=Autopilot.PX4)) == 0.0
    assert report.endurance.late_s > 0 and "ArduCopter's lateness" in report.endurance.text()


def test_upload_start_refused_before_any_datagram_naming_both_figures(cli, short_job, udp_socket):
    d, report, _scenario = short_job
    peer = udp_socket()
    peer.settimeout(0.3)
    r = cli("upload", d, "--no-progress", "--start", "--endpoint", f"udpout:127.0.0.1:{peer.getsockname()[1]}")
    assert r.returncode == 2, r.stderr
    flight = report.missions[0].metadata["endurance"]["flight_s"] / 60
    assert f"uav-01: the mission flies {flight:.1f} min from take-off to landing, the battery gives 4.8 min before " \
           "its 20 % reserve (6.0 min of endurance)" in " ".join(r.stderr.split()), r.stderr
    with pytest.raises(TimeoutError):
        peer.recvfrom(65535)  # nothing was sent


def test_vehicle_batt_capacity_refuses_the_start(short_job):
    """The scenario's battery would do (a patched 60 min), the vehicle's own BATT_CAPACITY does not."""
    from upload_helpers import fleet_for, sim_vehicles

    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import mission_params

    _d, report, _s = short_job
    m = report.missions[0]
    e = {**m.metadata["endurance"], "usable_s": 3600.0, "endurance_s": 4500.0}
    m = dataclasses.replace(m, metadata={**m.metadata, "endurance": e})
    wanted = tuple((p.name, p.value) for p in mission_params([m]))
    with sim_vehicles([m]) as server:
        server.vehicles[0].params.values["BATT_CAPACITY"] = 1500.0
        (r,) = upload_fleet([m], fleet_for([m], server.ports), UploadOptions(set_params=wanted, start=True)).results
        assert not server.vehicles[0].missions.mission
    assert not r.ok and r.error_type == "VehicleLimits" and not r.uploaded
    assert "BATT_CAPACITY 1500 mAh at 22.2 V and 444 W: 4.5 min, 3.6 min before the 20 % reserve" in r.error, r.error
    with sim_vehicles([m]) as server:  # without --start the battery is not the upload's business
        (ok,) = upload_fleet([m], fleet_for([m], server.ports), UploadOptions(set_params=wanted)).results
    assert ok.ok, ok.error


@pytest.mark.slow
def test_flyable_scenario_plans_builds_and_checks(cli, tmp_path):
    """The second shipped scenario, from take-off to landing, through `mavstealth run` with the sim check
    (about 33 CPU-s with a cold formation cache: 1 min 50 s wall at load 11 on the shared machine, 15 s warm)."""
    out = tmp_path / "fly"
    t0 = time.monotonic()
    r = cli("run", FLYABLE, "--out", out, "--no-progress")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    check = json.loads((out / "check.json").read_text())
    assert check["passed"] and check["completed"] and check["min_separation_m"] >= 3.0
    summary = json.loads((out / "missions" / "index.json").read_text())["summary"]
    assert summary["endurance"]["ok"] is True and summary["endurance"]["flight_s"] < 0.8 * 25 * 60
    flight, late = summary["endurance"]["flight_s"], summary["endurance"]["late_s"]
    assert flight >= (flight - late) * SITL_FLOWN_MIN / SITL_PLANNED_MIN  # at least what SITL flew longer
    m = json.loads((out / "missions" / "uav-01.json").read_text())
    assert m["fence"] is not None and len(m["metadata"]["failsafes"]) == 7
    print(f"flyable-5km: run {time.monotonic() - t0:.1f} s, flight {summary['endurance']['flight_s'] / 60:.1f} min, "
          f"min separation {check['min_separation_m']:.2f} m, max formation error "
          f"{1e3 * check['max_formation_error_m']:.1f} mm, max Pd achieved {check['max_pd_achieved']:.3g}")
