"""Shared fixtures of the test suite.

- ``shipped_scenario_path`` / ``shipped_scenario``: the shipped scenario file and its
  :class:`~mavstealth.model.scenario.Scenario`, read once per session.
- ``shipped_job`` / ``shipped_missions``: the shipped main job's directory (``mavstealth run
  SHIPPED --out DIR --no-sim``) and its missions, planned once per run: by the first
  pytest-xdist worker that asks, in the run's temporary directory, the others wait for it and
  read it. Read it, never write into it: copy it first (``shutil.copytree``).
- ``small_plan_dir``: a 3-cell plan of the shipped scenario with its missions, built once per
  session (the same rule).
- ``cli``: runs ``mavstealth.cli.main.main(argv)`` in this process and returns its exit status
  and captured output, as a subprocess would (argparse's ``SystemExit`` is the exit status).
- ``console_script``: the argv prefix of the installed ``mavstealth`` console entry point (for
  the few end-to-end smoke tests that run it as a user does, in a subprocess).
- ``udp_socket``: a loopback UDP socket bound to port 0 (a free port the OS picks), closed at
  the end of the test; ``sock.getsockname()[1]`` is its port.
- ``node_client``: tests/live_client (``@foxglove/ws-protocol`` under node) npm-installed once per
  session (skipped without node and npm); tests/live_helpers.py runs it and checks what it saw.
- ``sim_server``: starts a :class:`sim.mavlink.serve.SimServer` over the given vehicles (port 0
  binds read back with ``server.ports``) and stops it at the end of the test.

Marker ``slow`` (declared in pyproject.toml): end-to-end runs, real-time socket flights and
long loss simulations; ``python -m pytest -m "not slow"`` is the quick loop.

pytest-xdist (``-n`` in pyproject.toml's addopts, ``--dist loadgroup``): the tests marked ``sitl``
and the modules in :data:`SITL_PORT_MODULES` (they bind SITL's instance ports) all go to one
worker, the ``sitl`` group, so no two SITL fleets fly at once; every other module is a group of
its own (as ``--dist loadfile``); ``-n 0`` runs everything in one process. As root, a worker runs
the tests that fly (SITL, :data:`FLIGHT_MODULES`) at niceness 0 and the others at
:data:`COMPUTE_NICENESS`, so that a CPU-bound test never starves a flight on the other worker.

Marker ``bench`` (declared in pyproject.toml, deselected by its addopts): flights longer than a
test should be, run by hand (``python -m pytest -m bench``) and documented in docs/benchmarks.md.

Hypothesis profile ``deterministic`` (``--hypothesis-profile=deterministic``): the same examples
on every run (derandomized, no example database), for bisecting or comparing two runs.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import settings

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere

from paths import SHIPPED_SCENARIO  # noqa: E402

LOOPBACK = "127.0.0.1"

SITL_PORT_MODULES = frozenset({"test_sitl_clock_servo.py"})  # fake SITL instances on 5760 + 10 N

#: Modules whose tests fly vehicles against the wall clock (sim vehicles over UDP, live views):
#: like the SITL tests they run at normal priority, and every other test yields the CPU to them.
FLIGHT_MODULES = frozenset({
    "test_live.py", "test_live_fleet.py", "test_record_flown.py", "test_flown_foxglove.py", "test_upload_fence.py",
    "test_contingency.py", "test_run_record.py", "test_sim_serve_flight.py", "test_sim_serve_mavsdk.py",
    "test_upload_start_gate.py", "test_upload_sim.py",
})

#: Niceness of the tests that fly nothing while a worker beside them may fly: on a 2-core host a
#: CPU-bound test next to a flight starves the flight's vehicles and its ground station.
COMPUTE_NICENESS = 10


def _flies(item) -> bool:
    return bool(item.get_closest_marker("sitl")) or item.path.name in SITL_PORT_MODULES | FLIGHT_MODULES


def pytest_collection_modifyitems(config, items):
    """xdist groups: the SITL tests (and the fakes on SITL's ports) to one worker, one fleet at a
    time; every other module's tests to one worker each (its module fixtures built once, not once
    per worker that runs some of its tests)."""
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        sitl = item.get_closest_marker("sitl") or item.path.name in SITL_PORT_MODULES
        item.add_marker(pytest.mark.xdist_group("sitl" if sitl else item.path.stem))


def pytest_runtest_setup(item):
    """Under pytest-xdist, as root (who may lower a niceness again): a test that flies runs, and
    starts its vehicles, at niceness 0, any other at :data:`COMPUTE_NICENESS`."""
    if not os.environ.get("PYTEST_XDIST_WORKER") or os.geteuid() != 0:
        return
    os.setpriority(os.PRIO_PROCESS, 0, 0 if _flies(item) else COMPUTE_NICENESS)

@pytest.fixture(autouse=True, scope="session")
def _private_state_home(tmp_path_factory):
    """The ground station's signing state (one file per key and connection) goes to a temporary
    ``$XDG_STATE_HOME`` for the whole session, subprocesses included, not to ``~/.local/state``."""
    previous = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state-home"))
    yield
    if previous is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = previous


settings.register_profile("deterministic", derandomize=True, database=None)


@pytest.fixture(scope="session")
def shipped_scenario_path() -> Path:
    return SHIPPED_SCENARIO


@pytest.fixture(scope="session")
def shipped_scenario(shipped_scenario_path):
    from mavstealth.io.scenario_file import read_scenario

    return read_scenario(shipped_scenario_path)


def _built_once(tmp_path_factory, name: str, build) -> Path:
    """``ROOT/name``, made by ``build(dir)`` by the first worker that asks and read by the others:
    ROOT is this run's temporary directory, shared by the pytest-xdist workers of the run (each
    worker's own is below it); one at a time under an exclusive lock on ``ROOT/name.lock``."""
    import fcntl

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    done = root / name
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_dir():
            work = root / f"{name}.building"
            shutil.rmtree(work, ignore_errors=True)
            work.mkdir()
            build(work)
            work.rename(done)
    return done


@pytest.fixture(scope="session")
def shipped_job(tmp_path_factory, shipped_scenario_path) -> Path:
    """The shipped main job's directory, planned once (about 20 s): plan.json, missions/, ..."""
    from mavstealth.cli.main import main

    def build(d: Path) -> None:
        assert main(["run", str(shipped_scenario_path), "--out", str(d / "job"), "--no-sim", "--no-progress"]) == 0

    return _built_once(tmp_path_factory, "shipped-job", build) / "job"


@pytest.fixture(scope="session")
def small_plan_dir(tmp_path_factory, shipped_scenario) -> Path:
    """A small plan of the shipped scenario (3 cells, ``make_plan(scenario, "ED")``) with its
    missions: plan.json and missions/, built once per session. Read it, never write into it."""
    from missions_support import make_plan

    from mavstealth.io.mission_files import write_missions_for_plan
    from mavstealth.io.plan_file import write_plan

    def build(d: Path) -> None:
        plan = make_plan(shipped_scenario, "ED")
        write_plan(d / "plan.json", plan)
        write_missions_for_plan(d, plan, shipped_scenario)

    return _built_once(tmp_path_factory, "small-plan", build)


@pytest.fixture(scope="session")
def shipped_missions(shipped_job):
    """The shipped main job's missions (``read_mission_dir(shipped_job)``, a tuple, by UAV)."""
    from mavstealth.io.mission_files import read_mission_dir

    return read_mission_dir(shipped_job)


@dataclass(frozen=True)
class CliResult:
    """What ``mavstealth ARGS`` gave: the exit status and its captured output."""

    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def cli(capsys, monkeypatch):
    """``cli(*args, env={...})``: run the command line in-process (``env`` set for the call)."""
    from mavstealth.cli.main import main

    def run(*args, env: dict[str, str] | None = None) -> CliResult:
        with monkeypatch.context() as m:
            for name, value in (env or {}).items():
                m.setenv(name, value)
            capsys.readouterr()  # output of earlier calls is not this call's
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse: usage errors (2), --help and --version (0)
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            out, err = capsys.readouterr()
        return CliResult(code, out, err)

    return run


@pytest.fixture(scope="session")
def console_script() -> list[str]:
    """``[path of the mavstealth script]``: the one installed next to this interpreter (the venv's)."""
    path = Path(sys.executable).with_name("mavstealth")
    found = str(path) if path.is_file() else shutil.which("mavstealth")
    assert found, "the mavstealth console script is not installed (pip install -e '.[test]')"
    return [found]


@pytest.fixture(scope="session")
def node_client(tmp_path_factory) -> Path:
    """A directory with tests/live_client and its node_modules (npm install, pinned versions): the
    independent Foxglove WebSocket client of the live-view tests (tests/live_helpers.py)."""
    from live_helpers import install_node_client

    d = tmp_path_factory.mktemp("live_client")
    why = install_node_client(d)
    if why:
        pytest.skip(why)
    return d


@pytest.fixture
def udp_socket():
    """``udp_socket()``: a new UDP socket bound to ``127.0.0.1:0``; all are closed at teardown."""
    socks: list[socket.socket] = []

    def make() -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        socks.append(sock)
        sock.bind((LOOPBACK, 0))
        return sock

    yield make
    for sock in socks:
        sock.close()


@pytest.fixture
def sim_server():
    """``sim_server(vehicles, **kw)``: a started SimServer (stopped at teardown)."""
    from sim.mavlink.serve import SimServer

    servers: list[SimServer] = []

    def start(vehicles, **kw) -> SimServer:
        server = SimServer(list(vehicles), **kw)
        servers.append(server)
        return server.start()

    yield start
    for server in servers:
        server.stop()
        server.join()
