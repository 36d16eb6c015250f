"""``check --flown`` on ArduCopter SITL dataflash logs: the same check as the built-in sim's.

uav-01 and uav-02 of the shipped job (cut to 400 items) fly on two SITL instances at speedup 10
until some 25 s (sim) into cell 0's held segment; their logs (``SIM2`` truth) are then checked
with ``mavstealth check DIR --flown WORKDIR``: vehicles found by MAV_SYSID, clocks aligned at
the switch to AUTO. The flight is partial (status 3, incomplete) and the formation error is the
along-track schedule offset SITL is known to fly (docs/sitl.md: 0.8-1.6 m), far above the 30 mm
tolerance: the check must see it, as it would in the sim with the arducopter navigator.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary. Instances 10-11 (TCP
5860, 5870). About 1.5 minutes.
"""

from __future__ import annotations

import json
import os
import time

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

INSTANCE = 10
SPEEDUP = 10.0
FIT_ITEMS = 400
INTO_CELL_S = 25.0
LATE_S = 45.0  # the default missions reach cell 0 this much late on SITL (docs/sitl.md: +32 s)


def test_check_flown_on_sitl_logs(tmp_path, shipped_job, cli):
    import dataclasses
    import shutil

    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.autopilot_params import mission_params
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    job = tmp_path / "job"
    shutil.copytree(shipped_job, job)  # `mavstealth run SHIPPED --out job --no-sim`, planned once (conftest)
    full = read_mission_dir(job)[:2]

    def cut(m):
        seqs = [s for s in m.metadata["waypoint_seqs"] if s < FIT_ITEMS]
        return dataclasses.replace(m, items=m.items[:FIT_ITEMS], leg_times_s=m.leg_times_s[:len(seqs) - 1],
                                   metadata={**m.metadata, "waypoint_seqs": seqs})

    missions = [cut(m) for m in full]
    entry_s = max(m.segments[0].t_entry_s for m in missions)
    with SitlFleet(vehicles_for_missions(missions, free_first_instance(len(missions), INSTANCE)), tmp_path / "sitl", speedup=SPEEDUP,
                   params=mission_params(missions)) as sitl:
        pattern = "tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port
        report = upload_fleet(missions, Fleet.from_pattern(pattern, missions), UploadOptions(start=True))
        assert report.ok, [r.error for r in report.results]
        time.sleep((entry_s + LATE_S + INTO_CELL_S) / SPEEDUP)
    r = cli("check", job, "--flown", tmp_path / "sitl", "--no-png", "--json", tmp_path / "check.json")
    assert r.returncode in (1, 3), r.stdout + r.stderr
    rep = json.loads((tmp_path / "check.json").read_text())
    assert not rep["completed"] and rep["disturbance"].startswith("flown: ")
    cell0 = rep["cells"][0]
    print(f"cell 0 from SITL logs: window {cell0['t_open_s']:.1f}.. s, {cell0['steps']} samples, max "
          f"{cell0['max_m']:.3f} m, rms {cell0['rms_m']:.3f} m, min separation {rep['min_separation_m']:.2f} m")
    assert cell0["t_open_s"] is not None and cell0["steps"] > 100, cell0
    assert cell0["max_m"] > rep["tolerance_m"]  # SITL's along-track offset, seen by the check
    assert rep["min_separation_m"] is not None and rep["min_separation_m"] > 1.0
