"""The run log: Foxglove schemas, every channel round-tripped through the official mcap reader and
validated against the schema it registered, crash safety (exception, SIGKILL), thread safety."""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from mavstealth.runlog import foxglove
from mavstealth.runlog import schemas as rs
from mavstealth.model.frame_record import Direction, FrameRecord
from mavstealth.runlog.review import read_run_log
from mavstealth.runlog.messages import SimLogRates, dumps, jsonable, mission_messages
from mavstealth.runlog.writer import RunLog

sys.path.insert(0, str(Path(__file__).parent))
import runlog_fixtures as fx  # noqa: E402

# --------------------------------------------------------------------------------------------
# Foxglove schemas: the official files, vendored (mavstealth/runlog/foxglove_schemas/).

VENDORED = Path(foxglove.__file__).parent / "foxglove_schemas"

# (schema, its vendored file, required top-level fields, length and sha256 of the file): the files of
# @foxglove/schemas 2.1.0 (generated from github.com/foxglove/foxglove-sdk schemas/jsonschema/*.json;
# GeoJSON, FrameTransform and SceneUpdate compared byte for byte with the repository's files).
FOXGLOVE_TABLE = [
    ("foxglove.LocationFix", "LocationFix.json", ["timestamp", "frame_id", "latitude", "longitude", "altitude",
                                                  "position_covariance", "position_covariance_type"], 4309,
     "95f0593820c44c7b573c0038ab17670b972a1843ce1e7267cae68fb622e801c2"),
    ("foxglove.GeoJSON", "GeoJSON.json", ["geojson"], 345,
     "abb4c1e7ef3a3a656df58e97d61c56aa9c21a821c208efac1bc7bee00950ae1b"),
    ("foxglove.Log", "Log.json", ["timestamp", "level", "message", "name", "file", "line"], 1790,
     "9602ec5df10d88c9da8b73b1979f9eeaa32802de744ba1f7887dfc3a09b4d932"),
    ("foxglove.FrameTransform", "FrameTransform.json", ["timestamp", "parent_frame_id", "child_frame_id",
                                                        "translation", "rotation"], 2809,
     "2e69a6dede05bd8f860ac8492cb482c01ced5038281b7e8909648dab2f203c7a"),
    ("foxglove.PosesInFrame", "PosesInFrame.json", ["timestamp", "frame_id", "poses"], 2617,
     "84cdef3a262e2d9749c945f85632e5008f4ecc0215a78d9cf3502ae1809a83eb"),
    ("foxglove.SceneUpdate", "SceneUpdate.json", ["deletions", "entities"], 49990,
     "bc563208a8b4bb2eaecd17713405ef2d9ba87264ac73ae375ba5ab30368c8991"),
]


@pytest.mark.parametrize("name, file, required, length, sha", FOXGLOVE_TABLE)
def test_foxglove_schema_is_the_vendored_official_file(name, file, required, length, sha):
    data = (VENDORED / file).read_bytes()
    assert len(data) == length and hashlib.sha256(data).hexdigest() == sha
    assert foxglove.schema_bytes(name) == data  # what the log registers: the file verbatim
    schema = foxglove.SCHEMA_BUILDERS[name]()
    assert schema == json.loads(data) and schema["title"] == name and schema["required"] == required
    jsonschema.Draft7Validator.check_schema(schema)


def test_location_fix_schema_has_the_official_fields():
    props = foxglove.location_fix_schema()["properties"]
    assert {"heading", "velocity", "color", "metadata"} <= set(props)
    assert props["color"]["required"] == ["r", "g", "b", "a"]


def test_vendored_schemas_say_their_version_and_licence():
    readme = (VENDORED / "README.md").read_text(encoding="utf-8")
    assert "@foxglove/schemas" in readme and "2.1.0" in readme
    assert "MIT License" in (VENDORED / "LICENSE").read_text(encoding="utf-8")
    assert sorted(p.name for p in VENDORED.glob("*.json")) == sorted(row[1] for row in FOXGLOVE_TABLE)


def test_scene_entity_layout():
    entity = foxglove.scene_update_schema()["properties"]["entities"]["items"]
    assert entity["title"] == "foxglove.SceneEntity"
    assert list(entity["properties"]) == ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                                          "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                                          "models"]
    sphere = entity["properties"]["spheres"]["items"]
    assert list(sphere["properties"]) == ["pose", "size", "color"]
    assert list(sphere["properties"]["pose"]["properties"]["orientation"]["properties"]) == ["x", "y", "z", "w"]
    assert list(sphere["properties"]["color"]["properties"]) == ["r", "g", "b", "a"]
    assert entity["properties"]["lifetime"]["title"] == "duration"


@pytest.mark.parametrize("time_ns, sec, nsec", [
    (0, 0, 0), (1, 0, 1), (999_999_999, 0, 999_999_999), (1_000_000_000, 1, 0),
    (1_765_600_000_123_456_789, 1_765_600_000, 123_456_789),
])
def test_timestamp_layout(time_ns, sec, nsec):
    assert foxglove.timestamp(time_ns) == {"sec": sec, "nsec": nsec}


def test_negative_time_refused():
    with pytest.raises(ValueError, match="time_ns = -1"):
        foxglove.timestamp(-1)


def test_builders_validate():
    t = 1_765_600_000_500_000_000
    cases = [
        ("foxglove.LocationFix", foxglove.location_fix(t, "uav-01", 35.0, -117.0, 800.0)),
        ("foxglove.GeoJSON", foxglove.geojson({"type": "Point", "coordinates": [-117.0, 35.0]})),
        ("foxglove.Log", foxglove.log(t, foxglove.LogLevel.WARNING, "hello", file="x.py", line=3)),
        ("foxglove.FrameTransform", foxglove.frame_transform(t, "world", "swarm", (1.0, 2.0, 3.0))),
        ("foxglove.PosesInFrame", foxglove.poses_in_frame(t, "world", [(0, 0, 0), (1, 1, 1)])),
        ("foxglove.SceneUpdate", foxglove.scene_update(
            [foxglove.scene_entity(t, "world", "e", spheres=[foxglove.sphere((0, 0, 0), 1.0, (1, 0, 0, 1))],
                                   cubes=[foxglove.cube((0, 0, 0), (1, 2, 3), (0, 1, 0, 1))],
                                   cylinders=[foxglove.cylinder((0, 0, 0), (1, 1, 1), (0, 0, 1, 1))],
                                   lines=[foxglove.line_strip([(0, 0, 0), (1, 1, 1)], 2.0, (1, 1, 1, 1))],
                                   texts=[foxglove.text((0, 0, 1), "R1", 12.0)], metadata={"k": "v"})],
            [foxglove.scene_deletion(t)])),
    ]
    for name, message in cases:
        jsonschema.validate(message, foxglove.SCHEMA_BUILDERS[name]())
    bad = foxglove.location_fix(t, "uav-01", 35.0, -117.0, 800.0)
    bad["timestamp"]["nsec"] = 1_000_000_000
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, foxglove.location_fix_schema())


def test_every_topic_has_a_valid_schema():
    for name in list(rs.MAVSTEALTH_SCHEMAS) + list(foxglove.SCHEMA_BUILDERS):
        jsonschema.Draft7Validator.check_schema(rs.schema_dict(name))
    for topic in rs.TOPIC_SCHEMAS:
        assert rs.schema_for_topic(topic) in rs.MAVSTEALTH_SCHEMAS or rs.schema_for_topic(topic) in foxglove.SCHEMA_BUILDERS
    with pytest.raises(ValueError, match="not a run log topic"):
        rs.schema_for_topic("/nope")


# --------------------------------------------------------------------------------------------
# Round trip of every channel through the official reader.


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("runlog") / "run.mcap"
    written = fx.write_full_run(path)
    return path, written


def _read_official(path: Path):
    """(schemas by topic, messages by topic as (log_time, decoded), metadata, summary) via mcap.reader."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        by_topic: dict[str, list] = {}
        schemas: dict[str, object] = {}
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            schemas[channel.topic] = schema
            by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return schemas, by_topic, metadata, summary


def test_every_message_valid_against_its_registered_schema(full_run):
    path, _ = full_run
    schemas, by_topic, _, summary = _read_official(path)
    validators = {}
    for topic, msgs in by_topic.items():
        schema = schemas[topic]
        assert schema.name == rs.schema_for_topic(topic), topic
        assert json.loads(schema.data) == rs.schema_dict(schema.name)
        v = validators.setdefault(schema.name, jsonschema.Draft7Validator(json.loads(schema.data)))
        for log_time, m in msgs:
            v.validate(m)
            if "timestamp" in m:  # the Foxglove time field is the log time
                assert m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"] == log_time, topic
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert summary.statistics.message_count == sum(len(v) for v in by_topic.values())


def test_foxglove_messages_valid_against_the_vendored_official_schema(full_run):
    """Every Foxglove-typed channel registers the official file verbatim, and each of its messages
    validates against that file (not against our own copy of it)."""
    path, _ = full_run
    schemas, by_topic, _, _ = _read_official(path)
    files = {name: (VENDORED / file).read_bytes() for name, file, *_ in FOXGLOVE_TABLE}
    seen = set()
    for topic, msgs in by_topic.items():
        name = schemas[topic].name
        if not name.startswith("foxglove."):
            continue
        assert bytes(schemas[topic].data) == files[name], topic
        v = jsonschema.Draft7Validator(json.loads(files[name]))
        for _, m in msgs:
            v.validate(m)
        seen.add(name)
    assert seen == {"foxglove.LocationFix", "foxglove.GeoJSON", "foxglove.Log", "foxglove.FrameTransform",
                    "foxglove.SceneUpdate"}


def test_topics_present(full_run):
    path, _ = full_run
    _, by_topic, _, _ = _read_official(path)
    expected = {t for t in rs.TOPIC_SCHEMAS if not t.startswith("/flown/")}  # (a recorded flight's)
    expected |= {rs.MISSIONS_PREFIX + f"uav-{u + 1:02d}" for u in range(fx.N_UAV)}
    expected |= {rs.SIM_FIX_PREFIX + f"uav-{u + 1:02d}" for u in range(fx.N_UAV)}
    expected |= {rs.MAVLINK_PREFIX + f"uav-{t + 1:02d}" for t in range(fx.FRAME_THREADS)}
    assert set(by_topic) == expected


def test_metadata_round_trip(full_run):
    path, written = full_run
    _, _, metadata, _ = _read_official(path)
    scen = metadata[rs.META_SCENARIO]
    assert scen["toml"] == fx.SCENARIO_PATH.read_text(encoding="utf-8")
    assert json.loads(scen["parsed_json"]) == jsonable(written["scenario"])
    run = metadata[rs.META_RUN]
    assert json.loads(run["argv"])[:2] == ["mavstealth", "run"]
    assert run["seed"] == "5" and run["log_format_version"] == rs.RUNLOG_VERSION
    versions = metadata[rs.META_VERSIONS]
    import mcap
    from importlib.metadata import version
    assert versions["mcap"] == version("mcap") and versions["numpy"] == np.__version__
    assert mcap is not None
    end = metadata[rs.META_END]
    assert end["status"] == "failed" and end["exit_code"] == "1"
    assert int(end["mavlink_frames"]) == fx.FRAME_THREADS * fx.FRAMES_PER_THREAD


def test_plan_channels_round_trip(full_run):
    path, written = full_run
    _, by_topic, _, _ = _read_official(path)
    plan = written["plan"]
    cells = [m for _, m in by_topic[rs.PLAN_CELLS]]
    assert [c["k"] for c in cells] == list(range(fx.N_CELLS))
    for c, pc in zip(cells, plan.cells):
        np.testing.assert_allclose(c["offsets_m"], pc.offsets_m, atol=0, rtol=0)
        assert c["phase_bits"] == pc.phase_bits.tolist()
        assert c["pd_stealth"] == pc.pd_stealth and c["pd_baseline"] == pc.pd_baseline
        assert (c["required_tolerance_m"] is None) == (not math.isfinite(pc.required_tolerance_m))
        assert c["tolerance_sufficient"] == (pc.required_tolerance_m >= written["scenario"].swarm.tolerance_m)
        assert [s["radar"] for s in c["sectors"]] == list(pc.radars) or not pc.radars
    summary = by_topic[rs.PLAN_SUMMARY][0][1]
    assert [p["mode"] for p in summary["paths"]] == ["stealth", "baseline"]
    assert summary["paths"][1]["cells"][0] == [0, 1]
    assert summary["metrics"] == plan.metrics
    maps = {m["mode"]: m for _, m in by_topic[rs.PLAN_DETECTION_MAP]}
    np.testing.assert_array_equal(np.array(maps["baseline"]["pd"]).reshape(40, 40), written["pd_map"])
    conv = by_topic[rs.PLAN_CONVERGENCE][0][1]
    assert conv["best_cost"] == list(plan.convergence)
    assert conv["gap_percent"] == pytest.approx(0.5, abs=1e-9)
    geo = json.loads(by_topic[rs.PLAN_TRAJECTORY][0][1]["geojson"])
    kinds = [f["properties"]["kind"] for f in geo["features"]]
    assert kinds.count("radar") == 6 and kinds.count("path") == 2 and "start" in kinds and "goal" in kinds
    fixes = [m for _, m in by_topic[rs.PLAN_PATH_FIX]]
    assert len(fixes) == fx.N_CELLS
    # Cell (0, 0) centre at (2.5 km, 2.5 km) of the origin (35 N, 117 W): 1 deg lat ~ 110.9 km.
    assert fixes[0]["latitude"] == pytest.approx(35.0 + 2500.0 / 110_950.0, abs=2e-4)
    assert fixes[0]["altitude"] == 700.0 + 100.0  # heights above the origin, as the missions')


def test_missions_round_trip_exact(full_run):
    path, written = full_run
    _, by_topic, _, _ = _read_official(path)
    for m in written["missions"]:
        msg = by_topic[rs.MISSIONS_PREFIX + m.name][0][1]
        assert msg["sysid"] == m.sysid and msg["autopilot"] == "ardupilot"
        assert len(msg["items"]) == len(m.items)
        for got, item in zip(msg["items"], m.items):
            assert (got["seq"], got["command"], got["frame"], got["x"], got["y"]) == (
                item.seq, item.command, item.frame, item.x, item.y)
            for p in ("param1", "param2", "param3", "param4", "z"):
                want = getattr(item, p)
                assert got[p] == (None if math.isnan(want) else want)
        assert [s["t_entry_s"] for s in msg["segments"]] == [s.t_entry_s for s in m.segments]


def test_sim_channels_keep_peaks(full_run):
    path, written = full_run
    t, pos, err, cell, sep, pair = written["sim"]
    _, by_topic, _, _ = _read_official(path)
    errors = [m for _, m in by_topic[rs.SIM_FORMATION_ERROR]]
    # The spike sits between two logged samples: the window maximum keeps it.
    assert fx.SPIKE[0] * 0.5 % 2.0 != 0.0
    assert max(e["error_m"][fx.SPIKE[1]] for e in errors) == pytest.approx(fx.SPIKE[2])
    assert max(e["max_m"] for e in errors) == pytest.approx(np.nanmax(err))
    assert all(e["cell"] >= 0 for e in errors)
    seps = [m for _, m in by_topic[rs.SIM_SEPARATION]]
    assert min(s["min_m"] for s in seps) == pytest.approx(fx.DIP[1])
    assert any(not s["ok"] for s in seps)
    fixes = [m for _, m in by_topic[rs.SIM_FIX_PREFIX + "uav-01"]]
    assert len(fixes) == written["logged_samples"]
    tf = [m for _, m in by_topic[rs.SIM_TF]]
    np.testing.assert_allclose([tf[0]["translation"][a] for a in "xyz"], pos[0].mean(axis=0), atol=1e-9)
    scenes = [m for _, m in by_topic[rs.SIM_SWARM]]
    assert len(scenes) >= 6 and len(scenes[0]["entities"][0]["spheres"]) == fx.N_UAV
    assert scenes[0]["entities"][0]["frame_id"] == rs.SWARM_FRAME
    viol = [m["kind"] for _, m in by_topic[rs.SIM_VIOLATIONS]]
    assert viol == ["tolerance", "separation"]
    cells = [m for _, m in by_topic[rs.SIM_CELLS]]
    assert [c["tolerance_ok"] for c in cells] == [k != 1 for k in range(fx.N_CELLS)]
    summary = by_topic[rs.SIM_SUMMARY][0][1]
    assert summary["passed"] is False and summary["settings"] == {"rate_hz": 2.0, "wind": None}


def test_mavlink_frames_round_trip(full_run):
    path, _ = full_run
    _, by_topic, _, _ = _read_official(path)
    for th in range(fx.FRAME_THREADS):
        frames = [m for _, m in by_topic[rs.MAVLINK_PREFIX + f"uav-{th + 1:02d}"]]
        assert len(frames) == fx.FRAMES_PER_THREAD
        seqs = sorted(f["fields"]["seq"] for f in frames)
        assert seqs == list(range(fx.FRAMES_PER_THREAD))
        for f in frames:
            raw = base64.b64decode(f["raw_base64"])
            assert raw == fx.frame(f["fields"]["seq"], th).raw and f["length"] == len(raw)
            assert f["fields"]["custom_mode"] is None  # NaN is not JSON
            assert base64.b64decode(f["fields"]["blob"]) == b"\x00\x01"
            assert f["direction"] == ("sent" if f["fields"]["seq"] % 2 == 0 else "received")


def test_upload_channels(full_run):
    path, _ = full_run
    _, by_topic, _, _ = _read_official(path)
    results = [m for _, m in by_topic[rs.UPLOAD_RESULTS]]
    assert [r["ok"] for r in results] == [True, False]
    summary = by_topic[rs.UPLOAD_SUMMARY][0][1]
    assert (summary["ok"], summary["failed"], summary["frames"]) == (1, 1, fx.FRAME_THREADS * fx.FRAMES_PER_THREAD)


# --------------------------------------------------------------------------------------------
# Crash safety.


def test_exception_inside_context_leaves_a_finished_file(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(ZeroDivisionError):
        with RunLog(path, flush_interval_s=None) as log:
            log.write_run_metadata(command="run", argv=["x"], scenario=fx.scenario(), scenario_path=fx.SCENARIO_PATH)
            log.write_messages(mission_messages(fx.make_missions(), log.now_ns()))
            1 / 0
    schemas, by_topic, metadata, summary = _read_official(path)
    assert summary is not None and len(by_topic[rs.MISSIONS_PREFIX + "uav-01"]) == 1
    assert metadata[rs.META_END]["status"] == "error"
    assert "ZeroDivisionError" in metadata[rs.META_END]["error"]
    fatal = [m for _, m in by_topic[rs.LOG] if m["level"] == foxglove.LogLevel.FATAL]
    assert fatal and "Traceback" in fatal[0]["message"]


def test_keyboard_interrupt_is_recorded(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt):
        with RunLog(path, flush_interval_s=None) as log:
            log.log(foxglove.LogLevel.INFO, "before")
            raise KeyboardInterrupt
    _, _, metadata, _ = _read_official(path)
    assert metadata[rs.META_END]["status"] == "interrupted"


CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    import runlog_fixtures as fx
    from mavstealth.runlog.messages import mission_messages
    from mavstealth.runlog.writer import RunLog
    from mavstealth.runlog import foxglove
    log = RunLog({path!r}, flush_interval_s=0.2).open()
    log.write_run_metadata(command="run", argv=["child"], scenario=fx.scenario(), scenario_path=fx.SCENARIO_PATH)
    log.write_messages(mission_messages(fx.make_missions(), log.now_ns()))
    for i in range({lines}):
        log.log(foxglove.LogLevel.INFO, "line %d" % i)
    from mavstealth.runlog import schemas as rs
    from mavstealth.runlog.review import RunLogError, read_run_log

    def on_disk():  # the background flush (flush_interval_s) wrote the chunk
        try:
            return len(read_run_log({path!r}).topic(rs.LOG)) == {lines}
        except RunLogError:  # nothing readable yet (not even the magic bytes)
            return False

    deadline = time.monotonic() + 30.0
    while not on_disk():
        assert time.monotonic() < deadline, "the background flush wrote nothing in 30 s"
        time.sleep(0.02)
    print("flushed", flush=True)
    time.sleep(60)  # until killed
""")


@pytest.mark.slow
def test_sigkill_mid_run_leaves_a_readable_file(tmp_path):
    path = tmp_path / "run.mcap"
    code = CHILD.format(tests=str(Path(__file__).parent), path=str(path), lines=300)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "flushed"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    # The official non-seeking reader gets every message before the missing summary.
    got = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                got.append(channel.topic)
        except (McapError, struct.error):  # the file ends without a footer, maybe mid-record
            pass
    assert got.count(rs.LOG) == 300 and got.count(rs.MISSIONS_PREFIX + "uav-05") == 1
    contents = read_run_log(path)
    assert not contents.complete and contents.reader == "stream"
    assert len(contents.topic(rs.LOG)) == 300
    assert rs.META_SCENARIO in contents.metadata and rs.META_END not in contents.metadata
    assert any("no end record" in p for p in contents.problems)


MAIN_JOB_CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.cli.run_job import Progress, RunJob, RunOptions
    from mavstealth.runlog.writer import RunLog

    class SimPace(Progress):  # says how far the sim is, and slows it down so it can be killed mid-flight
        def update(self, task, completed, total):
            if total is None:  # the sim stage: completed is the sim time, s
                print("sim %.3f %d" % (completed, time.monotonic_ns()), flush=True)
                time.sleep({pace_s})

    out = Path({out!r})
    scenario = read_scenario({scenario!r})
    with RunLog(out / "run.mcap") as log:  # the main job's log: background flush every 1 s
        log.write_run_metadata(command="run", argv=["child"], scenario=scenario, scenario_path={scenario!r})
        RunJob(scenario, RunOptions(out_dir=out), log, SimPace()).execute()
""")


@pytest.mark.slow
def test_sigkill_mid_sim_keeps_the_sim_up_to_a_flush_interval_before(tmp_path):
    """The main job killed in the sim stage: the sim's messages up to about one flush interval
    (1 s) before the kill are in the file, read by the official reader."""
    from test_run import SMALL

    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL, encoding="utf-8")
    out = tmp_path / "out"
    code = MAIN_JOB_CHILD.format(out=str(out), scenario=str(scenario), pace_s=0.2)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    progress = []  # (monotonic ns, sim time s) as the child reported them
    try:
        for line in proc.stdout:
            if line.startswith("sim "):
                _, t_s, now_ns = line.split()
                progress.append((int(now_ns), float(t_s)))
                if float(t_s) >= 300.0:
                    break
        assert progress and progress[-1][1] >= 300.0, "the child ended before the sim got to 300 s"
        time.sleep(1.5)
        kill_ns = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    # The sim time the child had reached 1.3 s (one flush interval and a margin) before the kill.
    reached_s = max(t for now, t in progress if now <= kill_ns - 1_300_000_000)
    times: dict[str, list[int]] = {}
    with open(out / "run.mcap", "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                times.setdefault(channel.topic, []).append(message.log_time)
        except (McapError, struct.error):  # the file ends without a footer, maybe mid-record
            pass
    assert rs.PLAN_SUMMARY in times and rs.SIM_SUMMARY not in times  # killed in the sim stage
    fixes = times.get(rs.SIM_FIX_PREFIX + "uav-01", [])
    assert fixes, f"no sim message in the file: {sorted(times)}"
    logged_s = (max(fixes) - min(fixes)) / 1e9  # the first fix is at sim time 0
    # the fixes come every 10 s, a formation error waits for up to 32 s of samples (a full chunk)
    assert logged_s >= reached_s - 45.0, (logged_s, reached_s)
    for topic in (rs.SIM_TF, rs.SIM_SEPARATION, rs.SIM_SWARM, rs.SIM_FORMATION_ERROR):
        assert topic in times, topic
    contents = read_run_log(out / "run.mcap")
    assert len(contents.topic(rs.SIM_FIX_PREFIX + "uav-01")) == len(fixes)


@pytest.mark.slow
def test_streamed_sim_track_equals_the_whole_flight_track(tmp_path):
    """The main job writes the sim's track as the sim runs: the same topics, log times and
    messages as the track built from the whole recorded flight afterwards (the former way)."""
    from test_run import SMALL

    from mavstealth.cli.run_job import RunJob, RunOptions, _track
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.physics.separation import closest_pairs
    from mavstealth.runlog.messages import Geodetic, sim_track_messages
    from sim.core.checks import run_check

    path = tmp_path / "small.toml"
    # 12 UAVs: numpy sums 8 or more terms pairwise, in an order that depends on the memory layout
    path.write_text(SMALL.replace("uav_count = 4", "uav_count = 12").replace("box_m = [12.0, 12.0, 4.0]",
                                                                             "box_m = [30.0, 30.0, 8.0]"),
                    encoding="utf-8")
    scenario = read_scenario(path)
    assert scenario.swarm.uav_count == 12
    out = tmp_path / "out"
    options = RunOptions(out_dir=out, log_rates=SimLogRates(track_period_s=2.0, fix_period_s=4.0, scene_period_s=6.0))
    with RunLog(out / "run.mcap", chunk_size_bytes=64 * 1024) as log:
        job = RunJob(scenario, options, log)
        job.stage_plan()
        job.stage_missions()
        job.stage_sim()
    sim_prefixes = (rs.SIM_FIX_PREFIX, rs.SIM_TF, rs.SIM_SWARM, rs.SIM_FORMATION_ERROR, rs.SIM_SEPARATION)
    _, by_topic, _, _ = _read_official(out / "run.mcap")
    streamed = sorted((topic, t, json.dumps(m, sort_keys=True)) for topic, msgs in by_topic.items()
                      if topic.startswith(sim_prefixes) for t, m in msgs)
    epoch_ns = min(t for topic, t, _ in streamed if topic.startswith(rs.SIM_FIX_PREFIX))
    # The former way: the same flight (deterministic), its track built from the recorded positions.
    report, result = run_check(job.outcome.plan, scenario, job.outcome.mission_report.missions, seed=0)
    t_s, positions, err, cell = _track(report, result)
    sep, i, j = closest_pairs(positions)
    whole = sim_track_messages(t_s, positions, tolerance_m=report.tolerance_m,
                               required_separation_m=report.required_separation_m, min_separation_m=sep,
                               separation_pair=np.stack([i, j], axis=-1), epoch_ns=epoch_ns, geo=Geodetic.of(scenario),
                               formation_error_m=err, cell=cell, rates=options.log_rates,
                               geodetic=result.extra["formation"].enu_to_geodetic)
    reference = sorted((m.topic, m.log_time_ns, json.dumps(json.loads(m.data if isinstance(m.data, bytes)
                                                                      else dumps(m.data)), sort_keys=True))
                       for m in whole)
    assert len(streamed) == len(reference) > 100
    assert [r[:2] for r in streamed] == [r[:2] for r in reference]
    assert streamed == reference
    assert sum(topic == rs.SIM_FORMATION_ERROR for topic, _, _ in streamed) > 10


# --------------------------------------------------------------------------------------------
# Thread safety, JSON conversion, decimation.


def test_frame_sink_is_thread_safe_and_never_raises(tmp_path):
    path = tmp_path / "run.mcap"
    log = RunLog(path, chunk_size_bytes=4096, flush_interval_s=0.01).open()
    sink = log.frame_sink()
    barrier = threading.Barrier(8)

    def work(th):
        barrier.wait()
        for i in range(150):
            sink(FrameRecord(time.time_ns(), Direction.RECEIVED, f"sysid {th}", "PING", 4, th, 1, bytes([i % 256]) * 20,
                             {"seq": i}))

    threads = [threading.Thread(target=work, args=(th,)) for th in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    log.close()
    sink(FrameRecord(time.time_ns(), Direction.SENT, "late", "PING", 4, 1, 1, b"x"))  # after close: dropped
    assert log.dropped_frames == 1
    _, by_topic, _, summary = _read_official(path)
    assert sum(len(v) for k, v in by_topic.items() if k.startswith(rs.MAVLINK_PREFIX)) == 8 * 150
    assert set(by_topic) == {rs.MAVLINK_PREFIX + f"sysid_{th}" for th in range(8)}
    assert len(summary.chunk_indexes) > 1


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8) | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=5), children, max_size=4),
    max_leaves=20,
)


@pytest.mark.slow  # 200 examples
@settings(max_examples=200, deadline=None)
@given(json_values)
def test_dumps_always_gives_strict_json(value):
    text = dumps({"v": value}).decode("utf-8")
    parsed = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert parsed == {"v": jsonable(value)}


@pytest.mark.parametrize("times, period, expected", [
    (np.arange(10.0), 2.0, [0, 2, 4, 6, 8, 9]),
    (np.arange(10.0), 1.0, list(range(10))),
    (np.arange(0.0, 5.0, 0.5), 10.0, [0, 9]),
    (np.array([3.0]), 1.0, [0]),
])
def test_decimation(times, period, expected):
    from mavstealth.runlog.messages import _decimate

    assert _decimate(times, period).tolist() == expected


def test_min_separation_matches_brute_force():
    from mavstealth.physics.separation import closest_pairs

    rng = np.random.default_rng(1)
    pos = rng.normal(0, 5, (20, 7, 3))
    sep, i, j = closest_pairs(pos)
    pair = np.stack([i, j], axis=-1)
    for t in range(20):
        d = {(i, j): np.linalg.norm(pos[t, i] - pos[t, j]) for i in range(7) for j in range(i + 1, 7)}
        best = min(d, key=d.get)
        assert sep[t] == pytest.approx(d[best], rel=1e-12) and tuple(pair[t]) == best


def test_sim_log_rates_validated():
    with pytest.raises(ValueError, match="track_period_s = 0"):
        SimLogRates(track_period_s=0)


def test_track_rates(tmp_path):
    t = np.arange(0.0, 60.5, 0.5)
    pos = np.zeros((t.size, 3, 3))
    pos[:, :, 0] = np.arange(3) * 5.0
    pos[:, :, 1] = t[:, None]
    path = tmp_path / "run.mcap"
    from mavstealth.runlog.messages import Geodetic, sim_track_messages
    from mavstealth.physics.separation import closest_pairs

    sep, i, j = closest_pairs(pos)
    pair = np.stack([i, j], axis=-1)
    with RunLog(path, flush_interval_s=None) as log:
        log.write_run_metadata(command="t", argv=[], scenario=fx.scenario())
        track = sim_track_messages(t, pos, tolerance_m=0.03, required_separation_m=3.0, epoch_ns=10**18,
                                   min_separation_m=sep, separation_pair=pair, geo=Geodetic.of(fx.scenario()),
                                   rates=SimLogRates(track_period_s=2.0, fix_period_s=6.0, scene_period_s=20.0))
        log.write_messages(track)
        n = sum(m.topic == rs.SIM_TF for m in track)
    _, by_topic, _, _ = _read_official(path)
    stamps = [(lt - 10**18) / 1e9 for lt, _ in by_topic[rs.SIM_FIX_PREFIX + "uav-02"]]
    assert stamps == [0.0, 6.0, 12.0, 18.0, 24.0, 30.0, 36.0, 42.0, 48.0, 54.0, 60.0]
    assert n == len(by_topic[rs.SIM_SEPARATION]) == 31
    assert [(lt - 10**18) / 1e9 for lt, _ in by_topic[rs.SIM_SWARM]] == [0.0, 20.0, 40.0, 60.0]
    assert all(m["min_m"] == pytest.approx(5.0) for _, m in by_topic[rs.SIM_SEPARATION])
    assert rs.SIM_FORMATION_ERROR not in by_topic  # no errors given: none logged


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sim_track_stream_gives_the_messages_of_one_call(seed):
    """Fed in batches of any size as the sim runs, the stream builds exactly the messages of
    sim_track_messages over the whole flight (same topics, times and bytes)."""
    from mavstealth.physics.separation import closest_pairs
    from mavstealth.runlog.messages import Geodetic, SimTrackStream, sim_track_messages

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 97.5, 0.5)
    pos = rng.normal(0.0, 4.0, (t.size, 4, 3)) + np.arange(4)[None, :, None] * 6.0
    err = np.where(rng.random((t.size, 4)) < 0.3, np.nan, rng.random((t.size, 4)) * 0.05)
    err[40:60] = np.nan  # a transition
    cell = np.where(np.isnan(err).all(axis=1), -1, (t // 20).astype(int))
    sep, i, j = closest_pairs(pos)
    pair = np.stack([i, j], axis=-1)
    kw = dict(tolerance_m=0.03, required_separation_m=3.0, epoch_ns=10**18, geo=Geodetic.of(fx.scenario()),
              rates=SimLogRates(track_period_s=2.0, fix_period_s=5.0, scene_period_s=7.0))
    whole = sim_track_messages(t, pos, min_separation_m=sep, separation_pair=pair, formation_error_m=err,
                               cell=cell, **kw)
    stream = SimTrackStream(**kw)
    cuts = np.sort(rng.choice(np.arange(1, t.size), size=12, replace=False))
    parts = []
    for a, b in zip([0, *cuts, t.size][:-1], [*cuts, t.size]):
        parts += stream.add(t[a:b], pos[a:b], sep[a:b], pair[a:b], err[a:b], cell[a:b])
    parts += stream.finish()

    def key(m):
        return m.topic, m.log_time_ns, dumps(m.data)

    assert sorted(map(key, parts)) == sorted(map(key, whole))
    assert {m.topic for m in whole} >= {rs.SIM_TF, rs.SIM_SWARM, rs.SIM_FORMATION_ERROR, rs.SIM_SEPARATION}


@pytest.mark.parametrize("east_m, north_m, up_m", [
    (0.0, 0.0, 0.0), (2500.0, 2500.0, 100.0), (200_000.0, 200_000.0, 100.0), (-50_000.0, 120_000.0, 3000.0),
])
def test_plan_plane_round_trip(east_m, north_m, up_m):
    from mavstealth.runlog.messages import Geodetic

    geo = Geodetic(35.0, -117.0, 700.0)
    lat, lon, alt = geo.to_geodetic(east_m, north_m, up_m)
    np.testing.assert_allclose(geo.from_geodetic(lat, lon, alt), [east_m, north_m, up_m], atol=1e-4)


def test_track_in_a_foreign_frame_puts_the_swarm_frame_in_the_plan_plane(tmp_path):
    """Positions in the sim's tangent-plane ENU: the frame transform is in the plan plane."""
    import pymap3d

    from mavstealth.physics.separation import closest_pairs
    from mavstealth.runlog.messages import Geodetic, sim_track_messages

    sc = fx.scenario()
    o = sc.origin
    geo = Geodetic.of(sc)
    plane = np.array([[200_000.0, 200_000.0, 100.0]])
    lat, lon, alt = geo.to_geodetic(*plane[0])
    tangent = np.array(pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m))  # sim frame
    assert tangent[2] < -5000.0  # the earth curves away under a tangent plane at 283 km
    pos = np.tile(tangent, (3, 2, 1)) + np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])[None]
    path = tmp_path / "run.mcap"
    with RunLog(path, flush_interval_s=None) as log:
        log.write_run_metadata(command="t", argv=[], scenario=sc)
        sep, i, j = closest_pairs(pos)
        log.write_messages(sim_track_messages(
            np.array([0.0, 1.0, 2.0]), pos, tolerance_m=0.03, required_separation_m=3.0, min_separation_m=sep,
            separation_pair=np.stack([i, j], axis=-1), epoch_ns=log.now_ns(), geo=geo,
            geodetic=lambda p: pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], o.lat_deg, o.lon_deg, o.alt_m)))
    _, by_topic, _, _ = _read_official(path)
    tf = by_topic[rs.SIM_TF][0][1]["translation"]
    # (the 6 m step along the tangent plane's east axis climbs 6 m x sin(2.5 deg) / 2 at the centroid)
    np.testing.assert_allclose([tf["x"], tf["y"], tf["z"]], plane[0] + [3.0, 0.0, 0.13], atol=0.05)
    fix = by_topic[rs.SIM_FIX_PREFIX + "uav-01"][0][1]
    assert fix["latitude"] == pytest.approx(float(lat), abs=1e-9) and fix["altitude"] == pytest.approx(800.0, abs=1e-3)
