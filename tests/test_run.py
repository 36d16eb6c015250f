"""`mavstealth run`, the README's main command, end to end on a small fast scenario; a run
killed or interrupted mid-way leaves a log that `review` reads; bad input fails before any work.

The main run goes through the installed ``mavstealth`` console script, as the README runs it; the
sim vehicles of ``--upload sim`` get a block of ports the OS handed out (retried on a clash),
the silent upload targets are sockets bound to port 0; bad input runs in-process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import read_run_log

SMALL = """
[scenario]
name = "smoke-small"
description = "4 UAVs, 15 km x 15 km, one radar: the run smoke test"

[origin]
lat_deg = 35.0
lon_deg = -117.0
alt_m = 700.0

[region]
width_km = 15.0
height_km = 15.0
cell_size_km = 5.0

[start]
x_km = 2.5
y_km = 2.5

[goal]
x_km = 12.5
y_km = 12.5

[swarm]
uav_count = 4
uav_rcs_m2 = 0.05
freq_hz = 1.0e9
min_separation_m = 3.0
box_m = [12.0, 12.0, 4.0]
altitude_m = 100.0
cruise_speed_m_s = 15.0
phase_bits = false

[vehicle]
max_horizontal_speed_m_s = 20.0

[planner]
ants = 8
iterations = 10

[formation]
starts = 2
iterations = 60

[[radars]]
name = "R1"
x_km = 12.0
y_km = 3.0
alt_m = 10.0
tx_power_w = 30.0        # Pd 0.5 at about 7.5 km for the incoherent swarm
gain_db = 34.0
bandwidth_hz = 10.0e6
"""

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def mavstealth(*args: str, timeout: float = 240.0, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavstealth", *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


BIND_TRIES = 5


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "small.toml"
    path.write_text(SMALL, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def main_run(scenario_file, tmp_path_factory, console_script):
    from sim_serve_helpers import unused_port_block

    for _ in range(BIND_TRIES):  # the sim's ports are named on the command line: retry on a clash
        out = tmp_path_factory.mktemp("run") / "out"
        proc = subprocess.run([*console_script, "run", str(scenario_file), "--out", str(out), "--upload", "sim",
                               "--sim-base-port", str(unused_port_block(4)), "--seed", "3",
                               "--disturbance", "moderate", "--gnss-noise-m", "0.004", "--no-progress"],
                              capture_output=True, text=True, timeout=240)
        if "cannot bind" not in proc.stderr:
            break
    return out, proc


@pytest.mark.slow
def test_main_command_files_and_exit_status(main_run):
    out, proc = main_run
    assert proc.returncode in (0, 1), proc.stderr
    check = json.loads((out / "check.json").read_text())
    upload = json.loads((out / "upload.json").read_text())
    # Exit status: 0 exactly when the sim check passed and every vehicle verified.
    assert proc.returncode == (0 if check["passed"] and upload["ok"] else 1)
    assert upload["vehicles_ok"] == 4
    # run takes check's disturbance options: the moderate preset with the GNSS error overridden.
    assert check["disturbance"] == ("wind 3 m/s steady, common gust std 1 m/s (T 3 s), local gust std 0.1 m/s "
                                    "(T 1 s); GNSS error std 4 mm horizontal, 6 mm vertical (T 2 s)")
    assert (out / "plan.json").is_file()
    assert sorted(p.name for p in (out / "missions").glob("*.plan")) == [f"uav-0{i}.plan" for i in range(1, 5)]
    assert "mavstealth run: smoke-small" in proc.stdout and "run log" in proc.stdout


@pytest.mark.slow
def test_main_command_log_is_complete_and_valid(main_run):
    out, _ = main_run
    validators = {}
    topics = set()
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        for schema, channel, message in reader.iter_messages():
            v = validators.setdefault(schema.name, jsonschema.Draft7Validator(json.loads(schema.data)))
            v.validate(json.loads(message.data))
            topics.add(channel.topic)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    for topic in (rs.PLAN_SUMMARY, rs.PLAN_CELLS, rs.PLAN_TRAJECTORY, rs.PLAN_CONVERGENCE, rs.SIM_SUMMARY,
                  rs.SIM_CELLS, rs.SIM_FORMATION_ERROR, rs.SIM_SEPARATION, rs.UPLOAD_RESULTS, rs.UPLOAD_SUMMARY,
                  rs.LOG):
        assert topic in topics, topic
    for u in range(1, 5):
        assert f"{rs.MISSIONS_PREFIX}uav-0{u}" in topics and f"{rs.SIM_FIX_PREFIX}uav-0{u}" in topics
    assert any(t.startswith(rs.MAVLINK_PREFIX) for t in topics)
    assert metadata[rs.META_END]["status"] in ("ok", "failed")
    assert metadata[rs.META_SCENARIO]["toml"] == SMALL
    assert json.loads(metadata[rs.META_RUN]["argv"])[1:3] == ["run", metadata[rs.META_SCENARIO]["path"]]


@pytest.mark.slow
def test_review_of_the_main_run(main_run, tmp_path, cli):
    out, proc = main_run
    plots = tmp_path / "plots"
    r = cli("review", str(out / "run.mcap"), "--plot", str(plots), "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    assert review["file"]["complete"] is True
    assert review["scenario"]["name"] == "smoke-small"
    assert len(review["upload"]["vehicles"]) == 4
    check = json.loads((out / "check.json").read_text())
    assert review["verdicts"]["tolerance"] == ("pass" if check["formation_ok"] else "FAIL")
    assert review["verdicts"]["separation"] == ("pass" if check["separation_ok"] else "FAIL")
    pngs = sorted(plots.glob("*.png"))
    assert {p.name for p in pngs} == {"trajectory.png", "formation_error.png", "separation.png",
                                      "pd_along_path.png", "cell_pattern.png"}
    for p in pngs:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, p.name


# --------------------------------------------------------------------------------------------
# Killed and interrupted runs. The upload goes to UDP ports held by silent sockets of this
# test, so the run waits for heartbeats there until it is stopped.


def _silent_fleet(udp_socket, path: Path, n: int) -> Path:
    """A fleet file whose n vehicles are sockets of this test (port 0) that never answer."""
    ports = [udp_socket().getsockname()[1] for _ in range(n)]
    path.write_text("".join(f'[[vehicle]]\nuav = "uav-{i + 1:02d}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                            for i, p in enumerate(ports)))
    return path


def _start_stuck_run(scenario_file: Path, out: Path, fleet: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mavstealth", "run", str(scenario_file), "--out", str(out),
                             "--upload", str(fleet), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_topic(path: Path, topic: str, proc: subprocess.Popen, timeout_s: float = 180.0) -> None:
    from waits import wait_until

    def written() -> bool:
        assert proc.poll() is None, f"the run ended early: {proc.communicate()}"
        if path.exists() and path.stat().st_size > 0:
            try:
                return bool(read_run_log(path).topic(topic))
            except Exception:  # a chunk being written
                return False
        return False

    wait_until(written, timeout_s, f"{topic} in {path}", poll_s=0.05)


@pytest.mark.slow
def test_killed_run_leaves_a_log_review_reads(scenario_file, tmp_path, udp_socket, cli):
    out = tmp_path / "out"
    proc = _start_stuck_run(scenario_file, out, _silent_fleet(udp_socket, tmp_path / "fleet.toml", 4))
    try:
        _wait_for_topic(out / "run.mcap", rs.SIM_SUMMARY, proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    r = cli("review", str(out / "run.mcap"), "--json")
    assert r.returncode == 2 and "truncated or damaged" in r.stderr
    review = json.loads(r.stdout)
    assert review["file"]["complete"] is False
    assert review["plan"]["cells"] >= 3 and review["missions"]["vehicles"] == 4
    assert review["sim"]["summary"] is not None
    assert any("no end record" in a for a in review["anomalies"])


@pytest.mark.slow
def test_sigterm_finishes_the_log_as_interrupted(scenario_file, tmp_path, udp_socket):
    out = tmp_path / "out"
    proc = _start_stuck_run(scenario_file, out, _silent_fleet(udp_socket, tmp_path / "fleet.toml", 4))
    try:
        _wait_for_topic(out / "run.mcap", rs.SIM_SUMMARY, proc)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 130
    contents = read_run_log(out / "run.mcap")
    assert contents.complete and contents.reader == "indexed"
    assert contents.metadata[rs.META_END]["status"] == "interrupted"


# --------------------------------------------------------------------------------------------
# Bad input: a clear error before any work.


@pytest.mark.parametrize("args, message", [
    (["run", "nope.toml", "--out", "{out}"], "cannot read scenario file"),
    (["run", "{scenario}", "--out", "{out}", "--upload", "bogus"], "--upload = 'bogus'"),
    (["run", "{scenario}", "--out", "{out}", "--sim-rate-hz", "0"], "--sim-rate-hz = 0.0: must be > 0"),
    (["run", "{scenario}", "--out", "{out}", "--wind", "speed=-1"], "--wind 'speed=-1': speed = -1 must be >= 0"),
    (["run", "{scenario}", "--out", "{out}", "--gnss-noise-m", "-1"], "--gnss-noise-m = -1.0: must be a finite"),
    (["run", "{scenario}", "--out", "{out}", "--disturbance", "strong"], "argument --disturbance: invalid choice"),
    (["run", "{scenario}", "--out", "{out}", "--seed", "-1"], "--seed = -1: must be >= 0"),
    (["run", "{scenario}", "--out", "{out}", "--upload", ""], "--upload = '': must be 'sim'"),
    (["run", "{scenario}", "--out", "{out}", "--upload", "sim", "--sim-base-port", "65534"],
     "--sim-base-port 65534: ports 65534..65537 must lie in 1..65535"),
    (["run", "{scenario}", "--out", "{out}", "--upload", "udpout:127.0.0.1:{22300+i"], "unbalanced"),
    (["run", "{scenario}", "--out", "{out}", "--upload", "{fleet}"], "unknown table; allowed"),
])
def test_bad_input(scenario_file, tmp_path, cli, args, message):
    """Bad options and upload targets fail at once (before planning): one error line, no DIR."""
    out = tmp_path / "out"
    fleet = tmp_path / "fleet.toml"
    fleet.write_text('[[vehicles]]\nuav = 1\nconnection = "udpout:127.0.0.1:22300"\n')  # never dialled
    t0 = time.monotonic()
    r = cli(*[a.replace("{out}", str(out)).replace("{scenario}", str(scenario_file))
              .replace("{fleet}", str(fleet)) for a in args])
    assert r.returncode == 2
    assert message in r.stderr and r.stderr.count("error:") == 1 and "Traceback" not in r.stderr
    assert not out.exists()
    assert time.monotonic() - t0 < 20.0  # no planning or sim before the error


@pytest.mark.parametrize("kind, cell, uavs, size_m, detail, expected", [
    ("separation", -1, (15, 16), 2.9, "UAVs 16 and 17 at 2.903 m",
     ("separation", (16, 17), 2.9, 3.0, "separation violation at t = 1.5 s: UAVs 16 and 17 at 2.903 m (required 3 m)")),
    ("formation", 3, (4,), 0.05, "",
     ("tolerance", (4,), 0.05, 0.03, "tolerance violation, cell 3, UAV 4: 50.0 mm over 1.0-2.0 s (tolerance 30.0 mm)")),
    ("window", 3, (), float("inf"), "no common held window: a UAV left early",
     ("window", (), 0.0, 0.03, "window violation, cell 3: no common held window: a UAV left early")),
])
def test_sim_violations_as_logged(kind, cell, uavs, size_m, detail, expected):
    from mavstealth.model.check_result import Violation

    from mavstealth.runlog.messages import violation_messages

    limit_m = 3.0 if kind == "separation" else 0.03
    logged = violation_messages([Violation(kind, cell, uavs, 1.0, 2.0, 1.5, size_m, limit_m, detail)], epoch_ns=0)
    v = logged[0].data
    assert (v["kind"], tuple(v["uavs"]), v["value_m"], v["limit_m"], v["text"]) == expected
    assert v["cell"] == cell and v["t_s"] == 1.5
