"""``mavstealth sim serve`` as a user runs it: a subprocess, a pymavlink client, Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from mavstealth.cli.main import main
from sim.mavlink.mission_server import MissionResult

from paths import SHIPPED_SCENARIO
from sim_serve_helpers import Client, square_mission, unused_port_block

BIND_TRIES = 5


def _start(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="120")
    return subprocess.Popen([sys.executable, "-m", "mavstealth", "sim", "serve", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _serve(sysids, *args: str, key=None, link_id: int = 1):
    """``sim serve ARGS`` on a free block of ports, a client per vehicle that heard its heartbeat.

    The command line names its ports, so another process may take one between the probe and the
    bind; then the server exits with "cannot bind" and it starts again on another block.
    Returns ``(proc, ports, clients, heartbeats)``.
    """
    for _ in range(BIND_TRIES):
        base = unused_port_block(len(sysids))
        ports = list(range(base, base + len(sysids)))
        proc = _start("--base-port", str(base), *args)
        clients = [Client(p, key=key, link_id=link_id) for p in ports]
        heartbeats = [_heartbeat(proc, c, sysid) for c, sysid in zip(clients, sysids)]
        if all(hb is not None for hb in heartbeats):
            return proc, ports, clients, heartbeats
        for c in clients:
            c.close()
        proc.kill()
        _, err = proc.communicate(timeout=20)
        assert "cannot bind" in err, f"no heartbeat and not a port clash: {err}"
    raise AssertionError(f"sim serve found no free port block in {BIND_TRIES} tries")


def _heartbeat(proc: subprocess.Popen, client: Client, sysid: int, timeout_s: float = 15.0):
    """The vehicle's heartbeat, or None as soon as the server exited."""
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        hb = client.wait_heartbeat(sysid, timeout_s=0.5)
        if hb is not None:
            return hb
    return None


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_serve_upload_and_stop(sig, tmp_path):
    from mavstealth.mavlink.signing import key_from_passphrase

    key = key_from_passphrase("swarm secret")
    proc, ports, clients, heartbeats = _serve(
        [20, 21, 22], "--count", "3", "--sysid-base", "20", "--autopilot", "px4",
        "--signing-key", "swarm secret", "--signing-state", str(tmp_path / "state"),
        "--log", str(tmp_path / "serve.mcap"), key=key, link_id=5)
    try:
        assert all(hb.autopilot == 12 for hb in heartbeats)
        items = square_mission(5)
        assert clients[2].upload(22, items).type == MissionResult.ACCEPTED
        assert clients[2].download(22) == items
        unsigned = Client(ports[1])
        unsigned.mav.mission_count_send(21, 1, len(items), 0)
        clients[1].round_trip(21)  # the vehicle handled the unsigned count (and refused it)
        assert unsigned.pending(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 21) == []
        for c in clients + [unsigned]:
            c.close()
    finally:
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    for i, port in enumerate(ports):
        assert f"udpout:127.0.0.1:{port}" in out and f"uav-0{i + 1}" in out
    assert "signing required" in out
    assert "1 upload(s) accepted" in out and "frame(s) rejected by signing" in out
    assert "Traceback" not in err
    assert sorted(p.name for p in (tmp_path / "state").iterdir()) == [f"vehicle-{i}.json" for i in (20, 21, 22)]

    from mcap.reader import make_reader

    with open(tmp_path / "serve.mcap", "rb") as f:
        topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
    assert any(t.startswith("/mavlink/") for t in topics)


@pytest.mark.parametrize("argv,message", [
    (["--count", "0"], "--count 0: must be >= 1"),
    (["--count", "300", "--base-port", "20000"], "system ids"),
    (["--gcs", "nohost"], "--gcs 'nohost'"),
    (["--home", "91,0,0"], "latitude must be in"),
    (["--time-factor", "0"], "time_factor = 0.0"),
])
def test_bad_arguments(capsys, argv, message):
    if "--base-port" not in argv:  # not the default 14550, which another program may hold
        argv = [*argv, "--base-port", str(unused_port_block(1))]
    assert main(["sim", "serve", *argv, "--duration", "0"]) == 2
    assert message in capsys.readouterr().err


def test_port_in_use(udp_socket, capsys):
    port = udp_socket().getsockname()[1]
    assert main(["sim", "serve", "--base-port", str(port), "--duration", "0"]) == 2
    assert f"cannot bind udp 127.0.0.1:{port}" in capsys.readouterr().err


def test_duration_stops(cli):
    for _ in range(BIND_TRIES):  # the port is named on the command line: see _serve
        t0 = time.monotonic()
        r = cli("sim", "serve", "--base-port", unused_port_block(1), "--duration", "0.5", "--time-factor", "10")
        if not (r.returncode == 2 and "cannot bind" in r.stderr):
            break
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 5
    assert "stopped after" in r.stdout


@pytest.mark.slow
def test_serve_missions_dir(tmp_path):
    """--missions DIR: one vehicle per mission file, with its sysid, flavour and items preloaded."""
    from mavstealth.io.mission_files import write_mission_dir
    from mavstealth.model.mission_item import Autopilot, Mission

    from sim_serve_helpers import HOME, flight_mission

    missions = [Mission(uav=i, sysid=50 + i, autopilot=Autopilot.ARDUPILOT,
                        items=flight_mission(Autopilot.ARDUPILOT, legs=2 + i),
                        home_lat_deg=HOME[0], home_lon_deg=HOME[1], home_alt_m=HOME[2]) for i in range(2)]
    write_mission_dir(tmp_path, missions)
    proc, ports, clients, heartbeats = _serve(
        [50, 51], "--missions", str(tmp_path), "--time-factor", "5",
        "--scenario", str(SHIPPED_SCENARIO))
    try:
        for i, (c, hb) in enumerate(zip(clients, heartbeats)):
            assert hb.autopilot == 3
            assert c.download(50 + i) == missions[i].items
            c.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "uav-01" in out and "uav-02" in out
