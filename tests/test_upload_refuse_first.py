"""Refuse before the network, fail closed (issue 20 part 6).

A damaged or mismatched mission directory is refused before any datagram leaves: a real UDP
peer on loopback records every datagram that reaches it, and must record none. A vehicle that
never answers PARAM_REQUEST_READ is refused (nothing uploaded) unless ``--param-check off``.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from paths import SHIPPED_SCENARIO  # noqa: E402


@pytest.fixture(scope="module")
def built_dir(tmp_path_factory) -> Path:
    """A small plan (2 cells) of the shipped scenario with its missions, as `mavstealth missions` writes them."""
    from missions_support import make_plan

    from mavstealth.io.mission_files import write_missions_for_plan
    from mavstealth.io.scenario_file import read_scenario

    scenario = read_scenario(SHIPPED_SCENARIO)
    d = tmp_path_factory.mktemp("built")
    write_missions_for_plan(d, make_plan(scenario, "E"), scenario)
    return d


class RecordingPeer:
    """A UDP socket on 127.0.0.1:0 that records every datagram reaching it (a thread reads it)."""

    def __init__(self, answer_heartbeat: bool = False):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[bytes] = []
        self.answer_heartbeat = answer_heartbeat
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        from pymavlink.dialects.v20 import ardupilotmega as mav

        link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        peer = None
        last_beat = 0.0
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65535)
                self.datagrams.append(data)
            except socket.timeout:
                pass
            if self.answer_heartbeat and peer is not None and time.monotonic() - last_beat > 0.2:
                last_beat = time.monotonic()  # an ArduCopter heartbeat, and nothing else: never a PARAM_VALUE
                hb = link.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3)
                self.sock.sendto(hb.pack(link), peer)

    def message_types(self) -> list[str]:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        out = []
        for d in list(self.datagrams):
            for m in parser.parse_buffer(d) or []:
                out.append(m.get_type())
        return out

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


@pytest.fixture
def peer():
    peers = []

    def make(**kw) -> RecordingPeer:
        p = RecordingPeer(**kw)
        peers.append(p)
        return p

    yield make
    for p in peers:
        p.close()


def _damage_index_deleted(d: Path):
    (d / "missions" / "index.json").unlink()


def _damage_sysid(d: Path):
    f = d / "missions" / "uav-02.json"
    doc = json.loads(f.read_text())
    doc["sysid"] = 7
    f.write_text(json.dumps(doc))


def _damage_no_segments_key(d: Path):
    f = d / "missions" / "uav-01.json"
    doc = json.loads(f.read_text())
    del doc["segments"]
    f.write_text(json.dumps(doc))


def _damage_segments_emptied(d: Path):
    f = d / "missions" / "uav-01.json"
    doc = json.loads(f.read_text())
    doc["segments"] = []
    f.write_text(json.dumps(doc))


def _damage_duplicate_sysid(d: Path):
    for name in ("uav-02.json", "index.json"):
        f = d / "missions" / name
        doc = json.loads(f.read_text())
        if name == "index.json":
            doc["uavs"][1]["sysid"] = 1
        else:
            doc["sysid"] = 1
        f.write_text(json.dumps(doc))


def _damage_index_lists_more(d: Path):
    (d / "missions" / "uav-03.json").unlink()


def _damage_segment_seq(d: Path):
    f = d / "missions" / "uav-01.json"
    doc = json.loads(f.read_text())
    doc["segments"][0]["entry_seq"] -= 1  # the DO_CHANGE_SPEED before it, not a NAV_WAYPOINT
    f.write_text(json.dumps(doc))


@pytest.mark.parametrize("damage, needle", [
    (_damage_index_deleted, "index.json: missing"),
    (_damage_sysid, "uav-02.json: sysid = 7, but"),
    (_damage_no_segments_key, "uav-01.json: segments: missing"),
    (_damage_segments_emptied, "uav-01.json: segments: 0 held segment(s)"),
    (_damage_duplicate_sysid, "sysid = 1 is also uav-01's"),
    (_damage_index_lists_more, "uav-03, which has no uav-*.json"),
    (_damage_segment_seq, "segments[0].entry_seq: 13: must be the seq of a NAV_WAYPOINT"),
])
def test_damaged_directory_is_refused_before_any_datagram(cli, built_dir, tmp_path, peer, damage, needle):
    d = tmp_path / "job"
    shutil.copytree(built_dir, d)
    damage(d)
    p = peer()
    r = cli("upload", d, "--no-progress", "--endpoint", f"udpout:127.0.0.1:{p.port}", "--sysid", "{sysid}",
            "--heartbeat-timeout", "1")
    time.sleep(0.3)  # anything sent would have arrived on loopback by now
    assert r.returncode == 2, (r.returncode, r.stderr[-1500:])
    assert needle in r.stderr, r.stderr[-1500:]
    assert "Traceback" not in r.stderr
    assert p.datagrams == []


def test_undamaged_directory_reaches_the_peer(cli, built_dir, tmp_path, peer):
    """The control: the same upload of the intact directory does send (heartbeats at least)."""
    d = tmp_path / "job"
    shutil.copytree(built_dir, d)
    p = peer()
    r = cli("upload", d, "--no-progress", "--uav", "uav-01", "--endpoint", f"udpout:127.0.0.1:{p.port}",
            "--heartbeat-timeout", "0.5")
    assert r.returncode == 1  # no vehicle answers
    assert p.datagrams


def test_unanswered_parameter_read_refuses_the_vehicle(cli, built_dir, tmp_path, peer):
    """An ArduCopter heartbeat and nothing else: the vehicle is refused, no MISSION_COUNT is sent."""
    d = tmp_path / "job"
    shutil.copytree(built_dir, d)
    p = peer(answer_heartbeat=True)
    out = tmp_path / "r.json"
    r = cli("upload", d, "--no-progress", "--uav", "uav-01", "--endpoint", f"udpout:127.0.0.1:{p.port}",
            "--sysid", "1", "--timeout", "0.3", "--json", out)
    assert r.returncode == 1, r.stderr[-1500:]
    v = json.loads(out.read_text())["vehicles"][0]
    assert v["error_type"] == "ParamsNotRead" and not v["uploaded"], v
    assert "no answer to PARAM_REQUEST_READ" in v["error"] and "--param-check off" in v["error"]
    types = p.message_types()
    assert "PARAM_REQUEST_READ" in types
    assert not {"MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_ITEM_INT"} & set(types), sorted(set(types))


def test_param_check_off_uploads_unchecked(cli, built_dir, tmp_path, peer):
    """The user's explicit ``--param-check off``: no parameter read, the upload goes on (MISSION_COUNT sent)."""
    d = tmp_path / "job"
    shutil.copytree(built_dir, d)
    p = peer(answer_heartbeat=True)
    out = tmp_path / "r.json"
    r = cli("upload", d, "--no-progress", "--uav", "uav-01", "--endpoint", f"udpout:127.0.0.1:{p.port}",
            "--sysid", "1", "--timeout", "0.2", "--retries", "1", "--attempts", "1", "--param-check", "off",
            "--json", out)
    assert r.returncode == 1
    types = set(p.message_types())
    assert "PARAM_REQUEST_READ" not in types
    assert types & {"MISSION_COUNT", "MISSION_REQUEST_LIST"}, sorted(types)
    assert json.loads(out.read_text())["vehicles"][0]["error_type"] != "ParamsNotRead"
