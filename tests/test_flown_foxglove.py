"""A recorded flight draws in Foxglove: `upload --start --log RUN.mcap --record S` on `sim serve`
vehicles writes the sim log's Foxglove channels for the real telemetry (``/flown/*``), decoded
as the frames arrive, each message valid against the official schema file registered for it.

The served vehicles (built-in sim, real UDP sockets, pymavlink on both sides) fly the 4-UAV
fixture missions at time factor 8; the log is read back with the official ``mcap`` reader and
every Foxglove message validated with ``jsonschema`` against the vendored official file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jsonschema
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402

from mavstealth.runlog import foxglove  # noqa: E402
from mavstealth.runlog import schemas as rs  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.mavlink.serve import FleetOptions, build_server  # noqa: E402

SC = F.scenario()
TIME_FACTOR = 8.0
VENDORED = Path(foxglove.__file__).parent / "foxglove_schemas"


def _read(path):
    from mcap.reader import make_reader

    by_topic: dict[str, list] = {}
    schemas = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            schemas[channel.topic] = schema
            by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return schemas, by_topic


@pytest.mark.slow
def test_a_recorded_flight_has_the_foxglove_channels_of_the_sim_log(tmp_path, cli):
    from test_sim_checks import _plan_dir

    missions, plan = F.build(n=4)
    d = _plan_dir(tmp_path / "job", missions, plan)
    server = build_server(FleetOptions(count=len(missions), time_factor=TIME_FACTOR, telemetry_hz=4.0),
                          missions=missions, params=VehicleParams.from_scenario(SC), epoch_utc=F.EPOCH,
                          ports=[0] * len(missions))
    fleet = tmp_path / "fleet.toml"
    planned_s = max(m.metadata.get("arrival_s", [0.0])[-1] for m in missions)
    log = d / "flown.mcap"
    with server:
        fleet.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{p}"\n'
                                 for m, p in zip(missions, server.ports)), encoding="utf-8")
        r = cli("upload", d, "--fleet", fleet, "--start", "--log", log, "--record",
                f"{3 * planned_s / TIME_FACTOR + 60.0:.0f}", "--record-hz", "50", "--no-progress")
    assert r.returncode == 0, r.stdout + r.stderr
    schemas, by_topic = _read(log)
    names = [m.name for m in missions]
    for n in names:
        fixes = by_topic[rs.FLOWN_FIX_PREFIX + n]
        assert len(fixes) > 50 and all(m["frame_id"] == n for _, m in fixes)
    for topic in (rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION, rs.FLOWN_FORMATION, rs.FLOWN_CELLS,
                  rs.FLOWN_SUMMARY):
        assert by_topic.get(topic), (topic, sorted(by_topic))
    # every Foxglove channel registers the official file verbatim; every message validates against it
    files = {p.stem: p.read_bytes() for p in VENDORED.glob("*.json")}
    seen = set()
    for topic, msgs in by_topic.items():
        name = schemas[topic].name
        if name.startswith("foxglove."):
            official = files[name.split(".", 1)[1]]
            assert bytes(schemas[topic].data) == official, topic
            v = jsonschema.Draft7Validator(json.loads(official))
            for _, m in msgs:
                v.validate(m)
            if topic.startswith("/flown/"):
                seen.add(name)
        else:  # our own schemas, strict, as registered in the file
            v = jsonschema.Draft7Validator(json.loads(schemas[topic].data))
            for _, m in msgs[:200]:
                v.validate(m)
    assert seen >= {"foxglove.LocationFix", "foxglove.FrameTransform", "foxglove.SceneUpdate"}
    # decoded as the telemetry arrived: the fixes sit at the receive times of the positions they carry
    frames = [(t, m["fields"]) for t, m in by_topic["/mavlink/" + names[0]]
              if m["msg_name"] == "GLOBAL_POSITION_INT" and m["direction"] == "received"]
    at = dict(frames)
    for t, fix in by_topic[rs.FLOWN_FIX_PREFIX + names[0]][:20]:
        assert fix["latitude"] == at[t]["lat"] * 1e-7 and fix["longitude"] == at[t]["lon"] * 1e-7
    # the formation: one sphere per vehicle about the centroid the transform places
    last_scene = by_topic[rs.FLOWN_SWARM][-1][1]
    assert len(last_scene["entities"][0]["spheres"]) == len(missions)
    # the formation as it flew, in the held windows of both cells: error per vehicle and pair
    formation = [m for _, m in by_topic[rs.FLOWN_FORMATION]]
    assert {m["cell"] for m in formation} == set(range(len(plan.cells)))
    assert all(len(m["pair_error_m"]) == len(names) * (len(names) - 1) // 2 for m in formation)
    # (the picture as received: each vehicle's latest fix moved on by its velocity to the newest
    # frame's time; the receive jitter times the time factor 8 is in it, decimetres, the check is
    # the measurement)
    assert all(m["max_m"] < 5.0 and m["behind"] in names for m in formation), [m["max_m"] for m in formation]
    # the per-cell check of the whole recorded flight: the sim's verdict on these missions
    cells = [m for _, m in by_topic[rs.FLOWN_CELLS]]
    assert [c["k"] for c in cells] == list(range(len(plan.cells)))
    assert all(c["max_error_m"] is not None and c["max_error_m"] < SC.swarm.tolerance_m for c in cells), cells
    summary = by_topic[rs.FLOWN_SUMMARY][-1][1]
    assert summary["passed"] and summary["exit_status"] == 0
    # ... and the review reads the same flight from the file
    r = cli("review", log, "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    assert review["verdicts"]["flown_tolerance"] == "pass" and review["verdicts"]["flown_separation"] == "pass"
