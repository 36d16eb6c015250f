"""Mission files: exact round trips, MAVSDK's QGC importer, pymavlink's MAVWPLoader, errors, CLI."""

from __future__ import annotations

import dataclasses

import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.cli import main as cli
from mavstealth.model.errors import MissionFileError
from mavstealth.io.mission_files import (
    FLOAT_TO_INT_FRAME,
    mission_json_text,
    parse_mission_json,
    parse_plan_text,
    parse_waypoints_text,
    plan_file_text,
    read_mission_dir,
    waypoints_text,
    write_mission_dir,
    write_missions_for_plan,
)
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, Mission, MissionItem
from mavstealth.missions.build import build_missions
from mavstealth.model.plan import plan_from_dict, plan_to_dict
from mavstealth.io.scenario_file import parse_scenario_toml

from missions_support import SCENARIO_PATH, make_plan


@pytest.fixture(scope="module")
def scenario(shipped_scenario):
    return shipped_scenario


@pytest.fixture(scope="module")
def plan(scenario):
    return make_plan(scenario, "EDNE", seed=9)


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def report(request, plan, scenario):
    return build_missions(plan, scenario, autopilot=request.param)


_WRITTEN: dict = {}  # mission directory -> the report write_missions_for_plan returned for it


@pytest.fixture(scope="module")
def mission_dir(report, plan, scenario, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"plan-{report.missions[0].autopilot.value}")
    _WRITTEN[d] = write_missions_for_plan(d, plan, scenario, autopilot=report.missions[0].autopilot)
    return d


# ---- our own round trips ----------------------------------------------------------------------


def test_dir_round_trip_exact(report, mission_dir):
    names = sorted(p.name for p in (mission_dir / "missions").iterdir())
    assert len(names) == 3 * 31 + 2 and "index.json" in names and "uav-01.plan" in names and "abort.json" in names
    back = read_mission_dir(mission_dir)
    written = _WRITTEN[mission_dir]  # the same missions, with the margins and the abort's fence ceiling
    assert back == written.missions
    assert [dataclasses.replace(m, fence=None) for m in back] == [dataclasses.replace(m, fence=None) for m in report.missions]
    assert all(w.fence.alt_max_m >= r.fence.alt_max_m and w.fence.vertices_e7 == r.fence.vertices_e7
               for w, r in zip(written.missions, report.missions))
    assert all("margins" in m.metadata and "margins" not in r.metadata for m, r in zip(written.missions, report.missions))
    for a, b in zip(back, written.missions):  # fields excluded from == too
        assert a.metadata == b.metadata and a.segments == b.segments and a.slots == b.slots
    index = json.loads((mission_dir / "missions" / "index.json").read_text())
    assert [u["sysid"] for u in index["uavs"]] == [m.sysid for m in report.missions]
    assert index["summary"]["max_leg_spread_s"] <= 0.01


def test_each_format_round_trips_the_items(report):
    for m in report.missions:
        ap, items, home = parse_plan_text(plan_file_text(m))
        assert ap is m.autopilot and items == m.items
        assert parse_waypoints_text(waypoints_text(m), autopilot=m.autopilot) == m.items
        assert parse_mission_json(mission_json_text(m)) == m


def test_plan_layout(report):
    m = report.missions[0]
    doc = json.loads(plan_file_text(m))
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    mission = doc["mission"]
    assert mission["version"] == 2 and mission["vehicleType"] == 2
    assert mission["firmwareType"] == (3 if m.autopilot is Autopilot.ARDUPILOT else 12)
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    first = mission["items"][0]
    assert set(first) == {"type", "command", "frame", "params", "autoContinue", "doJumpId"}
    assert first["type"] == "SimpleItem" and first["command"] == MavCmd.NAV_TAKEOFF and first["frame"] == 3
    assert len(first["params"]) == 7 and first["doJumpId"] == 1
    offset = 1 if m.autopilot is Autopilot.ARDUPILOT else 0
    assert len(mission["items"]) == len(m.items) - offset
    lat, lon, amsl = mission["plannedHomePosition"]
    assert round(lat * 1e7) == m.items[0].x if offset else True
    assert amsl == 700.0


def test_waypoints_have_eight_decimals(report):
    line = waypoints_text(report.missions[0]).splitlines()[3]
    fields = line.split("\t")
    assert len(fields) == 12
    assert len(fields[8].split(".")[1]) == 8 and len(fields[9].split(".")[1]) == 8


# ---- real peers: MAVSDK's QGroundControl importer and pymavlink's MAVWPLoader ----------------


@pytest.fixture(scope="module")
def mavsdk_systems():
    """MAVSDK 4 with a raw:// connection: heartbeats pushed in, no network, no mavsdk_server.

    ``import_qgroundcontrol_mission`` lives on the MissionRaw plugin, which needs a System;
    a heartbeat fed through ``pass_received_raw_bytes`` makes one (autopilot type from it).
    """
    from pymavlink.dialects.v20 import common as mav
    from mavsdk.component_type import ComponentType
    from mavsdk.mavsdk import Configuration, Mavsdk

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection("raw://")

    class _Sink:
        def write(self, _b):
            pass

    systems = {}
    for sysid, autopilot in ((1, mav.MAV_AUTOPILOT_ARDUPILOTMEGA), (2, mav.MAV_AUTOPILOT_PX4)):
        link = mav.MAVLink(_Sink(), srcSystem=sysid, srcComponent=1)
        m.pass_received_raw_bytes(bytes(link.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0).pack(link)))
    from waits import wait_until

    def both():
        found = {s.get_system_id(): s for s in m.get_systems()}
        return found if len(found) == 2 else None

    found = wait_until(both, 2.0, "MAVSDK sees both systems")
    systems = {"ardupilot": found[1], "px4": found[2]}
    yield systems
    m.destroy()


def test_mavsdk_imports_every_plan_with_the_same_items(report, mission_dir, mavsdk_systems):
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    flavour = report.missions[0].autopilot.value
    raw = MissionRaw(mavsdk_systems[flavour])
    for m in report.missions:
        data = raw.import_qgroundcontrol_mission(str(mission_dir / "missions" / f"{m.name}.plan"))
        got = data.mission_items
        assert len(got) == len(m.items)
        for ours, theirs in zip(m.items, got):
            assert (theirs.seq, theirs.command, theirs.current, theirs.autocontinue, theirs.mission_type) == (
                ours.seq, ours.command, ours.current, ours.autocontinue, ours.mission_type)
            # the file carries the non-INT frame numbers, as QGroundControl writes them
            assert FLOAT_TO_INT_FRAME.get(theirs.frame, theirs.frame) == ours.frame
            assert (theirs.x, theirs.y) == (ours.x, ours.y)  # exact at deg*1e7
            assert theirs.z == ours.z
            assert (theirs.param1, theirs.param2, theirs.param3, theirs.param4) == ours.params


def test_mavwploader_loads_every_waypoints_file(report, mission_dir):
    from pymavlink import mavwp

    for m in report.missions:
        loader = mavwp.MAVWPLoader()
        count = loader.load(str(mission_dir / "missions" / f"{m.name}.waypoints"))
        home = int(m.autopilot is Autopilot.PX4)  # PX4: a home line before the items (line 0 is home)
        assert count == len(m.items) + home
        if home:
            assert loader.wp(0).command == MavCmd.NAV_WAYPOINT and round(loader.wp(0).x * 1e7) == round(m.home_lat_deg * 1e7)
        for ours in m.items:
            wp = loader.wp(ours.seq + home)
            assert (wp.seq - home, wp.command, wp.current, wp.autocontinue) == (ours.seq, ours.command, ours.current, ours.autocontinue)
            assert FLOAT_TO_INT_FRAME.get(wp.frame, wp.frame) == ours.frame
            assert round(wp.x * 1e7) == ours.x and round(wp.y * 1e7) == ours.y
            assert wp.z == ours.z and (wp.param1, wp.param2, wp.param3, wp.param4) == ours.params


# ---- hypothesis: random missions through all three formats -----------------------------------

f32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)
lat_e7 = st.integers(-900_000_000, 900_000_000)
lon_e7 = st.integers(-1_800_000_000, 1_799_999_999)


@st.composite
def random_missions(draw):
    autopilot = draw(st.sampled_from(list(Autopilot)))
    n = draw(st.integers(1, 12))
    items = []
    if autopilot is Autopilot.ARDUPILOT:
        items.append(MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT,
                                 x=draw(lat_e7), y=draw(lon_e7), z=draw(f32)))
    for k in range(n):
        command = draw(st.sampled_from([16, 21, 22, 93, 178, 20]))
        frame = draw(st.sampled_from([2, 5, 6, 11]))
        items.append(MissionItem(
            seq=len(items), command=command, frame=frame, current=int(k == 0), autocontinue=draw(st.integers(0, 1)),
            param1=draw(f32), param2=draw(f32), param3=draw(f32), param4=draw(f32),
            x=draw(lat_e7), y=draw(lon_e7), z=draw(f32),
        ))
    return Mission(uav=draw(st.integers(0, 98)), sysid=draw(st.integers(1, 255)), autopilot=autopilot,
                   items=tuple(items), home_lat_deg=draw(st.floats(-89, 89)), home_lon_deg=draw(st.floats(-179, 179)),
                   home_alt_m=draw(f32), leg_times_s=tuple(draw(st.lists(st.floats(0, 1e5), max_size=4))),
                   slots=tuple(draw(st.lists(st.integers(0, 30), max_size=4))))


@pytest.mark.slow  # 150 missions through every file format
@given(random_missions())
@settings(max_examples=150, deadline=None)
def test_random_missions_round_trip(m):
    ap, items, home = parse_plan_text(plan_file_text(m))
    assert ap is m.autopilot and items == m.items
    assert parse_waypoints_text(waypoints_text(m), autopilot=m.autopilot) == m.items
    back = parse_mission_json(mission_json_text(m))
    assert back == m and back.slots == m.slots and back.leg_times_s == m.leg_times_s


def test_nan_params_survive_plan_and_waypoints():
    m = Mission(uav=0, sysid=1, autopilot=Autopilot.PX4, items=(
        MissionItem(seq=0, command=22, current=1, param4=float("nan"), x=350000000, y=-1170000000, z=20.0),))
    (item,) = parse_plan_text(plan_file_text(m))[1]
    assert math.isnan(item.param4)
    assert json.loads(plan_file_text(m))["mission"]["items"][0]["params"][3] is None
    assert math.isnan(parse_waypoints_text(waypoints_text(m), autopilot=m.autopilot)[0].param4)


# ---- readers name the file and line/field; writes are atomic ---------------------------------


def test_reader_errors_name_file_and_place(tmp_path, report):
    m = report.missions[0]
    text = waypoints_text(m).splitlines()
    with pytest.raises(MissionFileError, match=r"x.waypoints: line 1: expected the header 'QGC WPL 110'"):
        parse_waypoints_text("QGC WPL 100\n", "x.waypoints")
    broken = "\n".join(text[:3] + [text[3].rsplit("\t", 1)[0]] + text[4:])
    with pytest.raises(MissionFileError, match=r"x.waypoints: line 4: expected 12 tab-separated fields, found 11"):
        parse_waypoints_text(broken, "x.waypoints")
    doc = json.loads(plan_file_text(m))
    doc["mission"]["items"][2]["params"] = [0, 0, 0]
    with pytest.raises(MissionFileError, match=r"x.plan: mission.items\[2\].params: must be a list of 7 numbers"):
        parse_plan_text(json.dumps(doc), "x.plan")
    doc["mission"]["firmwareType"] = 7
    with pytest.raises(MissionFileError, match=r"mission.firmwareType: 7: must be 3"):
        parse_plan_text(json.dumps(doc), "x.plan")
    with pytest.raises(MissionFileError, match=r"x.plan: line 1: not valid JSON"):
        parse_plan_text("{", "x.plan")
    d = json.loads(mission_json_text(m))
    del d["items"][3]["z"]
    with pytest.raises(MissionFileError, match=r"x.json: items\[3\]: must have the keys"):
        parse_mission_json(json.dumps(d), "x.json")


def test_reader_detects_files_that_disagree(tmp_path, report):
    write_mission_dir(tmp_path, report.missions[:2])
    wp = tmp_path / "missions" / "uav-02.waypoints"
    lines = wp.read_text().splitlines()
    fields = lines[5].split("\t")
    fields[8] = f"{float(fields[8]) + 1e-7:.8f}"  # one deg*1e7 step
    lines[5] = "\t".join(fields)
    wp.write_text("\n".join(lines) + "\n")
    item = 4 if report.missions[1].autopilot is Autopilot.ARDUPILOT else 3  # PX4: line 0 is the home line
    with pytest.raises(MissionFileError, match=rf"uav-02.waypoints: differs from uav-02.json: item {item}"):
        read_mission_dir(tmp_path)


def test_failed_write_leaves_the_old_directory(tmp_path, report):
    write_mission_dir(tmp_path, report.missions[:3])
    before = sorted(p.name for p in (tmp_path / "missions").iterdir())
    good = report.missions[3]
    items = list(good.items)
    first = 1 if good.autopilot is Autopilot.ARDUPILOT else 0
    items[first] = MissionItem(**{**items[first].__dict__, "current": 0})
    items[first + 1] = MissionItem(**{**items[first + 1].__dict__, "current": 1})
    bad = Mission(uav=4, sysid=5, autopilot=good.autopilot, items=tuple(items))
    with pytest.raises(MissionFileError, match="current = 1 on item"):
        write_mission_dir(tmp_path, [report.missions[3], bad])
    assert sorted(p.name for p in (tmp_path / "missions").iterdir()) == before
    assert [p.name for p in tmp_path.iterdir()] == ["missions"]  # no temporary directory left


# ---- the command -----------------------------------------------------------------------------


def test_cli_missions(tmp_path, plan, scenario, capsys):
    (tmp_path / "plan.json").write_text(json.dumps(plan_to_dict(plan)))
    assert cli.main(["missions", str(tmp_path), "--autopilot", "px4", "--sysid-base", "11"]) == 0
    out = capsys.readouterr().out
    assert "leg timing spread" in out and "min separation over the flight" in out and "precision budget" in out
    back = read_mission_dir(tmp_path)
    assert len(back) == 31 and back[0].sysid == 11 and back[0].autopilot is Autopilot.PX4
    # plan.json keeps offsets to 1e-6 m: compare with the plan as read back
    reread = plan_from_dict(json.loads((tmp_path / "plan.json").read_text()))
    built = build_missions(reread, scenario, autopilot="px4", sysid_base=11).missions
    assert [dataclasses.replace(m, fence=None) for m in back] == [dataclasses.replace(m, fence=None) for m in built]
    # the written fence is the built one with its ceiling raised over the abort's layers
    assert all(b.fence.vertices_e7 == m.fence.vertices_e7 and b.fence.alt_max_m >= m.fence.alt_max_m
               for b, m in zip(back, built))


def test_cli_refuses_ten_ghz_and_accepts_the_lowered_requirement(tmp_path, capsys):
    text = open(SCENARIO_PATH, encoding="utf-8").read().replace("freq_hz = 1.0e9", "freq_hz = 1.0e10")
    sc10 = parse_scenario_toml(text)
    plan10 = make_plan(sc10, "E", seed=1)
    d = plan_to_dict(plan10)
    d["scenario_toml"] = text
    (tmp_path / "plan.json").write_text(json.dumps(d))
    assert cli.main(["missions", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "precision budget" in err and "tolerance 3.0 mm" in err and "--allow-precision-m" in err
    assert not (tmp_path / "missions").exists()
    # the encoding (at most 14.3 mm) and the expected tracking error of the changes (issue 11)
    assert cli.main(["missions", str(tmp_path), "--allow-precision-m", "0.025"]) == 0
    assert len(read_mission_dir(tmp_path)) == 31


def test_binary_mission_file_is_a_clean_error(tmp_path):
    from mavstealth.model.errors import MissionFileError
    from mavstealth.io.mission_files import read_mission_json, read_plan_file, read_waypoints_file

    blob = tmp_path / "uav-01.json"
    blob.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    for reader in (read_mission_json, read_plan_file, read_waypoints_file):
        with pytest.raises(MissionFileError, match=r"uav-01.json: not a text file"):
            reader(blob)
    with pytest.raises(MissionFileError, match=r"missing.plan: cannot read"):
        read_plan_file(tmp_path / "missing.plan")
