"""The flight-parameter check and ``--set-params`` against a real ArduCopter (4.8 SITL).

One instance started with ArduCopter's defaults (no mission parameters): the upload of the
shipped main job's uav-01 is refused, naming ``ATC_ANGLE_MAX`` = 30 deg and ``WP_SPD_UP`` =
2.5 m/s; with ``set_params`` (the values ``sitl serve`` derives) the parameters are written,
read back equal, and the mission uploads and verifies. The names read are ArduCopter 4.8's:
every one of ``READ_PARAMS`` is answered.

Two instances that both keep ArduCopter's default ``MAV_SYSID`` 1 take uav-01 and uav-02 with
the ids from the heartbeat. The missions are cut to their first 400 items: this SITL keeps at
most 650 ("Only 650 items are supported"), the shipped ones have 656.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary. Instances 8-9 (TCP 5840,
5850), away from the other SITL tests' ports 5760-5780. About 75 s.
"""

from __future__ import annotations

import os
import re

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

INSTANCE = 8
FIT_ITEMS = 400


@pytest.fixture(scope="module")
def mission(shipped_missions):
    return tuple(_first_items(m, FIT_ITEMS) for m in shipped_missions[:2])


def _first_items(m, n):
    """The mission's first ``n`` items (this SITL keeps at most 650: "Only 650 items are supported")."""
    import dataclasses

    seqs = [s for s in m.metadata["waypoint_seqs"] if s < n]
    return dataclasses.replace(m, items=m.items[:n], leg_times_s=m.leg_times_s[:len(seqs) - 1],
                               metadata={**m.metadata, "waypoint_seqs": seqs})


def test_defaults_refused_then_set_params_verified(mission, tmp_path):
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import READ_PARAMS, SAFETY_READ_PARAMS, mission_params
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    mission = mission[:1]
    wanted = tuple((p.name, p.value) for p in mission_params(mission))
    with SitlFleet(vehicles_for_missions(mission, free_first_instance(len(mission), INSTANCE)), tmp_path, speedup=5.0) as sitl:
        fleet = Fleet.from_pattern(sitl.vehicles[0].endpoint, mission)
        (refused,) = upload_fleet(mission, fleet, UploadOptions()).results
        (fixed,) = upload_fleet(mission, fleet, UploadOptions(set_params=wanted)).results
    assert refused.error_type == "VehicleLimits" and not refused.uploaded, refused
    assert re.search(r"uav-01: ATC_ANGLE_MAX = 30 deg caps the speed near 10\.4 m/s, the mission commands "
                     r"15\.\d m/s \(uav-01 item \d+\)", refused.error), refused.error
    assert "WP_SPD_UP = 2.5 m/s caps the climb" in refused.error
    assert set(dict(refused.params)) == set(READ_PARAMS + SAFETY_READ_PARAMS), refused.params  # 4.8's names, all answered
    assert fixed.ok and fixed.verified and fixed.params_set, (fixed.error, fixed.notes)
    got = dict(fixed.params)
    for name, value in wanted:
        assert got[name] == pytest.approx(value, abs=1e-4), name


def test_two_vehicles_that_both_say_sysid_1(mission, tmp_path):
    """ArduCopter's default MAV_SYSID 1 on both instances: uav-01 and uav-02 (sysids 1, 2) go up with
    the ids from the heartbeat (and --set-params)."""
    import dataclasses

    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import mission_params
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    assert [m.sysid for m in mission] == [1, 2]
    vehicles = [dataclasses.replace(v, sysid=1) for v in vehicles_for_missions(mission, free_first_instance(len(mission), INSTANCE))]
    wanted = tuple((p.name, p.value) for p in mission_params(mission))
    with SitlFleet(vehicles, tmp_path, speedup=5.0) as sitl:
        pattern = "tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port
        fleet = Fleet.from_pattern(pattern, mission)
        plain = upload_fleet(mission, fleet, UploadOptions(heartbeat_timeout_s=2.0))
        auto = upload_fleet(mission, fleet.with_sysid_from_heartbeat(), UploadOptions(set_params=wanted))
    assert [r.ok for r in plain.results] == [False, False]  # uav-01 refused (defaults), uav-02 unheard
    assert "HEARTBEAT from sysid 2" in plain.results[1].error
    assert auto.ok, [(r.error, r.notes) for r in auto.results]
    assert [r.sysid for r in auto.results] == [1, 1]
    assert all(r.verified and r.params_set for r in auto.results)
