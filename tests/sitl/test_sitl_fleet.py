"""The shipped plan's missions on a real autopilot: three ArduCopter SITL instances on loopback.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary (``.ci/run`` sets it to
``shared/ardupilot-sitl/arducopter`` when that exists). At most three instances run at a time,
at speedup 5; every instance is stopped by its PID when its fixture ends. About 1-2 minutes.
"""

from __future__ import annotations

import os
import re
import time

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

SPEEDUP = 5.0
FLY_WALL_S = 25.0  # watch the flight this long: 125 s of sim time, take-off to the formation change
UAVS = 3
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MISSION_CURRENT_ID = 42


@pytest.fixture(scope="module")
def job(shipped_job):
    """The shipped main job (`mavstealth run ... --no-sim`, planned once: conftest): read only."""
    return shipped_job


@pytest.fixture(scope="module")
def missions(shipped_missions):
    """The first three missions of the shipped main job."""
    return shipped_missions[:UAVS]


def _fleet(missions, workdir, first_instance=None):
    """Instances from ``first_instance``, default the first ones whose ports are free."""
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions
    from sim.sitl.params import mission_params

    if first_instance is None:
        first_instance = free_first_instance(len(missions))
    return SitlFleet(vehicles_for_missions(missions, first_instance), workdir, speedup=SPEEDUP,
                     params=mission_params(missions))


def _upload(missions, fleet, **options):
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet

    pattern = "tcp:127.0.0.1:{%d+10*i}" % fleet.vehicles[0].port
    return upload_fleet(missions, Fleet.from_pattern(pattern, missions), UploadOptions(**options))


def test_start_before_ready_names_the_vehicles_reasons(missions, tmp_path):
    """Right after boot ArduCopter refuses to arm; with no time to wait, the error says why."""
    one = missions[:1]
    with _fleet(one, tmp_path) as fleet:
        report = _upload(one, fleet, start=True, ready_timeout_s=0.5)
    (r,) = report.results
    assert r.verified is True and r.started is False, r
    assert "refused" in r.error and "the vehicle says:" in r.error, r.error


def test_sitl_serve_prints_endpoints_and_sysids_and_stops(cli, missions, tmp_path):
    """The documented command, for a few seconds (before the module's fleet starts), on the first
    free instance numbers."""
    from mavstealth.io.mission_files import write_mission_dir
    from sim.sitl.harness import free_first_instance

    write_mission_dir(tmp_path / "m", missions[:2])
    first = free_first_instance(2)
    r = cli("sitl", "serve", "--count", "2", "--missions", tmp_path / "m", "--speedup", SPEEDUP, "--instance-base",
            first, "--duration", "2", "--workdir", tmp_path / "run", "--live", "127.0.0.1:0", env={"COLUMNS": "300"})
    assert r.returncode == 0, r.stderr
    for port, m in ((5760 + 10 * first, missions[0]), (5770 + 10 * first, missions[1])):
        assert f"tcp:127.0.0.1:{port}" in r.stdout and m.name in r.stdout
    assert "ATC_ANGLE_MAX" in r.stdout and "stopped 2 instance(s)" in r.stdout
    # --live: served on a free port, each instance's SERIAL2 read (its heartbeats in these 2 s)
    assert re.search(r"^live: ws://127\.0\.0\.1:[1-9][0-9]* ", r.stderr, re.M), r.stderr
    read = re.search(r"live: frames read \(SERIAL2\) (\S+) (\d+), (\S+) (\d+);", r.stdout)
    assert read and [read[1], read[3]] == [m.name for m in missions[:2]], r.stdout
    assert int(read[2]) > 0 and int(read[4]) > 0, r.stdout


@pytest.fixture(scope="module")
def fleet(missions, tmp_path_factory):
    with _fleet(missions, tmp_path_factory.mktemp("sitl")) as f:
        yield f


@pytest.fixture(scope="module")
def started(job, missions, fleet):
    """The fleet uploaded and started (once for the module), its telemetry read on every
    instance's SERIAL2 from before the start into the live view (`sitl serve --live`'s pieces:
    FleetTelemetry, the /flown/* stream of the plan, a LiveServer on a free port)."""
    from mavstealth.cli.live_view import flight_stream, live_sink
    from mavstealth.runlog.live import LiveServer
    from sim.sitl.telemetry import FleetTelemetry

    stream = flight_stream(missions, job)
    with LiveServer("127.0.0.1", 0) as live:
        live.advertise(stream.topics())
        with FleetTelemetry(fleet.vehicles, live_sink(stream, live)) as telemetry:
            report = _upload(missions, fleet, start=True)
            yield report, live, stream, telemetry


def test_sitl_instances_have_the_missions_sysids_and_pads(missions, fleet):
    assert [sp.vehicle.sysid for sp in fleet.running] == [m.sysid for m in missions]
    first = fleet.running[0].vehicle.port
    assert [sp.vehicle.port for sp in fleet.running] == [first, first + 10, first + 20]
    for sp, m in zip(fleet.running, missions):
        takeoff = next(it for it in m.items if it.command == 22)
        assert sp.vehicle.home[:2] == (takeoff.x / 1e7, takeoff.y / 1e7)
        text = (sp.workdir / "mavstealth.parm").read_text()
        assert f"MAV_SYSID {m.sysid}" in text and "ATC_ANGLE_MAX" in text and "WP_SPD_UP" in text
        assert sp.process.poll() is None


def test_upload_default_verify_passes_on_arducopter(missions, fleet):
    report = _upload(missions, fleet)
    assert [r.verified for r in report.results] == [True] * UAVS, [r.mismatches[:3] for r in report.results]
    assert all(r.autopilot == "ardupilot" and r.verify_mode == "ardupilot" for r in report.results)
    assert report.ok


def test_upload_default_verify_passes_on_arducopter_with_mavsdk(missions, fleet):
    from mavstealth.mavlink.upload import Backend

    report = _upload(missions, fleet, backend=Backend.MAVSDK)
    assert [r.verified for r in report.results] == [True] * UAVS, [r.error for r in report.results]


def test_start_waits_for_readiness_and_flies_items_in_order(missions, fleet, started):
    from pymavlink import mavutil

    report = started[0]
    assert report.ok and all(r.started for r in report.results), [r.error for r in report.results]
    assert report.start_spread_s is not None and report.start_spread_s < 0.1
    conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in fleet.vehicles]
    for c, v in zip(conns, fleet.vehicles):  # MISSION_CURRENT is not streamed unasked: 4 Hz
        c.mav.command_long_send(v.sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MISSION_CURRENT_ID, 250_000, 0, 0, 0, 0, 0)
    reached = [[] for _ in conns]
    current = [[] for _ in conns]
    try:
        end = time.monotonic() + FLY_WALL_S
        while time.monotonic() < end:
            for k, c in enumerate(conns):
                while (msg := c.recv_match(type=["MISSION_ITEM_REACHED", "MISSION_CURRENT"], blocking=False)):
                    seqs = reached[k] if msg.get_type() == "MISSION_ITEM_REACHED" else current[k]
                    if not seqs or seqs[-1] != msg.seq:
                        seqs.append(msg.seq)
            time.sleep(0.05)
    finally:
        for c in conns:
            c.close()
    staging = missions[0].metadata["waypoint_seqs"][1]
    for k, m in enumerate(missions):
        assert current[k] == sorted(current[k]) and len(current[k]) >= 3, (m.name, current[k])
        assert reached[k] == sorted(reached[k]) and len(reached[k]) >= 3, (m.name, reached[k])
        assert max(reached[k]) >= staging, (m.name, reached[k], staging)
    for sp in fleet.running:
        assert sp.process.poll() is None



def test_the_flight_served_live_to_an_independent_websocket_client(missions, fleet, started, node_client,
                                                                   shipped_scenario):
    """The started fleet (still flying) through `sitl serve --live`'s pieces to ``@foxglove/ws-protocol``'s
    client under node: every channel with its official schema, each vehicle airborne, and the
    formation error of cell 0 (entered by MISSION_ITEM_REACHED of its entry item, read on SERIAL2)
    per pair against the scenario's tolerance (lambda/10), the vehicle furthest behind."""
    from live_helpers import check_live, finish_client, start_client

    from mavstealth.runlog import schemas as rs

    _report, live, _stream, telemetry = started
    names = [m.name for m in missions]
    want = [rs.FLOWN_FIX_PREFIX + n for n in names] + [rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION,
                                                       rs.FLOWN_FORMATION]
    client = start_client(node_client, live.url, 50, 2, want)  # cell 0: ~120 s of sim time after the start
    client_out, client_err = finish_client(client, 60)
    assert not telemetry.errors, telemetry.errors
    _channels, got = check_live(client, client_out, client_err, want)
    for m in missions:
        fixes = got[rs.FLOWN_FIX_PREFIX + m.name]
        assert all(f["frame_id"] == m.name for f in fixes)
        assert fixes[-1]["altitude"] > m.home_alt_m + 50.0, (m.name, fixes[-1])  # at the formation's altitude
    for f in got[rs.FLOWN_FORMATION]:
        assert f["vehicles"] == names and f["cell"] == 0 and f["tolerance_m"] == shipped_scenario.swarm.tolerance_m
        assert f["pairs"] == [[0, 1], [0, 2], [1, 2]] and f["worst_pair_m"] == max(f["pair_error_m"])
        assert f["behind"] in names and f["behind_m"] == min(f["along_m"])
    assert all(s["min_m"] > 1.0 for s in got[rs.FLOWN_SEPARATION])
    for sp in fleet.running:
        assert sp.process.poll() is None
