"""`mavstealth run --upload FLEET --start --record S` (issue 12 item 5): after the upload the vehicles
are started and their telemetry goes into the run's own log, which `mavstealth review` then checks
against the run's plan as the sim's flight.

The vehicles are `sim serve` vehicles in this process (port 0 binds, homed at the missions' pads, at
time factor 20), the run a subprocess, as a user runs it; the recording is a few seconds of the
flight (the take-off), so the review's check of it is a partial flight.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import read_run_log

RECORD_S = 6.0


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavstealth", "run", *args, "--no-progress", "--seed", "3"],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_run_records_the_started_flight_into_its_log(tmp_path, cli):
    from test_run import SMALL

    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.io.scenario_file import read_scenario
    from sim.core.params import VehicleParams
    from sim.mavlink.serve import FleetOptions, build_server

    scenario_path = tmp_path / "small.toml"
    scenario_path.write_text(SMALL, encoding="utf-8")
    first = _run(str(scenario_path), "--out", str(tmp_path / "plan"), "--no-sim")  # the missions, for the pads
    assert first.returncode == 0, first.stderr
    missions = sorted(read_mission_dir(tmp_path / "plan" / "missions"), key=lambda m: m.uav)
    server = build_server(FleetOptions(count=len(missions), time_factor=20.0, telemetry_hz=4.0), missions=missions,
                          params=VehicleParams.from_scenario(read_scenario(scenario_path)), ports=[0] * len(missions))
    with server:
        fleet = tmp_path / "fleet.toml"
        fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                                 for m, p in zip(missions, server.ports)))
        out = tmp_path / "out"
        proc = _run(str(scenario_path), "--out", str(out), "--no-sim", "--upload", str(fleet), "--start",
                    "--record", str(RECORD_S), "--record-hz", "20")
    assert proc.returncode == 0, proc.stderr[-3000:]
    upload = json.loads((out / "upload.json").read_text())
    assert upload["ok"] and upload["start_requested"]
    for v in upload["vehicles"]:
        assert v["started"] and any(n.startswith("recorded ") for n in v["notes"]), v
    contents = read_run_log(out / "run.mcap")
    assert contents.complete
    for m in missions:  # every vehicle's positions, after its MISSION_START was acknowledged
        frames = contents.topic(rs.MAVLINK_PREFIX + m.name)
        started = max(k for k, f in enumerate(frames) if f["direction"] == "sent" and f["msg_name"] == "COMMAND_LONG")
        positions = [f for f in frames[started:] if f["direction"] == "received" and f["msg_name"] == "GLOBAL_POSITION_INT"]
        assert len(positions) >= 10, (m.name, len(positions))  # was: no --start/--record, nothing after the upload
        fixes = contents.topic(rs.FLOWN_FIX_PREFIX + m.name)  # the flight drawn in Foxglove, as it arrived
        assert len(fixes) >= 5 and all(f["frame_id"] == m.name for f in fixes), len(fixes)
    assert contents.schemas[rs.FLOWN_TF] == "foxglove.FrameTransform" and contents.topic(rs.FLOWN_SWARM)
    r = cli("review", out / "run.mcap", "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    flown = review["flown"]  # checked against the run's own plan (its directory)
    assert flown["plan_dir"] == str(out) and flown["vehicles"] == [m.name for m in missions]
    assert flown["summary"] is not None and flown["completed"] is False  # a few seconds of the take-off
    assert any(a.startswith("flown: the flown log ends before") for a in review["anomalies"])
