"""Served vehicles fly what they were sent (sim core FleetSim), seen through their telemetry."""

from __future__ import annotations

import math
import time

import pytest

from mavstealth.model.mission_item import Autopilot
from sim.mavlink.mission_server import MissionResult
from sim.mavlink.serve import FleetOptions, build_server

from sim_serve_helpers import HOME, Client, flight_mission, position_seqs
from waits import wait_sim_time

TIME_FACTOR = 20.0


def _distance_m(lat1, lon1, lat2, lon2) -> float:
    k = 111_320.0
    return math.hypot((lat2 - lat1) * k, (lon2 - lon1) * k * math.cos(math.radians(lat1)))


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", list(Autopilot), ids=[a.value for a in Autopilot])
def test_pymavlink_client_flies_mission(autopilot):
    server = build_server(FleetOptions(count=2, sysid_base=30, autopilot=autopilot,
                                       time_factor=TIME_FACTOR, home=HOME, telemetry_hz=10.0), ports=[0, 0])
    items = flight_mission(autopilot)
    with server:
        c = Client(server.ports[0])
        assert c.wait_heartbeat(30)
        assert c.upload(30, items).type == MissionResult.ACCEPTED
        assert c.download(30) == items
        assert c.command(30, 400, 1).result == 0
        mode = (1, 3) if autopilot is Autopilot.ARDUPILOT else (1, 4, 4)
        assert c.command(30, 176, *mode).result == 0
        reached, max_alt_m, positions = [], 0.0, []
        landed_disarmed = False
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            m = c.recv(["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED", "HEARTBEAT"], 1.0,
                       where=lambda m: m.get_srcSystem() == 30)
            if m is None:
                continue
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.get_type() == "GLOBAL_POSITION_INT":
                max_alt_m = max(max_alt_m, m.relative_alt / 1000)
                positions.append((m.lat * 1e-7, m.lon * 1e-7, m.relative_alt / 1000))
            elif reached and reached[-1] == items[-1].seq and not m.base_mode & 128:
                landed_disarmed = True
                break
        assert reached == position_seqs(items)
        assert landed_disarmed, "the vehicle disarms after landing"
        # take-off to 10 m; the sim core's climb overshoots by a few metres (reported to its owner)
        assert 9.5 <= max_alt_m <= 15.0
        last = positions[-1]
        target = items[-1]
        assert _distance_m(last[0], last[1], target.lat_deg, target.lon_deg) < 1.0
        assert abs(last[2]) < 0.1
        # the other vehicle stayed home, on the ground
        other = server.vehicles[1].flight.state()
        assert _distance_m(other.lat_deg, other.lon_deg, HOME[0], HOME[1]) < 0.01 and other.landed


@pytest.mark.slow
def test_mission_start_pause_and_set_current():
    server = build_server(FleetOptions(count=1, sysid_base=40, autopilot=Autopilot.PX4,
                                       time_factor=TIME_FACTOR, home=HOME, telemetry_hz=10.0), ports=[0])
    items = flight_mission(Autopilot.PX4, legs=4)
    vehicle = server.vehicles[0]
    with server:
        c = Client(server.ports[0])
        c.wait_heartbeat(40)
        assert c.upload(40, items).type == 0
        assert c.command(40, 300).result == 0  # MISSION_START while disarmed: mode only
        wait_sim_time(server, 6.0)
        assert vehicle.flight.state().landed and vehicle.reached == []
        assert c.command(40, 400, 1).result == 0  # armed in mission mode: it goes
        assert c.recv("MISSION_ITEM_REACHED", 5.0, where=lambda m: m.seq == 0) is not None
        assert c.command(40, 176, 1, 4, 3).result == 0  # PX4 AUTO.LOITER: hold
        wait_sim_time(server, 4.0)  # braked to a stop
        a = vehicle.flight.state()
        wait_sim_time(server, 10.0)
        b = vehicle.flight.state()
        assert _distance_m(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg) < 0.5
        assert c.command(40, 224, 5).result == 0  # jump to the last waypoint
        assert c.command(40, 176, 1, 4, 4).result == 0  # back to AUTO.MISSION
        m = c.recv("MISSION_ITEM_REACHED", 8.0, where=lambda m: m.get_srcSystem() == 40)
        assert m is not None and m.seq == 5  # items 2..4 were skipped
        assert c.command(40, 400, 0).result == 2  # no disarm in the air


@pytest.mark.slow
def test_time_factor():
    """Sim time runs time_factor times faster than the wall clock (within 15 %)."""
    server = build_server(FleetOptions(count=3, time_factor=50.0, home=HOME), ports=[0, 0, 0])
    with server:
        t0, s0 = time.monotonic(), server.sim_time_s
        time.sleep(1.0)  # the measurement window (wall clock), not a wait for an event
        ratio = (server.sim_time_s - s0) / (time.monotonic() - t0)
    assert 50 * 0.85 <= ratio <= 50 * 1.05


@pytest.mark.slow
def test_clear_in_flight_holds():
    server = build_server(FleetOptions(count=1, sysid_base=41, autopilot=Autopilot.PX4,
                                       time_factor=TIME_FACTOR, home=HOME), ports=[0])
    vehicle = server.vehicles[0]
    with server:
        c = Client(server.ports[0])
        c.wait_heartbeat(41)
        assert c.upload(41, flight_mission(Autopilot.PX4, legs=4)).type == 0
        c.command(41, 400, 1)
        c.command(41, 300)
        assert c.recv("MISSION_ITEM_REACHED", 5.0, where=lambda m: m.seq == 2) is not None
        c.mav.mission_clear_all_send(41, 1, 0)
        assert c.recv("MISSION_ACK", 2.0).type == 0
        wait_sim_time(server, 2.0)  # braked to a stop
        a = vehicle.flight.state()
        wait_sim_time(server, 8.0)
        b = vehicle.flight.state()
        assert not b.landed and b.alt_rel_m > 5
        assert _distance_m(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg) < 0.5
        assert vehicle.missions.mission == ()


def test_a_command_acts_at_the_sim_time_it_arrived():
    """A datagram acts at the sim time it arrived, within half a flight step: the flights are
    advanced to its arrival before it is handled. Five vehicles armed in mission mode (PX4: the
    arm starts the mission) one by one at random moments of the server's idle wait (at x1: up to
    ``wake_s`` = 50 ms of wall between two advances); each one's reference starts no earlier
    than the sim time of the moment the arm was sent (before: at the last advance, up to 50 ms
    early, so the vehicles of one MISSION_START burst handled either side of an advance flew
    their whole missions that much apart: 1.5 m at 15 m/s and x2)."""
    import random

    n, step_s = 5, 0.02
    server = build_server(FleetOptions(count=n, sysid_base=50, autopilot=Autopilot.PX4, time_factor=1.0,
                                       home=HOME, telemetry_hz=1.0), ports=[0] * n)
    items = flight_mission(Autopilot.PX4, legs=1)
    rng = random.Random(7)
    with server:
        clients = [Client(port) for port in server.ports]
        for k, c in enumerate(clients):
            c.wait_heartbeat(50 + k)
            assert c.upload(50 + k, items).type == 0
            assert c.command(50 + k, 300).result == 0  # MISSION_START disarmed: mission mode only
        start_s = min(time.monotonic() - server.wall_time_s for _ in range(300) if not time.sleep(0.001))
        exe = server.flight.sim.executor
        late_s = []
        for k, c in enumerate(clients):
            time.sleep(rng.uniform(0.2, 0.4))  # a random phase of the server's idle wait
            sent_sim_s = time.monotonic() - start_s  # x1; start_s is at or after the loop's start
            assert c.command(50 + k, 400, 1).result == 0
            late_s.append(float(exe._tl[k].t0[0]) - sent_sim_s)  # the started reference's first time
        for c in clients:
            c.close()
    assert min(late_s) >= -0.5 * step_s - 1e-3, [f"{1e3 * x:+.1f} ms" for x in late_s]
    assert max(late_s) < 0.5, late_s  # handled, not lost (an upper bound loose enough for a loaded host)
