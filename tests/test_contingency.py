"""Skew/lag margins, the abort plan, the abort sweep and failure injection in ``check``.

The margins are checked against an independent scan of the decoded mission items (pymap3d to a
local frame, plain numpy distances); the escape and the abort are flown by the sim (its own
flight, its own frame); injections run the whole ``check`` command.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from missions_support import make_plan
from paths import SHIPPED_SCENARIO

from mavstealth.io.abort_files import ABORT_FILE_NAME, abort_plan_from_dict, abort_plan_to_dict, read_abort_plan
from mavstealth.io.mission_files import read_mission_dir, write_missions_for_plan
from mavstealth.io.plan_file import PLAN_FILE_NAME, write_plan
from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.model.errors import MissionFileError

N_UAV = 8


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """A plan directory: 8 UAVs, six cells of random formations, missions with margins and abort plan."""
    text = SHIPPED_SCENARIO.read_text(encoding="utf-8").replace("uav_count = 31", f"uav_count = {N_UAV}")
    scenario = parse_scenario_toml(text, source=str(SHIPPED_SCENARIO))
    plan = make_plan(scenario, moves="EDNE", seed=3)
    from dataclasses import replace

    plan = replace(plan, scenario_toml=text)
    out = tmp_path_factory.mktemp("job")
    write_plan(out / PLAN_FILE_NAME, plan)
    report = write_missions_for_plan(out, plan, scenario)
    return out, scenario, report


def _copy(job_dir: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "job"
    shutil.copytree(job_dir, dst)
    return dst


def _local_entry_configs(missions, seq_of, origin):
    """Decoded positions of every UAV at the item ``seq_of(m)``, local ENU at their centroid (N, 3)."""
    lat = np.array([next(it for it in m.items if it.seq == seq_of(m)).x * 1e-7 for m in missions])
    lon = np.array([next(it for it in m.items if it.seq == seq_of(m)).y * 1e-7 for m in missions])
    h = origin[2] + np.array([next(it for it in m.items if it.seq == seq_of(m)).z for m in missions])
    e, n, u = pymap3d.geodetic2enu(lat, lon, h, lat.mean(), lon.mean(), h.mean())
    return np.column_stack([e, n, u])


def test_held_lag_margin_matches_an_independent_scan(job):
    """In a held segment the geometry is rigid: UAV i displaced by L back along the track must keep
    every pair with it at min(3 m, its planned distance); the margin is where the first one closes."""
    out, scenario, report = job
    missions = read_mission_dir(out)
    origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
    d_min = scenario.swarm.min_separation_m
    checked = 0
    for seg_index in range(len(missions[0].segments)):
        entry = _local_entry_configs(missions, lambda m: m.segments[seg_index].entry_seq, origin)
        exit_ = _local_entry_configs(missions, lambda m: m.segments[seg_index].exit_seq, origin)
        # track direction: the centroid's motion, in the frame at the entry centroid
        lat = np.array([[next(it for it in m.items if it.seq == s).x * 1e-7 for m in missions]
                        for s in (missions[0].segments[seg_index].entry_seq, missions[0].segments[seg_index].exit_seq)])
        lon = np.array([[next(it for it in m.items if it.seq == s).y * 1e-7 for m in missions]
                        for s in (missions[0].segments[seg_index].entry_seq, missions[0].segments[seg_index].exit_seq)])
        e, n, u = pymap3d.geodetic2enu(lat[1].mean(), lon[1].mean(), origin[2] + 100.0, lat[0].mean(), lon[0].mean(),
                                       origin[2] + 100.0)
        track = np.array([e, n, u]) / np.linalg.norm([e, n, u])
        assert np.allclose(entry - entry.mean(0), exit_ - exit_.mean(0), atol=0.02)  # rigid while held
        window = next(w for w in report.margins.windows if w.window.label == f"cell {seg_index} held")
        for i in range(N_UAV):
            others = np.delete(np.arange(N_UAV), i)
            r = entry[i] - entry[others]
            need = np.minimum(d_min, np.linalg.norm(r, axis=1))
            lags = np.arange(0.0, window.lag_limit_m + 1e-3, 0.002)

            def closest(lag):  # (L, N-1) distances to the others with UAV i ``lag`` metres back
                return np.linalg.norm(r[None] - np.atleast_1d(lag)[:, None, None] * track[None, None], axis=-1)

            below = closest(lags[lags <= window.lag_m[i]]) - need[None]
            # up to the margin no pair with UAV i closes (2 cm: the decoding and the sampled window;
            # a graze between grid points is under 4 cm)
            assert below.min() >= -0.04, (seg_index, i, below.min())
            if window.lag_m[i] < window.lag_limit_m - 1e-6:  # and just past it one does
                past = closest(window.lag_m[i] + 0.005 * window.speed_m_s + 0.02) - need[None]
                assert past.min() < 0.02, (seg_index, i, past.min())
            checked += 1
    assert checked == N_UAV * len(missions[0].segments)


def test_margins_are_written_into_every_mission_and_the_index(job):
    out, _scenario, report = job
    index = json.loads((out / "missions" / "index.json").read_text())
    worst = index["summary"]["margins"]
    assert worst["worst_skew_s"] == pytest.approx(report.margins.worst_skew.min_skew_s)
    for m in read_mission_dir(out):
        margins = m.metadata["margins"]
        assert len(margins["windows"]) == len(report.margins.windows)
        assert margins["bound_s"] == pytest.approx(report.margins.uav_bound_s(m.uav))
        kinds = {w["kind"] for w in margins["windows"]}
        assert kinds == {"held", "change"}
        assert all(w["skew_s"] >= 0 for w in margins["windows"])


def test_the_fence_ceiling_lets_every_uav_reach_its_abort_layer(job):
    """The abort climbs each UAV to its own layer above the formation: a fence ceiling only over
    the planned flight braked every sim vehicle at the fence on its way up. Read back from the
    written files: the .plan geoFence's parameters and the JSON fence agree on it."""
    out, _scenario, report = job
    for m in read_mission_dir(out):
        layer_m = report.abort.layers_m[m.uav]
        assert m.fence is not None and m.fence.alt_max_m > layer_m + report.abort.layer_spacing_m
        plan = json.loads((out / "missions" / f"{m.name}.plan").read_text())
        assert plan["geoFence"]["polygons"], "the .plan carries the fence"


def test_missions_command_prints_the_worst_margins(job, cli, tmp_path):
    d = _copy(job[0], tmp_path)
    res = cli("missions", d)
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert re.search(r"skew/lag margins before a pair falls under 3 m \(worst\): lag \d+ ms", text)
    assert "abort plan: 8 layers" in text
    assert (d / "missions" / ABORT_FILE_NAME).is_file()


def test_abort_plan_round_trips_and_names_bad_fields(job, tmp_path):
    out, _scenario, report = job
    plan = read_abort_plan(out)
    again = abort_plan_from_dict(json.loads(json.dumps(abort_plan_to_dict(plan))))
    assert again.layers_m == plan.layers_m and again.sysids == plan.sysids
    assert np.array_equal(again.pads_deg, plan.pads_deg)
    assert all(np.array_equal(a.lateral_m, b.lateral_m) and np.array_equal(a.blocked, b.blocked)
               for a, b in zip(again.windows, plan.windows))
    assert np.diff(plan.layers_m).min() >= report.abort.min_separation_m
    assert plan.layers_m[0] - plan.band_top_m >= plan.layer_spacing_m - 1e-9
    doc = abort_plan_to_dict(plan)
    for path, value, needle in ((("layer_spacing_m",), -1.0, "layer_spacing_m"), (("uavs", 2, "sysid"), 300, "uavs[2]"),
                                (("windows", 1, "lateral_m"), [[1.0]], "windows[1]"),
                                (("layers_m",), [100.0 + 0.5 * k for k in range(N_UAV)], "layers_m"),
                                (("version",), 9, "version")):
        bad = json.loads(json.dumps(doc))
        target = bad
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        with pytest.raises(MissionFileError, match=re.escape(needle)):
            abort_plan_from_dict(bad, "abort.json")


def test_check_abort_sweep_passes_and_reports_every_moment(job, cli, tmp_path):
    d = _copy(job[0], tmp_path)
    res = cli("check", d, "--no-png", "--max-rows", "0", "--abort-sweep")
    assert res.returncode == 0, res.stdout
    text = " ".join(res.stdout.split())
    assert "abort sweep" in text and "PASS: abort sweep" in text
    doc = json.loads((d / "check.json").read_text())["abort_sweep"]
    changes = sum(1 for w in read_abort_plan(d).windows if w.kind == "change")
    assert doc["ok"] and doc["moments"] >= 100 + 2 * changes  # 100 random + start/middle/end of the changes
    assert min(o["min_m"] for o in doc["swarm"]) >= 3.0
    assert doc["single_worst"]["min_m"] >= 3.0


def test_check_abort_sweep_names_the_moment_of_a_violation(job, cli, tmp_path):
    """Every pad moved onto one spot: the descents collide, and the sweep says when and which phase."""
    d = _copy(job[0], tmp_path)
    path = d / "missions" / ABORT_FILE_NAME
    doc = json.loads(path.read_text())
    for u in doc["uavs"]:
        u["pad_lat_deg"], u["pad_lon_deg"] = doc["uavs"][0]["pad_lat_deg"], doc["uavs"][0]["pad_lon_deg"]
    path.write_text(json.dumps(doc))
    res = cli("check", d, "--no-png", "--max-rows", "0", "--abort-sweep", "--abort-moments", "5")
    assert res.returncode == 1
    text = " ".join(res.stdout.split())
    assert re.search(r"aborts under 3 m", text)
    assert re.search(r"t = +\d+\.\d+ s \((random|start of|middle of|end of)[^)]*\): swarm abort: 0\.000 m in descent", text)
    assert "FAIL: abort sweep" in text


def _bound(d: Path, uav: int) -> float:
    return read_abort_plan(d).bound_s[uav]


def test_check_lag_past_the_margin_is_caught_without_escape_and_escapes_with_it(job, cli, tmp_path):
    d = _copy(job[0], tmp_path)
    report = job[2]
    w = next(w for w in report.margins.windows if w.window.label == "cell 1 held")
    uav = int(np.argmin(w.lag_s))
    t_lag = 0.5 * (w.window.t0_s + w.window.t1_s)
    spec = f"uav-{uav + 1:02d}@{t_lag:.1f}:4.0"
    caught = cli("check", d, "--no-png", "--max-rows", "0", "--lag", spec, "--no-escape")
    assert caught.returncode == 1
    text = " ".join(caught.stdout.split())
    assert "separation violated" in text and "(escape off)" in text
    doc = json.loads((d / "check.json").read_text())
    inj = doc["injections"][0]
    assert inj["closest_to_it_m"] < 3.0
    left = cli("check", d, "--no-png", "--max-rows", "0", "--lag", spec)
    text = " ".join(left.stdout.split())
    assert "leaves by its planned escape" in text
    inj = json.loads((d / "check.json").read_text())["injections"][0]
    assert inj["closest_to_it_m"] >= 3.0, inj
    assert inj["closest_others_m"] >= 3.0
    assert "separation ok" in text
    assert _bound(d, uav) < 4.0


def test_check_skew_within_the_margin_flies_on(job, cli, tmp_path):
    """Half the tightest UAV's margin: it flies on late and no pair closes under 3 m.

    (A skew near a margin of seconds is not flown safely in the sim: at the slow-down into the
    landing grid the late UAV's controller overshoots by metres more than the planned, rigid
    kinematics the margins assume; docs/missions.md.)"""
    d = _copy(job[0], tmp_path)
    bounds = read_abort_plan(d).bound_s
    uav = int(np.argmin(bounds))
    res = cli("check", d, "--no-png", "--max-rows", "0", "--skew", f"uav-{uav + 1:02d}:{0.5 * bounds[uav]:.4f}")
    text = " ".join(res.stdout.split())
    assert "within its margin" in text and "separation ok" in text


@pytest.mark.parametrize("kind", ["land", "rtl", "gps", "link", "stop"])
def test_check_fail_reports_pairs_still_flying_and_the_stealth_without_it(job, cli, tmp_path, kind):
    d = _copy(job[0], tmp_path)
    report = job[2]
    w = next(w for w in report.margins.windows if w.window.label == "cell 1 held")
    t = 0.5 * (w.window.t0_s + w.window.t1_s)
    res = cli("check", d, "--no-png", "--max-rows", "0", "--fail", f"uav-03@{t:.1f}:{kind}")
    text = " ".join(res.stdout.split())
    assert f"uav-03: {kind} at t = " in text and "the others fly their missions on" in text
    assert "stealth with uav-03 gone" in text
    inj = json.loads((d / "check.json").read_text())["injections"][0]
    assert inj["kind"] == kind and len(inj["pair_min_m"]) == N_UAV
    assert set(inj["pd_without"]) >= {"2", "3"}  # the cells held after the failure
    if kind == "stop":
        assert res.returncode == 3  # it never finishes its mission
    else:
        assert res.returncode in (0, 1)
    if kind in ("gps", "link"):
        assert inj["closest_to_it_m"] >= 3.0, inj  # its escape, or its mission flown on


def test_check_injection_specs_are_validated(job, cli):
    d = job[0]
    for args, needle in ((("--lag", "uav-07@10"), "expected UAV@T:S"), (("--lag", "uav-99@10:1"), "uav-01 ... uav-08"),
                         (("--skew", "uav-02:-1"), "must be finite and >= 0"),
                         (("--fail", "uav-02@5:explode"), "stop, rtl, land, gps, link"),
                         (("--skew", "uav-02:0"), "must be a finite number of seconds > 0")):
        res = cli("check", d, "--no-png", *args)
        assert res.returncode == 2, (args, res.stdout)
        assert needle in " ".join((res.stderr + res.stdout).split()), (args, res.stderr)


def test_check_fail_gps_needs_the_abort_plan(job, cli, tmp_path):
    d = _copy(job[0], tmp_path)
    (d / "missions" / ABORT_FILE_NAME).unlink()
    res = cli("check", d, "--no-png", "--fail", "uav-02@300:gps")
    assert res.returncode == 2
    assert "no abort plan" in " ".join(res.stderr.split())
    assert math.isfinite(300.0)


def test_timekeeping_script_takes_its_abort_bound_from_the_margins(job):
    """The Lua script states the UAV's bound (its smallest margin), its layer and its level move per
    held cell; without an abort plan the bound is 0 (off) and the script is as before."""
    from mavstealth.io.timekeeping_files import escape_spec, lua_script
    from mavstealth.missions.timekeeping import track_table

    out, _scenario, report = job
    missions = read_mission_dir(out)
    plan = read_abort_plan(out)
    for m in missions[:3]:
        text = lua_script(track_table(m), escape=escape_spec(plan, m.uav))
        got = re.search(r"local BOUND_S, LAYER_M, CLIMB_M_S, LATERAL_M_S = ([\d.]+), ([\d.]+), ([\d.]+), ([\d.]+)", text)
        assert float(got[1]) == pytest.approx(report.margins.uav_bound_s(m.uav), abs=5e-5)
        assert float(got[2]) == pytest.approx(plan.layers_m[m.uav], abs=5e-4)
        rows = dict((int(c), (float(e), float(n))) for c, e, n in
                    re.findall(r"^  \[(\d+)\] = \{(-?[\d.]+), (-?[\d.]+)\}", text, re.M))
        held = [w for w in plan.windows if w.kind == "held"]
        assert len(rows) == len(held)
        for w in held:
            cell = int(w.label.split()[1])
            assert rows[cell] == pytest.approx(tuple(w.lateral_m[m.uav]), abs=5e-4)
        assert "vehicle:set_mode(MODE_RTL)" in text and "degraded()" in text
        assert text.count("{") == text.count("}") and text.count("(") == text.count(")")
    off = lua_script(track_table(missions[0]))
    assert "local BOUND_S, LAYER_M, CLIMB_M_S, LATERAL_M_S = 0.0000" in off


@pytest.mark.slow
def test_abort_command_brings_a_flying_sim_fleet_home_over_udp(job, cli, tmp_path):
    """`mavstealth abort` against `sim serve` vehicles in the middle of the forming (the UAVs
    moving apart from their pads into cell 0's slots, relative speeds of metres a second; real
    UDP on loopback, pymavlink on both ends): every vehicle takes GUIDED and the formation brake,
    climbs to its own layer, lands on its own pad, and no pair comes within 3 m from the abort's
    first message on (the sim's truth sampled every ~5 ms wall). The command runs in this process,
    beside the server's thread: its bursts share the GIL with the flight (the timing a loaded host
    gives; its targets are timed on the vehicles' clock, so a late burst moves no one)."""
    import threading
    import time

    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import ParamCheck, UploadOptions, upload_fleet
    from sim.mavlink.serve import FleetOptions, build_server

    d = _copy(job[0], tmp_path)
    scenario = job[1]
    missions = list(read_mission_dir(d))
    plan = read_abort_plan(d)
    forming = next(w for w in plan.windows if w.label == "forming cell 0")
    o = scenario.origin
    server = build_server(FleetOptions(time_factor=10.0, home=(o.lat_deg, o.lon_deg, o.alt_m), telemetry_hz=4.0),
                          missions=missions, ports=[0] * len(missions))
    with server:
        fleet_file = tmp_path / "fleet.toml"
        fleet_file.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{port}"\n'
                                      for m, port in zip(missions, server.ports)))
        fleet = Fleet.from_file(fleet_file, missions)
        started = upload_fleet(missions, fleet, UploadOptions(start=True, param_check=ParamCheck.OFF))
        assert all(r.started for r in started.results), [r.error for r in started.results]
        sim = server.flight.sim
        seg = missions[0].segments[0]
        tl = sim.executor._tl[0]  # uav-01's reference reaches cell 0's entry at t1 (sim time)
        offset = float(tl.t1[int(np.flatnonzero(tl.seq == seg.entry_seq)[0])]) - seg.t_entry_s
        while sim.t_s < offset + 0.5 * (forming.t0_s + forming.t1_s):
            time.sleep(0.005)
        samples: list[np.ndarray] = []
        sample_t: list[float] = []
        first: list[float] = []
        stop = threading.Event()

        def sample():
            while not stop.is_set():
                samples.append(sim.state.position_m.copy())
                sample_t.append(sim.t_s)
                if not first and any(v.mode.value != "mission" for v in server.vehicles):
                    first.append(sim.t_s)
                time.sleep(0.005)

        watcher = threading.Thread(target=sample, daemon=True)
        watcher.start()
        res = cli("abort", d, "--fleet", fleet_file)
        assert res.returncode == 0, res.stdout + res.stderr
        text = " ".join(res.stdout.split())
        assert "abort started on 8 vehicles" in text
        assert text.count(": GUIDED") == len(missions), text  # every one braked with the formation
        landed_at = {}
        deadline = time.monotonic() + 150.0
        while time.monotonic() < deadline and len(landed_at) < len(missions):
            for i in range(len(missions)):
                if i not in landed_at and sim.landed(i):
                    landed_at[i] = sim.t_s
            time.sleep(0.01)
        stop.set()
        watcher.join()
        final = sim.state.position_m.copy()
    assert len(landed_at) == len(missions), f"landed: {sorted(landed_at)}"
    t = np.array(sample_t)
    p = np.array(samples[:len(t)])
    p, t = p[t >= first[0]], t[t >= first[0]]
    gaps = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1) + np.eye(len(missions))[None] * 1e9
    k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    assert gaps.min() >= 3.0, (f"closest pair {gaps.min():.3f} m (uav {k[1] + 1}-{k[2] + 1}) "
                               f"{t[k[0]] - first[0]:.1f} s after the first message, sent at mission t "
                               f"{first[0] - offset:.1f} s")
    pads = np.array([[m.home_lat_deg, m.home_lon_deg] for m in missions])
    at = sim.executor.geodetic_to_enu(pads[:, 0], pads[:, 1], np.full(len(pads), o.alt_m))  # the sim's own frame
    assert np.hypot(final[:, 0] - at[:, 0], final[:, 1] - at[:, 1]).max() < 2.0  # each on its own pad
    # each vehicle's highest point from the abort on is its layer: the formation flies below the band's
    # top, every layer lies above it, and a vehicle leaves its layer only downwards (its descent)
    layer = p[:, :, 2].max(axis=0)
    assert layer.min() > plan.band_top_m, (layer, plan.band_top_m)
    order = np.argsort(layer)
    assert np.diff(layer[order]).min() >= plan.layer_spacing_m - 0.5  # one layer each, 3.5 m apart


def test_swarm_abort_missions_keep_the_vertical_order_and_stagger_the_descents(job):
    """From any positions: layers by altitude rank, one climb time for all, holds over the pads
    that end lowest layer first, descent_gap_s apart; NAV_LAND on the own pad."""
    from mavstealth.missions.escape import swarm_abort_missions
    from mavstealth.model.mission_item import Autopilot, MavCmd

    plan = read_abort_plan(job[0])
    rng = np.random.default_rng(5)
    lat = plan.pads_deg[:, 0] + rng.uniform(0.01, 0.02, N_UAV)
    lon = plan.pads_deg[:, 1] + rng.uniform(0.01, 0.02, N_UAV)
    alt = rng.uniform(90.0, 110.0, N_UAV)
    missions = swarm_abort_missions(plan, lat, lon, alt, Autopilot.ARDUPILOT)
    layer = np.array([m.metadata["layer_m"] for m in missions])
    assert np.array_equal(np.argsort(layer), np.argsort(alt))  # the vertical order is kept
    assert np.allclose(np.sort(layer), plan.layers_m)
    climb = [next(it for it in m.items if it.command == MavCmd.DO_CHANGE_SPEED) for m in missions]
    t_climb = np.abs(layer - alt) / np.array([c.param2 for c in climb])
    assert np.ptp(t_climb) <= 1e-5 * t_climb.max() + 1e-6  # one synchronized leg (float32 speeds)
    ends = np.array([m.metadata["transit_s"] + m.metadata["hold_s"] for m in missions])
    order = np.argsort(layer)
    assert np.allclose(np.diff(ends[order]), plan.descent_gap_s)
    for m, (plat, plon) in zip(missions, plan.pads_deg):
        land = m.items[-1]
        assert land.command == MavCmd.NAV_LAND and (land.x, land.y) == (round(plat * 1e7), round(plon * 1e7))


def test_ctrl_c_during_upload_start_prints_the_exact_abort_command(job, cli, tmp_path, monkeypatch):
    """Ctrl-C in `upload --start`: the abort command is printed, and it is one the CLI runs (here
    against vehicles that are not there: it names each one it could not stop)."""
    import shlex

    from mavstealth.cli.commands import upload

    d = _copy(job[0], tmp_path)

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(upload, "_run_with_progress", interrupted)
    endpoint = "udpout:127.0.0.1:{9+i}"
    res = cli("upload", d, "--start", "--endpoint", endpoint)
    assert res.returncode != 0
    assert "To bring them all home:" in " ".join(res.stderr.split())
    lines = [x for x in res.stderr.splitlines() if x.startswith("mavstealth abort ")]
    assert len(lines) == 1, res.stderr
    argv = shlex.split(lines[0])
    assert argv[:3] == ["mavstealth", "abort", str(d)] and argv[3:] == ["--endpoint", endpoint]
    res = cli(*argv[1:], "--timeout-s", "0.02")
    assert res.returncode == 2  # a link error: the vehicles that could not be stopped are named
    text = " ".join((res.stderr + res.stdout).split())
    assert "uav-01: not held" in text and "DO_SET_MODE LOITER timed out" in text


def test_cross_distances_match_scipy():
    from scipy.spatial.distance import cdist

    from mavstealth.physics.separation import cross_distances_m

    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(4, 7, 3)) * 50, rng.normal(size=(4, 5, 3)) * 50
    got = cross_distances_m(a, b)
    want = np.stack([cdist(x, y) for x, y in zip(a, b)])
    assert np.allclose(got, want, rtol=4 * np.finfo(float).eps, atol=0)


def test_timekeeping_script_compiles_as_lua_with_and_without_the_escape(job):
    """Lua 5.4 (lupa) loads both scripts: the escape code is valid Lua, inert without an abort plan."""
    import lupa
    from mavstealth.io.timekeeping_files import escape_spec, lua_script
    from mavstealth.missions.timekeeping import track_table

    out = job[0]
    missions = read_mission_dir(out)
    plan = read_abort_plan(out)
    load = lupa.LuaRuntime().eval("function(s) local f, e = load(s); if f then return 'ok' end; return e end")
    for m in missions[:2]:
        for esc in (None, escape_spec(plan, m.uav)):
            assert load(lua_script(track_table(m), escape=esc)) == "ok"


def _serve_job(missions, scenario):
    from sim.mavlink.serve import FleetOptions, build_server

    o = scenario.origin
    return build_server(FleetOptions(time_factor=10.0, home=(o.lat_deg, o.lon_deg, o.alt_m), telemetry_hz=4.0),
                        missions=missions, ports=[0] * len(missions))


def _sigint_when_flying(cmd, sim, n, timeout_s=90.0):
    """Run ``cmd``, SIGINT it once all ``n`` vehicles of ``sim`` fly their missions; (rc, stdout, stderr)."""
    import signal
    import subprocess
    import time

    from sim.core.executor import VehicleMode

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and proc.poll() is None:
            if all(sim.mode(i) in (VehicleMode.RUNNING, VehicleMode.WAITING) for i in range(n)):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the command ended before the fleet flew: " + proc.stderr.read()[-2000:]
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


@pytest.mark.slow
def test_sigint_during_upload_start_record_offers_the_abort_of_the_flying_fleet(job, tmp_path, console_script):
    """A real SIGINT to `mavstealth upload --start --record` (its own process) while the sim
    fleet flies: exit 130 and, on stderr, the one-line abort command for this directory and fleet
    file, which the CLI parses as such."""
    import shlex

    d = _copy(job[0], tmp_path)
    missions = list(read_mission_dir(d))
    server = _serve_job(missions, job[1])
    with server:
        fleet_file = tmp_path / "fleet.toml"
        fleet_file.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{port}"\n'
                                      for m, port in zip(missions, server.ports)))
        rc, _out, err = _sigint_when_flying([*console_script, "upload", str(d), "--fleet", str(fleet_file), "--start",
                                             "--record", "120", "--log", str(tmp_path / "run.mcap"), "--param-check", "off",
                                             "--no-progress"],
                                            server.flight.sim, len(missions))
    assert rc == 130, err[-2000:]
    assert "To bring them all home:" in " ".join(err.split())
    lines = [x for x in err.splitlines() if x.startswith("mavstealth abort ")]
    assert len(lines) == 1, err[-2000:]
    assert shlex.split(lines[0])[1:] == ["abort", str(d), "--fleet", str(fleet_file)]


def test_sigint_during_run_upload_start_offers_the_abort(tmp_path):
    """A real SIGINT to `mavstealth run --upload PATTERN --start` (its own process, the job
    replaced by a wait so that no planning runs: the interrupt arrives where the fleet would be
    flying): exit 130 and the one-line abort command for the run's output directory."""
    import shlex
    import signal
    import subprocess
    import sys

    script = ("import sys, time\n"
              "from mavstealth.cli import run_job\n"
              "def execute(self):\n"
              "    print('EXECUTING', flush=True)\n"
              "    time.sleep(60)\n"
              "run_job.RunJob.execute = execute\n"
              "from mavstealth.cli.main import main\n"
              "sys.exit(main(sys.argv[1:]))\n")
    out_dir = tmp_path / "out"
    pattern = "udpout:127.0.0.1:{15000+i}"
    proc = subprocess.Popen([sys.executable, "-c", script, "run", str(SHIPPED_SCENARIO), "--out", str(out_dir),
                             "--no-sim", "--no-progress", "--upload", pattern, "--start"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "EXECUTING", proc.stderr.read()[-2000:]
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err[-2000:]
    assert "To bring them all home:" in " ".join(err.split())
    lines = [x for x in err.splitlines() if x.startswith("mavstealth abort ")]
    assert len(lines) == 1, err[-2000:]
    assert shlex.split(lines[0])[1:] == ["abort", str(out_dir), "--endpoint", pattern]


def test_abort_of_a_partial_fleet_takes_the_lowest_layers_and_its_own_pads(job, cli, tmp_path):
    """`abort --uav`: the plan restricted to those UAVs (their pads and sysids, the lowest layers,
    their exits); an unknown name is refused naming it, before any traffic."""
    from mavstealth.missions.escape import swarm_abort_missions
    from mavstealth.model.mission_item import Autopilot

    plan = read_abort_plan(job[0])
    sub = plan.subset([5, 1, 6])
    assert sub.uav_count == 3 and sub.layers_m == plan.layers_m[:3]
    assert np.array_equal(sub.pads_deg, plan.pads_deg[[5, 1, 6]]) and sub.sysids == tuple(plan.sysids[i] for i in (5, 1, 6))
    assert all(np.array_equal(w.blocked, v.blocked[[5, 1, 6]]) for w, v in zip(sub.windows, plan.windows))
    aborts = swarm_abort_missions(sub, sub.pads_deg[:, 0] + 1e-3, sub.pads_deg[:, 1], np.array([100.0, 90.0, 95.0]),
                                  Autopilot.ARDUPILOT)
    assert [m.metadata["layer_m"] for m in aborts] == [sub.layers_m[2], sub.layers_m[0], sub.layers_m[1]]
    for bad in ([], [1, 1], [N_UAV]):
        with pytest.raises(ValueError, match="subset"):
            plan.subset(bad)
    res = cli("abort", job[0], "--uav", "uav-01", "--uav", "uav-99", "--endpoint", "udpout:127.0.0.1:{9+i}")
    assert res.returncode == 2 and "--uav uav-99: not in" in " ".join(res.stderr.split())
