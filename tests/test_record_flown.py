"""End to end without SITL: fly the missions on `sim serve` vehicles, `upload --start --record` into
the run log, then `check --flown` on that log gives the built-in sim check's verdict.

The served vehicles fly at time factor 8 (TIME_FACTOR); their GLOBAL_POSITION_INT is asked for at
50 Hz (wall) and sent at their telemetry rate, 4 Hz of sim time (32 Hz wall), which the straight
held segments interpolate well.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402

from mavstealth.mavlink.fleet import ConnectionString, Fleet, FleetEntry  # noqa: E402
from mavstealth.mavlink.upload import UploadOptions, upload_fleet  # noqa: E402
from mavstealth.runlog.flown import flown_from_run_log  # noqa: E402
from mavstealth.runlog.writer import RunLog, RunStatus  # noqa: E402
from sim.core.flown import check_flown  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.mavlink.serve import FleetOptions, build_server  # noqa: E402

SC = F.scenario()
TIME_FACTOR = 8.0  # telemetry at 4 Hz model time is 32 Hz wall per vehicle: a loaded CI machine keeps up (at 20x it did not)


@pytest.mark.slow
def test_upload_start_record_then_check_flown(tmp_path):
    missions, plan = F.build()
    server = build_server(FleetOptions(count=len(missions), time_factor=TIME_FACTOR, telemetry_hz=4.0),
                          missions=missions, params=VehicleParams.from_scenario(SC), epoch_utc=F.EPOCH,
                          ports=[0] * len(missions))  # homed at the missions' pads
    log_path = tmp_path / "run.mcap"
    with server, RunLog(log_path) as log:
        fleet = Fleet(tuple(FleetEntry(m.name, ConnectionString.parse(f"udpout:127.0.0.1:{p}"), m.sysid)
                            for m, p in zip(missions, server.ports)), source="tests")
        planned_s = max(m.metadata.get("arrival_s", [0.0])[-1] for m in missions)
        report = upload_fleet(missions, fleet, UploadOptions(start=True, frame_sink=log.frame_sink(),
                                                                record_s=3 * planned_s / TIME_FACTOR + 60.0, record_hz=50.0))
        # (ends when every vehicle has landed and disarmed: a loaded machine's sim runs slower)
        log.write_queued_frames()
        log.set_outcome(RunStatus.OK, 0)
    assert report.ok, [(r.error, r.notes) for r in report.failed]
    recorded = [n for n in report.results[0].notes if n.startswith("recorded")]
    assert recorded and float(recorded[0].split()[1]) < 3 * planned_s / TIME_FACTOR + 60.0, recorded
    flown = flown_from_run_log(log_path)
    check, _, _ = check_flown(plan, SC, missions, flown, sample_hz=10.0)
    assert check.completed, [len(v.reached) for v in flown.vehicles]
    assert check.status == 0, (check.max_error_m, check.violations[:3])
    assert check.max_error_m < SC.swarm.tolerance_m
