"""Issue 13: every traceback and hang found by a hostile or careless user is one ``error:`` line
with exit status 2, checked before any work; outputs stay whole and inside their directory.

Each case ran into a traceback, a hang or a silent wrong result before its fix (noted per table).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from paths import SHIPPED_SCENARIO

BIG = "9" * 5000
NESTED = "(" * 3000 + "1" + ")" * 3000


def assert_one_error(result, *needles: str) -> None:
    """Exit 2, no traceback, exactly one ``error:`` line that holds every needle."""
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr + result.stdout
    errors = [line for line in result.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, result.stderr[-2000:]
    for needle in needles:
        assert needle in errors[0], errors[0][:500]


@pytest.fixture(scope="module")
def plan_dir(small_plan_dir) -> Path:
    """A small plan (3 cells) with its missions: plan.json and missions/ (conftest, built once)."""
    return small_plan_dir


def damaged_copy(plan_dir: Path, tmp_path: Path, mutate) -> Path:
    d = tmp_path / "damaged"
    shutil.copytree(plan_dir, d)
    p = d / "plan.json"
    p.write_bytes(mutate(p.read_bytes()))
    return d


def _json(edit):
    def mutate(data: bytes) -> bytes:
        doc = json.loads(data)
        edit(doc)
        return json.dumps(doc).encode()
    return mutate


# ---- upload: options and endpoint patterns (tracebacks; inf waited for ever) ------------------

@pytest.mark.parametrize("args, needle", [
    (["--attempts", "0"], "--attempts"),
    (["--attempts", "-3"], "--attempts"),
    (["--heartbeat-timeout", "0"], "--heartbeat-timeout"),
    (["--heartbeat-timeout", "-1"], "--heartbeat-timeout"),
    (["--heartbeat-timeout", "nan"], "--heartbeat-timeout"),
    (["--heartbeat-timeout", "inf"], "--heartbeat-timeout"),  # hung
    (["--timeout", "inf"], "--timeout"),
    (["--ready-timeout", "nan"], "--ready-timeout"),
    (["--gcs-sysid", "256"], "--gcs-sysid"),
    (["--gcs-sysid", "-1"], "--gcs-sysid"),
    (["--gcs-sysid", "0"], "--gcs-sysid"),  # accepted: 0 is no system id
    (["--endpoint", "udpout:127.0.0.1:{" + BIG + "}"], "digits"),
    (["--endpoint", "udpout:127.0.0.1:{" + NESTED + "}"], "nested"),
    (["--endpoint", "udpout:127.0.0.1:{99999999*99999999*99999999*99999999}"], "beyond"),
    (["--endpoint", "udpbcast:127.255.255.255:14550", "--backend", "mavsdk"], "MAVSDK"),
    (["--gps-epoch"], "--gps-epoch needs --start"),
])
def test_upload_bad_options_are_one_error(cli, plan_dir, args, needle):
    assert_one_error(cli("upload", plan_dir, "--no-progress", *args), needle)


def test_upload_mavsdk_udpin_on_a_port_in_use_is_one_error(cli, plan_dir, udp_socket):
    port = udp_socket().getsockname()[1]
    r = cli("upload", plan_dir, "--no-progress", "--backend", "mavsdk", "--uav", "uav-01",
            "--endpoint", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "1")
    assert_one_error(r, "MAVSDK", "BIND_ERROR")


# ---- check and missions on damaged plans; check's options --------------------------------------

DAMAGES = {
    "non-utf8": lambda b: b[:100] + b"\xff" + b[100:],
    "flipped-bits": lambda b: bytes(x ^ (1 << (i % 7)) if i % 97 == 5 else x for i, x in enumerate(b)),
    "cells-string": _json(lambda d: d.__setitem__("cells", "x")),
    "cells-list-of-lists": _json(lambda d: d.__setitem__("cells", [[1]])),
    "deep-nesting": lambda b: b"[" * 100_000 + b"]" * 100_000,
    "array": lambda b: b"[1, 2]",
    "ix-negative": _json(lambda d: d["cells"][0].__setitem__("ix", -5)),  # was accepted
    "iy-outside": _json(lambda d: d["cells"][1].__setitem__("iy", 10_000)),
    "mode-foo": _json(lambda d: d.__setitem__("mode", "foo")),
    "phase-bits-128": _json(lambda d: d["cells"][0].__setitem__("phase_bits", 128)),  # was an OverflowError
    "phase-bits-2": _json(lambda d: d["cells"][0].__setitem__("phase_bits", [2] * len(d["cells"][0]["phase_bits"]))),
}


@pytest.mark.parametrize("command", ["missions", "check"])
@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_damaged_plan_is_one_error(cli, plan_dir, tmp_path, command, damage):
    d = damaged_copy(plan_dir, tmp_path, DAMAGES[damage])
    extra = ["--no-png"] if command == "check" else []
    assert_one_error(cli(command, d, *extra), "plan.json")


@pytest.mark.parametrize("args, needle", [
    (["--rate-hz", "1e9"], "--rate-hz"),  # hung
    (["--rate-hz", "nan"], "--rate-hz"),
    (["--max-rows", "-1"], "--max-rows"),  # was accepted
    (["--wind", "speed=1e308"], "speed"),  # flew into nan
    (["--gnss-noise-m", "1e300"], "--gnss-noise-m"),
])
def test_check_bad_options_are_one_error(cli, plan_dir, args, needle):
    assert_one_error(cli("check", plan_dir, "--no-png", *args), needle)


def test_check_json_that_is_a_directory_fails_before_the_sim(cli, plan_dir, tmp_path):
    d = tmp_path / "p"
    shutil.copytree(plan_dir, d)
    (d / "check.json").mkdir()
    r = cli("check", d, "--no-png")
    assert_one_error(r, "check.json", "directory")
    assert "flight" not in r.stdout  # refused up front, not after flying
    assert sorted(p.name for p in d.iterdir()) == ["check.json", "missions", "plan.json"]


def test_missions_allow_precision_inf_is_one_error(cli, plan_dir):
    assert_one_error(cli("missions", plan_dir, "--allow-precision-m=inf"), "--allow-precision-m")


# ---- scenarios: deep nesting, min_separation_m = 0 --------------------------------------------

def _scenario(tmp_path: Path, edit) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(edit(SHIPPED_SCENARIO.read_text(encoding="utf-8")), encoding="utf-8")
    return p


NESTINGS = {
    "arrays": "x = " + "[" * 100_000 + "]" * 100_000,
    "inline-tables": "x = " + "{a=" * 3000 + "1" + "}" * 3000,
    "arrays-under-the-limit": "x = " + "[" * 500 + "]" * 500,
}


@pytest.mark.parametrize("nesting", sorted(NESTINGS))
@pytest.mark.parametrize("command", ["detect", "plan", "run"])
def test_deeply_nested_scenario_is_one_error(cli, tmp_path, command, nesting):
    s = _scenario(tmp_path, lambda t: t.replace("[scenario]\n", f"[scenario]\n{NESTINGS[nesting]}\n", 1))
    out = ["--out", tmp_path / "out"] if command in ("plan", "run") else []
    assert_one_error(cli(command, s, *out), "s.toml")
    assert not (tmp_path / "out").exists()


def test_min_separation_zero_is_refused(cli, tmp_path):
    s = _scenario(tmp_path, lambda t: t.replace("min_separation_m = 3.0", "min_separation_m = 0"))
    assert_one_error(cli("detect", s), "swarm.min_separation_m")


@pytest.mark.parametrize("value", ["200", "nan", "-1000"])
def test_detect_suppression_out_of_range_is_one_error(cli, value):
    assert_one_error(cli("detect", SHIPPED_SCENARIO, f"--suppression-db={value}"), "--suppression-db")


def test_detect_pd_never_reached_shows_no_range(cli):
    r = cli("detect", SHIPPED_SCENARIO, "--suppression-db=-300")
    assert r.returncode == 0 and "range at Pd 0.1 / 0.5 / 0.9: - / - / - km" in r.stdout


# ---- sim serve options --------------------------------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["--telemetry-hz", "1e9"], "--telemetry-hz"),
    (["--time-factor", "1e12"], "--time-factor"),
    (["--duration", "nan"], "--duration"),
    (["--home", "0,0,inf"], "--home"),
    (["--home", "0,0,nan"], "--home"),
    (["--host", ""], "--allow-remote"),  # bound every interface
    (["--host", "0.0.0.0"], "--allow-remote"),
    (["--count", "0"], "--count"),
])
def test_sim_serve_bad_options_are_one_error(cli, args, needle):
    assert_one_error(cli("sim", "serve", *args), needle)


# ---- plan / study: outputs ----------------------------------------------------------------------

def test_plan_out_empty_is_an_error(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_one_error(cli("plan", SHIPPED_SCENARIO, "--out", ""), "--out")
    assert list(tmp_path.iterdir()) == []


def test_cache_that_is_a_file_is_an_error(cli, tmp_path):
    f = tmp_path / "cache"
    f.write_text("not a directory")
    assert_one_error(cli("plan", SHIPPED_SCENARIO, "--out", tmp_path / "out", "--cache", f), "--cache")
    assert not (tmp_path / "out").exists()


def test_scenario_name_becomes_a_safe_directory_name(cli, tmp_path, monkeypatch):
    from mavstealth.io.atomic import safe_file_name

    assert safe_file_name("a/b/../../../x") == "a_b_.._.._.._x"
    assert safe_file_name("..") == "unnamed" and safe_file_name("../etc/passwd") == "_etc_passwd"
    assert safe_file_name("paper-six-radars") == "paper-six-radars"
    work = tmp_path / "w" / "x" / "y"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    s = _scenario(tmp_path, lambda t: t.replace('name = "paper-six-radars"', 'name = "a/b/../../../x"', 1))
    # only the output directory matters: stop the study right after it is chosen
    import mavstealth.planning.study as study

    def stop(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(study, "run_study", stop)
    from mavstealth.io import atomic

    chosen = []
    real = atomic.check_output_dir
    monkeypatch.setattr(atomic, "check_output_dir", lambda p, *a: chosen.append(Path(p)) or real(p, *a))
    r = cli("study", s, "--no-cache", "--workers", "1")
    assert r.returncode == 130
    assert chosen == [Path("study-a_b_.._.._.._x")]
    assert (work / chosen[0]).resolve().parent == work.resolve()


def test_missions_directory_that_is_a_file_is_refused_and_leaves_nothing(cli, plan_dir, tmp_path):
    d = tmp_path / "p"
    d.mkdir()
    shutil.copy(plan_dir / "plan.json", d / "plan.json")
    (d / "missions").write_text("a file")
    r = cli("missions", d)
    assert_one_error(r, "missions")
    assert sorted(p.name for p in d.iterdir()) == ["missions", "plan.json"]  # no .missions.old-PID
    assert (d / "missions").read_text() == "a file"


def test_atomic_directory_replaces_a_symlink_and_leaves_nothing(tmp_path):
    from mavstealth.io.atomic import atomic_directory

    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", tmp_path / "out")
    with atomic_directory(tmp_path / "out") as d:
        (d / "f").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere", "out"]
    assert not (tmp_path / "out").is_symlink() and (tmp_path / "out" / "f").exists()


def test_sim_serve_log_on_a_busy_port_fails_before_the_log(cli, tmp_path, udp_socket):
    port = udp_socket().getsockname()[1]
    log = tmp_path / "serve.mcap"
    r = cli("sim", "serve", "--count", "2", "--base-port", port, "--duration", "0.1", "--log", log)
    assert_one_error(r, str(port))
    assert list(tmp_path.iterdir()) == []  # was: a run log of a server that never ran


@pytest.mark.parametrize("command, option", [("detect", "--json"), ("detect", "--plot"),
                                             ("upload", "--json"), ("upload", "--log")])
def test_output_file_that_is_a_directory_fails_up_front(cli, plan_dir, tmp_path, command, option):
    where = SHIPPED_SCENARIO if command == "detect" else plan_dir
    extra = ["--no-progress", "--heartbeat-timeout", "30", "--uav", "uav-01"] if command == "upload" else []
    r = cli(command, where, option, tmp_path, *extra)  # upload: was a 30 s wait, then the error
    assert_one_error(r, option, "directory")


@pytest.mark.parametrize("args", [["--sim-rate-hz", "1e9"], ["--sim-rate-hz", "inf"], ["--wind", "speed=1e308"]])
def test_run_bad_options_fail_before_planning(cli, tmp_path, monkeypatch, args):
    import mavstealth.planning.planner as planner

    def no_planning(*_a, **_k):
        raise AssertionError("planned: the option was not checked up front")

    monkeypatch.setattr(planner, "plan_scenario", no_planning)
    assert_one_error(cli("run", SHIPPED_SCENARIO, "--out", tmp_path / "out", "--no-progress", *args), args[0])
    assert not (tmp_path / "out").exists()


def test_fleet_file_nested_too_deeply_is_one_error(cli, plan_dir, tmp_path):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert_one_error(cli("upload", plan_dir, "--no-progress", "--fleet", fleet), "fleet.toml")


# ---- sitl serve options (nan/inf accepted: a home at infinite altitude, a duration never reached) ----

@pytest.mark.parametrize("args, needle", [
    (["--home", "0,0,inf"], "--home"),
    (["--home", "nan,0,100"], "--home"),
    (["--home", "0,nan,100"], "--home"),
    (["--home", "91,0,100"], "--home"),
    (["--home", "0,-181,100"], "--home"),
    (["--home", "0,0,1e9"], "--home"),
    (["--home", "0,0"], "--home"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "inf"], "--duration"),
    (["--duration", "-1"], "--duration"),
    (["--speedup", "inf"], "--speedup"),
    (["--count", "0"], "--count"),
    (["--sysid-base", "256"], "--sysid-base"),
    (["--sysid-base", "250", "--count", "7"], "--sysid-base"),
])
def test_sitl_serve_bad_options_are_one_error(cli, monkeypatch, args, needle):
    import sim.sitl.harness as harness

    def no_fleet(*_a, **_k):
        raise AssertionError("SITL started: the option was not checked")

    monkeypatch.setattr(harness, "SitlFleet", no_fleet)
    monkeypatch.delenv("MAVSTEALTH_ARDUCOPTER_SITL", raising=False)  # checked before the binary is looked for
    assert_one_error(cli("sitl", "serve", *args), needle)


def test_run_upload_sim_on_a_port_in_use_fails_before_planning(cli, tmp_path, monkeypatch, udp_socket):
    import mavstealth.planning.planner as planner

    def no_planning(*_a, **_k):
        raise AssertionError("planned: the sim vehicles' ports were not checked up front")

    monkeypatch.setattr(planner, "plan_scenario", no_planning)
    port = udp_socket().getsockname()[1]
    r = cli("run", SHIPPED_SCENARIO, "--out", tmp_path / "out", "--no-progress", "--upload", "sim",
            "--sim-base-port", port)
    assert_one_error(r, "--sim-base-port", f"127.0.0.1:{port}")
    assert not (tmp_path / "out").exists()  # was: plan, missions and check written, then the error


# ---- ulimit -f (RLIMIT_FSIZE): was a truncated run.mcap and "error: File too large" naming no file ----

def _limited(limit_bytes: int):
    def preexec() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return preexec


def test_run_under_a_file_size_limit_names_the_log_and_leaves_no_truncated_file(tmp_path):
    import subprocess
    import sys

    from test_run import SMALL

    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL, encoding="utf-8")
    out = tmp_path / "out"
    # 60 kB: the plan and missions fit, the run log (about 95 kB) does not
    proc = subprocess.run([sys.executable, "-m", "mavstealth", "run", str(scenario), "--out", str(out), "--no-sim",
                           "--no-progress"], capture_output=True, text=True, timeout=240, preexec_fn=_limited(60_000))
    assert_one_error(proc, str(out / "run.mcap"), "File too large")
    assert not (out / "run.mcap").exists()  # was: 60000 bytes of a log no reader can finish
    assert not [p.name for p in out.rglob(".*")]  # no temporary files either
    assert (out / "plan.json").stat().st_size > 0 and len(list((out / "missions").glob("*.plan"))) == 4


def test_atomic_write_under_a_file_size_limit_names_the_file(tmp_path):
    import subprocess
    import sys

    target = tmp_path / "big.json"
    code = ("import sys; from mavstealth.io.atomic import atomic_write_bytes\n"
            "try:\n    atomic_write_bytes(sys.argv[1], b'x' * 100_000)\n"
            "except OSError as exc:\n    print(exc.filename, exc.strerror)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, text=True, timeout=60,
                          preexec_fn=_limited(10_000))
    assert proc.stdout.strip() == f"{target} File too large", proc
    assert list(tmp_path.iterdir()) == []  # the temporary file removed, nothing at the target


def test_atomic_directory_under_a_file_size_limit_names_the_directory(tmp_path):
    import subprocess
    import sys

    target = tmp_path / "missions"
    code = ("import sys; from mavstealth.io.atomic import atomic_directory\n"
            "try:\n    with atomic_directory(sys.argv[1]) as d:\n        (d / 'uav-01.plan').write_bytes(b'x' * 100_000)\n"
            "except OSError as exc:\n    print(exc.filename, exc.strerror)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, text=True, timeout=60,
                          preexec_fn=_limited(10_000))
    assert proc.stdout.strip() == f"{target} File too large", proc  # was: "None File too large"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, needle", [
    (["--start"], "--upload"),
    (["--upload", "sim", "--start"], "do not fly"),
    (["--upload", "udpout:127.0.0.1:{14550+i}", "--record", "5"], "--record needs --start"),
    (["--upload", "udpout:127.0.0.1:{14550+i}", "--start", "--record", "5", "--backend", "mavsdk"],
     "not supported with --backend mavsdk: use pymavlink"),
    (["--upload", "udpout:127.0.0.1:{14550+i}", "--start", "--record", "inf"], "--record"),
])
def test_run_start_and_record_are_checked_before_planning(cli, tmp_path, monkeypatch, args, needle):
    import mavstealth.planning.planner as planner

    def no_planning(*_a, **_k):
        raise AssertionError("planned: the option was not checked up front")

    monkeypatch.setattr(planner, "plan_scenario", no_planning)
    assert_one_error(cli("run", SHIPPED_SCENARIO, "--out", tmp_path / "out", "--no-progress", *args), needle)
    assert not (tmp_path / "out").exists()


# ---- what only the pymavlink backend does: refused with --backend mavsdk, before any work ----------

@pytest.mark.parametrize("args, option", [
    (["--set-params"], "--set-params"),  # was refused after the log was opened (a log left behind)
    (["--start", "--record", "5"], "--record"),
    (["--param-check", "auto"], "--param-check auto"),  # was skipped with a note
    (["--sysid-from-heartbeat"], "--sysid-from-heartbeat"),
    (["--signing-key", "k"], "--signing-key"),
    (["--timeout", "3"], "--timeout"),  # were silently ignored (MAVSDK keeps its own)
    (["--item-timeout", "1"], "--item-timeout"),
    (["--retries", "9"], "--retries"),
    (["--start", "--gps-epoch"], "--gps-epoch"),
])
def test_upload_mavsdk_refuses_what_only_pymavlink_does(cli, plan_dir, tmp_path, monkeypatch, udp_socket, args, option):
    import mavstealth.mavlink.upload.mavsdk_backend as mavsdk_backend

    def no_upload(*_a, **_k):
        raise AssertionError("uploaded: the option was not refused")

    monkeypatch.setattr(mavsdk_backend, "upload_fleet_mavsdk", no_upload)
    port = udp_socket().getsockname()[1]
    log = tmp_path / "upload.mcap"
    r = cli("upload", plan_dir, "--no-progress", "--backend", "mavsdk", "--uav", "uav-01",
            "--endpoint", f"udpout:127.0.0.1:{port}", "--log", log, *args)
    assert_one_error(r, f"{option} is not supported with --backend mavsdk: use pymavlink")
    assert not log.exists()


def test_upload_mavsdk_notes_what_it_did_not_do():
    from mavstealth.cli.commands.upload import _mavsdk_notes
    from mavstealth.mavlink.upload import UploadOptions, UploadReport, VehicleResult

    report = UploadReport("mavsdk", (VehicleResult("uav-01", 1, 1, "udpout:127.0.0.1:1", 3, uploaded=True, verified=False),
                                     VehicleResult("uav-02", 2, 1, "udpout:127.0.0.1:2", 3, uploaded=True, verified=True)),
                          1.0)
    noted = _mavsdk_notes(report, UploadOptions(frame_sink=lambda rec: None))
    first, second = (r.notes for r in noted.results)
    assert any("flight parameters not checked" in n for n in first + second)
    assert all(any("MAVLink frames not logged" in n for n in notes) for notes in (first, second))
    assert any("previous mission not restored" in n for n in first)
    assert not any("restored" in n for n in second)


def test_upload_gps_epoch_reaches_the_start(cli, plan_dir, monkeypatch, udp_socket):
    """``--start --gps-epoch`` hands the time-keeping's GpsEpoch to the backend's start barrier."""
    import mavstealth.mavlink.upload as upload
    from mavstealth.missions.timekeeping import GpsEpoch

    seen = []

    def capture(missions, fleet, options, *a, **k):
        seen.append(options)
        raise KeyboardInterrupt  # stop before any traffic: only the options matter here

    monkeypatch.setattr(upload, "upload_fleet", capture)
    port = udp_socket().getsockname()[1]
    for extra, epoch in (([], None), (["--gps-epoch"], GpsEpoch())):
        cli("upload", plan_dir, "--no-progress", "--uav", "uav-01", "--endpoint", f"udpout:127.0.0.1:{port}",
            "--start", *extra)
        assert seen[-1].start_epoch == epoch


@pytest.mark.parametrize("command", ["plan", "study"])
def test_workers_beyond_any_machine_are_one_error(cli, tmp_path, command):
    """``--workers 100000`` was accepted silently (each worker holds a formation map)."""
    assert_one_error(cli(command, SHIPPED_SCENARIO, "--out", tmp_path / "o", "--workers", "100000"),
                     "--workers", "100000", "<= 256")


def test_review_cell_without_plot_is_one_error(cli, tmp_path):
    """``--cell`` only picks the cell the plots draw: alone it was silently ignored."""
    log = tmp_path / "missing.mcap"
    assert_one_error(cli("review", log, "--cell", "99999"), "--cell 99999", "--plot")
    assert_one_error(cli("review", log, "--plot", tmp_path / "p", "--cell", "-1"), "--cell", "-1")


@pytest.mark.parametrize("param, needle", [("WP_SPD=1e308", "allowed <= 50"), ("WP_JERK=1e-9", "allowed >= 1")])
def test_check_absurd_autopilot_param_is_one_error(cli, plan_dir, param, needle):
    """A finite but absurd navigator parameter gave no output and no exit within 60 s."""
    assert_one_error(cli("check", plan_dir, "--navigator", "arducopter", "--autopilot-param", param),
                     "--autopilot-param", needle)
