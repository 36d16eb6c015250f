"""Topics of the run log and the jsonschemas of mavstealth's own messages.

Every channel of ``run.mcap`` is JSON-encoded with a ``jsonschema`` schema. Where Foxglove has
a message type for the data (a track on the Map, a scene in 3D, a log line), the channel uses
it (:mod:`mavstealth.runlog.foxglove`); everything else uses one of the ``mavstealth.*`` schemas below.
They are flat where a Plot panel should draw them (``/sim/formation_error.max_m``,
``/sim/formation_error.error_m[3]``, ``/sim/cells.pd_achieved``) and strict
(``required`` fields, no unknown ones), so the tests' validation can fail.

Format version: :data:`RUNLOG_VERSION` is written into the ``mavstealth.run`` metadata record;
a reader refuses a newer major version. Nothing here does I/O.
"""

from __future__ import annotations

import json
from typing import Any

from mavstealth.runlog import foxglove
from mavstealth.runlog.foxglove import _array as _arr
from mavstealth.runlog.foxglove import _boolean as _bool
from mavstealth.runlog.foxglove import _number as _num
from mavstealth.runlog.foxglove import _string as _str

RUNLOG_PROFILE = ""  # MCAP profile: none of the well-known ones (ros1/ros2) applies
RUNLOG_VERSION = "1.0"

# ---- topics ---------------------------------------------------------------------------------

LOG = "/log"
PLAN_SUMMARY = "/plan/summary"
PLAN_TRAJECTORY = "/plan/trajectory"  # foxglove.GeoJSON: planned path(s), radars, start, goal
PLAN_PATH_FIX = "/plan/path"  # foxglove.LocationFix: the planned cell centres in flight order
PLAN_RADARS = "/plan/radars"
PLAN_DETECTION_MAP = "/plan/detection_map"
PLAN_CELLS = "/plan/cells"
PLAN_CONVERGENCE = "/plan/convergence"
PLAN_SCENE = "/plan/scene"  # foxglove.SceneUpdate: radars and planned path in the world frame
MISSIONS_PREFIX = "/missions/"  # + vehicle name (uav-01 ...)
SIM_FIX_PREFIX = "/sim/fix/"  # + vehicle name: foxglove.LocationFix over time
SIM_SWARM = "/sim/swarm"  # foxglove.SceneUpdate: UAVs around the swarm centroid (frame "swarm")
SIM_TF = "/sim/tf"  # foxglove.FrameTransform world -> swarm
SIM_FORMATION_ERROR = "/sim/formation_error"
SIM_SEPARATION = "/sim/separation"
SIM_VIOLATIONS = "/sim/violations"
SIM_CELLS = "/sim/cells"
SIM_SUMMARY = "/sim/summary"
# a recorded flight (upload --start --log --record), decoded from the telemetry (runlog.flown_track)
FLOWN_FIX_PREFIX = "/flown/fix/"  # + vehicle name: foxglove.LocationFix
FLOWN_SWARM = "/flown/swarm"  # foxglove.SceneUpdate: the vehicles about their centroid (frame "swarm")
FLOWN_TF = "/flown/tf"  # foxglove.FrameTransform world -> swarm
FLOWN_SEPARATION = "/flown/separation"
FLOWN_FORMATION = "/flown/formation"  # mavstealth.FlownFormation: per-vehicle and per-pair error in a held window
FLOWN_LOG = "/flown/log"  # foxglove.Log: alerts (tolerance, separation, the vehicles' warnings, mode changes)
FLOWN_CELLS = "/flown/cells"  # the check of the recorded flight, per cell (at the end of the recording)
FLOWN_VIOLATIONS = "/flown/violations"
FLOWN_SUMMARY = "/flown/summary"
MAVLINK_PREFIX = "/mavlink/"  # + vehicle name: every frame sent or received
UPLOAD_RESULTS = "/upload/results"
UPLOAD_SUMMARY = "/upload/summary"

# Metadata record names.
META_RUN = "mavstealth.run"  # tool, version, command line, seed, start time, log format version
META_VERSIONS = "mavstealth.versions"  # python and dependency versions
META_SCENARIO = "mavstealth.scenario"  # file name, the file verbatim, the parsed scenario (JSON)
META_END = "mavstealth.end"  # status, exit code, error, end time: written in ``finally``

WORLD_FRAME = "world"  # local ENU frame of the scenario origin, metres
SWARM_FRAME = "swarm"  # ENU axes, origin at the swarm centroid

# ---- schema helpers -------------------------------------------------------------------------


def _obj(title: str, description: str, properties: dict[str, Any], optional: tuple[str, ...] = ()) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": [k for k in properties if k not in optional],
        "additionalProperties": False,
    }


def _num_or_null(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _int(description: str, minimum: int | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "integer", "description": description}
    if minimum is not None:
        d["minimum"] = minimum
    return d


def _nums(description: str) -> dict[str, Any]:
    return _arr({"type": "number"}, description)


def _ints(description: str) -> dict[str, Any]:
    return _arr({"type": "integer"}, description)


def _time() -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "required": ["sec", "nsec"],
        "additionalProperties": False,
        "description": "Timestamp (Foxglove layout)",
    }


def _xyz(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3, "description": description}


_FREE_OBJECT = {"type": "object", "description": "Free-form JSON object"}

# ---- mavstealth schemas ---------------------------------------------------------------------

PLAN_SUMMARY_SCHEMA = _obj("mavstealth.PlanSummary", "What was planned: the path metrics in both modes", {
    "timestamp": _time(),
    "scenario_name": _str("Scenario name"),
    "mode": _str("Cost the path was planned with: stealth or baseline"),
    "uav_count": _int("UAVs in the swarm", 1),
    "cells": _int("Cells on the planned path", 1),
    "wavelength_m": _num("Radar wavelength, m"),
    "tolerance_m": _num("Configured positioning tolerance (ball radius), m"),
    "required_tolerance_m": _num_or_null("Tightest tolerance any planned cell needs to keep its suppression within 1 dB, m"),
    "metrics": _FREE_OBJECT | {"description": "Plan.metrics verbatim: path metrics in both modes, ACO gap"},
    "figures": _FREE_OBJECT | {"description": "The named Pd figures (mavstealth.model.figures.NamedFigures): ideal, "
                               "expected, flight max, cumulative, baseline"},
    "paths": _arr(_obj("mavstealth.PlannedPath", "A planned cell path", {
        "mode": _str("Cost the path was planned with"),
        "cells": _arr(_ints("ix, iy") | {"minItems": 2, "maxItems": 2}, "Cells in flight order"),
        "length_km": _num("Length through the cell centres, km"),
        "metrics": _FREE_OBJECT | {"description": "That plan's Plan.metrics verbatim"},
    }), "The logged plan first, then any alternative plans (e.g. the baseline)"),
    "start_km": _nums("Start point x, y, km") | {"minItems": 2, "maxItems": 2},
    "goal_km": _nums("Goal point x, y, km") | {"minItems": 2, "maxItems": 2},
}, optional=("figures",))  # absent in logs written before it

RADARS_SCHEMA = _obj("mavstealth.Radars", "The scenario's radars", {
    "timestamp": _time(),
    "radars": _arr(_obj("mavstealth.Radar", "One radar", {
        "index": _int("Index in the scenario", 0),
        "name": _str("Radar name"),
        "position_m": _xyz("ENU position, m"),
        "latitude": _num("Latitude, deg"),
        "longitude": _num("Longitude, deg"),
        "altitude": _num("Altitude (origin altitude + up), m"),
        "tx_power_w": _num("Transmit power, W"),
        "gain_db": _num("Antenna gain, dB"),
        "bandwidth_hz": _num("Bandwidth, Hz"),
        "pfa": _num("False alarm probability"),
        "pulses": _int("Pulses integrated", 1),
        "range_pd50_baseline_m": _num_or_null("Range at which the incoherent swarm is detected with Pd 0.5, m"),
    }), "Radars in scenario order"),
})

DETECTION_MAP_SCHEMA = _obj("mavstealth.DetectionMap", "Per-cell combined Pd over the whole grid, one mode", {
    "timestamp": _time(),
    "mode": _str("stealth, stealth_expected or baseline"),
    "nx": _int("Cells along x (east)", 1),
    "ny": _int("Cells along y (north)", 1),
    "cell_size_m": _num("Cell side, m"),
    "width_m": _num("Region width, m"),
    "height_m": _num("Region height, m"),
    "pd": _nums("Combined Pd per cell, row-major (iy, ix), ny * nx values; null where not computed") | {
        "items": {"type": ["number", "null"]}},
})

SECTOR_SCHEMA = _obj("mavstealth.Sector", "How one radar sees the swarm while it crosses the cell", {
    "radar": _int("Radar index", 0),
    "az_min_deg": _num("Azimuth span start (from east, counter-clockwise), deg"),
    "az_max_deg": _num("Azimuth span end (may exceed 360), deg"),
    "el_min_deg": _num("Elevation span start, deg"),
    "el_max_deg": _num("Elevation span end, deg"),
    "range_min_m": _num("Closest range, m"),
    "range_max_m": _num("Farthest range, m"),
})

PLANNED_CELL_SCHEMA = _obj("mavstealth.PlannedCell", "One cell of the planned path with its formation", {
    "timestamp": _time(),
    "k": _int("Position along the path", 0),
    "ix": _int("Cell column", 0),
    "iy": _int("Cell row", 0),
    "center_m": _arr({"type": "number"}, "Cell centre (east, north), m") | {"minItems": 2, "maxItems": 2},
    "latitude": _num("Cell centre latitude, deg"),
    "longitude": _num("Cell centre longitude, deg"),
    "offsets_m": _arr(_xyz("Offset of one slot"), "Formation slot offsets (N, 3), ENU, m"),
    "phase_bits": _ints("Phase bit C_n of each slot (0 or 1)"),
    "pd_stealth": _num("Combined Pd with the ideal formation"),
    "pd_stealth_expected": _num("Combined Pd with the formation's expected RCS under the tolerance"),
    "pd_baseline": _num("Combined Pd of the incoherent swarm"),
    "pd_per_radar": _nums("Stealth Pd per scenario radar"),
    "suppression_db": _num_or_null("Planned sector-mean |AF|^2/N, worst radar, dB"),
    "expected_suppression_db": _num_or_null("The same under the configured tolerance, dB"),
    "peak_suppression_db": _num_or_null("Worst |AF|^2/N over every radar's whole span, dB (what the cost uses)"),
    "required_tolerance_m": _num_or_null("Tolerance (ball radius) that keeps the suppression within 1 dB, m"),
    "tolerance_m": _num("Configured tolerance, m"),
    "tolerance_sufficient": _bool("required_tolerance_m >= tolerance_m"),
    "radars": _ints("Radars synthesized against in this cell"),
    "sectors": _arr(SECTOR_SCHEMA, "Threat sectors of those radars"),
    "min_separation_m": _num("Smallest 3D distance between two slots, m"),
})

CONVERGENCE_SCHEMA = _obj("mavstealth.Convergence", "Ant colony convergence and its gap to the exact optimum", {
    "timestamp": _time(),
    "best_cost": _nums("Best eq. (15) cost after each iteration (Plot panel: index-based x axis)"),
    "iterations": _int("Iterations run", 0),
    "aco_cost": _num_or_null("Final ant colony cost"),
    "dijkstra_cost": _num_or_null("Exact optimum on the same graph (Dijkstra)"),
    "gap_percent": _num_or_null("(aco - dijkstra) / dijkstra, percent"),
})

MISSION_ITEM_SCHEMA = _obj("mavstealth.MissionItem", "One MISSION_ITEM_INT", {
    "seq": _int("Sequence number", 0),
    "command": _int("MAV_CMD", 0),
    "frame": _int("MAV_FRAME", 0),
    "current": _int("1 for the current item", 0),
    "autocontinue": _int("Autocontinue flag", 0),
    "param1": _num_or_null("param1"),
    "param2": _num_or_null("param2"),
    "param3": _num_or_null("param3"),
    "param4": _num_or_null("param4"),
    "x": _int("Latitude, deg*1e7"),
    "y": _int("Longitude, deg*1e7"),
    "z": _num_or_null("Altitude, m"),
    "mission_type": _int("MAV_MISSION_TYPE", 0),
})

MISSION_SCHEMA = _obj("mavstealth.Mission", "The mission of one UAV, as written and uploaded", {
    "timestamp": _time(),
    "vehicle": _str("Vehicle name (uav-01 ...)"),
    "uav": _int("0-based UAV index", 0),
    "sysid": _int("MAVLink system id", 1),
    "compid": _int("MAVLink component id", 0),
    "autopilot": _str("ardupilot or px4"),
    "home": _arr({"type": "number"}, "Home latitude deg, longitude deg, altitude m") | {"minItems": 3, "maxItems": 3},
    "items": _arr(MISSION_ITEM_SCHEMA, "MISSION_ITEM_INT list"),
    "leg_times_s": _nums("Planned leg durations after the synchronized start, s"),
    "slots": _ints("Formation slot per planned cell"),
    "segments": _arr(_obj("mavstealth.HeldSegment", "A held formation segment", {
        "cell": _int("Index into the planned cells", 0),
        "slot": _int("Slot held", 0),
        "entry_seq": _int("Item seq at entry", 0),
        "exit_seq": _int("Item seq at exit", 0),
        "t_entry_s": _num("Planned entry time from the synchronized start, s"),
        "t_exit_s": _num("Planned exit time, s"),
    }), "Held segments, one per planned cell"),
    "metadata": _FREE_OBJECT,
})

FORMATION_ERROR_SCHEMA = _obj("mavstealth.FormationError",
                              "Formation error of every UAV at one logged sim instant (max over the window since the previous one)", {
    "timestamp": _time(),
    "t_s": _num("Sim time from the synchronized start, s"),
    "cell": _int("Planned cell being held (index along the path), -1 in a transition"),
    "error_m": _nums("Per-UAV formation error |(p_i - centroid) - (planned_i - planned centroid)|, m"),
    "max_m": _num("Largest error over the UAVs, m"),
    "rms_m": _num("RMS error over the UAVs, m"),
    "tolerance_m": _num("Tolerance, m (draw it as the limit line)"),
    "over_tolerance": _int("UAVs over the tolerance", 0),
})

SEPARATION_SCHEMA = _obj("mavstealth.Separation", "Smallest 3D distance between two UAVs (min over the window)", {
    "timestamp": _time(),
    "t_s": _num("Sim time, s"),
    "min_m": _num("Smallest distance between any two UAVs, m"),
    "pair": _ints("The two UAV indices") | {"minItems": 2, "maxItems": 2},
    "required_m": _num("Required minimum separation, m"),
    "ok": _bool("min_m >= required_m"),
})

FLOWN_FORMATION_SCHEMA = _obj("mavstealth.FlownFormation",
                              "A recorded flight's formation in a held window, from the latest telemetry of each "
                              "vehicle brought to one instant by its reported velocity (the picture, not the check)", {
    "timestamp": _time(),
    "cell": _int("Planned cell being held (index along the path)"),
    "vehicles": _arr({"type": "string"}, "Vehicle names, in the order of the arrays"),
    "error_m": _nums("Per-vehicle formation error about the centroid against the planned offsets, m"),
    "along_m": _nums("Per-vehicle along-track part of it (positive: ahead of its slot), m"),
    "pairs": _arr(_ints("Two vehicle indices") | {"minItems": 2, "maxItems": 2}, "Every pair (i, j), i < j"),
    "pair_error_m": _nums("Per pair, |(p_j - p_i) - (planned_j - planned_i)|, m"),
    "max_m": _num("Largest per-vehicle error, m"),
    "worst_pair": _ints("The pair with the largest error") | {"minItems": 2, "maxItems": 2},
    "worst_pair_m": _num("Its error, m"),
    "tolerance_m": _num("Tolerance (lambda/10 by default), m: draw it as the limit line"),
    "behind": {"type": "string", "description": "The vehicle furthest behind its slot (most negative along_m)"},
    "behind_m": _num("Its along-track error, m"),
})

VIOLATION_SCHEMA = _obj("mavstealth.Violation", "A tolerance or separation violation found by the sim", {
    "timestamp": _time(),
    "t_s": _num("Sim time, s"),
    "kind": {"type": "string", "enum": ["tolerance", "window", "separation"],
             "description": "tolerance: a UAV outside the ball; window: no common held window in a cell; "
                            "separation: two UAVs too close"},
    "cell": _int("Planned cell, -1 in a transition"),
    "uavs": _ints("UAV indices involved"),
    "value_m": _num("Formation error or distance, m"),
    "limit_m": _num("Tolerance or required separation, m"),
    "text": _str("Human-readable description"),
})

CELL_CHECK_SCHEMA = _obj("mavstealth.CellCheck", "Planned against achieved, per planned cell", {
    "timestamp": _time(),
    "k": _int("Position along the path", 0),
    "ix": _int("Cell column"),
    "iy": _int("Cell row"),
    "pd_planned": _num("Planned combined Pd (ideal formation)"),
    "pd_planned_expected": _num("Planned combined Pd under the tolerance"),
    "pd_achieved": _num("Combined Pd from the simulated positions"),
    "pd_baseline": _num("Combined Pd of the incoherent swarm"),
    "max_error_m": _num_or_null("Largest formation error in the cell, m"),
    "rms_error_m": _num_or_null("RMS formation error in the cell, m"),
    "tolerance_m": _num("Tolerance, m"),
    "tolerance_ok": _bool("max_error_m <= tolerance_m"),
    "min_separation_m": _num_or_null("Smallest distance between two UAVs in the cell, m"),
})

SIM_SUMMARY_SCHEMA = _obj("mavstealth.SimSummary", "Verdicts of the simulated flight", {
    "timestamp": _time(),
    "passed": _bool("Tolerance and separation both held"),
    "tolerance_ok": _bool("Every held formation stayed within the tolerance"),
    "separation_ok": _bool("UAVs always kept the minimum separation"),
    "tolerance_m": _num("Tolerance, m"),
    "max_error_m": _num_or_null("Largest formation error in any held segment, m"),
    "rms_error_m": _num_or_null("RMS formation error over the held segments, m"),
    "required_separation_m": _num("Minimum separation required, m"),
    "min_separation_m": _num_or_null("Smallest distance between two UAVs, m"),
    "violations": _int("Violations found", 0),
    "duration_s": _num("Simulated time, s"),
    "pd_planned_max": _num_or_null("Largest planned Pd along the path"),
    "pd_achieved_max": _num_or_null("Largest achieved Pd along the path"),
    "exit_status": _int("Exit status of the check (0 passed)", 0),
    "settings": _FREE_OBJECT | {"description": "Sim settings (rate, disturbances, seed)"},
})

MAVLINK_FRAME_SCHEMA = _obj("mavstealth.MavlinkFrame", "One MAVLink frame as it crossed the wire", {
    "timestamp": _time(),
    "direction": {"type": "string", "enum": ["sent", "received"], "description": "Seen from the tool's side of the link"},
    "vehicle": _str("Vehicle side of the link"),
    "msg_name": _str("Message name"),
    "msg_id": _int("Message id", 0),
    "src_system": _int("Source system id", 0),
    "src_component": _int("Source component id", 0),
    "length": _int("Frame length, bytes", 0),
    "raw_base64": _str("The frame's bytes, base64"),
    "fields": _FREE_OBJECT | {"description": "Decoded fields (pymavlink to_dict)"},
})

UPLOAD_RESULT_SCHEMA = _obj("mavstealth.UploadResult", "The upload of one vehicle's mission", {
    "timestamp": _time(),
    "vehicle": _str("Vehicle name"),
    "endpoint": _str("Connection string"),
    "sysid": _int("Target system id", 0),
    "items": _int("Items uploaded", 0),
    "retries": _int("Retransmissions", 0),
    "seconds": _num("Wall time of upload and read-back, s"),
    "verified": _bool("Read-back matched"),
    "ok": _bool("Upload accepted and verified"),
    "error": _str("Error text, empty when ok"),
})

UPLOAD_SUMMARY_SCHEMA = _obj("mavstealth.UploadSummary", "The upload of the whole swarm", {
    "timestamp": _time(),
    "target": _str("Fleet file, endpoint pattern, or 'sim'"),
    "backend": _str("Upload backend"),
    "vehicles": _int("Vehicles", 0),
    "ok": _int("Vehicles uploaded and verified", 0),
    "failed": _int("Vehicles that failed", 0),
    "seconds": _num("Wall time, s"),
    "frames": _int("MAVLink frames logged", 0),
})

MAVSTEALTH_SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s
    for s in (
        PLAN_SUMMARY_SCHEMA, RADARS_SCHEMA, DETECTION_MAP_SCHEMA, PLANNED_CELL_SCHEMA, CONVERGENCE_SCHEMA,
        MISSION_SCHEMA, FORMATION_ERROR_SCHEMA, SEPARATION_SCHEMA, VIOLATION_SCHEMA, CELL_CHECK_SCHEMA,
        SIM_SUMMARY_SCHEMA, MAVLINK_FRAME_SCHEMA, UPLOAD_RESULT_SCHEMA, UPLOAD_SUMMARY_SCHEMA,
        FLOWN_FORMATION_SCHEMA,
    )
}

# Which schema each fixed topic uses (prefix topics: see TOPIC_PREFIX_SCHEMAS).
TOPIC_SCHEMAS: dict[str, str] = {
    LOG: "foxglove.Log",
    PLAN_SUMMARY: "mavstealth.PlanSummary",
    PLAN_TRAJECTORY: "foxglove.GeoJSON",
    PLAN_PATH_FIX: "foxglove.LocationFix",
    PLAN_RADARS: "mavstealth.Radars",
    PLAN_DETECTION_MAP: "mavstealth.DetectionMap",
    PLAN_CELLS: "mavstealth.PlannedCell",
    PLAN_CONVERGENCE: "mavstealth.Convergence",
    PLAN_SCENE: "foxglove.SceneUpdate",
    SIM_SWARM: "foxglove.SceneUpdate",
    SIM_TF: "foxglove.FrameTransform",
    SIM_FORMATION_ERROR: "mavstealth.FormationError",
    SIM_SEPARATION: "mavstealth.Separation",
    SIM_VIOLATIONS: "mavstealth.Violation",
    SIM_CELLS: "mavstealth.CellCheck",
    SIM_SUMMARY: "mavstealth.SimSummary",
    FLOWN_SWARM: "foxglove.SceneUpdate",
    FLOWN_TF: "foxglove.FrameTransform",
    FLOWN_SEPARATION: "mavstealth.Separation",
    FLOWN_FORMATION: "mavstealth.FlownFormation",
    FLOWN_LOG: "foxglove.Log",
    FLOWN_CELLS: "mavstealth.CellCheck",
    FLOWN_VIOLATIONS: "mavstealth.Violation",
    FLOWN_SUMMARY: "mavstealth.SimSummary",
    UPLOAD_RESULTS: "mavstealth.UploadResult",
    UPLOAD_SUMMARY: "mavstealth.UploadSummary",
}
TOPIC_PREFIX_SCHEMAS: dict[str, str] = {
    MISSIONS_PREFIX: "mavstealth.Mission",
    SIM_FIX_PREFIX: "foxglove.LocationFix",
    FLOWN_FIX_PREFIX: "foxglove.LocationFix",
    MAVLINK_PREFIX: "mavstealth.MavlinkFrame",
}


def schema_for_topic(topic: str) -> str:
    """The schema name a topic of the run log uses; ``ValueError`` for an unknown topic."""
    if topic in TOPIC_SCHEMAS:
        return TOPIC_SCHEMAS[topic]
    for prefix, name in TOPIC_PREFIX_SCHEMAS.items():
        if topic.startswith(prefix) and len(topic) > len(prefix):
            return name
    raise ValueError(f"topic {topic!r} is not a run log topic")


def schema_dict(name: str) -> dict[str, Any]:
    """The jsonschema (dict) registered for schema ``name`` (Foxglove or mavstealth)."""
    if name in foxglove.SCHEMA_BUILDERS:
        return foxglove.SCHEMA_BUILDERS[name]()
    try:
        return json.loads(json.dumps(MAVSTEALTH_SCHEMAS[name]))
    except KeyError:
        raise ValueError(f"unknown schema {name!r}") from None


def schema_bytes(name: str) -> bytes:
    """The bytes of the MCAP Schema record: a Foxglove schema's official file verbatim, or the
    compact UTF-8 JSON of a mavstealth schema."""
    if name in foxglove.SCHEMA_BUILDERS:
        return foxglove.schema_bytes(name)
    return json.dumps(schema_dict(name), separators=(",", ":")).encode("utf-8")
