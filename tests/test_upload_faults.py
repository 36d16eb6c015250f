"""Uploads through the fault-injecting proxy: 30 % loss each way, 100 % loss, a link dying mid-upload.

Every vehicle keeps its previous mission unless a complete upload replaced it (the sim's uploads
are atomic); every failure is a clear error naming the vehicle.
"""

from __future__ import annotations

import contextlib
import re
import threading

import pytest

from faultproxy import FaultProxy, Faults, Route
from mavstealth.mavlink.protocol import ProtocolTiming
from mavstealth.mavlink.upload import Backend, Phase, UploadOptions, upload_fleet
from mavstealth.mavlink.verify import compare
from upload_helpers import fleet_for, make_mission, sim_vehicles

HEARTBEAT = frozenset({0})
# MAVSDK gives up on a silent link only after its own fixed timeouts (seconds): slow
BACKENDS = [Backend.PYMAVLINK, pytest.param(Backend.MAVSDK, marks=pytest.mark.slow)]


def setup(n, n_wp=8):
    missions = [make_mission(i, n_wp) for i in range(n)]
    old = [make_mission(i, 3, salt=11) for i in range(n)]
    return missions, old


@contextlib.contextmanager
def proxied(missions, old, retry_timeout_s: float = 0.25, **proxy_kw):
    """Sim vehicles holding ``old``, each behind its own proxy route; yields ``(server, proxy, fleet)``
    with the fleet pointing at the proxy (every port bound as port 0 and read back)."""
    with sim_vehicles(missions, previous=old, retry_timeout_s=retry_timeout_s) as server, \
            FaultProxy([Route(0, (port,)) for port in server.ports], **proxy_kw) as proxy:
        yield server, proxy, fleet_for(missions, proxy.listen_ports)


def holds(vehicle, mission) -> bool:
    return compare(mission.items, vehicle.missions.mission) == []


@pytest.mark.slow
def test_30_percent_loss_each_way_every_mission_arrives_and_verifies():
    missions, old = setup(8)
    faults = Faults(drop=0.3, duplicate=0.05, reorder=0.05, delay_s=(0.0, 0.005))
    timing = ProtocolTiming(ack_timeout_s=0.5, item_timeout_s=0.1, retries=12)
    with proxied(missions, old, retry_timeout_s=0.1, up=faults, down=faults, seed=2026) as (server, proxy, fleet):
        report = upload_fleet(missions, fleet, UploadOptions(timing=timing, heartbeat_timeout_s=10.0))
        assert report.ok, [r.error for r in report.failed]
        assert all(holds(v, m) for v, m in zip(server.vehicles, missions))
    assert proxy.stats["up"].dropped > 50 and proxy.stats["down"].dropped > 50
    assert sum(r.retries for r in report.results) > 0
    assert all(r.verified for r in report.results)


@pytest.mark.slow
def test_30_percent_loss_on_mavsdk_never_leaves_a_mixed_mission():
    """MAVSDK (0.5 s x 5 per message) often gives up at this loss; what it leaves must be whole."""
    missions, old = setup(4)
    faults = Faults(drop=0.3, duplicate=0.05, reorder=0.05)
    with proxied(missions, old, retry_timeout_s=0.1, up=faults, down=faults, seed=7) as (server, _, fleet):
        report = upload_fleet(missions, fleet, UploadOptions(backend=Backend.MAVSDK, attempts=2,
                                                             heartbeat_timeout_s=10.0))
        for r, v, m, o in zip(report.results, server.vehicles, missions, old):
            if r.ok:
                assert holds(v, m)
            else:
                assert r.error and m.name in r.error
                assert holds(v, m) or holds(v, o)  # never a mix of both


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
@pytest.mark.slow
def test_100_percent_loss_after_the_heartbeat_times_out_per_vehicle_and_keeps_old_missions(backend):
    missions, old = setup(4)
    dead = Faults(drop=1.0, spare_msg_ids=HEARTBEAT)
    timing = ProtocolTiming(ack_timeout_s=0.2, item_timeout_s=0.1, retries=2)
    with proxied(missions, old, up=dead, down=dead, seed=1) as (server, _, fleet):
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend, timing=timing, attempts=2))
        assert all(holds(v, o) for v, o in zip(server.vehicles, old))
    assert not report.ok and len(report.failed) == 4
    for r, m in zip(report.results, missions):
        assert not r.uploaded and m.name in r.error and re.search(r"timed out|timeout", r.error, re.I)
        if backend is Backend.PYMAVLINK:
            assert r.error_type == "MissionTimeout"
            assert "MISSION_REQUEST after MISSION_COUNT" in r.error
            # two upload attempts, and the download of the previous mission (to restore it) before them
            assert r.attempts == 2 and r.retries == 3 * timing.retries
            assert any("previous mission not read" in n for n in r.notes)


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.value)
@pytest.mark.slow
def test_100_percent_loss_from_the_start_is_a_heartbeat_timeout(backend):
    missions, old = setup(3)
    dead = Faults(drop=1.0)
    with proxied(missions, old, up=dead, down=dead, seed=1) as (server, _, fleet):
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend, heartbeat_timeout_s=1.0))
        assert all(holds(v, o) for v, o in zip(server.vehicles, old))
    for r, m in zip(report.results, missions):
        assert not r.ok and r.error_type == "MissionTimeout"
        assert m.name in r.error and f"sysid {m.sysid}" in r.error


def test_link_dying_mid_upload_keeps_the_previous_mission():
    missions, old = setup(1, n_wp=20)
    timing = ProtocolTiming(ack_timeout_s=0.3, item_timeout_s=0.1, retries=2)
    with proxied(missions, old, retry_timeout_s=0.1, seed=1) as (server, proxy, fleet):
        killed = threading.Event()

        def progress(vehicle, phase, done, total):
            if phase is Phase.UPLOAD and done >= 6 and not killed.is_set():
                proxy.set_faults(up=Faults(drop=1.0), down=Faults(drop=1.0))
                killed.set()

        report = upload_fleet(missions, fleet, UploadOptions(timing=timing, attempts=1), progress)
        assert killed.is_set()
        (r,) = report.results
        assert not r.ok and not r.uploaded and r.error_type == "MissionTimeout"
        assert "MISSION_REQUEST for item" in r.error
        assert holds(server.vehicles[0], old[0])
