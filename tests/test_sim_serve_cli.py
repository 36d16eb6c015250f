"""``mavstealth sim serve`` as a user runs it: a subprocess, a pymavlink client, Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavstealth.cli.main import main
from sim.mavlink.mission_server import MissionResult

from sim_serve_helpers import Client, free_ports, square_mission


def _start(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="120")
    return subprocess.Popen([sys.executable, "-m", "mavstealth", "sim", "serve", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_serve_upload_and_stop(sig, tmp_path):
    ports = free_ports(3)
    proc = _start("--count", "3", "--base-port", str(ports[0]), "--sysid-base", "20", "--autopilot", "px4",
                  "--signing-key", "swarm secret", "--log", str(tmp_path / "serve.mcap"))
    try:
        from sim.mavlink.signing import key_from_passphrase

        key = key_from_passphrase("swarm secret")
        clients = [Client(p, key=key, link_id=5) for p in ports]
        for i, c in enumerate(clients):
            hb = c.wait_heartbeat(20 + i, timeout_s=15.0)
            assert hb is not None and hb.autopilot == 12
        items = square_mission(5)
        assert clients[2].upload(22, items).type == MissionResult.ACCEPTED
        assert clients[2].download(22) == items
        unsigned = Client(ports[1])
        assert unsigned.upload(21, items, timeout_s=0.5) is None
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
    assert main(["sim", "serve", *argv, "--duration", "0"]) == 2
    assert message in capsys.readouterr().err


def test_port_in_use(capsys):
    import socket

    (port,) = free_ports(1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    try:
        assert main(["sim", "serve", "--base-port", str(port), "--duration", "0"]) == 2
        assert f"cannot bind udp 127.0.0.1:{port}" in capsys.readouterr().err
    finally:
        s.close()


def test_duration_stops(capsys):
    (port,) = free_ports(1)
    t0 = time.monotonic()
    assert main(["sim", "serve", "--base-port", str(port), "--duration", "0.5", "--time-factor", "10"]) == 0
    assert time.monotonic() - t0 < 5
    assert "stopped after" in capsys.readouterr().out


def test_serve_missions_dir(tmp_path):
    """--missions DIR: one vehicle per mission file, with its sysid, flavour and items preloaded."""
    from mavstealth.io.mission_files import write_mission_dir
    from mavstealth.model.mission_item import Autopilot, Mission

    from sim_serve_helpers import HOME, flight_mission

    missions = [Mission(uav=i, sysid=50 + i, autopilot=Autopilot.ARDUPILOT,
                        items=flight_mission(Autopilot.ARDUPILOT, legs=2 + i),
                        home_lat_deg=HOME[0], home_lon_deg=HOME[1], home_alt_m=HOME[2]) for i in range(2)]
    write_mission_dir(tmp_path, missions)
    ports = free_ports(2)
    proc = _start("--missions", str(tmp_path), "--base-port", str(ports[0]), "--time-factor", "5",
                  "--scenario", str(Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"))
    try:
        for i, port in enumerate(ports):
            c = Client(port)
            assert c.wait_heartbeat(50 + i, timeout_s=15.0).autopilot == 3
            assert c.download(50 + i) == missions[i].items
            c.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "uav-01" in out and "uav-02" in out
