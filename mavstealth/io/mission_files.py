"""Mission files: QGroundControl ``.plan``, ``QGC WPL 110`` ``.waypoints`` and a JSON mission.

One set per UAV in ``DIR/missions/``: ``uav-01.plan``, ``uav-01.waypoints``, ``uav-01.json``
... plus ``index.json`` (the list of UAVs and the generation figures). Formats:

* ``.plan`` (docs/design.md section 6): JSON ``fileType "Plan"``, ``version 1``, ``mission.version
  2``, ``firmwareType`` 3 (ArduPilot) or 12 (PX4), ``vehicleType`` 2, ``plannedHomePosition
  [lat, lon, amsl]``, ``SimpleItem`` items with ``params [p1..p4, lat_deg, lon_deg, alt]``.
  For ArduPilot the home item (seq 0) is not an item of the file but its planned home
  position, as QGroundControl does, and readers (ours and MAVSDK's) put it back as seq 0.
  ``current`` is not stored: it is the first item after home.
* ``.waypoints``: ``QGC WPL 110`` then one tab-separated line per item ``INDEX CURRENT FRAME
  COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``. Line 0 is home, as QGroundControl and
  Mission Planner read it: ArduPilot's item 0, and for PX4 (whose items hold no home) a home
  line ``0 0 0 16 0 0 0 0 LAT LON AMSL 1`` before the items (numbered from 1), which the reader
  drops again (``autopilot=PX4``); without it those programs took the take-off for home.
  Lat/lon with 8 decimals (exact at
  deg*1e7; Mission Planner and pymavlink's writer keep 6, about 5 cm), params and altitude
  with the shortest decimal that reads back exactly.
* ``.json``: ``format "mavstealth-mission"``, ``version 1``: everything of
  :class:`~mavstealth.model.mission_item.Mission` (UAV, sysid, slots, per-leg times, held segments,
  metadata) and the items with their MISSION_ITEM_INT fields.

The two text formats carry lat/lon in decimal degrees and use the frame numbers without
``_INT`` (6 -> 3, 5 -> 0, 11 -> 10), as QGroundControl and Mission Planner write them; the
readers map them back, so every format round-trips the exact ``MISSION_ITEM_INT`` items.
Readers raise :class:`~mavstealth.model.errors.MissionFileError` naming the file and the line or
field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mavstealth.io.atomic import atomic_directory
from mavstealth.model.errors import MissionFileError
from mavstealth.model.geofence import Geofence
from mavstealth.model.mission_item import Autopilot, HeldSegment, MavCmd, MavFrame, Mission, MissionItem, MissionType

MISSION_FORMAT = "mavstealth-mission"
MISSION_FORMAT_VERSION = 1
WPL_HEADER = "QGC WPL 110"
LATLON_DECIMALS = 8
FIRMWARE_TYPE = {Autopilot.ARDUPILOT: 3, Autopilot.PX4: 12}  # MAV_AUTOPILOT
VEHICLE_TYPE_QUADROTOR = 2
INT_TO_FLOAT_FRAME = {MavFrame.GLOBAL_INT: MavFrame.GLOBAL, MavFrame.GLOBAL_RELATIVE_ALT_INT: MavFrame.GLOBAL_RELATIVE_ALT, 11: 10}
FLOAT_TO_INT_FRAME = {int(v): int(k) for k, v in INT_TO_FLOAT_FRAME.items()}


def _file_frame(frame: int) -> int:
    return int(INT_TO_FLOAT_FRAME.get(frame, frame))


def _item_frame(frame: int) -> int:
    return FLOAT_TO_INT_FRAME.get(int(frame), int(frame))


def _deg(v: int) -> float:
    return v / 1e7


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _dumps(doc: dict[str, Any], lists: dict[str, list]) -> str:
    """JSON of ``doc`` indented, with each list of ``lists`` written one compact item per line.

    ``json`` indents with its pure-Python encoder; items on one line each use the C encoder
    (about 10 times faster for a few hundred items) and stay readable.
    """
    marks = {f"@@{key}@@": value for key, value in lists.items()}
    text = json.dumps(doc, indent=2, allow_nan=False)
    for mark, value in marks.items():
        body = ",\n".join("    " + json.dumps(v, allow_nan=False) for v in value)
        text = text.replace(json.dumps(mark), "[\n" + body + "\n  ]" if value else "[]")
    return text + "\n"


def _first_item(autopilot: Autopilot) -> int:
    return 1 if autopilot is Autopilot.ARDUPILOT else 0


def _check_writable(mission: Mission, what: str) -> None:
    first = _first_item(mission.autopilot)
    if len(mission.items) <= first:
        raise MissionFileError(f"{mission.name}: {what} needs at least one item after home")
    if mission.items[first].current != 1:
        raise MissionFileError(f"{mission.name}: {what} requires current = 1 on item {first} (the first after home)")
    if mission.items[0].mission_type != MissionType.MISSION:
        raise MissionFileError(f"{mission.name}: {what} holds mission items only (mission_type 0)")


# ---- QGroundControl .plan ------------------------------------------------------------------


def plan_file_dict(mission: Mission, cruise_speed_m_s: float = 15.0, hover_speed_m_s: float | None = None) -> dict[str, Any]:
    """The QGroundControl ``.plan`` document of one mission.

    ``cruiseSpeed`` and ``hoverSpeed`` (m/s) are QGroundControl's default speeds for fixed-wing
    and multirotor vehicles; ``hover_speed_m_s`` defaults to ``cruise_speed_m_s``, the swarm's
    speed (QGroundControl flies and times a multirotor's mission with ``hoverSpeed``).
    """
    if hover_speed_m_s is None:
        hover_speed_m_s = cruise_speed_m_s
    _check_writable(mission, ".plan")
    first = _first_item(mission.autopilot)
    if mission.autopilot is Autopilot.ARDUPILOT:
        home = mission.items[0]
        planned_home = [_deg(home.x), _deg(home.y), float(home.z)]
    else:
        planned_home = [mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_m]
    items = []
    for item in mission.items[first:]:
        items.append({
            "type": "SimpleItem",
            "command": int(item.command),
            "frame": _file_frame(item.frame),
            "params": [_num(item.param1), _num(item.param2), _num(item.param3), _num(item.param4),
                       _deg(item.x), _deg(item.y), float(item.z)],
            "autoContinue": bool(item.autocontinue),
            "doJumpId": item.seq - first + 1,
        })
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "mavstealth",
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_TYPE[mission.autopilot],
            "vehicleType": VEHICLE_TYPE_QUADROTOR,
            "cruiseSpeed": float(cruise_speed_m_s),
            "hoverSpeed": float(hover_speed_m_s),
            "plannedHomePosition": planned_home,
            "items": items,
        },
        "geoFence": geofence_dict(mission.fence),
        "rallyPoints": {"version": 2, "points": []},
    }


def geofence_dict(fence: Geofence | None) -> dict[str, Any]:
    """QGroundControl's ``geoFence`` (version 2): the fence as one inclusion polygon of [lat, lon] degrees.

    The altitudes are not part of QGroundControl's format; they are ``FENCE_ALT_MAX`` /
    ``FENCE_ALT_MIN`` (the mission JSON's ``fence``).
    """
    polygons = [] if fence is None else [{"inclusion": True, "version": 1,
                                          "polygon": [[_deg(lat), _deg(lon)] for lat, lon in fence.vertices_e7]}]
    return {"version": 2, "circles": [], "polygons": polygons}


def parse_geofence_polygon(doc: Any, path: str = "<plan>") -> tuple[tuple[int, int], ...] | None:
    """The one inclusion polygon of a ``.plan`` document's ``geoFence`` (deg*1e7), None when it has none."""
    fence = doc.get("geoFence") if isinstance(doc, dict) else None
    _need(isinstance(fence, dict) and fence.get("version") == 2, path, "geoFence", "must be an object with version 2")
    polygons = fence.get("polygons", [])
    _need(isinstance(polygons, list) and len(polygons) <= 1, path, "geoFence.polygons",
          "must be a list of at most one polygon (the mission's inclusion fence)")
    _need(not fence.get("circles"), path, "geoFence.circles", "must be empty (the fence is one polygon)")
    if not polygons:
        return None
    poly = polygons[0]
    _need(isinstance(poly, dict) and poly.get("inclusion") is True, path, "geoFence.polygons[0].inclusion", "must be true")
    pts = poly.get("polygon")
    _need(isinstance(pts, list) and len(pts) >= 3 and all(isinstance(p, list) and len(p) == 2 for p in pts), path,
          "geoFence.polygons[0].polygon", "must be a list of at least 3 [lat, lon] pairs")
    return tuple((_e7(_number(a, path, "geoFence.polygons[0].polygon")), _e7(_number(b, path, "geoFence.polygons[0].polygon")))
                 for a, b in pts)


def plan_file_text(mission: Mission, **kw) -> str:
    doc = plan_file_dict(mission, **kw)
    items = doc["mission"]["items"]
    doc["mission"]["items"] = "@@items@@"
    return _dumps(doc, {"items": items})


def _need(cond: bool, path: str, field: str, allowed: str) -> None:
    if not cond:
        raise MissionFileError(f"{path}: {field}: {allowed}")


def _number(v: Any, path: str, field: str, allow_null: bool = False) -> float:
    if v is None and allow_null:
        return float("nan")
    _need(isinstance(v, (int, float)) and not isinstance(v, bool), path, field, f"{v!r} must be a number")
    return float(v)


def parse_plan_text(text: str, path: str = "<plan>") -> tuple[Autopilot, tuple[MissionItem, ...], tuple[float, float, float]]:
    """Read a ``.plan`` document: (autopilot, MISSION_ITEM_INT items, planned home [lat, lon, amsl])."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
    _need(isinstance(doc, dict) and doc.get("fileType") == "Plan", path, "fileType", 'must be "Plan"')
    _need(doc.get("version") == 1, path, "version", f"{doc.get('version')!r}: this reader reads version 1")
    mission = doc.get("mission")
    _need(isinstance(mission, dict), path, "mission", "must be an object")
    _need(mission.get("version") == 2, path, "mission.version", f"{mission.get('version')!r}: must be 2")
    firmware = mission.get("firmwareType")
    by_type = {v: k for k, v in FIRMWARE_TYPE.items()}
    _need(firmware in by_type, path, "mission.firmwareType", f"{firmware!r}: must be 3 (ArduPilot) or 12 (PX4)")
    autopilot = by_type[firmware]
    home = mission.get("plannedHomePosition")
    _need(isinstance(home, list) and len(home) == 3, path, "mission.plannedHomePosition", "must be [lat, lon, amsl]")
    home_t = tuple(_number(h, path, f"mission.plannedHomePosition[{i}]") for i, h in enumerate(home))
    raw = mission.get("items")
    _need(isinstance(raw, list), path, "mission.items", "must be a list")
    items: list[MissionItem] = []
    if autopilot is Autopilot.ARDUPILOT:
        items.append(MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT,
                                 x=_e7(home_t[0]), y=_e7(home_t[1]), z=home_t[2]))
    for k, it in enumerate(raw):
        where = f"mission.items[{k}]"
        _need(isinstance(it, dict), path, where, "must be an object")
        _need(it.get("type") == "SimpleItem", path, f"{where}.type", f"{it.get('type')!r}: only SimpleItem is supported")
        params = it.get("params")
        _need(isinstance(params, list) and len(params) == 7, path, f"{where}.params", "must be a list of 7 numbers")
        p = [_number(v, path, f"{where}.params[{i}]", allow_null=i < 4) for i, v in enumerate(params)]
        for key in ("command", "frame"):
            _need(isinstance(it.get(key), int) and not isinstance(it.get(key), bool), path, f"{where}.{key}", "must be an integer")
        _need(isinstance(it.get("autoContinue"), bool), path, f"{where}.autoContinue", "must be true or false")
        seq = len(items)
        try:
            items.append(MissionItem(
                seq=seq, command=it["command"], frame=_item_frame(it["frame"]), current=int(seq == _first_item(autopilot)),
                autocontinue=int(it["autoContinue"]), param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                x=_e7(p[4]), y=_e7(p[5]), z=p[6],
            ))
        except ValueError as exc:
            raise MissionFileError(f"{path}: {where}: {exc}") from exc
    _need(len(items) > _first_item(autopilot), path, "mission.items", "must hold at least one item")
    return autopilot, tuple(items), home_t  # type: ignore[return-value]


def _read_text(path: str | Path) -> str:
    """A mission file's text; MissionFileError names the file when it cannot be read as UTF-8."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from exc


def read_plan_file(path: str | Path) -> tuple[Autopilot, tuple[MissionItem, ...], tuple[float, float, float]]:
    return parse_plan_text(_read_text(path), str(path))


# ---- QGC WPL 110 .waypoints ---------------------------------------------------------------


def _short(x: float) -> str:
    return repr(float(x)) if not math.isnan(x) else "nan"


def waypoints_text(mission: Mission) -> str:
    """The ``QGC WPL 110`` text of one mission: line 0 home (ArduPilot's item 0; for PX4 a home
    line from the mission's home, AMSL, then the items numbered from 1)."""
    if mission.items[0].mission_type != MissionType.MISSION:
        raise MissionFileError(f"{mission.name}: .waypoints holds mission items only (mission_type 0)")
    lines = [WPL_HEADER]
    shift = 0
    if mission.autopilot is not Autopilot.ARDUPILOT:
        shift = 1
        lines.append("\t".join(["0", "0", str(int(MavFrame.GLOBAL)), str(int(MavCmd.NAV_WAYPOINT)), "0", "0", "0", "0",
                                f"{_deg(_e7(mission.home_lat_deg)):.{LATLON_DECIMALS}f}",
                                f"{_deg(_e7(mission.home_lon_deg)):.{LATLON_DECIMALS}f}",
                                _short(mission.home_alt_m), "1"]))
    for it in mission.items:
        fields = [
            str(it.seq + shift), str(it.current), str(_file_frame(it.frame)), str(int(it.command)),
            _short(it.param1), _short(it.param2), _short(it.param3), _short(it.param4),
            f"{_deg(it.x):.{LATLON_DECIMALS}f}", f"{_deg(it.y):.{LATLON_DECIMALS}f}", _short(it.z),
            str(it.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def parse_waypoints_text(text: str, path: str = "<waypoints>",
                         autopilot: Autopilot = Autopilot.ARDUPILOT) -> tuple[MissionItem, ...]:
    """Read ``QGC WPL 110`` text into MISSION_ITEM_INT items.

    Line 0 is home: ArduPilot's item 0; for ``autopilot=PX4`` it is no mission item and is
    dropped (a NAV_WAYPOINT line, as :func:`waypoints_text` and Mission Planner write it).
    """
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise MissionFileError(f"{path}: line 1: expected the header {WPL_HEADER!r}")
    items = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split("\t") if "\t" in line else line.split()
        if len(f) != 12:
            raise MissionFileError(f"{path}: line {number}: expected 12 tab-separated fields, found {len(f)}")
        try:
            seq, current, frame, command = (int(v) for v in f[:4])
            p = [float(v) for v in f[4:11]]
            autocontinue = int(f[11])
        except ValueError as exc:
            raise MissionFileError(f"{path}: line {number}: {exc}") from exc
        if seq != len(items):
            raise MissionFileError(f"{path}: line {number}: INDEX {seq}, expected {len(items)}")
        try:
            items.append(MissionItem(
                seq=seq, command=command, frame=_item_frame(frame), current=current, autocontinue=autocontinue,
                param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=_e7(p[4]), y=_e7(p[5]), z=p[6],
            ))
        except ValueError as exc:
            raise MissionFileError(f"{path}: line {number}: {exc}") from exc
    if autopilot is not Autopilot.ARDUPILOT:
        if not items or items[0].command != MavCmd.NAV_WAYPOINT:
            raise MissionFileError(f"{path}: line 2: expected the home line (INDEX 0, command 16) of a "
                                   f"{autopilot.value} mission")
        items = [dataclasses.replace(it, seq=it.seq - 1) for it in items[1:]]
    if not items:
        raise MissionFileError(f"{path}: no mission items")
    return tuple(items)


def read_waypoints_file(path: str | Path, autopilot: Autopilot = Autopilot.ARDUPILOT) -> tuple[MissionItem, ...]:
    return parse_waypoints_text(_read_text(path), str(path), autopilot)


# ---- JSON mission --------------------------------------------------------------------------

_ITEM_KEYS = ("seq", "command", "frame", "current", "autocontinue", "params", "x", "y", "z", "mission_type")


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    return {
        "format": MISSION_FORMAT,
        "version": MISSION_FORMAT_VERSION,
        "uav": mission.uav,
        "name": mission.name,
        "sysid": mission.sysid,
        "compid": mission.compid,
        "autopilot": mission.autopilot.value,
        "home": {"lat_deg": mission.home_lat_deg, "lon_deg": mission.home_lon_deg, "alt_m": mission.home_alt_m},
        "slots": list(mission.slots),
        "leg_times_s": list(mission.leg_times_s),
        "segments": [
            {"cell": s.cell, "slot": s.slot, "entry_seq": s.entry_seq, "exit_seq": s.exit_seq,
             "t_entry_s": s.t_entry_s, "t_exit_s": s.t_exit_s}
            for s in mission.segments
        ],
        "metadata": mission.metadata,
        "fence": None if mission.fence is None else mission.fence.to_dict(),
        "items": [
            {"seq": it.seq, "command": int(it.command), "frame": int(it.frame), "current": it.current,
             "autocontinue": it.autocontinue, "params": [_num(p) for p in it.params],
             "x": it.x, "y": it.y, "z": float(it.z), "mission_type": int(it.mission_type)}
            for it in mission.items
        ],
    }


def mission_json_text(mission: Mission) -> str:
    doc = mission_to_dict(mission)
    items = doc["items"]
    doc["items"] = "@@items@@"
    return _dumps(doc, {"items": items})


def mission_from_dict(d: Any, path: str = "<mission>") -> Mission:
    _need(isinstance(d, dict) and d.get("format") == MISSION_FORMAT, path, "format", f"must be {MISSION_FORMAT!r}")
    _need(d.get("version") == MISSION_FORMAT_VERSION, path, "version",
          f"{d.get('version')!r}: this reader reads version {MISSION_FORMAT_VERSION}")
    try:
        autopilot = Autopilot(d.get("autopilot"))
    except ValueError:
        raise MissionFileError(f"{path}: autopilot: {d.get('autopilot')!r}: must be 'ardupilot' or 'px4'") from None
    for key in ("uav", "sysid", "compid"):
        _need(isinstance(d.get(key), int) and not isinstance(d.get(key), bool), path, key, f"{d.get(key)!r} must be an integer")
    raw = d.get("items")
    _need(isinstance(raw, list) and raw, path, "items", "must be a non-empty list")
    items = []
    for k, it in enumerate(raw):
        where = f"items[{k}]"
        _need(isinstance(it, dict) and all(key in it for key in _ITEM_KEYS), path, where, f"must have the keys {', '.join(_ITEM_KEYS)}")
        params = it["params"]
        _need(isinstance(params, list) and len(params) == 4, path, f"{where}.params", "must be a list of 4 numbers")
        p = [_number(v, path, f"{where}.params[{i}]", allow_null=True) for i, v in enumerate(params)]
        for key in ("seq", "command", "frame", "current", "autocontinue", "x", "y", "mission_type"):
            _need(isinstance(it[key], int) and not isinstance(it[key], bool), path, f"{where}.{key}", f"{it[key]!r} must be an integer")
        try:
            items.append(MissionItem(
                seq=it["seq"], command=it["command"], frame=it["frame"], current=it["current"],
                autocontinue=it["autocontinue"], param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                x=it["x"], y=it["y"], z=_number(it["z"], path, f"{where}.z"), mission_type=it["mission_type"],
            ))
        except ValueError as exc:
            raise MissionFileError(f"{path}: {where}: {exc}") from exc
    home = d.get("home")
    _need(isinstance(home, dict), path, "home", "must be an object with lat_deg, lon_deg, alt_m")
    segments = []
    for k, s in enumerate(d.get("segments", [])):
        try:
            segments.append(HeldSegment(
                cell=int(s["cell"]), slot=int(s["slot"]), entry_seq=int(s["entry_seq"]), exit_seq=int(s["exit_seq"]),
                t_entry_s=float(s["t_entry_s"]), t_exit_s=float(s["t_exit_s"]),
            ))
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFileError(f"{path}: segments[{k}]: {exc!r}") from exc
    metadata = d.get("metadata", {})
    _need(isinstance(metadata, dict), path, "metadata", "must be an object")
    fence = _fence_from_dict(d.get("fence"), path)
    try:
        return Mission(
            uav=d["uav"], sysid=d["sysid"], autopilot=autopilot, items=tuple(items), compid=d["compid"],
            home_lat_deg=_number(home.get("lat_deg"), path, "home.lat_deg"),
            home_lon_deg=_number(home.get("lon_deg"), path, "home.lon_deg"),
            home_alt_m=_number(home.get("alt_m"), path, "home.alt_m"),
            leg_times_s=tuple(_number(t, path, f"leg_times_s[{i}]") for i, t in enumerate(d.get("leg_times_s", []))),
            slots=tuple(int(s) for s in d.get("slots", [])),
            segments=tuple(segments),
            metadata=metadata,
            fence=fence,
        )
    except ValueError as exc:
        raise MissionFileError(f"{path}: {exc}") from exc


def _fence_from_dict(f: Any, path: str) -> Geofence | None:
    if f is None:
        return None
    _need(isinstance(f, dict), path, "fence", "must be an object (vertices_e7, alt_max_m, alt_min_m, buffer_m, margin_m) or null")
    verts = f.get("vertices_e7")
    _need(isinstance(verts, list) and all(isinstance(v, list) and len(v) == 2 and all(isinstance(c, int) and not isinstance(c, bool) for c in v)
                                          for v in verts), path, "fence.vertices_e7", "must be a list of [lat, lon] int deg*1e7 pairs")
    try:
        return Geofence(tuple((v[0], v[1]) for v in verts),
                        alt_max_m=_number(f.get("alt_max_m"), path, "fence.alt_max_m"),
                        alt_min_m=_number(f.get("alt_min_m"), path, "fence.alt_min_m"),
                        buffer_m=_number(f.get("buffer_m"), path, "fence.buffer_m"),
                        margin_m=_number(f.get("margin_m", 2.0), path, "fence.margin_m"))
    except ValueError as exc:
        raise MissionFileError(f"{path}: {exc}") from exc


def parse_mission_json(text: str, path: str = "<mission>") -> Mission:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
    return mission_from_dict(d, path)


def read_mission_json(path: str | Path) -> Mission:
    return parse_mission_json(_read_text(path), str(path))


# ---- mission directories -------------------------------------------------------------------


def write_mission_dir(out_dir: str | Path, missions, *, summary: dict[str, Any] | None = None,
                      cruise_speed_m_s: float = 15.0, abort_plan=None) -> Path:
    """Write ``OUT_DIR/missions/`` atomically (all files or none); returns that directory.

    Parameters
    ----------
    out_dir : path
        Plan directory; ``missions/`` inside it is replaced as a whole.
    missions : sequence of Mission
    summary : dict, optional
        Figures stored in ``index.json`` next to the list of UAVs (JSON-serializable).
    cruise_speed_m_s : float
        ``cruiseSpeed`` of the ``.plan`` files (QGroundControl's default speed).
    abort_plan : AbortPlan, optional
        Written as ``abort.json`` in the same atomic directory (``io.abort_files``).
    """
    missions = tuple(missions)
    if not missions:
        raise MissionFileError(f"{out_dir}: no missions to write")
    names = [m.name for m in missions]
    if len(set(names)) != len(names):
        raise MissionFileError(f"{out_dir}: duplicate UAV indices {names}")
    target = Path(out_dir) / "missions"
    with atomic_directory(target) as tmp:
        for m in missions:
            (tmp / f"{m.name}.plan").write_text(plan_file_text(m, cruise_speed_m_s=cruise_speed_m_s), encoding="utf-8")
            (tmp / f"{m.name}.waypoints").write_text(waypoints_text(m), encoding="utf-8")
            (tmp / f"{m.name}.json").write_text(mission_json_text(m), encoding="utf-8")
        index = {
            "format": "mavstealth-missions",
            "version": 1,
            "uavs": [{"uav": m.uav, "name": m.name, "sysid": m.sysid, "items": len(m.items)} for m in missions],
            "summary": summary or {},
        }
        (tmp / "index.json").write_text(json.dumps(index, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        if abort_plan is not None:
            from mavstealth.io.abort_files import ABORT_FILE_NAME, abort_plan_json_text

            (tmp / ABORT_FILE_NAME).write_text(abort_plan_json_text(abort_plan), encoding="utf-8")
    return target


def _first_difference(a, b) -> str:
    if len(a) != len(b):
        return f"{len(a)} items against {len(b)}"
    for x, y in zip(a, b):
        if x != y:
            return f"item {x.seq}: {y} against {x}"
    return ""


def read_mission_dir(path: str | Path) -> tuple[Mission, ...]:
    """Read every ``uav-*.json`` of ``PATH/missions`` (or of ``PATH`` itself), ordered by UAV.

    The ``.plan`` and ``.waypoints`` of each UAV are read too and must hold the same items.
    """
    folder = mission_dir_folder(path)
    files = sorted(folder.glob("uav-*.json"))
    if not files:
        raise MissionFileError(f"{folder}: no uav-*.json mission files")
    missions = []
    for f in files:
        m = read_mission_json(f)
        if f.stem != m.name:
            raise MissionFileError(f"{f}: uav = {m.uav} names {m.name}, not the file name")
        plan_path, wp_path = f.with_suffix(".plan"), f.with_suffix(".waypoints")
        autopilot, plan_items, _home = read_plan_file(plan_path)
        if autopilot is not m.autopilot:
            raise MissionFileError(f"{plan_path}: mission.firmwareType is {autopilot.value}, {f.name} says {m.autopilot.value}")
        diff = _first_difference(m.items, plan_items)
        if diff:
            raise MissionFileError(f"{plan_path}: differs from {f.name}: {diff}")
        plan_fence = parse_geofence_polygon(json.loads(_read_text(plan_path)), str(plan_path))
        json_fence = None if m.fence is None else m.fence.vertices_e7
        if plan_fence != json_fence:
            raise MissionFileError(f"{plan_path}: geoFence differs from {f.name}'s fence "
                                   f"({'no polygon' if plan_fence is None else f'{len(plan_fence)} vertices'} against "
                                   f"{'none' if json_fence is None else f'{len(json_fence)} vertices'}, or moved)")
        diff = _first_difference(m.items, read_waypoints_file(wp_path, m.autopilot))
        if diff:
            raise MissionFileError(f"{wp_path}: differs from {f.name}: {diff}")
        missions.append(m)
    missions.sort(key=lambda m: m.uav)
    return tuple(missions)


def mission_dir_folder(path: str | Path) -> Path:
    """The folder of ``uav-*.json`` files: ``PATH/missions`` when it exists, else ``PATH``."""
    path = Path(path)
    return path / "missions" if (path / "missions").is_dir() else path


def check_mission_dir(path: str | Path, missions) -> None:
    """Refuse a damaged or mismatched mission directory before anything goes to a vehicle.

    :func:`read_mission_dir` reads each UAV's files and checks them against each other; this
    checks the directory as :func:`write_mission_dir` leaves it, so that an edited, truncated
    or half-deleted directory is refused before the network (``mavstealth upload``):

    * ``index.json`` exists, is ``format "mavstealth-missions"`` version 1, and lists exactly
      the UAVs of the ``uav-*.json`` files, each with the same sysid and item count;
    * every ``uav-*.json`` has the keys the writer always writes (``segments``, ``slots``,
      ``leg_times_s``, ``home``, ``metadata``);
    * no two missions share a sysid (the MAVProxy#422 class of mix-up);
    * a mission built by the missions stage (its metadata lists ``waypoint_cells``) has one
      held segment per planned cell, each between NAV_WAYPOINT items of the mission.

    Raises :class:`~mavstealth.model.errors.MissionFileError` naming the file and the field.
    """
    folder = mission_dir_folder(path)
    index_path = folder / "index.json"
    if not index_path.is_file():
        raise MissionFileError(f"{index_path}: missing: a mission directory as `mavstealth missions` writes it "
                               "has an index.json next to the uav-*.json files (refused before any upload)")
    try:
        index = json.loads(_read_text(index_path))
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{index_path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
    _need(isinstance(index, dict) and index.get("format") == "mavstealth-missions", str(index_path), "format",
          "must be 'mavstealth-missions'")
    _need(index.get("version") == 1, str(index_path), "version", f"{index.get('version')!r}: this reader reads version 1")
    uavs = index.get("uavs")
    _need(isinstance(uavs, list) and all(isinstance(u, dict) for u in uavs), str(index_path), "uavs",
          "must be a list of objects with name, sysid, items")
    listed = {u.get("name"): u for u in uavs}
    by_name = {m.name: m for m in missions}
    missing = sorted(set(listed) - set(by_name), key=str)
    extra = sorted(set(by_name) - set(listed))
    if missing:
        raise MissionFileError(f"{index_path}: uavs lists {', '.join(map(str, missing))}, which has no uav-*.json in {folder}")
    if extra:
        raise MissionFileError(f"{index_path}: uavs does not list {', '.join(extra)} (its uav-*.json is in {folder})")
    seen: dict[int, str] = {}
    for m in missions:
        f = folder / f"{m.name}.json"
        entry = listed[m.name]
        if entry.get("sysid") != m.sysid:
            raise MissionFileError(f"{f}: sysid = {m.sysid}, but {index_path} lists {m.name} with sysid "
                                   f"{entry.get('sysid')!r}")
        if entry.get("items") != len(m.items):
            raise MissionFileError(f"{f}: {len(m.items)} items, but {index_path} lists {m.name} with "
                                   f"{entry.get('items')!r}")
        if m.sysid in seen:
            raise MissionFileError(f"{f}: sysid = {m.sysid} is also {seen[m.sysid]}'s: each vehicle needs its own")
        seen[m.sysid] = m.name
        raw = json.loads(_read_text(f))
        for key in ("segments", "slots", "leg_times_s", "home", "metadata"):
            _need(key in raw, str(f), key, "missing (the mission writer always writes it)")
        cells = m.metadata.get("waypoint_cells")
        if isinstance(cells, list):
            planned = sorted({c for c in cells if isinstance(c, int) and c >= 0})
            have = sorted(s.cell for s in m.segments)
            _need(have == planned, str(f), "segments",
                  f"{len(m.segments)} held segment(s) for cells {have}, the mission's waypoints plan cells {planned}")
        for k, s in enumerate(m.segments):
            for name in ("entry_seq", "exit_seq"):
                seq = getattr(s, name)
                _need(0 <= seq < len(m.items) and int(m.items[seq].command) == int(MavCmd.NAV_WAYPOINT), str(f),
                      f"segments[{k}].{name}", f"{seq}: must be the seq of a NAV_WAYPOINT item of the mission")


# ---- from a plan to files ------------------------------------------------------------------


def margins_summary(margins) -> dict[str, Any]:
    """The worst skew and lag margins (``missions.margins.Margins``), JSON-ready."""
    lag, skew = margins.worst_lag, margins.worst_skew
    return {
        "worst_lag_s": lag.min_lag_s, "worst_lag_m": float(np.min(lag.lag_m)), "worst_lag_uav": int(np.argmin(lag.lag_s)),
        "worst_lag_window": lag.window.label, "worst_skew_s": skew.min_skew_s,
        "worst_skew_uav": int(np.argmin(skew.skew_s)), "worst_skew_window": skew.window.label,
        "windows": [{"label": w.window.label, "min_lag_s": w.min_lag_s, "min_skew_s": w.min_skew_s}
                    for w in margins.windows],
    }


def report_summary(report) -> dict[str, Any]:
    """The JSON-serializable figures of a :class:`~mavstealth.missions.build.MissionReport`."""
    return {
        "uav_count": len(report.missions),
        "autopilot": report.missions[0].autopilot.value,
        "item_counts": list(report.item_counts),
        "speed_merge_m": getattr(report, "speed_merge_m", None),  # None: every leg has its own DO_CHANGE_SPEED
        "speed_merge_worst_m": getattr(report, "speed_merge_worst_m", 0.0),
        "speed_items_left_out": getattr(report, "speed_items_left_out", 0),
        "legs": len(report.leg_times_s),
        "duration_s": report.duration_s,
        "endurance": None if getattr(report, "endurance", None) is None else report.endurance.to_dict(),
        "max_leg_spread_s": report.max_leg_spread_s,
        "min_separation_planned_m": report.min_separation_planned_m,
        "min_separation_decoded_m": report.min_separation_decoded_m,
        "closest": report.closest_text,
        "encoding_error_abs_m": report.encoding_error_abs_m,
        "encoding_error_rel_m": report.encoding_error_rel_m,
        "encoding_bound_m": report.encoding_bound_m,
        "tolerance_m": report.tolerance_m,
        "tolerance_source": report.tolerance_source,
        "pad_spacing_m": report.pad_spacing_m,
        "formation_min_separation_m": report.formation_min_separation_m,
        "required_separation_m": report.required_separation_m,
        "transitions": [
            {"label": t.label, "resolution": t.resolution.value, "expansion": t.expansion,
             "largest_move_m": t.largest_move_m, "duration_s": t.duration_s, "length_m": t.length_m,
             "closest_m": t.closest_m}
            for t in report.transitions
        ],
    } | ({} if report.margins is None else {"margins": margins_summary(report.margins)}) | ({} if not report.changes else {
        "change_path": report.change_path,
        "changes": [  # missions.exposure: the forming, every change between two cells, the landing
            {"label": c.label, "from_cell": c.from_cell, "to_cell": c.to_cell, "duration_s": c.duration_s,
             "pd_ideal": c.pd_ideal, "pd_expected": c.pd_expected, "pd_per_radar": list(c.pd_per_radar),
             "peak_rel_db": c.peak_rel_db if math.isfinite(c.peak_rel_db) else None,
             "worst_radar": c.worst_radar, "worst_t_s": c.worst_t_s}
            for c in report.changes
        ],
    })


def write_missions_for_plan(out_dir: str | Path, plan, scenario, autopilot: Autopilot | str = Autopilot.ARDUPILOT,
                            *, write_plan_file: bool = True, **options):
    """Build the missions of ``plan`` and write ``OUT_DIR/missions/`` atomically.

    ``options`` go to :func:`mavstealth.missions.build.build_missions` (``sysid_base``,
    ``allow_precision_m``, ``final``, ...). Nothing is written if generation fails.
    ``write_plan_file``: also write ``OUT_DIR/plan.json`` as flown (the chosen formations, the
    schedule and the changes priced), as ``plan`` and ``run`` do once; ``mavstealth missions``
    passes False: it never rewrites the plan it was given.

    Returns
    -------
    MissionReport
    """
    from mavstealth.missions.build import build_missions

    from mavstealth.missions.contingency import add_contingency

    report = add_contingency(build_missions(plan, scenario, autopilot=autopilot, **options), scenario)
    plan = report.plan if report.plan is not None else plan  # as flown (missions.schedule)
    write_mission_dir(out_dir, report.missions, summary=report_summary(report),
                      cruise_speed_m_s=scenario.swarm.cruise_speed_m_s, abort_plan=report.abort)
    from dataclasses import replace

    from mavstealth.missions.exposure import plan_changes

    # the plan as flown carries the changes of these missions, priced (plan.json "changes")
    changes = (plan_changes(plan, scenario, report.changes, report.change_path, report.held_encoded_pd)
               if report.changes else None)
    report = replace(report, plan=replace(plan, changes=changes))
    if write_plan_file and (report.changes or report.schedule is not None):
        from mavstealth.io.plan_file import PLAN_FILE_NAME, write_plan

        write_plan(Path(out_dir) / PLAN_FILE_NAME, report.plan if report.plan is not None else plan)
    return report
