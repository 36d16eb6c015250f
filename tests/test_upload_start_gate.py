"""The start gate (issue 19): MISSION_START only once every vehicle's arming delay has passed.

The gate's decisions from a table (:func:`gate_verdict`), PARAM_ERROR settling a parameter
read, and the whole start over real UDP sockets against ``sim serve`` vehicles of the
ArduPilot flavour, which hold their motors ``ARMING_DELAY_SEC`` (2 s) after an ARM and, with
``DISARM_DELAY`` set, disarm when left armed on the ground. The take-off times are read by a
separate pymavlink ground station from the vehicles' GLOBAL_POSITION_INT (the fleet sim's
common clock in ``time_boot_ms``), not from the upload.
"""

from __future__ import annotations

import threading
import time

import pytest

from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet
from mavstealth.mavlink.upload.start_gate import (ARDUCOPTER_ARMING_DELAY_S, ArmState, GateAction,
                                                  arming_delay_s, boot_ms_since, gate_verdict)
from mavstealth.model.mission_item import Autopilot
from sim.mavlink.serve import FleetOptions, build_server
from sim_serve_helpers import HOME, Client, flight_mission
from upload_helpers import fleet_for
from waits import wait_until

GUARD_S = 0.5
BACKENDS = pytest.mark.parametrize("backend", [Backend.PYMAVLINK, Backend.MAVSDK], ids=lambda b: b.value)


# --------------------------------------------------------------------------- the decision
@pytest.mark.parametrize("states, action, rearm, wait_s", [
    # armed 2.5 s and 3.0 s on their clocks, delay 2 s + guard 0.5 s: start
    ([ArmState(2.0, 1000, 3500), ArmState(2.0, 70_000, 73_000)], GateAction.START, (), 0.0),
    # the second armed only 1.0 s: wait 1.5 s more on its clock
    ([ArmState(2.0, 1000, 3500), ArmState(2.0, 72_000, 73_000)], GateAction.WAIT, (), 1.5),
    # one clock not read since the ARM: wait, remaining unknown
    ([ArmState(2.0, 1000, 3500), ArmState(2.0, None, 73_000)], GateAction.WAIT, (), None),
    # one disarmed itself: re-arm it (the others' times do not matter then)
    ([ArmState(2.0, 1000, 9000), ArmState(2.0, 1000, 9000, disarmed=True)], GateAction.REARM, (1,), None),
    # a vehicle without an arming delay (PX4): the guard alone
    ([ArmState(0.0, 5000, 5499)], GateAction.WAIT, (), 0.001),
    ([ArmState(0.0, 5000, 5500)], GateAction.START, (), 0.0),
    # time_boot_ms wrapped between the ARM and now (uint32)
    ([ArmState(2.0, 2**32 - 1000, 1500)], GateAction.START, (), 0.0),
])
def test_gate_verdict_table(states, action, rearm, wait_s):
    v = gate_verdict(states, GUARD_S)
    assert v.action is action and v.rearm == rearm
    if wait_s is None:
        assert v.wait_s is None
    else:
        assert v.wait_s == pytest.approx(wait_s, abs=1e-9)  # ms resolution, exact in binary to 1e-12


def test_gate_verdict_refuses_bad_input():
    with pytest.raises(ValueError, match="no vehicles"):
        gate_verdict([])
    with pytest.raises(ValueError, match="guard_s"):
        gate_verdict([ArmState(2.0, 0, 0)], -0.1)


def test_boot_ms_since_wraps():
    assert boot_ms_since(5, 2**32 - 5) == 10
    assert boot_ms_since(3000, 1000) == 2000


def test_arming_delay_from_parameter_or_flavour():
    assert arming_delay_s(3.5, True)[0] == 3.5
    value, how = arming_delay_s(None, True)
    assert value == ARDUCOPTER_ARMING_DELAY_S == 2.0 and "built-in" in how
    value, how = arming_delay_s(None, False)
    assert value == 0.0 and "not ArduPilot" in how
    with pytest.raises(ValueError, match="ARMING_DELAY_SEC = -1"):
        arming_delay_s(-1.0, True)


def test_param_read_settles_a_name_the_vehicle_refuses_with_param_error():
    """ArduPilot 4.7+ answers PARAM_ERROR for a name it does not have: no timeout, no retry."""
    from mavstealth.mavlink.params import ParamRead
    from mavstealth.mavlink.protocol import Ids, mavlink

    read = ParamRead(Ids(255, 190, 7, 1), "uav-07", ("ARMING_DELAY_SEC", "WP_SPD"), timeout_s=1.5, retries=3)
    read.start(0.0)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)

    def frame(msg):
        return mav.decode(bytearray(msg.pack(mav)))

    read.handle(frame(mavlink.MAVLink_param_error_message(255, 190, b"ARMING_DELAY_SEC", -1, 1)), 0.1)
    assert not read.finished
    read.handle(frame(mavlink.MAVLink_param_value_message(b"WP_SPD", 10.0, 9, 2, 1)), 0.2)
    assert read.finished and read.error is None and read.retries == 0
    assert read.values == {"WP_SPD": 10.0} and read.missing == ("ARMING_DELAY_SEC",)
    assert read.refused == {"ARMING_DELAY_SEC": 1}


# --------------------------------------------------------------------------- against sim serve
def _missions(n: int):
    from mavstealth.model.mission_item import Mission

    out = []
    for k in range(n):
        home = (HOME[0], HOME[1] + 6e-5 * k, HOME[2])  # pads about 4.5 m apart
        out.append(Mission(uav=k, sysid=40 + k, autopilot=Autopilot.ARDUPILOT,
                           items=flight_mission(Autopilot.ARDUPILOT, home=home),
                           home_lat_deg=home[0], home_lon_deg=home[1], home_alt_m=home[2]))
    return out


class _Watcher(threading.Thread):
    """An independent ground station per vehicle: the sim clock (time_boot_ms) of the first
    GLOBAL_POSITION_INT above 0.5 m, and the ARMED flag of every HEARTBEAT."""

    def __init__(self, ports, sysids):
        super().__init__(daemon=True)
        self.clients = [Client(p, sysid=250) for p in ports]
        self.sysids = sysids
        self.takeoff_ms: dict[int, int] = {}
        self.armed_seen: dict[int, list[bool]] = {s: [] for s in sysids}
        self.stop = threading.Event()

    def run(self):
        for c, s in zip(self.clients, self.sysids):
            assert c.wait_heartbeat(s, 5.0)
        while not self.stop.is_set():
            for c, s in zip(self.clients, self.sysids):
                while (m := c.conn.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=False)):
                    if m.get_srcSystem() != s:
                        continue
                    if m.get_type() == "HEARTBEAT":
                        self.armed_seen[s].append(bool(m.base_mode & 128))
                    elif m.relative_alt > 500 and s not in self.takeoff_ms:
                        self.takeoff_ms[s] = m.time_boot_ms
            time.sleep(0.005)

    def close(self):
        self.stop.set()
        self.join(5)
        for c in self.clients:
            c.close()


@pytest.fixture
def served():
    """Three flying ArduPilot-flavoured sim vehicles at time factor 1, GLOBAL_POSITION_INT at 50 Hz."""
    missions = _missions(3)
    server = build_server(FleetOptions(count=3, sysid_base=40, autopilot=Autopilot.ARDUPILOT, telemetry_hz=50.0,
                                       home=HOME), ports=[0, 0, 0])
    with server:
        yield server, missions


def _start(server, missions, **options):
    watcher = _Watcher(server.ports, [m.sysid for m in missions])
    watcher.start()
    try:
        report = upload_fleet(missions, fleet_for(missions, server.ports),
                              UploadOptions(start=True, ready_timeout_s=options.pop("ready_timeout_s", 10.0),
                                            **options))
        if report.ok:
            wait_until(lambda: len(watcher.takeoff_ms) == len(missions), 15.0, "every take-off")
    finally:
        watcher.close()
    return report, watcher


@BACKENDS
def test_one_arm_held_back_still_takes_off_together(served, backend):
    """uav-03's ARM 1.5 s after the others': without the gate it would leave 1.5 s late."""
    server, missions = served
    report, watcher = _start(server, missions, backend=backend, arm_delay_s=(("uav-03", 1.5),))
    assert report.ok and all(r.started for r in report.results), [r.error for r in report.results]
    assert all(r.arming_delay_s == 2.0 for r in report.results)
    assert all(any("ARMING_DELAY_SEC = 2 s (read from the vehicle)" in n for n in r.notes) for r in report.results)
    takeoff_s = [watcher.takeoff_ms[m.sysid] * 1e-3 for m in missions]
    assert max(takeoff_s) - min(takeoff_s) < 0.2, takeoff_s  # one fleet clock: 20 ms steps at 50 Hz
    # the last ARM had to age its 2 s delay + the 0.5 s guard first (time factor 1: host ~ sim time)
    assert report.gate_wait_s >= ARDUCOPTER_ARMING_DELAY_S + GUARD_S - 0.05, report.gate_wait_s


def test_sim_vehicle_holds_its_motors_for_the_arming_delay(served):
    """ARM and MISSION_START back to back (what the upload did before the gate): the sim, like
    ArduCopter, takes off only once ARMING_DELAY_SEC has passed since the ARM."""
    server, missions = served
    from sim.mavlink.mission_server import MissionResult

    m = missions[0]
    c = Client(server.ports[0])
    try:
        assert c.wait_heartbeat(m.sysid)
        assert c.upload(m.sysid, m.items).type == MissionResult.ACCEPTED
        assert c.command(m.sysid, 176, 1, 4).result == 0  # GUIDED
        arm = c.command(m.sysid, 400, 1)
        assert arm.result == 0
        armed_ms = c.recv("GLOBAL_POSITION_INT", 1.0, where=lambda x: x.get_srcSystem() == m.sysid).time_boot_ms
        assert c.command(m.sysid, 300, 0, 0).result == 0
        first = None
        deadline = time.monotonic() + 10
        while first is None and time.monotonic() < deadline:
            g = c.recv("GLOBAL_POSITION_INT", 1.0, where=lambda x: x.get_srcSystem() == m.sysid)
            if g is not None and g.relative_alt > 500:
                first = g.time_boot_ms
    finally:
        c.close()
    assert first is not None and (first - armed_ms) * 1e-3 >= ARDUCOPTER_ARMING_DELAY_S, (first, armed_ms)


@BACKENDS
def test_vehicle_that_disarms_itself_is_armed_again_and_the_fleet_waits_again(served, backend):
    server, missions = served
    server.vehicles[0].params.values["DISARM_DELAY"] = 3.0  # disarms 3 s after its ARM, on the ground
    report, watcher = _start(server, missions, backend=backend, arm_delay_s=(("uav-03", 1.5),))
    assert report.ok and all(r.started for r in report.results), [r.error for r in report.results]
    first = report.results[0]
    assert any("disarmed itself at the start gate" in n for n in first.notes), first.notes
    assert False in watcher.armed_seen[missions[0].sysid][1:], "uav-01 never reported itself disarmed"
    takeoff_s = [watcher.takeoff_ms[m.sysid] * 1e-3 for m in missions]
    assert max(takeoff_s) - min(takeoff_s) < 0.2, takeoff_s


@BACKENDS
def test_fleet_that_cannot_start_within_the_ready_timeout_starts_none_and_disarms(served, backend):
    server, missions = served
    server.vehicles[0].params.values["DISARM_DELAY"] = 1.0  # never armed the 2.5 s the gate needs
    report, _watcher = _start(server, missions, backend=backend, ready_timeout_s=1.0)
    assert not report.ok and report.brought_down == ()
    assert [r.started for r in report.results] == [False] * 3
    assert all(r.stood_down == "disarmed" for r in report.results), [r.stood_down for r in report.results]
    assert "start gate did not open" in report.results[1].error and "uav-01" in report.results[1].error
    time.sleep(0.3)
    assert not any(v.armed or v.mission_running for v in server.vehicles)


@BACKENDS
def test_vehicle_refusing_mission_start_brings_the_started_ones_down(served, backend):
    """uav-03 loses its mission at the gate and refuses MISSION_START: the two that accepted it
    are sent LAND (and disarm on landing), and the report names them."""
    server, missions = served
    third = server.vehicles[2]
    c = Client(server.ports[2])

    def clear_when_armed():
        wait_until(lambda: all(v.armed for v in server.vehicles), 10.0, "every vehicle armed")
        c.mav.mission_clear_all_send(missions[2].sysid, 1, 0)

    t = threading.Thread(target=clear_when_armed, daemon=True)
    try:
        assert c.wait_heartbeat(missions[2].sysid)
        t.start()
        report, _watcher = _start(server, missions, backend=backend)
        t.join(5)
    finally:
        c.close()
    assert not third.missions.mission
    assert not report.ok and report.brought_down == ("uav-01", "uav-02")
    r1, r2, r3 = report.results
    assert r1.stood_down == r2.stood_down == "landing" and r3.stood_down == "disarmed"
    assert "brought down (LAND)" in r1.error and "uav-03 refused MISSION_START" in r1.error
    assert "refused" in r3.error
    wait_until(lambda: not any(v.armed for v in server.vehicles), 10.0, "every vehicle disarmed (landed)")


def test_cli_names_the_vehicles_it_disarmed_when_the_fleet_cannot_start(served, tmp_path, capsys):
    from mavstealth.cli.main import main as cli_main
    from mavstealth.io.mission_files import write_mission_dir

    server, missions = served
    server.vehicles[1].params.values["DISARM_DELAY"] = 1.0
    write_mission_dir(tmp_path / "plan", missions)
    fleet = tmp_path / "fleet.toml"
    fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                             for m, p in zip(missions, server.ports)))
    out = tmp_path / "result.json"
    rc = cli_main(["upload", str(tmp_path / "plan"), "--fleet", str(fleet), "--start", "--ready-timeout", "1",
                   "--param-check", "off", "--json", str(out), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 1
    assert "disarmed, not started: uav-01, uav-02, uav-03" in text, text
    assert "start gate did not open" in text and "uav-02" in text
    import json

    doc = json.loads(out.read_text())
    assert doc["brought_down"] == [] and [v["stood_down"] for v in doc["vehicles"]] == ["disarmed"] * 3
