"""A small synthetic run written through every channel of the run log (tests of runlog/review).

The data are constructed here (no planner, no sim) so the log tests do not depend on them:
a 6-cell diagonal plan of 5 UAVs over the shipped scenario, missions for the 5 UAVs, a short
simulated flight with one tolerance spike and one separation dip, MAVLink frames from
several threads and two upload results (one failed).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from mavstealth.model.frame_record import Direction, FrameRecord
from mavstealth.model.mission_item import Autopilot, HeldSegment, MavCmd, Mission, MissionItem
from mavstealth.model.plan import Plan, PlannedCell
from mavstealth.cli.run_job import plan_figures
from mavstealth.io.scenario_file import read_scenario
from mavstealth.model.scenario import Scenario
from mavstealth.runlog import messages as msg
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.messages import Geodetic, SimLogRates, SimSummary, UploadResult
from mavstealth.runlog.writer import RunLog, RunStatus
from mavstealth.model.check_result import CellCheck, Violation

from paths import SHIPPED_SCENARIO as SCENARIO_PATH

N_UAV = 5
N_CELLS = 6
SIM_SAMPLES = 121  # 0..60 s at 0.5 s
SPIKE = (25, 2, 0.05)  # sample, UAV, error m: above the 30 mm tolerance, between two logged samples
DIP = (53, 1.2)  # sample, distance m: below the 3 m separation
FRAME_THREADS = 4
FRAMES_PER_THREAD = 50


def scenario() -> Scenario:
    return read_scenario(SCENARIO_PATH)


def offsets(k: int) -> np.ndarray:
    rng = np.random.default_rng(100 + k)
    base = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [-4, 0, 1], [0, -4, -1]], dtype=float)
    return base + rng.uniform(-0.5, 0.5, base.shape)


def make_plan(mode: str = "stealth", shift: int = 0) -> Plan:
    cells = []
    for k in range(N_CELLS):
        ix, iy = k, k + shift
        cells.append(PlannedCell(
            ix=ix, iy=iy, center_m=((ix + 0.5) * 5000.0, (iy + 0.5) * 5000.0), offsets_m=offsets(k),
            phase_bits=np.array([0, 1, 0, 0, 1]), pd_stealth=1e-4 * (k + 1), pd_stealth_expected=3e-4 * (k + 1),
            pd_baseline=0.05 * (k + 1), pd_per_radar=tuple(1e-5 * (k + 1) for _ in range(6)),
            suppression_db=-12.0 + k, expected_suppression_db=-5.5,
            required_tolerance_m=0.004 if k in (2, 3) else float("inf"), radars=(0, 1) if k in (2, 3) else (),
        ))
    metrics = {
        "stealth": {"length_km": 42.4, "max_pd": 6e-4, "mean_pd": 3.5e-4, "cumulative_pd": 2.1e-3},
        "baseline": {"length_km": 48.0, "max_pd": 0.3, "mean_pd": 0.17, "cumulative_pd": 0.66},
        "aco": {"cost": 10.05}, "dijkstra": {"cost": 10.0},
    }
    return Plan(scenario_name="paper-six-radars", scenario_toml=SCENARIO_PATH.read_text(), mode=mode,
                cells=tuple(cells), metrics=metrics, convergence=tuple(np.linspace(12.0, 10.05, 30)))


def make_missions() -> list[Mission]:
    missions = []
    for u in range(N_UAV):
        items = [MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, current=1, x=350000000 + u, y=-1170000000 - u, z=0.0)]
        items.append(MissionItem(seq=1, command=MavCmd.NAV_TAKEOFF, x=350000000 + u, y=-1170000000 - u, z=20.0))
        items.append(MissionItem(seq=2, command=MavCmd.DO_CHANGE_SPEED, param1=1.0, param2=15.0 + 0.01 * u,
                                 param3=-1.0, param4=float("nan")))
        for k in range(N_CELLS):
            items.append(MissionItem(seq=3 + k, command=MavCmd.NAV_WAYPOINT, param2=1.0,
                                     x=350225000 + 450000 * k + 10 * u, y=-1169725000 + 550000 * k - 10 * u, z=100.0))
        items.append(MissionItem(seq=3 + N_CELLS, command=MavCmd.NAV_LAND, x=351000000, y=-1168000000, z=0.0))
        segments = tuple(HeldSegment(cell=k, slot=u, entry_seq=3 + k, exit_seq=3 + k, t_entry_s=10.0 * k,
                                     t_exit_s=10.0 * k + 5.0) for k in range(N_CELLS))
        missions.append(Mission(uav=u, sysid=u + 1, autopilot=Autopilot.ARDUPILOT, items=tuple(items),
                                home_lat_deg=35.0, home_lon_deg=-117.0, home_alt_m=700.0,
                                leg_times_s=tuple(10.0 for _ in range(N_CELLS)), slots=tuple([u] * N_CELLS),
                                segments=segments, metadata={"note": "synthetic"}))
    return missions


def sim_data():
    """``times_s (T,), positions_m (T, N, 3), error_m (T, N), cell (T,), separation (T,), pair (T, 2)``."""
    t = np.arange(SIM_SAMPLES) * 0.5
    pos = np.zeros((SIM_SAMPLES, N_UAV, 3))
    pos[:, :, 0] = (t * 15.0)[:, None]
    pos[:, :, 2] = 100.0
    pos += offsets(0)[None]
    rng = np.random.default_rng(7)
    err = np.abs(rng.normal(0.0, 0.005, (SIM_SAMPLES, N_UAV)))
    err[SPIKE[0], SPIKE[1]] = SPIKE[2]
    cell = (t // 10.0).astype(int)
    err[t % 10.0 >= 5.0] = np.nan  # transitions: no formation error
    cell[t % 10.0 >= 5.0] = -1
    sep = np.full(SIM_SAMPLES, 4.0)
    sep[DIP[0]] = DIP[1]
    pair = np.tile([0, 1], (SIM_SAMPLES, 1))
    return t, pos, err, cell, sep, pair


def frame(i: int, thread: int) -> FrameRecord:
    raw = bytes([0xFD, 9, 0, 0, i % 256, 255, 190, 0, 0, 0]) + bytes([thread]) * 9 + b"\x12\x34"
    return FrameRecord(time_ns=time.time_ns(), direction=Direction.SENT if i % 2 == 0 else Direction.RECEIVED,
                       vehicle=f"uav-{thread + 1:02d}", msg_name="HEARTBEAT", msg_id=0, src_system=255,
                       src_component=190, raw=raw, fields={"mavpackettype": "HEARTBEAT", "type": 2, "seq": i,
                                                          "custom_mode": float("nan"), "blob": b"\x00\x01"})


def write_full_run(path: Path, *, rates: SimLogRates = SimLogRates(track_period_s=2.0, fix_period_s=2.0,
                                                                  scene_period_s=10.0),
                   flush_interval_s: float | None = 1.0, chunk_size_bytes: int = 1 << 20) -> dict:
    """Write the synthetic run to ``path`` through every channel; returns what was written."""
    sc = scenario()
    plan = make_plan()
    baseline = make_plan("baseline", shift=1)
    missions = make_missions()
    t, pos, err, cell, sep, pair = sim_data()
    pd_map = np.random.default_rng(3).uniform(0.0, 1.0, (40, 40))
    with RunLog(path, flush_interval_s=flush_interval_s, chunk_size_bytes=chunk_size_bytes) as log:
        log.write_run_metadata(command="run", argv=["mavstealth", "run", str(SCENARIO_PATH), "--out", "x"], seed=5,
                               scenario=sc, scenario_path=SCENARIO_PATH)
        log.log(2, "planning")
        geo = Geodetic.of(sc)
        log.write_messages(msg.plan_messages(plan, sc, plan_figures(plan, sc), geo, log.now_ns(), alternatives=[baseline],
                                             detection_maps={"baseline": pd_map, "stealth": pd_map / 10}))
        log.write_messages(msg.mission_messages(missions, log.now_ns()))
        epoch = log.now_ns()
        track = msg.sim_track_messages(t, pos, tolerance_m=sc.swarm.tolerance_m, required_separation_m=3.0,
                                       formation_error_m=err, cell=cell, min_separation_m=sep, separation_pair=pair,
                                       epoch_ns=epoch, geo=geo, rates=rates)
        log.write_messages(track)
        logged = sum(m.topic == rs.SIM_TF for m in track)
        t_spike, t_dip = float(t[SPIKE[0]]), float(t[DIP[0]])
        log.write_messages(msg.violation_messages([
            Violation("formation", int(cell[SPIKE[0]]), (SPIKE[1],), t_spike, t_spike, t_spike, SPIKE[2],
                      sc.swarm.tolerance_m),
            Violation("separation", -1, (0, 1), t_dip, t_dip, t_dip, DIP[1], 3.0, f"UAVs 1 and 2 at {DIP[1]:.3f} m"),
        ], epoch_ns=epoch))
        log.write_messages(msg.cell_check_messages([
            CellCheck(cell=k, ix=k, iy=k, t_close_s=10.0 * k + 5.0, max_error_m=(0.05 if k == 1 else 0.01,),
                      rms_error_m=(0.005,), min_separation_m=3.5, pd_planned=1e-4 * (k + 1),
                      pd_planned_expected=3e-4 * (k + 1), pd_baseline=0.05 * (k + 1),
                      pd_achieved_max=(0.2 if k == 4 else 2e-4 * (k + 1)))
            for k in range(N_CELLS)], tolerance_m=sc.swarm.tolerance_m, epoch_ns=epoch))
        log.write_messages([msg.sim_summary_message(SimSummary(passed=False, tolerance_ok=False, separation_ok=False,
                                       tolerance_m=sc.swarm.tolerance_m, max_error_m=SPIKE[2], rms_error_m=0.006,
                                       required_separation_m=3.0, min_separation_m=DIP[1], violations=2,
                                       duration_s=float(t[-1]), pd_planned_max=6e-4, pd_achieved_max=0.2,
                                       exit_status=1, settings={"rate_hz": 2.0, "wind": None}), log.now_ns())])
        sink = log.frame_sink()
        threads = [threading.Thread(target=lambda th=th: [sink(frame(i, th)) for i in range(FRAMES_PER_THREAD)])
                   for th in range(FRAME_THREADS)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        frames = log.write_queued_frames()
        log.write_messages(msg.upload_messages([
            UploadResult("uav-01", "udpout:127.0.0.1:22001", 1, 10, 0, 0.4, True, True),
            UploadResult("uav-02", "udpout:127.0.0.1:22002", 2, 10, 5, 7.5, False, False, "timeout after 5 retries"),
        ], target="sim", backend="pymavlink", seconds=7.6, frames=frames, time_ns=log.now_ns()))
        log.set_outcome(RunStatus.FAILED, 1)
    return {"plan": plan, "baseline": baseline, "missions": missions, "sim": (t, pos, err, cell, sep, pair),
            "logged_samples": logged, "scenario": sc, "pd_map": pd_map}
