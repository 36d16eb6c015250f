"""The SITL harness without SITL: binary checks, parameters from missions, stop by PID."""

from __future__ import annotations

import os
import time

import pytest

from mavstealth.model.mission_item import Autopilot, MavCmd, Mission, MissionItem
from sim.sitl.harness import (ENV_BINARY, SitlError, SitlFleet, SitlVehicle, find_binary, instance_ports_free,
                              vehicles_for_missions)
from sim.sitl.params import lean_angle_for_speed_deg, mission_params


def _fake_sitl(tmp_path, script: str):
    d = tmp_path / "sitl"
    d.mkdir()
    (d / "loopback_bind.so").write_bytes(b"")
    (d / "copter.parm").write_text("")
    binary = d / "arducopter"
    binary.write_text("#!/bin/sh\n" + script)
    binary.chmod(0o755)
    return binary


@pytest.mark.parametrize("setup, message", [
    (lambda p: "", "set MAVSTEALTH_ARDUCOPTER_SITL"),
    (lambda p: str(p / "nope"), "no such file"),
    (lambda p: (p / "f").write_text("x") and str(p / "f"), "not executable"),
])
def test_find_binary_says_what_is_wrong(tmp_path, setup, message):
    with pytest.raises(SitlError, match=message):
        find_binary(environ={ENV_BINARY: setup(tmp_path)})


def test_find_binary_wants_the_loopback_shim_beside_it(tmp_path):
    binary = _fake_sitl(tmp_path, "exit 0\n")
    assert find_binary(environ={ENV_BINARY: str(binary)}) == binary.resolve()
    (binary.parent / "loopback_bind.so").unlink()
    with pytest.raises(SitlError, match="loopback_bind.so"):
        find_binary(binary)


@pytest.mark.parametrize("speed, angle", [(5.0, 30), (10.4, 30), (12.7, 38), (15.0, 45), (15.89, 48), (40.0, 70)])
def test_lean_angle_for_speed(speed, angle):
    assert lean_angle_for_speed_deg(speed) == angle


def _mission(uav, speed_m_s=15.0, climb_m=80.0, leg_s=20.0):
    items = [MissionItem(0, MavCmd.NAV_WAYPOINT, frame=0, x=350000000, y=-1170000000, z=700.0),
             MissionItem(1, MavCmd.NAV_TAKEOFF, current=1, x=350000000 + uav, y=-1170000000, z=20.0),
             MissionItem(2, MavCmd.NAV_WAYPOINT, x=350000000 + uav, y=-1170000000, z=20.0),
             MissionItem(3, MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=speed_m_s, param3=-1.0),
             MissionItem(4, MavCmd.NAV_WAYPOINT, x=350001000 + uav, y=-1170000000, z=20.0 + climb_m)]
    return Mission(uav=uav, sysid=uav + 1, autopilot=Autopilot.ARDUPILOT, items=tuple(items),
                   home_alt_m=700.0, leg_times_s=(leg_s,), metadata={"waypoint_seqs": [2, 4]})


def test_mission_params_take_the_fleet_worst_case():
    params = {p.name: p for p in mission_params([_mission(0), _mission(1, speed_m_s=15.89, climb_m=90.0)])}
    assert params["ATC_ANGLE_MAX"].value == 48 and params["WP_SPD"].value == 16.0
    assert params["WP_SPD_UP"].value == 6.0  # 4.5 m/s x 1.25, up to 0.5 m/s
    assert "uav-02 leg 0" in params["WP_SPD_UP"].reason
    assert params["WP_SPD_DN"].value == 1.5  # no descent: ArduCopter's default
    slow = {p.name: p.value for p in mission_params([_mission(0, speed_m_s=5.0, climb_m=10.0)])}
    assert slow["ATC_ANGLE_MAX"] == 30 and slow["WP_SPD_UP"] == 2.5


def test_vehicles_for_missions_use_sysid_and_pad():
    a, b = vehicles_for_missions([_mission(0), _mission(1)], first_instance=2)
    assert (a.instance, a.sysid, a.port, a.endpoint) == (2, 1, 5780, "tcp:127.0.0.1:5780")
    assert b.home == (35.0000001, -117.0, 700.0, 0.0) and b.sysid == 2
    with pytest.raises(SitlError, match="same sysid"):
        vehicles_for_missions([_mission(0), _mission(0)])


def test_a_vehicle_that_never_answers_is_stopped_by_pid(tmp_path):
    """SIGTERM ignored: the harness reports the boot timeout with the log and SIGKILLs it."""
    binary = _fake_sitl(tmp_path, "trap '' TERM\necho booting forever\nexec sleep 30\n")
    # an instance whose ports nothing holds (a real SITL there would answer: "no HEARTBEAT", not "no server")
    inst = next(i for i in range(7, 100) if instance_ports_free(i))
    fleet = SitlFleet([SitlVehicle(inst, 1, (35.0, -117.0, 700.0, 0.0), "uav-01")], tmp_path / "run",
                      binary=binary, boot_timeout_s=1.0, stop_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(SitlError, match="(?s)no MAVLink server.*booting forever") as info:
        fleet.start()
    assert "pid" in str(info.value) and fleet.running == []
    assert time.monotonic() - t0 < 5
    pid = int(str(info.value).split("pid ")[1].split(")")[0])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert (tmp_path / "run" / f"inst{inst}" / "mavstealth.parm").read_text().splitlines()[1] == "MAV_SYSID 1"


def test_a_vehicle_that_exits_is_reported(tmp_path):
    binary = _fake_sitl(tmp_path, "echo bad option >&2\nexit 3\n")
    with pytest.raises(SitlError, match="(?s)exited.*bad option"):
        SitlFleet([SitlVehicle(7, 1, (35.0, -117.0, 700.0, 0.0))], tmp_path / "run", binary=binary).start()


def test_sitl_serve_without_a_binary_is_one_clear_error(cli):
    r = cli("sitl", "serve", "--count", "2", env={ENV_BINARY: ""})
    assert r.returncode == 2 and "set MAVSTEALTH_ARDUCOPTER_SITL" in r.stderr, r


def test_sitl_serve_refuses_bad_counts(cli, tmp_path):
    binary = _fake_sitl(tmp_path, "exit 0\n")
    assert "--count 0" in cli("sitl", "serve", "--count", "0", env={ENV_BINARY: str(binary)}).stderr
    assert "--speedup" in cli("sitl", "serve", "--speedup", "0", env={ENV_BINARY: str(binary)}).stderr


def test_scripts_are_written_into_the_instance_with_scr_enable(tmp_path):
    binary = _fake_sitl(tmp_path, "echo bad option >&2\nexit 3\n")
    vehicles = [SitlVehicle(7, 1, (35.0, -117.0, 700.0, 0.0), "uav-01"), SitlVehicle(8, 2, (35.0, -117.0, 700.0, 0.0))]
    fleet = SitlFleet(vehicles, tmp_path / "run", binary=binary, scripts={7: {"tk.lua": "return\n"}})
    with pytest.raises(SitlError, match="exited"):
        fleet.start()
    assert (tmp_path / "run" / "inst7" / "scripts" / "tk.lua").read_text() == "return\n"
    assert "SCR_ENABLE 1" in (tmp_path / "run" / "inst7" / "mavstealth.parm").read_text()
    with pytest.raises(SitlError, match="no such vehicle"):
        SitlFleet(vehicles, tmp_path / "run", binary=binary, scripts={9: {"tk.lua": ""}})
    with pytest.raises(SitlError, match="plain file name"):
        SitlFleet(vehicles, tmp_path / "run2", binary=binary, scripts={7: {"../x.lua": ""}}).start()


def test_sitl_serve_timekeeping_needs_missions(cli, tmp_path):
    binary = _fake_sitl(tmp_path, "exit 0\n")
    r = cli("sitl", "serve", "--timekeeping", env={ENV_BINARY: str(binary)})
    assert r.returncode != 0 and "--timekeeping needs --missions" in r.stderr, r


def test_sitl_serve_live_needs_missions_and_a_good_address_before_any_instance(cli, tmp_path):
    binary = _fake_sitl(tmp_path, "echo started > started\nexit 0\n")
    r = cli("sitl", "serve", "--count", "1", "--live", env={ENV_BINARY: str(binary)})
    assert r.returncode == 2 and "--live needs --missions" in r.stderr, r
    (tmp_path / "m").mkdir()
    r = cli("sitl", "serve", "--missions", tmp_path / "m", "--live", "127.0.0.1:70000", env={ENV_BINARY: str(binary)})
    assert r.returncode == 2 and "--live '127.0.0.1:70000'" in r.stderr and "[0, 65535]" in r.stderr, r
    assert not list(tmp_path.rglob("started"))


def test_a_common_start_time_goes_to_every_instance(tmp_path):
    """``start_time_unix_s``: ``--start-time N`` on every instance's command line (SITL's GPS
    time is N plus its simulated time); whole UNIX seconds after the GPS epoch only."""
    binary = _fake_sitl(tmp_path, 'echo "$@" > argv.txt\necho bad option >&2\nexit 3\n')
    vehicles = [SitlVehicle(7, 1, (35.0, -117.0, 700.0, 0.0)), SitlVehicle(8, 2, (35.0, -117.0, 700.0, 0.0))]
    for k in (7, 8):
        fleet = SitlFleet([vehicles[k - 7]], tmp_path / "run", binary=binary, start_time_unix_s=1_798_000_000)
        with pytest.raises(SitlError, match="exited"):
            fleet.start()
        argv = (tmp_path / "run" / f"inst{k}" / "argv.txt").read_text().split()
        assert argv[argv.index("--start-time") + 1] == "1798000000"
    for bad in (1.5e9, 0, 315_964_799, 2**31, "1798000000"):
        with pytest.raises(SitlError, match="start_time_unix_s"):
            SitlFleet(vehicles, tmp_path / "run", binary=binary, start_time_unix_s=bad)


def test_without_a_start_time_the_instance_takes_its_launch_second(tmp_path):
    binary = _fake_sitl(tmp_path, 'echo "$@" > argv.txt\nexit 3\n')
    with pytest.raises(SitlError):
        SitlFleet([SitlVehicle(7, 1, (35.0, -117.0, 700.0, 0.0))], tmp_path / "run", binary=binary).start()
    assert "--start-time" not in (tmp_path / "run" / "inst7" / "argv.txt").read_text()


def test_sitl_serve_instance_base_and_shared_clock_reach_the_binary(cli, tmp_path):
    """``--instance-base 7 --shared-clock``: the instance is ``-I 7`` with a ``--start-time``."""
    binary = _fake_sitl(tmp_path, 'echo "$@" > argv.txt\necho bad option >&2\nexit 3\n')
    r = cli("sitl", "serve", "--count", "1", "--instance-base", "7", "--shared-clock",
            "--workdir", str(tmp_path / "run"), env={ENV_BINARY: str(binary)})
    assert r.returncode != 0 and "instance 7" in r.stderr, r
    argv = (tmp_path / "run" / "inst7" / "argv.txt").read_text().split()
    assert argv[argv.index("-I") + 1] == "7" and int(argv[argv.index("--start-time") + 1]) > 1_700_000_000
    assert "--instance-base" in cli("sitl", "serve", "--instance-base", "100", env={ENV_BINARY: str(binary)}).stderr
