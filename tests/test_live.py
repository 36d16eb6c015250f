"""`upload --start --record S --live HOST:PORT` serves the flight over the Foxglove WebSocket protocol
(foxglove-sdk), and an independent client reads it: ``@foxglove/ws-protocol``'s FoxgloveClient under
node (tests/live_client/, installed with npm into a session directory; skipped without node and npm).

Four `sim serve`-style vehicles (the built-in sim on real UDP sockets, in this process) fly the
fixture missions at time factor 8; `mavstealth upload` runs as its own process with ``--live
127.0.0.1:0`` (a free port, printed) and ``--log``; the client subscribes to every advertised
channel. Checked: the advertised channels and schemas (the official Foxglove files verbatim),
every message decoded and valid against them, the formation error in the held windows against the
tolerance, the vehicle furthest behind, and the log written beside it as usual.
"""

from __future__ import annotations

import datetime as dt
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402
from live_helpers import check_live, finish_client, start_client, wait_line  # noqa: E402
from sim_serve_helpers import unused_port_block  # noqa: E402

from mavstealth.runlog import schemas as rs  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.mavlink.serve import FleetOptions, build_server  # noqa: E402

SC = F.scenario()
TIME_FACTOR = 8.0
# the sim clock starts this much before the fixture's epoch: the UTC timed start is then 150 s of sim
# time (19 s wall) away, not 90 s (11 s), for the upload process to start, verify and arm on a loaded
# host; a vehicle at the NAV_DELAY after its time of day waits for the next day (as ArduPilot)
EARLY_EPOCH_S = 60.0

pytestmark = pytest.mark.slow


def test_live_flight_to_an_independent_websocket_client(tmp_path, node_client, console_script):
    from test_sim_checks import _plan_dir

    missions, plan = F.build(n=4)
    names = [m.name for m in missions]
    d = _plan_dir(tmp_path / "job", missions, plan)
    server = build_server(FleetOptions(count=len(missions), time_factor=TIME_FACTOR, telemetry_hz=4.0),
                          missions=missions, params=VehicleParams.from_scenario(SC),
                          epoch_utc=F.EPOCH - dt.timedelta(seconds=EARLY_EPOCH_S), ports=[0] * len(missions))
    planned_s = EARLY_EPOCH_S + max(m.metadata.get("arrival_s", [0.0])[-1] for m in missions)
    record_s = 3 * planned_s / TIME_FACTOR + 60.0
    want = [rs.FLOWN_FIX_PREFIX + n for n in names] + [rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION,
                                                       rs.FLOWN_FORMATION]
    err_lines: list[str] = []
    with server:
        fleet = tmp_path / "fleet.toml"
        fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                                 for m, p in zip(missions, server.ports)), encoding="utf-8")
        proc = subprocess.Popen(console_script + ["upload", str(d), "--fleet", str(fleet), "--start", "--record",
                                                  f"{record_s:.0f}", "--record-hz", "50", "--live", "127.0.0.1:0",
                                                  "--log", str(d / "flown.mcap"), "--no-progress"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "COLUMNS": "200"})
        try:
            url = wait_line(proc.stderr, "live: ws://", 60.0, err_lines).split()[1]
            assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")
            client = start_client(node_client, url, record_s, 2, want)
            out, _ = proc.communicate(timeout=record_s + 60)  # the flight, until every vehicle landed
            client_out, client_err = finish_client(client, 5)
        finally:
            for p in (proc, locals().get("client")):
                if p is not None and p.poll() is None:
                    p.terminate()
                    p.wait(10)
    assert proc.returncode == 0, out[-2000:] + "".join(err_lines)[-2000:]  # the flight first: did it start?
    _check_live(client, client_out, client_err, want, names)
    assert (d / "flown.mcap").stat().st_size > 0


def _check_live(client, client_out: str, client_err: str, want: list[str], names: list[str]) -> None:
    """The channels and schemas (live_helpers.check_live), the formation per vehicle and pair, the scene."""
    _channels, got = check_live(client, client_out, client_err, want)
    for n in names:
        assert all(m["frame_id"] == n for m in got[rs.FLOWN_FIX_PREFIX + n])
    formation = got.get(rs.FLOWN_FORMATION, [])
    assert all(m["vehicles"] == names and m["tolerance_m"] == SC.swarm.tolerance_m and m["behind"] in names
               and len(m["pair_error_m"]) == 6 for m in formation)
    assert all(len(m["entities"][0]["spheres"]) == len(names) for m in got[rs.FLOWN_SWARM])


def test_sim_serve_live_to_an_independent_websocket_client(tmp_path, node_client, console_script, cli):
    """`sim serve --missions DIR --live`: the served vehicles' own frames feed the view; the flight
    is started by `upload --start --record` (in this process, without --live). The CLI's sim serve
    starts its clock now, not at the fixture's epoch, so the missions' timed start waits and only
    the climb is flown in these 20 s: the held windows are the upload test's."""
    from test_sim_checks import _plan_dir

    missions, plan = F.build(n=4)
    names = [m.name for m in missions]
    d = _plan_dir(tmp_path / "job", missions, plan)
    scenario = tmp_path / "scenario.toml"  # the vehicles' limits
    scenario.write_text(F.SCENARIO_TOML.format(n=len(missions)), encoding="utf-8")
    base = unused_port_block(len(missions))
    record_s = 20.0
    want = [rs.FLOWN_FIX_PREFIX + n for n in names] + [rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION]
    err_lines: list[str] = []
    serve = subprocess.Popen(console_script + ["sim", "serve", "--missions", str(d), "--scenario", str(scenario),
                                               "--base-port", str(base), "--time-factor", f"{TIME_FACTOR:g}",
                                               "--live", "127.0.0.1:0", "--duration", f"{record_s + 60:.0f}"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "COLUMNS": "200"})
    client = None
    try:
        url = wait_line(serve.stderr, "live: ws://", 60.0, err_lines).split()[1]
        client = start_client(node_client, url, record_s + 20, 2, want)
        r = cli("upload", d, "--endpoint", f"udpout:127.0.0.1:{{{base}+i}}", "--start", "--record",
                f"{record_s:.0f}", "--record-hz", "50", "--log", tmp_path / "flown.mcap", "--no-progress")
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        client_out, client_err = finish_client(client, 20)
    finally:
        for p in (serve, client):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(15)
    _check_live(client, client_out, client_err, want, names)
