"""``mavstealth check --flown``: a flown log checked by the sim's own monitors and truth.

The flown log here is synthetic: the built-in sim's recorded positions and reached items,
written as the run log's MAVLink frames (GLOBAL_POSITION_INT at int32 deg*1e7 / mm, receive
times with up to 20 ms of link jitter) as `upload --start --log --record` writes them. Read
back and checked, it must give the sim's own verdict within the telemetry's resolution; a
50 mm offset of one UAV in one cell must show as that UAV's violation there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402

from mavstealth.model.frame_record import Direction, FrameRecord  # noqa: E402
from mavstealth.runlog.flown import flown_from_run_log  # noqa: E402
from mavstealth.runlog.writer import RunLog, RunStatus  # noqa: E402
from sim.core.checks import run_check  # noqa: E402
from sim.core.executor import EventKind  # noqa: E402
from sim.core.flown import check_flown  # noqa: E402

SC = F.scenario()
T0_NS = 1_800_000_000 * 10**9


@pytest.fixture(scope="module")
def flight():
    missions, plan = F.build()
    report, result = run_check(plan, SC, missions, epoch_utc=F.EPOCH, record_hz=10.0)
    return missions, plan, report, result


def write_flown_log(path, missions, result, offset_m=None, seed=0, speedup=1.0, system_time=False):
    """The sim's flight as recorded telemetry (``offset_m``: (uav, t0, t1, (3,) ENU) added), the
    vehicles' clocks ``speedup`` times as fast as the ground station's (SITL's --speedup), with
    SYSTEM_TIME (UTC on the vehicles' clocks) once a second when ``system_time``."""
    rng = np.random.default_rng(seed)
    t, p = result.recorder.t_s, result.recorder.positions_m.copy()  # (M,), (3, N, M)
    if offset_m is not None:
        i, ta, tb, d = offset_m
        sel = (t >= ta) & (t < tb)
        p[:, i, sel] += np.asarray(d, dtype=float)[:, None]
    origin = (SC.origin.lat_deg, SC.origin.lon_deg, SC.origin.alt_m)
    lat, lon, h = pymap3d.enu2geodetic(p[0], p[1], p[2], *origin)  # (N, M) each
    with RunLog(path) as log:
        for i, m in enumerate(missions):
            for k in range(len(t)):
                recv_ns = T0_NS + int(t[k] / speedup * 1e9) + int(rng.uniform(0, 0.02) * 1e9) + 5_000_000
                log.log_frame(FrameRecord(recv_ns, Direction.RECEIVED, m.name, "GLOBAL_POSITION_INT", 33, m.sysid, 1,
                                          b"", {"time_boot_ms": int(round(t[k] * 1000)) + 7000,
                                                "lat": int(round(lat[i, k] * 1e7)), "lon": int(round(lon[i, k] * 1e7)),
                                                "alt": int(round(h[i, k] * 1000)), "relative_alt": 0}))
                if system_time and k % 10 == 0:
                    log.log_frame(FrameRecord(recv_ns, Direction.RECEIVED, m.name, "SYSTEM_TIME", 2, m.sysid, 1, b"",
                                              {"time_unix_usec": int((F.EPOCH.timestamp() + t[k]) * 1e6),
                                               "time_boot_ms": int(round(t[k] * 1000)) + 7000}))
            for e in result.events:
                if e.kind is EventKind.REACHED and e.vehicle == i:
                    log.log_frame(FrameRecord(T0_NS + int(e.t_s / speedup * 1e9) + 5_000_000, Direction.RECEIVED, m.name,
                                              "MISSION_ITEM_REACHED", 46, m.sysid, 1, b"", {"seq": e.seq}))
        log.set_outcome(RunStatus.OK, 0)
    return path


@pytest.mark.slow
def test_flown_log_of_the_sim_gives_the_sims_verdict(flight, tmp_path):
    missions, plan, sim_report, result = flight
    flown = flown_from_run_log(write_flown_log(tmp_path / "run.mcap", missions, result))
    assert [v.name for v in flown.vehicles] == [m.name for m in missions]
    report, formation, _ = check_flown(plan, SC, missions, flown, sample_hz=10.0)
    assert sim_report.status == 0 and report.status == 0, report.violations[:3]
    assert report.completed and report.formation_ok and report.separation_ok
    for a, b in zip(report.cells, sim_report.cells):
        assert a.t_open_s is not None and a.steps > 100
        assert a.max_m < sim_report.tolerance_m / 2  # the 1e-7 deg / mm telemetry floor
        assert abs(a.max_m - b.max_m) < 0.012
        assert a.min_separation_m == pytest.approx(b.min_separation_m, abs=0.03)
        assert a.pd_achieved_max == pytest.approx(b.pd_achieved_max, rel=0.05, abs=1e-6)
        assert abs((a.t_close_s - a.t_open_s) - (b.t_close_s - b.t_open_s)) < 0.1
    assert report.min_separation_m == pytest.approx(sim_report.min_separation_m, abs=0.03)
    d = report.to_dict()
    assert d["disturbance"].startswith("flown: ") and d["passed"]


def test_an_offset_in_the_flown_log_is_that_uavs_violation(flight, tmp_path):
    missions, plan, sim_report, result = flight
    c = sim_report.cells[0]
    window = (c.t_open_s + 5.0, c.t_open_s + 15.0)
    flown = flown_from_run_log(write_flown_log(tmp_path / "run.mcap", missions, result,
                                               offset_m=(2, *window, (0.0, 0.05, 0.0))))
    report, _, _ = check_flown(plan, SC, missions, flown)
    assert report.status == 1 and not report.formation_ok
    bad = [v for v in report.violations if v.kind == "formation"]
    assert {v.cell for v in bad} == {0} and 2 in {v.uav for v in bad}
    assert max(v.size_m for v in bad) == pytest.approx(0.05 * (1 - 1 / len(missions)), abs=0.012)


def test_a_partial_flight_is_incomplete(flight, tmp_path):
    missions, plan, _, result = flight
    flown = flown_from_run_log(write_flown_log(tmp_path / "run.mcap", missions, result))
    cut = flown.vehicles[0]
    t_cut = cut.t_s[len(cut.t_s) // 2]
    import dataclasses

    short = dataclasses.replace(flown, vehicles=tuple(
        dataclasses.replace(v, t_s=v.t_s[v.t_s < t_cut], lat_deg=v.lat_deg[v.t_s < t_cut],
                            lon_deg=v.lon_deg[v.t_s < t_cut], alt_m=v.alt_m[v.t_s < t_cut],
                            reached=tuple(r for r in v.reached if r[0] < t_cut)) for v in flown.vehicles))
    report, _, _ = check_flown(plan, SC, missions, short)
    assert not report.completed and report.status == 3


@pytest.mark.slow
def test_cli_check_flown(flight, tmp_path, cli):
    import json

    from test_sim_checks import _plan_dir

    missions, plan, _, result = flight
    d = _plan_dir(tmp_path / "job", missions, plan)
    log = write_flown_log(tmp_path / "run.mcap", missions, result)
    r = cli("check", d, "--flown", log, env={"COLUMNS": "200"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS" in r.stdout and "flown log:" in r.stdout and "max err mm" in r.stdout
    rep = json.loads((d / "check.json").read_text())
    assert rep["passed"] and rep["disturbance"] == f"flown: {log}" and len(rep["cells"]) == 2
    assert (d / "check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    some = write_flown_log(tmp_path / "some.mcap", missions[:2], result)  # two of the five vehicles
    r = cli("check", d, "--flown", some, "--no-png", env={"COLUMNS": "200"})
    assert r.returncode == 0 and "only uav-01, uav-02 in the log" in r.stdout, r.stdout + r.stderr
    rep = json.loads((d / "check.json").read_text())
    assert rep["stats"]["subset"] and rep["stats"]["vehicles"] == ["uav-01", "uav-02"]
    assert len(rep["cells"][0]["max_error_m"]) == 2


# ---- `mavstealth review` of a flown log (issue 12 item 5): the same check, reported as the sim's ----

def test_review_of_a_flown_log_reports_it_as_the_sims(flight, tmp_path, cli):
    """A flown log in its plan's directory (as `run --upload ... --record` leaves it) is reviewed with
    a ``flown`` section: formation error against the tolerance, separation and achieved Pd, the
    same figures as `check --flown`, in the sim section's form."""
    import json

    from test_sim_checks import _plan_dir

    missions, plan, _, result = flight
    d = _plan_dir(tmp_path / "job", missions, plan)
    log = write_flown_log(d / "run.mcap", missions, result)
    r = cli("review", log, "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    flown = review["flown"]  # was: no flown section, the recorded telemetry only counted as frames
    report, _, _ = check_flown(*_read(d), flown_from_run_log(log), sample_hz=10.0)
    s = flown["summary"]
    assert s["passed"] and s["tolerance_ok"] and s["separation_ok"] and s["exit_status"] == 0
    assert s["max_error_m"] == report.max_error_m and s["min_separation_m"] == report.min_separation_m
    assert s["tolerance_m"] == SC.swarm.tolerance_m and s["required_separation_m"] == SC.swarm.min_separation_m
    assert s["pd_achieved_max"] == report.to_dict()["max_pd_achieved"]
    assert [c["k"] for c in flown["cells"]] == [0, 1] and all(c["tolerance_ok"] for c in flown["cells"])
    assert [c["pd_achieved"] for c in flown["cells"]] == [c.pd_achieved_max for c in report.cells]
    assert flown["vehicles"] == [m.name for m in missions] and flown["completed"] and flown["plan_dir"] == str(d)
    assert review["verdicts"]["flown_tolerance"] == "pass" and review["verdicts"]["flown_separation"] == "pass"
    assert not [a for a in review["anomalies"] if a.startswith("flown") and "violated" in a]
    # (the fixture's plan prices its cells at Pd 0.01: the achieved Pd is flagged above it, as the sim's would be)
    assert any(a.startswith("flown: achieved Pd exceeds the plan in 2 cell(s)") for a in review["anomalies"])
    r = cli("review", log, env={"COLUMNS": "200"})
    assert r.returncode == 0 and "Flown" in r.stdout and "Planned vs achieved per cell (flown)" in r.stdout


def test_review_of_a_flown_log_names_the_violation(flight, tmp_path, cli):
    import json

    from test_sim_checks import _plan_dir

    missions, plan, sim_report, result = flight
    d = _plan_dir(tmp_path / "job", missions, plan)
    c = sim_report.cells[0]
    log = write_flown_log(tmp_path / "elsewhere.mcap", missions, result,
                          offset_m=(2, c.t_open_s + 5.0, c.t_open_s + 15.0, (0.0, 0.05, 0.0)))
    r = cli("review", log, "--json")  # not in a plan directory: a note says how to check it
    assert r.returncode == 0 and "flown" not in json.loads(r.stdout)
    assert any("--plan DIR" in a for a in json.loads(r.stdout)["anomalies"])
    r = cli("review", log, "--json", "--plan", d)
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    assert review["verdicts"]["flown_tolerance"] == "FAIL" and not review["flown"]["summary"]["tolerance_ok"]
    assert any(a.startswith("flown: formation tolerance violated") for a in review["anomalies"])
    assert review["flown"]["first_violations"][0].startswith("tolerance violation, cell 0, UAV 2")
    assert not review["flown"]["cells"][0]["tolerance_ok"] and review["flown"]["cells"][1]["tolerance_ok"]


@pytest.mark.parametrize("system_time", [False, True])  # the log's clock: the ground station's, the vehicles'
def test_review_of_a_sped_up_flown_log_tells_vehicle_and_wall_time(flight, tmp_path, cli, system_time):
    """At a x5 speedup (SITL's --speedup 5) the vehicles' own clocks run five times as fast as the
    ground station's: the review says both spans ("300 s of vehicle time, 60 s wall"), not one
    of them as "N s flown"."""
    import json

    from test_sim_checks import _plan_dir

    missions, plan, _, result = flight
    d = _plan_dir(tmp_path / "job", missions, plan)
    log = write_flown_log(d / "run.mcap", missions, result, speedup=5.0, system_time=system_time)
    flown = flown_from_run_log(log)
    per_s = (flown.vehicle_s_per_s, flown.wall_s_per_s)
    assert per_s == pytest.approx((1.0, 0.2) if system_time else (5.0, 1.0), rel=1e-3)
    f = json.loads(cli("review", log, "--json").stdout)["flown"]
    vehicle_s, wall_s, duration_s = f["vehicle_s"], f["wall_s"], f["summary"]["duration_s"]
    assert (vehicle_s if system_time else wall_s) == duration_s  # the log's own clock
    assert vehicle_s == pytest.approx(5.0 * wall_s, rel=1e-3) and vehicle_s > 100.0
    r = cli("review", log, env={"COLUMNS": "200"})
    assert f"Flown {vehicle_s:.0f} s of vehicle time, {wall_s:.0f} s wall; max formation error" in r.stdout, r.stdout
    assert "s flown;" not in r.stdout


def test_review_plan_without_recorded_positions_is_one_error(tmp_path, cli):
    from test_sim_checks import _plan_dir

    missions, plan = F.build()
    d = _plan_dir(tmp_path / "job", missions, plan)
    with RunLog(d / "run.mcap") as log:
        log.set_outcome(RunStatus.OK, 0)
    r = cli("review", d / "run.mcap", "--plan", d)
    assert r.returncode == 2 and "recorded no vehicle positions" in r.stderr


def _read(d):
    from mavstealth.io.plan_dir import read_plan_dir

    return read_plan_dir(d)
