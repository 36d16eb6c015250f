"""Studies (issue 14): sweeps, the pure seeded tasks, and the Dask study on an in-process
LocalCluster (2 workers, threads): the same table on 1 and 2 workers, resume after a crash, a
failing task recorded, a bad --sweep refused before any task runs."""

from __future__ import annotations

import json
import math

import pytest

from mavstealth.io.scenario_file import parse_scenario_toml, read_scenario
from mavstealth.model.errors import PlanningError, ScenarioError
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection
from mavstealth.planning import study as study_mod
from mavstealth.planning.sweep import (PowerPolicy, SweepPoint, apply_point, check_sweep, parse_sweep,
                                       scenario_tables)
from paths import SHIPPED_SCENARIO

TINY = """
[scenario]
name = "tiny"
[origin]
lat_deg = 35.0
lon_deg = -117.0
alt_m = 700.0
[region]
width_km = 20.0
height_km = 20.0
cell_size_km = 5.0
[start]
x_km = 2.5
y_km = 2.5
[goal]
x_km = 17.5
y_km = 17.5
[swarm]
uav_count = 6
uav_rcs_m2 = 0.05
freq_hz = 1.0e9
min_separation_m = 2.0
box_m = [8.0, 8.0, 3.0]
altitude_m = 100.0
cruise_speed_m_s = 15.0
[planner]
ants = 8
iterations = 10
[formation]
starts = 1
iterations = 20
[[radars]]
name = "R1"
x_km = 8.0
y_km = 12.0
alt_m = 10.0
tx_power_w = 5.0
gain_db = 34.0
bandwidth_hz = 10.0e6
noise_figure_db = 3.0
losses_db = 6.0
[[radars]]
name = "R2"
x_km = 13.0
y_km = 6.0
alt_m = 10.0
tx_power_w = 5.0
gain_db = 34.0
bandwidth_hz = 10.0e6
noise_figure_db = 3.0
losses_db = 6.0
"""

# The figures of a row that depend on the machine, not on the inputs.
MACHINE_COLUMNS = ("seconds", "worker")


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def figures(rows):
    return [{k: v for k, v in r.items() if k not in MACHINE_COLUMNS} for r in rows]


def same_rows(a, b):
    assert len(a) == len(b) and a
    for x, y in zip(figures(a), figures(b)):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and math.isnan(x[k]):
                assert isinstance(y[k], float) and math.isnan(y[k]), k
            else:
                assert x[k] == y[k], k


# ---- sweeps -------------------------------------------------------------------------------------------


def test_scenario_tables_read_back_equal():
    for s in (read_scenario(SHIPPED_SCENARIO), parse_scenario_toml(TINY)):
        assert Scenario.from_dict(scenario_tables(s), source=s.source, source_text=s.source_text) == s


@pytest.mark.parametrize("text, path, value", [
    ("swarm.freq_hz=1e9,3e9", "swarm.freq_hz", (1e9, 3e9)),
    ("radars.pulses=1,4", "radars.pulses", (1, 4)),
    ("radars[1].x_km=10,12.5", "radars[1].x_km", (10, 12.5)),
    ("swarm.box_m[2]=3,4", "swarm.box_m[2]", (3, 4)),
    ("detection.model=marcum,swerling1", "detection.model", ("marcum", "swerling1")),
    ("swarm.phase_bits=true,false", "swarm.phase_bits", (True, False)),
])
def test_sweep_axes_parse(text, path, value):
    (axis,) = parse_sweep([text]).axes
    assert axis.path == path and axis.values == value


def test_swept_fields_reach_the_scenario():
    base = parse_scenario_toml(TINY)
    sweep = parse_sweep(["radars.pulses=1,4", "radars[1].x_km=10,12.5", "swarm.box_m[2]=3,4",
                         "detection.model=swerling1"])
    scenarios = check_sweep(base, sweep)
    assert len(scenarios) == 8 and len(sweep.points()) == 8
    last = scenarios[-1]
    assert [r.pulses for r in last.radars] == [4, 4] and last.radars[1].x_km == 12.5
    assert last.radars[0].x_km == base.radars[0].x_km and last.swarm.box_m == (8.0, 8.0, 4.0)
    assert last.detection.model.value == "swerling1"


BAD_SWEEPS = [
    ("swarm.freq=1e9", "--sweep swarm.freq", "unknown key"),
    ("swarm.freq_hz=1e15", "--sweep swarm.freq_hz", "must be <= 1e+12"),
    ("swarm.freq_hz=abc", "--sweep swarm.freq_hz", "must be a number"),
    ("swarm.freq_hz=", "--sweep swarm.freq_hz", "comma-separated values"),
    ("swarm.freq_hz=1e9,1e9", "--sweep swarm.freq_hz", "twice"),
    ("freq_hz", "--sweep", "PATH=V1,V2"),
    ("swarm.box_m=3", "--sweep swarm.box_m", "scalar"),
    ("swarm.box_m[3]=3", "--sweep swarm.box_m[3]", "index out of range"),
    ("radars.pfa=2", "--sweep radars.pfa", "must be < 1"),
    ("radars[5].x_km=1", "--sweep radars[5].x_km", "index out of range"),
    ("swarm.uav_count=1.5", "--sweep swarm.uav_count", "must be an integer"),
    ("swarm.uav_count=400", "--sweep swarm.uav_count", "too small to hold"),
    ("swarm.tolerance_m=0", "--sweep swarm.tolerance_m", "> 0"),
    ("swarm.tolerance_m=50", "--sweep swarm.tolerance_m", "tolerance_wavelengths"),
    ("detection.model=foo", "--sweep detection.model", "must be one of"),
    ("goal.x_km=21", "--sweep goal.x_km", "must lie in the region"),
]


@pytest.mark.parametrize("text, where, allowed", BAD_SWEEPS)
def test_bad_sweep_is_one_scenario_error(text, where, allowed):
    base = parse_scenario_toml(TINY)
    with pytest.raises(ScenarioError) as exc:
        check_sweep(base, parse_sweep([text]))
    assert str(exc.value).startswith(where) and allowed in str(exc.value)


def test_tolerance_in_metres_holds_in_every_band_and_power_keeps_the_range():
    base = parse_scenario_toml(TINY)
    sweep = parse_sweep(["swarm.freq_hz=1.5e8,3e9", "swarm.tolerance_m=0.005,0.5"])
    sigma = base.swarm.uav_count * base.swarm.uav_rcs_m2
    r0 = detection.range_for_pd(base.radars[0], base.swarm.wavelength_m, sigma, 0.5)
    for point, s in zip(sweep.points(), check_sweep(base, sweep)):
        p = point.as_dict()
        assert s.swarm.freq_hz == p["swarm.freq_hz"]
        assert s.swarm.tolerance_m == pytest.approx(p["swarm.tolerance_m"], rel=1e-12)
        # same-range (default): the incoherent swarm is detected at the same range in every band
        r = detection.range_for_pd(s.radars[0], s.swarm.wavelength_m, sigma, 0.5)
        assert r == pytest.approx(r0, rel=1e-9)
        assert s.radars[0].tx_power_w == pytest.approx(5.0 * (s.swarm.freq_hz / 1e9) ** 2)
    fixed = apply_point(base, SweepPoint((("swarm.freq_hz", 3e9),)), PowerPolicy.FIXED)
    assert fixed.radars[0].tx_power_w == 5.0
    r_fixed = detection.range_for_pd(fixed.radars[0], fixed.swarm.wavelength_m, sigma, 0.5)
    assert r_fixed == pytest.approx(r0 * 3 ** -0.5, rel=1e-6)  # R^4 ~ lambda^2


def test_tasks_are_seeded_and_named_by_their_inputs():
    base = parse_scenario_toml(TINY)
    sweep = parse_sweep(["swarm.tolerance_m=0.005,0.1"])
    a = study_mod.study_tasks(base, random_count=2, seed=3, sweep=sweep)
    b = study_mod.study_tasks(base, random_count=2, seed=3, sweep=sweep)
    c = study_mod.study_tasks(base, random_count=2, seed=4, sweep=sweep)
    assert [t.task_id for t in a] == [t.task_id for t in b] and len(a) == 6
    assert len({t.task_id for t in a}) == 6
    assert [t.task_id for t in a][::3] == [t.task_id for t in c][::3]  # the scenario layout does not move
    assert [t.task_id for t in a][1] != [t.task_id for t in c][1]
    # the same layouts (radar positions) at every point, with the point's radars
    assert [(r.x_km, r.y_km) for r in a[1].scenario.radars] == [(r.x_km, r.y_km) for r in a[4].scenario.radars]
    assert a[4].scenario.swarm.tolerance_m == pytest.approx(0.1)


def test_task_rows_carry_every_figure():
    base = parse_scenario_toml(TINY)
    (task,) = study_mod.study_tasks(base)
    r1 = study_mod.evaluate_task(task)
    r2 = study_mod.evaluate_task(task)
    assert r1.ok and [m["mode"] for m in r1.rows] == ["stealth", "baseline"]
    same_rows(list(r1.rows), list(r2.rows))
    st = r1.rows[0]
    for k in ("length_km", "max_pd", "mean_pd", "cumulative_pd", "aco_gap", "max_pd_ideal", "max_pd_expected",
              "cumulative_pd_baseline", "range_ratio", "seconds", "pd_source", "change_max_pd"):
        assert k in st
    assert st["pd_source"] == "held" and math.isnan(st["change_max_pd"])
    assert st["max_pd"] <= st["max_pd_baseline"] + 1e-12


def test_a_planning_error_is_the_tasks_error(monkeypatch):
    (task,) = study_mod.study_tasks(parse_scenario_toml(TINY))

    def fail(*_a, **_k):
        raise PlanningError("no path on this layout")

    monkeypatch.setattr(study_mod, "plan_scenario", fail)
    r = study_mod.evaluate_task(task)
    assert not r.ok and r.rows == () and r.error == "PlanningError: no path on this layout"


# ---- the command on an in-process LocalCluster ----------------------------------------------------------


def run_study(cli, tiny, out, *extra):
    return cli("study", tiny, "--random-layouts", "1", "--seed", "2", "--sweep", "swarm.tolerance_m=0.005,0.1",
               "--out", out, "--no-cache", "--threads", "--no-png", *extra)


def table(out):
    from mavstealth.cluster.results import read_table

    return read_table(out)


def test_same_table_on_one_and_two_workers_and_a_resume_runs_nothing(cli, tiny, tmp_path, monkeypatch):
    one = run_study(cli, tiny, tmp_path / "one", "--workers", "1")
    assert one.returncode == 0, one.stderr
    two = run_study(cli, tiny, tmp_path / "two", "--workers", "2")
    assert two.returncode == 0, two.stderr
    rows1, rows2 = table(tmp_path / "one"), table(tmp_path / "two")
    assert len(rows1) == 8  # 2 points x 2 layouts x 2 modes
    same_rows(rows1, rows2)
    assert {r["worker"] for r in rows2} <= {"0", "1"}
    csv_lines = (tmp_path / "two" / "study.csv").read_text().splitlines()
    assert len(csv_lines) == 9 and "swarm.tolerance_m" in csv_lines[0]
    doc = json.loads((tmp_path / "two" / "manifest.json").read_text())
    assert doc["done"] == 4 and doc["failed"] == 0 and doc["sweep"][0]["path"] == "swarm.tolerance_m"
    assert doc["seeds"] == {"layouts": 2, "colony": 1, "formation": 0}
    assert doc["scenario"]["toml"] == TINY and doc["versions"]["distributed"]
    # run again: every task is read back from DIR, nothing is submitted
    import mavstealth.cluster.runner as runner

    monkeypatch.setattr(runner, "run_task", lambda *a, **k: pytest.fail("a finished task ran again"))
    again = run_study(cli, tiny, tmp_path / "two", "--workers", "2")
    assert again.returncode == 0, again.stderr
    same_rows(table(tmp_path / "two"), rows2)


def test_resume_after_a_crash_runs_only_the_missing_tasks(cli, tiny, tmp_path, monkeypatch):
    from mavstealth.cluster.results import TaskStore

    real_save = TaskStore.save
    saved = []

    def save_then_crash(self, result):
        real_save(self, result)
        saved.append(result.task_id)
        if len(saved) == 2:
            raise KeyboardInterrupt  # the study is killed after two tasks finished

    monkeypatch.setattr(TaskStore, "save", save_then_crash)
    first = run_study(cli, tiny, tmp_path / "s", "--workers", "1")
    assert first.returncode == 130, first.stderr
    done = sorted(p.stem for p in (tmp_path / "s" / "tasks").glob("*.json"))
    assert done == sorted(saved) and len(done) == 2
    assert not (tmp_path / "s" / "study.parquet").exists()
    monkeypatch.setattr(TaskStore, "save", real_save)
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "s" / "tasks").glob("*.json")}
    second = run_study(cli, tiny, tmp_path / "s", "--workers", "2")
    assert second.returncode == 0, second.stderr
    # the two finished tasks were read back, not rerun (their files untouched); the other two ran
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert len(list((tmp_path / "s" / "tasks").glob("*.json"))) == 4
    whole = run_study(cli, tiny, tmp_path / "whole", "--workers", "2")
    assert whole.returncode == 0
    same_rows(table(tmp_path / "s"), table(tmp_path / "whole"))


def test_a_failing_task_is_recorded_and_the_study_goes_on(cli, tiny, tmp_path, monkeypatch):
    real = study_mod.plan_scenario

    def fail_on_layout_1(scenario, **kw):
        if scenario.radars[0].name == "R1" and scenario.radars[0].x_km != 8.0 and scenario.swarm.tolerance_m > 0.05:
            raise PlanningError("the goal cannot be reached on this layout")
        return real(scenario, **kw)

    monkeypatch.setattr(study_mod, "plan_scenario", fail_on_layout_1)
    r = run_study(cli, tiny, tmp_path / "f", "--workers", "2")
    assert r.returncode == 1 and "failed" in r.stdout and "the goal cannot be reached" in r.stdout
    doc = json.loads((tmp_path / "f" / "manifest.json").read_text())
    assert doc["done"] == 3 and doc["failed"] == 1
    (bad,) = [t for t in doc["tasks"] if t["status"] == "failed"]
    assert bad["layout"] == 1 and bad["error"] == "PlanningError: the goal cannot be reached on this layout"
    stored = json.loads((tmp_path / "f" / "tasks" / f"{bad['task']}.json").read_text())
    assert stored["status"] == "failed" and stored["rows"] == []
    assert len(table(tmp_path / "f")) == 6


def test_an_exception_on_a_worker_is_recorded(cli, tiny, tmp_path, monkeypatch):
    import mavstealth.cluster.runner as runner
    from mavstealth.cluster.worker import run_task

    def boom(task, *a, **k):
        if task.layout == 0 and task.point_index == 1:
            raise RuntimeError("worker ran out of memory")
        return run_task(task, *a, **k)

    monkeypatch.setattr(runner, "run_task", boom)
    r = run_study(cli, tiny, tmp_path / "x", "--workers", "2")
    assert r.returncode == 1
    doc = json.loads((tmp_path / "x" / "manifest.json").read_text())
    assert [t["error"] for t in doc["tasks"] if t["status"] == "failed"] == ["RuntimeError: worker ran out of memory"]


@pytest.mark.parametrize("sweep, allowed", [("swarm.freq=1", "unknown key"), ("swarm.freq_hz=0", "must be >= 1e+06"),
                                            ("radars.pfa=x", "must be a number"), ("swarm", "PATH=V1,V2")])
def test_a_bad_sweep_is_refused_before_any_task(cli, tiny, tmp_path, monkeypatch, sweep, allowed):
    import mavstealth.cluster.engine as engine

    monkeypatch.setattr(engine, "study_client", lambda *a, **k: pytest.fail("a cluster was started"))
    r = cli("study", tiny, "--sweep", sweep, "--out", tmp_path / "o", "--no-cache")
    assert r.returncode == 2 and r.stderr.count("error:") == 1 and allowed in r.stderr, r.stderr
    assert "--sweep" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_a_bad_scheduler_address_is_refused(cli, tiny, tmp_path):
    r = cli("study", tiny, "--scheduler", "localhost", "--out", tmp_path / "o", "--no-cache")
    assert r.returncode == 2 and r.stderr.count("error:") == 1 and "tcp://HOST:PORT" in r.stderr


def test_report_prints_the_summary_and_plots_draw(cli, tiny, tmp_path):
    out = tmp_path / "r"
    assert run_study(cli, tiny, out, "--workers", "2").returncode == 0
    r = cli("study", tiny, "--out", out, "--report")
    assert r.returncode == 0 and "Study: max Pd" in r.stdout and "1000 MHz: stealth advantage" in r.stdout
    from mavstealth.cli.plots.study_plots import draw_study

    doc = json.loads((out / "study.json").read_text())
    paths = draw_study(table(out), doc, out)
    assert [p.name for p in paths] == ["study-maxpd.png", "study-range.png", "study-table2.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


def test_advantage_by_band_finds_where_it_disappears():
    rows = []
    for i, (tol, s, b) in enumerate([(0.005, 0.1, 0.9), (0.03, 0.5, 0.9), (0.1, 0.895, 0.9), (0.5, 0.9, 0.9)]):
        for mode, pd in (("stealth", s), ("baseline", b)):
            rows.append({"task": f"t{i}", "mode": mode, "freq_hz": 1e9, "tolerance_m": tol, "max_pd": pd})
    (band,) = study_mod.advantage_by_band(rows)
    assert band["disappears_at_m"] == 0.1 and band["advantage"][0] == pytest.approx(0.8)
    assert study_mod.advantage_by_band(rows[:4])[0]["disappears_at_m"] is None


def test_changes_priced_on_request(cli, tiny, tmp_path):
    r = cli("study", tiny, "--changes", "--out", tmp_path / "c", "--no-cache", "--threads", "--workers", "1",
            "--no-png")
    assert r.returncode == 0, r.stderr
    stealth, baseline = table(tmp_path / "c")
    assert stealth["pd_source"] == "held+changes" and 0.0 <= stealth["change_max_pd"] <= 1.0
    assert 0.0 <= stealth["cumulative_pd_with_changes"] <= 1.0 and 0.0 <= stealth["held_max_pd_flown"] <= 1.0
    assert baseline["pd_source"] == "held" and math.isnan(baseline["change_max_pd"])


def test_task_files_round_trip_and_a_broken_one_is_rerun(tmp_path):
    from mavstealth.cluster.results import TaskStore, read_table, write_table
    from mavstealth.planning.study import TaskResult

    store = TaskStore(tmp_path)
    rows = ({"task": "t1", "mode": "stealth", "max_pd": 0.25, "change_max_pd": math.nan, "pd_source": "held"},
            {"task": "t1", "mode": "baseline", "max_pd": 0.5, "change_max_pd": math.nan, "pd_source": "held"})
    store.save(TaskResult("t1", rows, "", 1.5, "w0"))
    back = store.load("t1")
    assert back.ok and back.worker == "w0" and back.seconds == 1.5
    same_rows(list(back.rows), list(rows))
    store.save(TaskResult("t2", (), "MissionError: too many items", 0.1))
    assert store.load("t2").error == "MissionError: too many items"
    store.path("t3").write_text('{"task": "t3", "rows": [')  # killed while writing by hand: not ours, a miss
    assert store.load("t3") is None and store.load("missing") is None
    store.path("t4").write_text(store.path("t1").read_text())  # another task's file: a miss
    assert store.load("t4") is None
    write_table(list(rows), tmp_path)
    same_rows(read_table(tmp_path), list(rows))
