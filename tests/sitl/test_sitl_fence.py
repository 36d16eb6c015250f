"""The geofence and the swarm's failsafes on a real ArduCopter (4.8 SITL), three instances.

The instances boot with the missions' flight parameters only, so ArduCopter's own failsafe
and fence defaults are what the upload finds: it refuses each vehicle before any upload,
naming FS_EKF_ACTION, FENCE_ENABLE and the RC failsafe. With ``set_params`` (the flight
parameters and :func:`~mavstealth.missions.autopilot_params.safety_params`) every parameter
reads back equal, the mission and its MISSION_TYPE_FENCE polygon are accepted and read back
equal on 3/3 (through MAVSDK's geofence plugin as well, before), and all three arm and start with the fence enabled (ArduCopter's pre-arm fence
check passes: the polygon is valid and the pad inside it).

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary. Instances from 50
(the first free ones). About 60 s.
"""

from __future__ import annotations

import os

import pytest

from paths import SHIPPED_SCENARIO
from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

INSTANCE = 50
UAVS = 3


@pytest.fixture(scope="module")
def missions():
    from missions_support import make_plan

    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.missions.build import build_missions

    scenario = read_scenario(SHIPPED_SCENARIO)
    return build_missions(make_plan(scenario, "E"), scenario).missions[:UAVS]


def test_fence_and_failsafes_on_three_arducopters(missions, tmp_path):
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import Backend, ParamCheck, UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import flight_params, mission_params
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    flight = flight_params(missions)
    wanted = tuple((p.name, p.value) for p in mission_params(missions))
    vehicles = vehicles_for_missions(missions, free_first_instance(UAVS, INSTANCE))
    with SitlFleet(vehicles, tmp_path, speedup=5.0, params=flight) as sitl:
        fleet = Fleet.from_pattern("tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port, missions)
        refused = upload_fleet(missions, fleet, UploadOptions())
        sdk = upload_fleet(missions, fleet, UploadOptions(backend=Backend.MAVSDK, param_check=ParamCheck.OFF))
        done = upload_fleet(missions, fleet, UploadOptions(set_params=wanted, start=True, ready_timeout_s=60.0))
    for r in refused.results:
        assert r.error_type == "VehicleLimits" and not r.uploaded, r
        for needle in ("FS_EKF_ACTION = 1 would fly it through the formation", "FENCE_ENABLE = 0",
                       "FS_THR_ENABLE = 1 without FS_OPTIONS bit 0"):
            assert needle in r.error, r.error
    fence_n = len(missions[0].fence.vertices_e7)
    assert sdk.ok, [(r.vehicle, r.error, r.notes) for r in sdk.results]  # MAVSDK's geofence plugin, read back equal
    assert all(r.fence_items == fence_n and any("geofence plugin" in n for n in r.notes) for r in sdk.results)
    assert done.ok, [(r.vehicle, r.error, r.notes) for r in done.results]
    for r in done.results:
        assert r.verified and r.params_set and r.started and r.fence_items == fence_n, r
        got = dict(r.params)
        for name, value in wanted:
            if name in got:
                assert got[name] == pytest.approx(value, abs=1e-4), name
        assert got["FENCE_ENABLE"] == 1.0 and got["FS_EKF_ACTION"] == 2.0
