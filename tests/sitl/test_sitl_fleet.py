"""The shipped plan's missions on a real autopilot: three ArduCopter SITL instances on loopback.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the SITL binary (``.ci/run`` sets it to
``shared/ardupilot-sitl/arducopter`` when that exists). At most three instances run at a time,
at speedup 5; every instance is stopped by its PID when its fixture ends. About 1-2 minutes.
"""

from __future__ import annotations

import os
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
def missions(shipped_missions):
    """The first three missions of the shipped main job (`mavstealth run ... --no-sim`, planned once: conftest)."""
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
    """The documented command, for a few seconds (before the module's fleet starts: ports 5760..)."""
    from mavstealth.io.mission_files import write_mission_dir

    write_mission_dir(tmp_path / "m", missions[:2])
    r = cli("sitl", "serve", "--count", "2", "--missions", tmp_path / "m", "--speedup", SPEEDUP,
            "--duration", "2", "--workdir", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    for port, m in ((5760, missions[0]), (5770, missions[1])):
        assert f"tcp:127.0.0.1:{port}" in r.stdout and m.name in r.stdout
    assert "ATC_ANGLE_MAX" in r.stdout and "stopped 2 instance(s)" in r.stdout


@pytest.fixture(scope="module")
def fleet(missions, tmp_path_factory):
    with _fleet(missions, tmp_path_factory.mktemp("sitl")) as f:
        yield f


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


def test_start_waits_for_readiness_and_flies_items_in_order(missions, fleet):
    from pymavlink import mavutil

    report = _upload(missions, fleet, start=True)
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

