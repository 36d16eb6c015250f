"""Issue 13: every entry point fed random and mutated files and options, in-process.

Whatever the input: the exit status is 0, 1 or 2 (``check`` also 3: a mission did not finish),
there is no traceback, and on 2 exactly one ``error:`` line. The planner, the study and the
run's job are replaced by a stub that raises :class:`ReachedWork`: an input that gets that far
was accepted, and the fuzz stays fast. Uploads and ``sim serve`` use loopback only, with short
timeouts and durations. The quick profile runs in the default suite; ``@pytest.mark.slow`` runs
the same properties with more examples.
"""

from __future__ import annotations

import itertools
import json
import shutil
import socket
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from paths import SHIPPED_SCENARIO

QUICK = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                          HealthCheck.too_slow])
BIG = settings(QUICK, max_examples=80)


class ReachedWork(Exception):
    """The stubbed heavy stage was reached: every check before it passed."""


def _stub(*_a, **_k):
    raise ReachedWork


def assert_clean(result, allowed=(0, 1, 2)) -> None:
    assert "Traceback" not in result.stderr + result.stdout, result.stderr[-3000:]
    assert result.returncode in allowed, (result.returncode, result.stderr[-2000:])
    if result.returncode == 2:
        errors = [line for line in result.stderr.splitlines() if "error:" in line]
        assert len(errors) == 1, result.stderr[-2000:]


def run_clean(cli, *args, allowed=(0, 1, 2)) -> None:
    try:
        result = cli(*args)
    except ReachedWork:
        return
    assert_clean(result, allowed)


# ---- strategies ------------------------------------------------------------------------------

NASTY = ["0", "-1", "-3", "nan", "inf", "-inf", "1e9", "1e308", "-1e308", "", " ", "abc", "9" * 5000,
         "0x10", "1_000", "256", "65536", "1e-300", "\x00", "--", "-"]
numbers = st.one_of(st.sampled_from(NASTY), st.floats().map(repr), st.integers(-10**9, 10**9).map(str))
values = st.one_of(numbers, st.text(max_size=12))


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` with a few random edits: bit flips, cut ranges, inserted bytes, a truncation."""
    out = bytearray(data)
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "truncate", "nest"]))
        pos = draw(st.integers(0, max(len(out) - 1, 0)))
        if op == "flip" and out:
            out[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del out[pos:pos + draw(st.integers(1, 200))]
        elif op == "insert":
            out[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif op == "truncate":
            del out[pos:]
        else:
            depth = draw(st.sampled_from([10, 1000, 50_000]))
            out[pos:pos] = b"[" * depth + b"]" * depth
    return bytes(out)


def options(table: dict[str, st.SearchStrategy]) -> st.SearchStrategy:
    """Some of ``table``'s options, each with a drawn value, as a flat argv list."""
    return st.lists(st.sampled_from(sorted(table)), unique=True, max_size=len(table)).flatmap(
        lambda names: st.tuples(*[table[n].map(lambda v, n=n: [f"{n}={v}"] if v.startswith("-") else [n, v])
                                  for n in names]).map(lambda parts: [a for p in parts for a in p]))


_counter = itertools.count()


def fresh_dir(base: Path) -> Path:
    d = base / f"ex{next(_counter)}"
    d.mkdir(parents=True)
    return d


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def plan_dir(small_plan_dir) -> Path:
    """A small plan (3 cells) with its missions: plan.json and missions/ (conftest, built once)."""
    return small_plan_dir


@pytest.fixture(scope="module")
def run_log(tmp_path_factory, plan_dir) -> Path:
    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.runlog.messages import mission_messages
    from mavstealth.runlog.writer import RunLog

    path = tmp_path_factory.mktemp("fuzzlog") / "run.mcap"
    with RunLog(path) as log:
        log.write_run_metadata(command="test", argv=["test"])
        log.write_messages(mission_messages(read_mission_dir(plan_dir), log.now_ns()))
    return path


@pytest.fixture
def no_heavy_work(monkeypatch):
    """Planning, studies and the run's job raise ReachedWork instead of working for minutes."""
    import mavstealth.planning.planner as planner
    import mavstealth.planning.study as study

    monkeypatch.setattr(planner, "plan_scenario", _stub)
    monkeypatch.setattr(study, "run_study", _stub)


SCENARIO_BYTES = SHIPPED_SCENARIO.read_bytes()
scenario_files = st.one_of(mutated(SCENARIO_BYTES), st.binary(max_size=64))


def write(base: Path, name: str, data: bytes) -> Path:
    p = fresh_dir(base) / name
    p.write_bytes(data)
    return p


# ---- scenario entry points: detect, plan, study, run -------------------------------------------

DETECT = {"--suppression-db": values, "--ranges-km": st.one_of(st.sampled_from(["5:100:5", "0:1:1", "1:1:0", "nan:1:1",
                                                                               "1:1e9:1", "a:b:c", ""]), st.text(max_size=10)),
          "--model": st.sampled_from(["albersheim", "marcum", "swerling1", "foo"])}


def _detect(cli, tmp_path, data, opts):
    run_clean(cli, "detect", write(tmp_path, "s.toml", data), *opts)


@QUICK
@given(data=scenario_files, opts=options(DETECT))
def test_fuzz_detect(cli, tmp_path, data, opts):
    _detect(cli, tmp_path, data, opts)


PLANNING = {"--seed": values, "--workers": values, "--cache": st.sampled_from(["", "FILE", "DIR"])}


def _planning_args(base: Path, opts: list[str]) -> list[str]:
    d = fresh_dir(base)
    (d / "FILE").write_text("x")
    (d / "DIR").mkdir()
    return [str(d / a) if a in ("FILE", "DIR") else a for a in opts]


@QUICK
@given(data=scenario_files, opts=options(PLANNING), out=st.sampled_from(["", "out", "FILE"]))
def test_fuzz_plan(cli, tmp_path, no_heavy_work, data, opts, out):
    s = write(tmp_path, "s.toml", data)
    run_clean(cli, "plan", s, "--out", *_planning_args(tmp_path, [out] + opts))


@QUICK
@given(data=scenario_files, opts=options({**PLANNING, "--random-layouts": values}))
def test_fuzz_study(cli, tmp_path, no_heavy_work, monkeypatch, data, opts):
    monkeypatch.chdir(fresh_dir(tmp_path))
    run_clean(cli, "study", write(tmp_path, "s.toml", data), "--no-png", *_planning_args(tmp_path, opts))


RUN = {"--seed": values, "--sim-rate-hz": st.sampled_from(["50", "nan", "-1", "0"]), "--wind": values,
       "--gnss-noise-m": values, "--log-period-s": st.sampled_from(["5", "nan", "-1", "0"]),
       "--autopilot": st.sampled_from(["px4", "ardupilot", "x"]), "--record": values, "--record-hz": values,
       "--upload": st.sampled_from(["sim", "udpout:127.0.0.1:{1+i}", "x"]), "--sim-base-port": values,
       "--backend": st.sampled_from(["pymavlink", "mavsdk", "x"])}


@QUICK
@given(data=scenario_files, opts=options(RUN), start=st.sampled_from([[], ["--start"]]))
def test_fuzz_run(cli, tmp_path, no_heavy_work, data, opts, start):
    s = write(tmp_path, "s.toml", data)
    run_clean(cli, "run", s, "--out", fresh_dir(tmp_path) / "out", "--no-progress", *start, *opts)


FORMATION = {"--starts": values, "--iterations": values, "--generations": values, "--population": values,
             "--seed": values, "--method": st.sampled_from(["ga", "lbfgs", "x"]),
             "--out": st.sampled_from(["", "FILE", "DIR"])}
SECTORS = st.one_of(st.sampled_from(["0:30", "nan:inf", "0:1e308", "30:0", "0:30:0:5", "0:30:5:0", "-400:0", "", ":"]),
                    st.text(alphabet="0123456789:.-e", max_size=14))


@QUICK
@given(data=scenario_files, sectors=st.lists(SECTORS, min_size=1, max_size=3), opts=options(FORMATION))
def test_fuzz_formation(cli, tmp_path, monkeypatch, data, sectors, opts):
    import mavstealth.cli.commands.formation as formation

    monkeypatch.setattr(formation, "synthesize", _stub)
    s = write(tmp_path, "s.toml", data)
    run_clean(cli, "formation", s, *[a for t in sectors for a in (f"--sector={t}",)],
              *_planning_args(tmp_path, opts))


# ---- plan.json entry points: missions, check ---------------------------------------------------

def _damaged_plan(plan_dir: Path, base: Path, data: bytes) -> Path:
    d = fresh_dir(base) / "p"
    shutil.copytree(plan_dir, d)
    (d / "plan.json").write_bytes(data)
    return d


def _json_edits():
    """plan.json with one field replaced by a random JSON value."""
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=False),
                     st.text(max_size=5))
    return st.tuples(st.sampled_from(["cells", "mode", "version", "format", "scenario_toml", "cells.0.ix",
                                      "cells.0.offsets_m", "cells.1.center_m", "cells.0.phase_bits", "changes"]),
                     st.recursive(leaf, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=3), c,
                                                                                             max_size=3), max_leaves=6))


def _edit(text: bytes, where: str, value) -> bytes:
    doc = json.loads(text)
    keys = [int(k) if k.isdigit() else k for k in where.split(".")]
    target = doc
    for k in keys[:-1]:
        target = target[k]
    target[keys[-1]] = value
    return json.dumps(doc).encode()


def plan_files(plan_dir_bytes: bytes):
    return st.one_of(mutated(plan_dir_bytes), _json_edits().map(lambda e: _edit(plan_dir_bytes, *e)))


MISSIONS = {"--sysid-base": values, "--allow-precision-m": values, "--autopilot": st.sampled_from(["px4", "x"]),
            "--final": st.sampled_from(["rtl", "land", "x"])}


@QUICK
@given(data=st.data())
def test_fuzz_missions(cli, tmp_path, plan_dir, data):
    plan = data.draw(plan_files((plan_dir / "plan.json").read_bytes()))
    opts = data.draw(options(MISSIONS))
    run_clean(cli, "missions", _damaged_plan(plan_dir, tmp_path, plan), *opts)


CHECK = {"--rate-hz": st.sampled_from(["1e9", "nan", "inf", "0", "-1", "abc", "1e-9"]), "--max-rows": values,
         "--wind": st.one_of(values, st.sampled_from(["speed=1e308", "speed=nan", "gust=1e300", "off", "speed=-1"])),
         "--gnss-noise-m": values, "--gnss-time-s": values, "--seed": values, "--epoch-utc": values,
         "--json": st.sampled_from(["", "DIR"])}


@QUICK
@given(data=st.data())
def test_fuzz_check(cli, tmp_path, plan_dir, data):
    plan = data.draw(plan_files((plan_dir / "plan.json").read_bytes()))
    d = _damaged_plan(plan_dir, tmp_path, plan)
    (d / "DIR").mkdir()
    opts = [str(d / a) if a == "DIR" else a for a in data.draw(options(CHECK))]
    # a plan that survived the mutation flies for seconds: an invalid --rate-hz keeps it fast
    if "--rate-hz" not in opts and not any(o.startswith("--rate-hz=") for o in opts):
        opts += ["--rate-hz", "nan"]
    run_clean(cli, "check", d, "--no-png", *opts, allowed=(0, 1, 2, 3))


# ---- upload, sim serve, review -----------------------------------------------------------------

# waits and counts: the nasty ones, and valid ones that keep a failing upload short (a valid
# --heartbeat-timeout 256 would wait 256 s for a vehicle that is not there)
WAITS = st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e9", "1e308", "86401", "", "abc", "9" * 5000, "0x10",
                         "\x00", "--", "1e-300", "0.05", "0.01"])
COUNTS = st.sampled_from(["0", "-3", "1001", "1e3", "", "abc", "9" * 5000, "0x10", "1", "2"])
EXPR = st.text(alphabet="0123456789+-*() i", max_size=40).map(lambda e: "udpout:127.0.0.1:{" + e + "}")
UPLOAD = {"--attempts": COUNTS, "--gcs-sysid": values, "--compid": values,
          "--timeout": WAITS, "--item-timeout": WAITS, "--retries": COUNTS,
          "--endpoint": st.one_of(EXPR, st.sampled_from(["udpout:127.0.0.1:{" + "(" * 3000 + "1" + ")" * 3000 + "}",
                                                         "udpout:127.0.0.1:{" + "9" * 5000 + "}", "", "udp://:",
                                                         "/dev/ttyACM0:x", "udpbcast:", "mcast:1:2:3"])),
          "--sysid": st.one_of(values, st.text(alphabet="0123456789+-*(){}sysid", max_size=20)),
          "--backend": st.sampled_from(["pymavlink", "mavsdk", "x"])}


@QUICK
@given(opts=options(UPLOAD), heartbeat=WAITS)
def test_fuzz_upload(cli, plan_dir, opts, heartbeat):
    port = free_port()  # nothing listens: a valid upload fails after one short heartbeat wait
    opts = [o.replace("127.0.0.1:{", f"127.0.0.1:{{{port}+0*") if o.startswith("udpout:127.0.0.1:{") else o
            for o in opts]
    if "--attempts" not in " ".join(opts):
        opts += ["--attempts", "1"]
    run_clean(cli, "upload", plan_dir, "--no-progress", "--uav", "uav-01", "--heartbeat-timeout", heartbeat,
              "--ready-timeout", "0", *opts)


SERVE = {"--telemetry-hz": values, "--time-factor": values, "--home": st.one_of(values, st.sampled_from(
    ["0,0,inf", "0,0,nan", "91,0,0", "0,0", "1,2,3"])), "--host": st.one_of(st.sampled_from(
        ["", "0.0.0.0", "127.0.0.1", "localhost", "::", "10.0.0.1"]), st.text(max_size=8)),
    "--sysid-base": values, "--signing-state": st.just("state")}


@QUICK
@given(opts=options(SERVE), duration=st.sampled_from(["nan", "inf", "-1", "0", "abc", "0.05"]))
def test_fuzz_sim_serve(cli, opts, duration):
    run_clean(cli, "sim", "serve", "--count", "1", "--base-port", free_port(), "--duration", duration, *opts)


@QUICK
@given(data=st.data())
def test_fuzz_review(cli, tmp_path, run_log, data):
    log = data.draw(st.one_of(mutated(run_log.read_bytes()), st.binary(max_size=64)))
    cell = data.draw(st.one_of(st.just([]), values.map(lambda v: ["--cell", v])))
    run_clean(cli, "review", write(tmp_path, "run.mcap", log), "--json", *cell)


@QUICK
@given(data=st.data(), opts=options({"--flown-hz": values, "--cell": values}))
def test_fuzz_review_flown_options(cli, tmp_path, run_log, plan_dir, data, opts):
    plan = data.draw(st.sampled_from([[], ["--plan", str(plan_dir)], ["--plan", str(tmp_path / "missing")],
                                      ["--plan", ""]]))
    run_clean(cli, "review", run_log, "--json", *plan, *opts)


SITL = {"--count": values, "--speedup": values, "--sysid-base": values, "--duration": values,
        "--home": st.one_of(values, st.sampled_from(["0,0,inf", "nan,0,0", "0,nan,0", "91,0,0", "0,-181,0",
                                                     "0,0,1e9", "0,0", "1,2,3", "35,-117,700"]))}


@pytest.fixture
def no_sitl(monkeypatch):
    """The SITL fleet raises ReachedWork instead of starting ArduCopter (an input that gets there was accepted)."""
    import sim.sitl.harness as harness

    monkeypatch.setattr(harness, "SitlFleet", _stub)


@QUICK
@given(opts=options(SITL))
def test_fuzz_sitl_serve(cli, no_sitl, opts):
    run_clean(cli, "sitl", "serve", *opts)


# ---- the bigger profile ------------------------------------------------------------------------

@pytest.mark.slow
@BIG
@given(data=scenario_files, opts=options(DETECT))
def test_fuzz_detect_more(cli, tmp_path, data, opts):
    _detect(cli, tmp_path, data, opts)


@pytest.mark.slow
@BIG
@given(data=st.data())
def test_fuzz_missions_more(cli, tmp_path, plan_dir, data):
    plan = data.draw(plan_files((plan_dir / "plan.json").read_bytes()))
    run_clean(cli, "missions", _damaged_plan(plan_dir, tmp_path, plan), *data.draw(options(MISSIONS)))


@pytest.mark.slow
@BIG
@given(opts=options(UPLOAD), heartbeat=WAITS)
def test_fuzz_upload_more(cli, plan_dir, opts, heartbeat):
    test_fuzz_upload.hypothesis.inner_test(cli, plan_dir, opts, heartbeat)
