"""A 31-vehicle formation watched live: ``sim serve --missions DIR --live`` to an independent client.

31 built-in sim vehicles (``mavstealth sim serve``, its own process, time factor 10) fly the
hand-built missions of tests/sim_fixtures.py (cells 0 and 1 held), started by ``upload --start
--record`` (its own process, stopped with the others once the client has what it waits for); ``@foxglove/ws-protocol``'s client under node (tests/live_client/)
subscribes to every channel the view advertises. The missions' UTC NAV_DELAY is made a 0 s delay
(the formation flat, so the climbs are equal), so that the held windows come as soon as the
upload of 31 is done, however long that takes on a loaded host.

Checked, from what the client decoded with the schemas the server advertised (the official
Foxglove files verbatim): all 31 vehicles' LocationFix; the formation message per pair (465 pairs)
against lambda/10 of the scenario's carrier, its worst pair and the vehicle furthest behind
(smallest along-track error) as the message's own arrays say; the min separation against the
planned formation's, within the largest pair error at that instant; and the alerts as
``foxglove.Log``, one of them for uav-05, made to fly its run-in 10 % fast (about 18 m ahead of its
slot in cell 0).
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402
from live_helpers import check_live, finish_client, start_client, wait_line  # noqa: E402
from sim_serve_helpers import unused_port_block  # noqa: E402

from mavstealth.model.mission_item import MavCmd  # noqa: E402
from mavstealth.runlog import schemas as rs  # noqa: E402

pytestmark = pytest.mark.slow

UAVS = 31
TIME_FACTOR = 10.0
WAIT_S = 90.0  # wall, at most: the upload, the climb, the run-in and cell 0 held (6 s at x10)
EARLY = (4, "runin", 1.10)  # uav-05 flies the run-in 10 % fast: ~18 m ahead of its slot in cell 0
SPEED_OF_LIGHT_M_S = 299_792_458.0
FREQ_HZ = 1.0e9  # tests/sim_fixtures.SCENARIO_TOML's carrier


def _no_timed_start(missions):
    """The missions with their UTC NAV_DELAY made a 0 s delay: a time of day already past when a
    vehicle reaches it is tomorrow's (the sim, as ArduPilot), and the upload of 31 on a loaded host
    can take longer than any short timed start. The start gate's simultaneous take-off and the
    flat formation's equal climbs keep them together instead (within the start spread)."""
    out = []
    for m in missions:
        items = tuple(dataclasses.replace(it, param1=0.0, param2=0.0, param3=0.0, param4=0.0)
                      if it.command == MavCmd.NAV_DELAY and it.param1 == -1.0 else it for it in m.items)
        out.append(dataclasses.replace(m, items=items))
    return out


def test_31_vehicles_live_to_an_independent_websocket_client(tmp_path, node_client, console_script):
    from test_sim_checks import _plan_dir

    missions, plan = F.build(n=UAVS, box=(30.0, 30.0, 0.0), speed_factor=EARLY)
    names = [m.name for m in missions]
    missions = _no_timed_start(missions)
    d = _plan_dir(tmp_path / "job", missions, plan)
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(F.SCENARIO_TOML.format(n=UAVS), encoding="utf-8")
    base = unused_port_block(UAVS)
    fixes = [rs.FLOWN_FIX_PREFIX + n for n in names]
    want = fixes + [rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION, rs.FLOWN_FORMATION, rs.FLOWN_LOG]
    err_lines: list[str] = []
    t0 = time.monotonic()
    serve = subprocess.Popen(console_script + ["sim", "serve", "--missions", str(d), "--scenario", str(scenario),
                                               "--base-port", str(base), "--time-factor", f"{TIME_FACTOR:g}",
                                               "--live", "127.0.0.1:0", "--duration", f"{WAIT_S + 30:.0f}"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "COLUMNS": "200"})
    client = upload = None
    try:
        url = wait_line(serve.stderr, "live: ws://", 60.0, err_lines).split()[1]
        client = start_client(node_client, url, WAIT_S, 3, want)
        upload = subprocess.Popen(console_script + [
            "upload", str(d), "--endpoint", f"udpout:127.0.0.1:{{{base}+i}}", "--start", "--record", f"{WAIT_S:.0f}",
            "--record-hz", "10", "--log", str(tmp_path / "flown.mcap"), "--no-progress",
            "--verify", "none", "--no-fence", "--param-check", "off", "--timeout", "3"],  # not what is tested
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        client_out, client_err = finish_client(client, WAIT_S + 5)  # done once every topic has 3 messages
    finally:
        for p in (upload, serve, client):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(15)
    upload_out = upload.communicate(timeout=10)[0] if upload is not None else ""
    print(f"31-vehicle live flight: the client had every topic {time.monotonic() - t0:.1f} s after sim serve started")
    try:
        _channels, got = check_live(client, client_out, client_err, want, min_count=3)
    except AssertionError as exc:  # what the upload said: did the flight start?
        raise AssertionError(f"{exc}\nupload (exit {upload.returncode}): {upload_out[-3000:]}") from None
    for n in names:  # every vehicle, at its own frame
        assert all(m["frame_id"] == n for m in got[rs.FLOWN_FIX_PREFIX + n])
    assert all(len(m["entities"][0]["spheres"]) == UAVS for m in got[rs.FLOWN_SWARM])

    tolerance_m = SPEED_OF_LIGHT_M_S / FREQ_HZ / 10  # lambda / 10
    pairs = [list(p) for p in itertools.combinations(range(UAVS), 2)]
    formation = got[rs.FLOWN_FORMATION]
    for m in formation:
        assert m["vehicles"] == names and m["cell"] in (0, 1)
        assert m["tolerance_m"] == pytest.approx(tolerance_m, rel=4 * np.finfo(float).eps)
        assert m["pairs"] == pairs and len(m["pair_error_m"]) == len(pairs) == 465
        assert m["worst_pair_m"] == max(m["pair_error_m"])
        assert m["pairs"][m["pair_error_m"].index(m["worst_pair_m"])] == m["worst_pair"]
        k = names.index(m["behind"])
        assert m["behind_m"] == min(m["along_m"]) == m["along_m"][k]
        assert m["max_m"] == max(m["error_m"])
    # the min separation in a held window: the planned formation's closest pair (as flown, to a metre)
    offsets = {c: np.asarray(cell.offsets_m) for c, cell in enumerate(plan.cells)}
    planned_min = {c: min(np.linalg.norm(o[i] - o[j]) for i, j in pairs) for c, o in offsets.items()}
    held = {m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"]: m["cell"] for m in formation}
    seps = [(held[t], s) for s in got[rs.FLOWN_SEPARATION]
            if (t := s["timestamp"]["sec"] * 10**9 + s["timestamp"]["nsec"]) in held]
    assert seps, "no separation in a held window"
    worst = {m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"]: m["worst_pair_m"] for m in formation}
    for c, s in seps:  # |min flown - min planned| <= the largest pair error at that instant (same positions)
        t = s["timestamp"]["sec"] * 10**9 + s["timestamp"]["nsec"]
        assert s["required_m"] == 2.0 and s["ok"] == (s["min_m"] >= 2.0)
        assert abs(s["min_m"] - planned_min[c]) <= worst[t] + 0.01, (c, s, planned_min[c], worst[t])
    # alerts: foxglove.Log (level WARNING = 3), named "flown", each naming a vehicle
    logs = got[rs.FLOWN_LOG]
    assert all(m["level"] == 3 and m["name"] == "flown" for m in logs)
    assert all(any(n in m["message"] for n in names) for m in logs), [m["message"] for m in logs]
    early = names[EARLY[0]]  # the fast run-in: alerted, ahead (never the one behind)
    assert any(m["message"].startswith(f"cell 0: {early} ") for m in logs), [m["message"] for m in logs]
    assert all(m["behind"] != early for m in formation)
    assert max(m["along_m"][EARLY[0]] for m in formation) > 10.0
