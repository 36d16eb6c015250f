"""The review of a real time-keeping flight: three ArduCopter SITL vehicles through cells 0-1.

Fixture (recorded 2026-12-25, this branch, 2 shared cores): ``mavstealth run
missions/paper-six-radars.toml --out job --no-sim``, ``mavstealth sitl serve --count 3
--instance-base 30 --missions job --speedup 5 --timekeeping``, ``mavstealth upload job --uav
uav-01 --uav uav-02 --uav uav-03 --endpoint 'tcp:127.0.0.1:{6060+10*i}' --start --log
job/flown.mcap --record 240``, cut with ``tests/data/cut_flown_log.py job/flown.mcap
tests/data/sitl_timekeeping_3uav.mcap --end-s 186 --position-every 3 --heartbeat-every 5``
(cells 0 and 1 held to their exit, the log ends 7 s into cell 2's window); the plan directory
(``plan.json``, ``missions/``) is ``tests/data/sitl_timekeeping_plan.tar.xz``.

The held segments were flown in GUIDED by the onboard time-keeping: no MISSION_ITEM_REACHED
for the entries and exits (the old review found no window in any cell and said FAIL for all
40). The SITL instances share no clock and the log has no SYSTEM_TIME, so the common clock is
the ground station's receive time (0.3-0.9 m of error at x5: link and pacing, not the
formation); the aligned figure is each vehicle's own clock after one constant shift.
"""

from __future__ import annotations

import dataclasses
import json
import tarfile
from pathlib import Path

import pytest

from mavstealth.runlog.flown import flown_from_contents
from mavstealth.runlog.review import read_run_log

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "sitl_timekeeping_3uav.mcap"
PLAN = DATA / "sitl_timekeeping_plan.tar.xz"
TOL_M = 0.030


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("plan")
    with tarfile.open(PLAN) as tar:
        tar.extractall(d, filter="data")
    return d


@pytest.fixture(scope="module")
def checked(plan_dir):
    from mavstealth.io.plan_dir import read_plan_dir
    from sim.core.flown import check_flown

    contents = read_run_log(FIXTURE)
    plan, scenario, missions = read_plan_dir(plan_dir)
    report, _, _ = check_flown(plan, scenario, missions, flown_from_contents(contents, FIXTURE),
                               aligned=flown_from_contents(contents, FIXTURE, clock="vehicle"))
    return contents, plan, scenario, missions, report


def test_the_fixture_is_small():
    assert FIXTURE.stat().st_size + PLAN.stat().st_size < 1.5e6


def test_held_windows_come_from_the_time_keeping_and_guided_spans(checked):
    contents, _plan, _sc, missions, report = checked
    fl = report.stats["flown"]
    cells = fl["cells"]
    assert [c["window_source"] for c in cells[:3]] == [["time-keeping"]] * 3
    assert all(c["window_source"] == [] for c in cells[3:])
    # the time-keeping flies each held segment in GUIDED: a GUIDED span per vehicle and cell
    for name, spans in fl["modes"].items():
        guided = [s for s in spans if s["mode"] == "GUIDED" and s["t_end_s"] - s["t_start_s"] > 5]
        assert len(guided) == 3, (name, spans)
    # ArduCopter reports a waypoint followed by a DO item as the DO item (17 for 16, ...), and in
    # GUIDED no held entry is reported at all: the review's reached rule (the item or a DO item up to
    # the next NAV item) counts the run-in's waypoints and never the entries 18, 26, 34
    from sim.core.flown import _reached_times

    reported = {seq for v in flown_from_contents(contents, FIXTURE).vehicles for _t, seq in v.reached}
    assert not reported & {18, 26, 34} and 17 in reported, sorted(reported)
    for m, v in zip(missions, flown_from_contents(contents, FIXTURE).vehicles):
        counted = _reached_times(m, v.reached, 0.0)
        assert 16 in counted and not counted.keys() & {18, 26, 34}, sorted(counted)


def test_per_cell_verdicts_are_measured_or_unknown_with_a_reason(checked):
    *_, report = checked
    fl = report.stats["flown"]
    assert fl["verdict_axis"] == "aligned"  # no shared clock in this log
    c0, c1, c2 = fl["cells"][:3]
    for c in (c0, c1):
        common, aligned = c["common"], c["aligned"]
        # common clock: the receive-time line (link delay and SITL pacing), decimetres
        assert common["max_m"] > 0.2
        # aligned: the formation itself; MAVLink's 1e-7 deg and 1 ms stamps put ~1-4 cm on top
        assert 0.01 < aligned["max_m"] < 0.1 and aligned["within"] >= 0.98, aligned
        assert len(aligned["pairs"]) == 3 and all(p["p95_m"] < 0.06 for p in aligned["pairs"])
        assert c["verdict"] == ("pass" if aligned["max_m"] <= TOL_M else "fail")
        assert c["axis"] == "aligned" and "mm" in c["reason"]
    assert c2["verdict"] == "unknown" and "ends inside the window" in c2["reason"]
    assert all(c["verdict"] == "unknown" and "not flown within the log" in c["reason"] for c in fl["cells"][3:])
    # one constant shift per vehicle of a few ms (the scripts' epochs seen 1-140 ms late, ms stamps)
    assert all(abs(s) < 0.02 for s in fl["time_shift_s"].values()), fl["time_shift_s"]
    assert fl["separation"]["verdict"] == "unknown"  # no violation, but the flight is not over
    assert 3.0 < report.min_separation_m < 4.0
    # the "no common window" of the cells not flown is not a violation
    assert not [v for v in report.violations if v.kind == "window"]
    assert report.status == (1 if "fail" in (c0["verdict"], c1["verdict"]) else 3)


def test_the_track_gives_the_same_windows_without_the_scripts_events(checked):
    """The fallbacks (the item reported reached, the track crossing the entry and exit waypoints)
    against the time-keeping's own events: the scripts enter on schedule, so they agree to a sample."""
    from sim.core.flown import check_flown

    contents, plan, scenario, missions, report = checked
    bare_contents = dataclasses.replace(contents, messages={}, raw={
        topic: [(t, b) for t, b in items if not (topic.startswith("/mavlink/") and b'"NAMED_VALUE_FLOAT"' in b)]
        for topic, items in contents.raw.items()})
    bare, _, _ = check_flown(plan, scenario, missions, flown_from_contents(bare_contents, FIXTURE))
    cells = bare.stats["flown"]["cells"]
    # without the scripts' events: the exits from the reported DO item after them (AUTO resumes
    # there), everything else from the track crossing the waypoints
    assert all(c["window_source"] and set(c["window_source"]) <= {"reached", "track"} for c in cells[:3]), \
        [c["window_source"] for c in cells[:3]]
    assert all("track" in c["window_source"] for c in cells[:3])
    speedup_s = 1 / 5.0  # the log's clock runs at wall time, the vehicles at x5
    for a, b in zip(bare.cells[:2], report.cells[:2]):
        assert a.t_open_s == pytest.approx(b.t_open_s, abs=2 * speedup_s)
        assert a.t_close_s == pytest.approx(b.t_close_s, abs=2 * speedup_s)


def test_review_and_check_report_both_axes(plan_dir, cli, tmp_path):
    r = cli("review", str(FIXTURE), "--plan", str(plan_dir), "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    flown = review["flown"]
    assert flown["clock"].startswith("the ground station's receive time")
    assert flown["aligned_by"].startswith("each vehicle's own clock")
    assert review["verdicts"]["flown_separation"] == "unknown"
    assert review["verdicts"]["flown_tolerance"] in ("FAIL", "unknown")
    assert [row["verdict"] for row in flown["held"][2:]] == ["unknown"] * 38
    text = cli("review", str(FIXTURE), "--plan", str(plan_dir))
    assert "Flown held windows per cell" in text.stdout and "cells 3-39: unknown, not flown within the log" in text.stdout
    assert "no common held window" not in text.stdout
    r = cli("check", str(plan_dir), "--flown", str(FIXTURE), "--json", str(tmp_path / "c.json"), "--no-png")
    check = json.loads((tmp_path / "c.json").read_text())
    assert r.returncode == check["status"] and r.returncode in (1, 3)
    assert check["stats"]["flown"]["cells"][0]["aligned"]["within"] >= 0.98
    assert ("FAIL (exit status 1)" if r.returncode == 1 else "UNKNOWN (exit status 3)") in r.stdout
