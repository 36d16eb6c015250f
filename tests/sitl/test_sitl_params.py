"""The flight-parameter check and ``--set-params`` against a real ArduCopter (4.8 SITL).

One instance started with ArduCopter's defaults (no mission parameters): the upload of the
shipped main job's uav-01 is refused, naming ``ATC_ANGLE_MAX`` = 30 deg and ``WP_SPD_UP`` =
2.5 m/s; with ``set_params`` (the values ``sitl serve`` derives) the parameters are written,
read back equal, and the mission uploads and verifies. The names read are ArduCopter 4.8's:
every one of ``READ_PARAMS`` is answered.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary. Instance 8 (TCP 5840),
away from the other SITL tests' ports 5760-5780.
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
def mission(tmp_path_factory, shipped_scenario_path):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import read_mission_dir

    out = tmp_path_factory.mktemp("plan") / "job"
    assert main(["run", str(shipped_scenario_path), "--out", str(out), "--no-sim", "--no-progress"]) == 0
    return (_first_items(read_mission_dir(out)[0], FIT_ITEMS),)


def _first_items(m, n):
    """The mission's first ``n`` items (this SITL keeps at most 650: "Only 650 items are supported")."""
    import dataclasses

    seqs = [s for s in m.metadata["waypoint_seqs"] if s < n]
    return dataclasses.replace(m, items=m.items[:n], leg_times_s=m.leg_times_s[:len(seqs) - 1],
                               metadata={**m.metadata, "waypoint_seqs": seqs})


def test_defaults_refused_then_set_params_verified(mission, tmp_path):
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import READ_PARAMS, mission_params
    from sim.sitl.harness import SitlFleet, vehicles_for_missions

    wanted = tuple((p.name, p.value) for p in mission_params(mission))
    with SitlFleet(vehicles_for_missions(mission, INSTANCE), tmp_path, speedup=5.0) as sitl:
        fleet = Fleet.from_pattern(sitl.vehicles[0].endpoint, mission)
        (refused,) = upload_fleet(mission, fleet, UploadOptions()).results
        (fixed,) = upload_fleet(mission, fleet, UploadOptions(set_params=wanted)).results
    assert refused.error_type == "VehicleLimits" and not refused.uploaded, refused
    assert re.search(r"uav-01: ATC_ANGLE_MAX = 30 deg caps the speed near 10\.4 m/s, the mission commands "
                     r"15\.\d m/s \(uav-01 item \d+\)", refused.error), refused.error
    assert "WP_SPD_UP = 2.5 m/s caps the climb" in refused.error
    assert set(dict(refused.params)) == set(READ_PARAMS), refused.params  # 4.8's names, all answered
    assert fixed.ok and fixed.verified and fixed.params_set, (fixed.error, fixed.notes)
    got = dict(fixed.params)
    for name, value in wanted:
        assert got[name] == pytest.approx(value, abs=1e-4), name
