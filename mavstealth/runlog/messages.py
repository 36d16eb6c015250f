"""The run log's messages: pure builders, one per topic family, of :class:`LogMessage` records.

Each builder takes the typed results of a stage (a plan and the figures computed for it, the
missions, the sim's track, violations and per-cell checks, the upload results, a MAVLink frame)
and returns the messages that record them: topic, log time and the JSON-ready payload, in the
order they are written. Nothing here writes a file; :class:`mavstealth.runlog.writer.RunLog`
writes what these return (``log.write_messages(...)``), so the writer knows nothing of plans,
missions or checks, and a message's JSON is defined in one place.

Times: ``time_ns`` / ``epoch_ns`` are wall-clock ns; sim messages are placed at
``epoch_ns + t_s`` (the sim's time from the synchronized start).
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import json
import math
import os
import platform
import shlex
import time
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from mavstealth import __version__
from mavstealth.model.figures import named_figures
from mavstealth.model.frame_record import FrameRecord
from mavstealth.model.mission_item import Mission
from mavstealth.model.plan import Plan, PlannedCell
from mavstealth.model.scenario import Scenario
from mavstealth.physics.geodesy import geodetic_to_reference, reference_to_geodetic
from mavstealth.runlog import foxglove
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.foxglove import LogLevel
from mavstealth.model.check_result import CellCheck, Violation

DEPENDENCIES = ("numpy", "scipy", "pymap3d", "rich", "matplotlib", "pymavlink", "mavsdk", "mcap", "zstandard")


@dataclass(frozen=True)
class LogMessage:
    """One message of the run log: ``data`` is JSON-ready, or ``bytes`` already encoded as JSON."""

    topic: str
    log_time_ns: int
    data: Any


@dataclass(frozen=True)
class MetadataRecord:
    """One MCAP metadata record (values stored as strings, JSON for non-strings)."""

    name: str
    values: Mapping[str, Any]


# --------------------------------------------------------------------------------------------
# Records of the stages that have no type of their own elsewhere.


@dataclass(frozen=True)
class SimLogRates:
    """How densely the sim is logged (the sim itself may run at 50 Hz).

    Each logged formation-error sample carries the maximum over the window since the previous
    one, and each separation sample the minimum, so decimation never hides a peak.
    """

    track_period_s: float = 5.0  # formation error, separation, frame transform of the swarm centroid
    fix_period_s: float = 10.0  # LocationFix per UAV (31 UAVs: the bulk of the messages)
    scene_period_s: float = 30.0  # SceneUpdate of the swarm

    def __post_init__(self):
        for name in ("track_period_s", "fix_period_s", "scene_period_s"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} = {v!r}: must be > 0 s")


@dataclass(frozen=True)
class SimSummary:
    passed: bool
    tolerance_ok: bool
    separation_ok: bool
    tolerance_m: float
    max_error_m: float
    rms_error_m: float
    required_separation_m: float
    min_separation_m: float
    violations: int
    duration_s: float
    pd_planned_max: float | None = None
    pd_achieved_max: float | None = None
    exit_status: int = 0
    settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class UploadResult:
    vehicle: str
    endpoint: str
    sysid: int
    items: int
    retries: int
    seconds: float
    verified: bool
    ok: bool
    error: str = ""


# --------------------------------------------------------------------------------------------
# JSON helpers.


def jsonable(obj: Any) -> Any:
    """A JSON-ready copy: numpy to Python, enums to values, bytes to base64, NaN/inf to null."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(obj)).decode("ascii")
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def dumps(message: Any) -> bytes:
    """Compact JSON bytes; values JSON cannot hold are converted by :func:`jsonable`."""
    try:
        return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except (TypeError, ValueError):
        return json.dumps(jsonable(message), separators=(",", ":"), allow_nan=False).encode("utf-8")


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def dependency_versions() -> dict[str, str]:
    """Installed versions of Python, mavstealth and its dependencies."""
    versions = {"python": platform.python_version(), "platform": platform.platform(), "mavstealth": __version__}
    for name in DEPENDENCIES:
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def scenario_to_dict(scenario: Scenario) -> Any:
    """The parsed scenario as JSON-ready data (dataclasses expanded, enums as their values)."""
    return jsonable(scenario)


# --------------------------------------------------------------------------------------------
# Geodesy: the scenario's local ENU frame to WGS84 (pymap3d), broadcast over arrays.


class Geodetic:
    """Converts the scenario's plan-plane metres (east, north, up) to latitude, longitude, altitude."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.lat0_deg = float(lat_deg)
        self.lon0_deg = float(lon_deg)
        self.alt0_m = float(alt_m)

    @classmethod
    def of(cls, scenario: Scenario) -> "Geodetic":
        o = scenario.origin
        return cls(o.lat_deg, o.lon_deg, o.alt_m)

    def to_geodetic(self, east_m, north_m, up_m):
        """``(lat_deg, lon_deg, alt_m)`` arrays for plan-plane coordinates (broadcast).

        As the missions do (:func:`mavstealth.physics.geodesy.reference_to_geodetic`): latitude and
        longitude of the foot of the ellipsoid normal, altitude = origin altitude + up.
        """
        east, north, up = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float),
                                              np.asarray(up_m, float))
        lat, lon = reference_to_geodetic(east, north, self.lat0_deg, self.lon0_deg)
        return lat, lon, self.alt0_m + up

    def from_geodetic(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        """Inverse of :meth:`to_geodetic`: plan-plane ``(..., 3)`` east, north, up of geodetic points
        (:func:`mavstealth.physics.geodesy.geodetic_to_reference`)."""
        return geodetic_to_reference(lat_deg, lon_deg, alt_m, self.lat0_deg, self.lon0_deg, self.alt0_m)


def _circle_lonlat(geo: Geodetic, center_m: Sequence[float], radius_m: float, points: int = 72) -> list[list[float]]:
    a = np.linspace(0.0, 2.0 * np.pi, points + 1)
    lat, lon, _ = geo.to_geodetic(center_m[0] + radius_m * np.cos(a), center_m[1] + radius_m * np.sin(a), 0.0)
    ring = np.stack([lon, lat], axis=-1)
    ring[-1] = ring[0]  # close the ring exactly
    return ring.tolist()


# --------------------------------------------------------------------------------------------
# Metadata and log lines.


def run_metadata(*, command: str, argv: Sequence[str], start_time_ns: int, seed: int | None = None,
                 scenario: Scenario | None = None, scenario_path: str | Path | None = None, scenario_text: str | None = None,
                 extra: Mapping[str, Any] | None = None) -> list[MetadataRecord]:
    """The run, versions and scenario metadata records (``scenario_text``: the file verbatim)."""
    run = {
        "tool": "mavstealth",
        "version": __version__,
        "log_format_version": rs.RUNLOG_VERSION,
        "command": command,
        "argv": list(argv),
        "command_line": " ".join(shlex.quote(str(a)) for a in argv),
        "seed": "" if seed is None else str(seed),
        "start_time_ns": str(start_time_ns),
        "start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(start_time_ns / 1e9)),
        "cwd": os.getcwd(),
        "pid": str(os.getpid()),
    }
    run.update(extra or {})
    records = [MetadataRecord(rs.META_RUN, run), MetadataRecord(rs.META_VERSIONS, dependency_versions())]
    if scenario is not None or scenario_text is not None:
        records.append(MetadataRecord(rs.META_SCENARIO, {
            "path": "" if scenario_path is None else str(scenario_path),
            "name": getattr(scenario, "name", ""),
            "toml": scenario_text or "",
            "parsed_json": scenario_to_dict(scenario) if scenario is not None else {},
        }))
    return records


def log_line(level: LogLevel, text: str, time_ns: int, *, name: str = "mavstealth") -> LogMessage:
    """A ``foxglove.Log`` line on ``/log``."""
    return LogMessage(rs.LOG, time_ns, foxglove.log(time_ns, level, text, name=name))


# --------------------------------------------------------------------------------------------
# The plan.


@dataclass(frozen=True)
class RadarSpan:
    """How one radar sees the swarm while it crosses a path cell (``mavstealth.Sector``)."""

    radar: int
    az_min_deg: float
    az_max_deg: float
    el_min_deg: float
    el_max_deg: float
    range_min_m: float
    range_max_m: float


@dataclass(frozen=True)
class PlanFigures:
    """What the log records about a plan besides the plan itself, computed upstream.

    ``radar_range_pd50_m[r]``: range at which radar ``r`` sees the incoherent swarm with Pd 0.5
    (None where the model has no such range); ``sectors[k]``: the spans of the radars path cell
    ``k`` was synthesized against (or of every visible one); ``min_separation_m[k]``: the
    smallest distance between two UAVs of cell ``k``'s formation.
    """

    radar_range_pd50_m: tuple[float | None, ...]
    sectors: tuple[tuple[RadarSpan, ...], ...]
    min_separation_m: tuple[float, ...]


def plan_messages(plan: Plan, scenario: Scenario, figures: PlanFigures, geo: Geodetic, time_ns: int, *,
                  alternatives: Sequence[Plan] = (), detection_maps: Mapping[str, np.ndarray] | None = None,
                  cell_times_s: Sequence[float] | None = None, dijkstra_cost: float | None = None,
                  aco_cost: float | None = None) -> list[LogMessage]:
    """Everything about the plan, on the ``/plan/*`` topics.

    Parameters
    ----------
    plan : mavstealth.model.plan.Plan
        The plan the missions are generated from.
    scenario : mavstealth.model.scenario.Scenario
    figures : PlanFigures
        Radar ranges, sectors and formation separations of ``plan``, computed upstream
        (:func:`mavstealth.cli.run_job.plan_figures`).
    geo : Geodetic
        The scenario's plan plane to WGS84.
    time_ns : int
        Log time of every plan message (the planned path's fixes follow at the cell times).
    alternatives : sequence of Plan
        Other plans of the same scenario (e.g. the baseline one): drawn, not detailed.
    detection_maps : mapping of str to (ny, nx) arrays
        Per-cell combined Pd over the grid by mode (``baseline``, ``stealth`` ...).
    cell_times_s : sequence of float, optional
        Planned time of each path cell from the synchronized start (LocationFix timestamps).
    dijkstra_cost, aco_cost : float, optional
        Override the costs found in ``plan.metrics``.
    """
    paths = [plan, *alternatives]
    alt = float(scenario.swarm.altitude_m)
    centers = _centers_m(plan)
    lat, lon, h = (np.atleast_1d(v) for v in geo.to_geodetic(centers[:, 0], centers[:, 1],
                                                              np.full(len(centers), alt)))
    radar_rows = _radar_rows(scenario, figures, geo)
    out = [
        LogMessage(rs.PLAN_SUMMARY, time_ns, _plan_summary(plan, paths, scenario, time_ns)),
        LogMessage(rs.PLAN_RADARS, time_ns, {"timestamp": foxglove.timestamp(time_ns), "radars": radar_rows}),
        LogMessage(rs.PLAN_TRAJECTORY, time_ns, _trajectory(plan, paths, scenario, radar_rows, geo)),
    ]
    times = _cell_times(plan, scenario) if cell_times_s is None else [float(t) for t in cell_times_s]
    for k in range(len(centers)):  # the planned path as LocationFix points (the Map panel draws a track)
        tk = time_ns + int(round(times[k] * 1e9)) if times else time_ns + k
        out.append(LogMessage(rs.PLAN_PATH_FIX, tk, foxglove.location_fix(tk, rs.WORLD_FRAME, lat[k], lon[k], h[k])))
    out += _detection_map_messages(scenario, detection_maps or {}, time_ns)
    out += [LogMessage(rs.PLAN_CELLS, time_ns, _planned_cell(k, c, scenario, figures, lat[k], lon[k], time_ns))
            for k, c in enumerate(plan.cells)]
    out.append(LogMessage(rs.PLAN_CONVERGENCE, time_ns, _convergence(plan, time_ns, aco_cost, dijkstra_cost)))
    out.append(LogMessage(rs.PLAN_SCENE, time_ns, _plan_scene(radar_rows, centers, alt, time_ns)))
    return out


def _centers_m(plan: Plan) -> np.ndarray:
    return np.array([c.center_m for c in plan.cells], dtype=float).reshape(-1, 2)


def _plan_summary(plan: Plan, paths: Sequence[Plan], scenario: Scenario, time_ns: int) -> dict[str, Any]:
    required = [c.required_tolerance_m for c in plan.cells if math.isfinite(c.required_tolerance_m)]
    return {
        "timestamp": foxglove.timestamp(time_ns),
        "scenario_name": plan.scenario_name,
        "mode": plan.mode,
        "uav_count": int(plan.uav_count),
        "cells": len(plan.cells),
        "wavelength_m": float(scenario.swarm.wavelength_m),
        "tolerance_m": float(scenario.swarm.tolerance_m),
        "required_tolerance_m": min(required) if required else None,
        "metrics": jsonable(plan.metrics),
        "figures": named_figures(plan).to_dict(),  # the named figures every command prints
        "paths": [{
            "mode": p.mode,
            "cells": [[int(c.ix), int(c.iy)] for c in p.cells],
            "length_km": _path_length_km(p),
            "metrics": jsonable(p.metrics),
        } for p in paths],
        "start_km": [float(scenario.start.x_km), float(scenario.start.y_km)],
        "goal_km": [float(scenario.goal.x_km), float(scenario.goal.y_km)],
    }


def _radar_rows(scenario: Scenario, figures: PlanFigures, geo: Geodetic) -> list[dict[str, Any]]:
    """The radars with their geodetic position and the incoherent swarm's Pd = 0.5 range."""
    rows = []
    for i, r in enumerate(scenario.radars):
        pos = r.position_m
        rlat, rlon, ralt = geo.to_geodetic(pos[0], pos[1], pos[2])
        rows.append({
            "index": i, "name": r.name, "position_m": [float(p) for p in pos],
            "latitude": float(rlat), "longitude": float(rlon), "altitude": float(ralt),
            "tx_power_w": float(r.tx_power_w), "gain_db": float(r.gain_db), "bandwidth_hz": float(r.bandwidth_hz),
            "pfa": float(r.pfa), "pulses": int(r.pulses), "range_pd50_baseline_m": figures.radar_range_pd50_m[i],
        })
    return rows


def _trajectory(plan: Plan, paths: Sequence[Plan], scenario: Scenario, radar_rows: Sequence[Mapping[str, Any]],
                geo: Geodetic) -> dict[str, Any]:
    """The Map panel's GeoJSON: radars with their Pd 0.5 circle, the planned paths, start and goal."""
    features = []
    for row in radar_rows:
        features.append(_feature("Point", [row["longitude"], row["latitude"]],
                                 {"name": row["name"], "kind": "radar", "style": {"color": "#d62728"}}))
        r50 = row["range_pd50_baseline_m"]
        if r50:
            features.append(_feature("Polygon", [_circle_lonlat(geo, row["position_m"], r50)], {
                "name": f"{row['name']} Pd 0.5 (incoherent swarm)", "kind": "radar_range",
                "style": {"color": "#d62728", "weight": 1, "opacity": 0.6, "fillOpacity": 0.08},
            }))
    alt = float(scenario.swarm.altitude_m)
    colors = {"stealth": "#1f77b4", "baseline": "#ff7f0e"}
    for p in paths:
        pc = _centers_m(p)
        plat, plon, _ = geo.to_geodetic(pc[:, 0], pc[:, 1], np.full(len(pc), alt))
        coords = np.stack([np.atleast_1d(plon), np.atleast_1d(plat)], axis=-1).tolist()
        features.append(_feature("LineString", coords, {
            "name": f"planned path ({p.mode})", "kind": "path", "mode": p.mode,
            "length_km": _path_length_km(p),
            "style": {"color": colors.get(p.mode, "#2ca02c"), "weight": 3 if p is plan else 2},
        }))
    for name, pt in (("start", scenario.start), ("goal", scenario.goal)):
        slat, slon, _ = geo.to_geodetic(pt.x_km * 1e3, pt.y_km * 1e3, alt)
        features.append(_feature("Point", [float(slon), float(slat)], {"name": name, "kind": name}))
    return foxglove.geojson({"type": "FeatureCollection", "features": features})


def _grid_shape(scenario: Scenario) -> tuple[int, int]:
    cell_km = float(scenario.region.cell_size_km)
    return (int(math.ceil(scenario.region.width_km / cell_km - 1e-9)),
            int(math.ceil(scenario.region.height_km / cell_km - 1e-9)))


def _detection_map_messages(scenario: Scenario, maps: Mapping[str, np.ndarray], time_ns: int) -> list[LogMessage]:
    nx, ny = _grid_shape(scenario)
    out = []
    for mode, pd_map in maps.items():
        arr = np.asarray(pd_map, dtype=float).reshape(ny, nx)
        out.append(LogMessage(rs.PLAN_DETECTION_MAP, time_ns, {
            "timestamp": foxglove.timestamp(time_ns), "mode": str(mode), "nx": nx, "ny": ny,
            "cell_size_m": float(scenario.region.cell_size_km) * 1e3, "width_m": scenario.region.width_km * 1e3,
            "height_m": scenario.region.height_km * 1e3,
            "pd": [None if not math.isfinite(v) else v for v in arr.reshape(-1).tolist()],
        }))
    return out


def _planned_cell(k: int, c: PlannedCell, scenario: Scenario, figures: PlanFigures, lat_deg: float, lon_deg: float,
                  time_ns: int) -> dict[str, Any]:
    """One cell of the path: formation, phase bits, Pd and suppression, the tolerance it needs, sectors."""
    req = c.required_tolerance_m
    tol = float(scenario.swarm.tolerance_m)
    return {
        "timestamp": foxglove.timestamp(time_ns),
        "k": k, "ix": int(c.ix), "iy": int(c.iy),
        "center_m": [float(c.center_m[0]), float(c.center_m[1])],
        "latitude": float(lat_deg), "longitude": float(lon_deg),
        "offsets_m": c.offsets_m.tolist(),
        "phase_bits": [int(b) for b in c.phase_bits],
        "pd_stealth": float(c.pd_stealth),
        "pd_stealth_expected": float(c.pd_stealth_expected),
        "pd_baseline": float(c.pd_baseline),
        "pd_per_radar": [float(p) for p in c.pd_per_radar],
        "suppression_db": _finite_or_none(c.suppression_db),
        "peak_suppression_db": _finite_or_none(getattr(c, "peak_suppression_db", None)),
        "expected_suppression_db": _finite_or_none(c.expected_suppression_db),
        "required_tolerance_m": req if math.isfinite(req) else None,
        "tolerance_m": tol,
        "tolerance_sufficient": bool(req >= tol),
        "radars": [int(r) for r in c.radars],
        "sectors": [dataclasses.asdict(s) for s in figures.sectors[k]],
        "min_separation_m": figures.min_separation_m[k],
    }


def _convergence(plan: Plan, time_ns: int, aco_cost: float | None, dijkstra_cost: float | None) -> dict[str, Any]:
    """Ant colony convergence and its gap to the exact optimum."""
    aco, dij, gap = convergence_figures(plan.metrics or {}, plan.convergence)
    aco = aco_cost if aco_cost is not None else aco
    dij = dijkstra_cost if dijkstra_cost is not None else dij
    if aco_cost is not None or dijkstra_cost is not None:
        gap = (aco - dij) / dij * 100.0 if aco is not None and dij else None
    return {
        "timestamp": foxglove.timestamp(time_ns),
        "best_cost": [float(x) for x in plan.convergence],
        "iterations": len(plan.convergence),
        "aco_cost": _finite_or_none(aco), "dijkstra_cost": _finite_or_none(dij), "gap_percent": _finite_or_none(gap),
    }


def _plan_scene(radar_rows: Sequence[Mapping[str, Any]], centers_m: np.ndarray, alt_m: float,
                time_ns: int) -> dict[str, Any]:
    """The 3D panel: radars and the planned path in the world frame."""
    return foxglove.scene_update([
        foxglove.scene_entity(time_ns, rs.WORLD_FRAME, "radars", cylinders=[
            foxglove.cylinder((r["position_m"][0], r["position_m"][1], r["position_m"][2] / 2.0),
                              (500.0, 500.0, max(r["position_m"][2], 1.0) + 200.0), (0.84, 0.15, 0.16, 0.9))
            for r in radar_rows
        ], texts=[
            foxglove.text((r["position_m"][0], r["position_m"][1], r["position_m"][2] + 400.0), r["name"], 14.0)
            for r in radar_rows
        ]),
        foxglove.scene_entity(time_ns, rs.WORLD_FRAME, "planned_path", lines=[
            foxglove.line_strip([(x, y, alt_m) for x, y in centers_m.tolist()], 3.0, (0.12, 0.47, 0.71, 1.0))
        ]),
    ])


def _feature(kind: str, coordinates: Any, properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coordinates}, "properties": properties}


def _path_length_km(plan: Plan) -> float:
    c = _centers_m(plan)
    return float(np.hypot(*np.diff(c, axis=0).T).sum() / 1e3) if len(c) > 1 else 0.0


def _cell_times(plan: Plan, scenario: Scenario) -> list[float]:
    """Planned time of each cell centre at cruise speed along the path, s."""
    c = _centers_m(plan)
    if len(c) < 2:
        return [0.0] * len(c)
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
    return (d / float(scenario.swarm.cruise_speed_m_s)).tolist()


def convergence_figures(metrics: Mapping[str, Any], convergence: Sequence[float]) -> tuple:
    """``(aco_cost, dijkstra_cost, gap_percent)`` from a plan's metrics (None where absent).

    Reads the planner's ``cost`` / ``optimum_cost`` / ``aco_gap`` (a fraction), or sections
    ``{"aco": {"cost"}, "dijkstra": {"cost"}}``; the gap is computed from the costs when absent.
    """
    def number(v: Any) -> float | None:
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None

    def section(name: str) -> Mapping[str, Any]:
        v = metrics.get(name)
        return v if isinstance(v, Mapping) else {}

    aco = number(metrics.get("aco_cost", metrics.get("cost")))
    if aco is None:
        aco = number(section("aco").get("cost"))
    if aco is None and convergence:
        aco = number(convergence[-1])
    dij = number(metrics.get("dijkstra_cost", metrics.get("optimum_cost")))
    if dij is None:
        dij = number(section("dijkstra").get("cost"))
    gap = number(metrics.get("gap_percent"))
    if gap is None and number(metrics.get("aco_gap")) is not None:
        gap = number(metrics.get("aco_gap")) * 100.0
    if gap is None and aco is not None and dij:
        gap = (aco - dij) / dij * 100.0
    return aco, dij, gap


# --------------------------------------------------------------------------------------------
# The missions.


def mission_message(m: Mission, time_ns: int) -> dict[str, Any]:
    """The ``mavstealth.Mission`` message of a :class:`~mavstealth.model.mission_item.Mission`."""
    return {
        "timestamp": foxglove.timestamp(time_ns),
        "vehicle": m.name,
        "uav": int(m.uav),
        "sysid": int(m.sysid),
        "compid": int(m.compid),
        "autopilot": m.autopilot.value if isinstance(m.autopilot, enum.Enum) else str(m.autopilot),
        "home": [float(m.home_lat_deg), float(m.home_lon_deg), float(m.home_alt_m)],
        "items": [{
            "seq": int(i.seq), "command": int(i.command), "frame": int(i.frame), "current": int(i.current),
            "autocontinue": int(i.autocontinue), "param1": _finite_or_none(i.param1), "param2": _finite_or_none(i.param2),
            "param3": _finite_or_none(i.param3), "param4": _finite_or_none(i.param4), "x": int(i.x), "y": int(i.y),
            "z": _finite_or_none(i.z), "mission_type": int(i.mission_type),
        } for i in m.items],
        "leg_times_s": [float(x) for x in m.leg_times_s],
        "slots": [int(s) for s in m.slots],
        "segments": [{
            "cell": int(s.cell), "slot": int(s.slot), "entry_seq": int(s.entry_seq), "exit_seq": int(s.exit_seq),
            "t_entry_s": float(s.t_entry_s), "t_exit_s": float(s.t_exit_s),
        } for s in getattr(m, "segments", ())],
        "metadata": jsonable(dict(m.metadata or {})),
    }


def mission_messages(missions: Iterable[Mission], time_ns: int) -> list[LogMessage]:
    """One ``mavstealth.Mission`` message per UAV on ``/missions/<name>``."""
    return [LogMessage(rs.MISSIONS_PREFIX + m.name, time_ns, mission_message(m, time_ns)) for m in missions]


# --------------------------------------------------------------------------------------------
# The sim.


_FIX_FORMAT = ('{{"timestamp":{{"sec":{},"nsec":{}}},"frame_id":{},"latitude":{!r},"longitude":{!r},'
               '"altitude":{!r},"position_covariance":[0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0],'
               '"position_covariance_type":0}}')


def sim_track_messages(times_s, positions_m, *, tolerance_m: float, required_separation_m: float,
                       min_separation_m, separation_pair, epoch_ns: int, geo: Geodetic | None,
                       formation_error_m=None, cell=None, names: Sequence[str] | None = None,
                       rates: SimLogRates = SimLogRates(),
                       geodetic: Callable[[np.ndarray], Any] | None = None) -> list[LogMessage]:
    """The simulated flight over time, decimated to ``rates`` (all samples at once; see
    :class:`SimTrackStream` for the same messages built as the sim runs).

    Parameters
    ----------
    times_s : (T,) array
        Sim time of each sample from the synchronized start, s (increasing).
    positions_m : (T, N, 3) array
        ENU positions of the N UAVs, m.
    tolerance_m, required_separation_m : float
        Limits drawn next to the errors and distances.
    min_separation_m : (T,) array
        Smallest inter-UAV distance at each sample.
    separation_pair : (T, 2) int array or None
        The UAVs at that distance (None: ``(0, 0)``).
    epoch_ns : int
        Wall time of ``t_s = 0``.
    geo : Geodetic or None
        The scenario's plan plane (the world frame); needed unless ``geodetic`` is given.
    formation_error_m : (T, N) array, optional
        Per-UAV formation error (NaN outside held segments); omitted: not logged.
    cell : (T,) int array, optional
        Planned cell held at each sample, -1 in transitions.
    names : sequence of str, optional
        Vehicle names (``uav-01`` ...), default from the UAV index.
    geodetic : callable, optional
        ENU (..., 3) -> ``(lat_deg, lon_deg, alt_m)`` of the frame ``positions_m`` are in (the
        sim's own); default: the plan plane (``geo``).

    Returns
    -------
    list of LogMessage : the per-UAV fixes, the frame transform, formation error, separation
    and (at the scene period) the swarm scene of every logged sample.
    """
    stream = SimTrackStream(tolerance_m=tolerance_m, required_separation_m=required_separation_m,
                            epoch_ns=epoch_ns, geo=geo, names=names, rates=rates, geodetic=geodetic)
    return stream.add(times_s, positions_m, min_separation_m, separation_pair, formation_error_m, cell) + stream.finish()


class SimTrackStream:
    """The messages of :func:`sim_track_messages`, built batch by batch as the sim runs.

    Feed the samples in order with :meth:`add` (any split gives the same messages as one call
    with all of them), then call :meth:`finish`. The last sample fed is held back until the next
    :meth:`add` or :meth:`finish`, since the decimation always logs the flight's last sample.
    The parameters are :func:`sim_track_messages`'s; ``names`` default to ``uav-01`` ...
    """

    def __init__(self, *, tolerance_m: float, required_separation_m: float, epoch_ns: int, geo: Geodetic | None,
                 names: Sequence[str] | None = None, rates: SimLogRates = SimLogRates(),
                 geodetic: Callable[[np.ndarray], Any] | None = None):
        if geodetic is None and geo is None:
            raise ValueError("the sim track needs the scenario's plan plane (geo) or the frame's geodetic conversion")
        self.tolerance_m = float(tolerance_m)
        self.required_separation_m = float(required_separation_m)
        self.epoch_ns = int(epoch_ns)
        self.geo = geo
        self.geodetic = geodetic
        self.rates = rates
        self.names = None if names is None else list(names)
        self._t0: float | None = None
        self._last_slot: dict[float, int] = {}  # period -> slot of the last sample processed
        self._held: tuple | None = None  # the last sample fed: (t, pos, sep, pair, err, cell), each with length 1
        self._window: tuple | None = None  # (sep, pair, err, cells) since the last logged track sample
        self._finished = False

    def add(self, times_s, positions_m, min_separation_m, separation_pair=None, formation_error_m=None,
            cell=None) -> list[LogMessage]:
        """Messages of the samples fed so far, all but the last one; shapes as :func:`sim_track_messages`'s."""
        if self._finished:
            raise RuntimeError("SimTrackStream.add after finish")
        t = np.asarray(times_s, dtype=float).reshape(-1)
        pos = np.asarray(positions_m, dtype=float)
        if pos.ndim != 3 or pos.shape[0] != t.shape[0] or pos.shape[2] != 3:
            raise ValueError(f"positions_m has shape {pos.shape}: must be (T, N, 3) with T = {t.shape[0]}")
        if not (np.all(np.isfinite(pos))):
            raise ValueError("positions_m holds NaN or infinite values")
        if t.size == 0:
            return []
        n_uav = pos.shape[1]
        if self.names is None:
            self.names = [f"uav-{i + 1:02d}" for i in range(n_uav)]
        err = None if formation_error_m is None else np.asarray(formation_error_m, dtype=float).reshape(t.shape[0], n_uav)
        cells = None if cell is None else np.asarray(cell, dtype=np.int64).reshape(-1)
        sep = np.asarray(min_separation_m, dtype=float).reshape(-1)
        pair = (np.zeros((t.shape[0], 2), dtype=np.int64) if separation_pair is None
                else np.asarray(separation_pair, dtype=np.int64).reshape(-1, 2))
        batch = (t, pos, sep, pair, err, cells)
        if self._held is not None:
            batch = tuple(None if a is None else np.concatenate([h, a]) for h, a in zip(self._held, batch))
        self._held = tuple(None if a is None else a[-1:] for a in batch)
        return self._process(tuple(None if a is None else a[:-1] for a in batch), final=False)

    def finish(self) -> list[LogMessage]:
        """The messages of the last sample (always logged); the stream takes no more samples."""
        if self._finished:
            return []
        self._finished = True
        held, self._held = self._held, None
        return [] if held is None else self._process(held, final=True)

    def _slots_start(self, t: np.ndarray, period_s: float, final: bool) -> np.ndarray:
        """Indices of ``t`` that start a decimation slot (as :func:`_decimate` over the whole flight)."""
        slots = np.floor((t - self._t0) / period_s + 1e-9).astype(np.int64)
        prev = self._last_slot.get(period_s)
        first = np.concatenate([[prev is None or slots[0] != prev], slots[1:] != slots[:-1]])
        self._last_slot[period_s] = int(slots[-1])
        if final:
            first[-1] = True
        return np.flatnonzero(first)

    def _process(self, batch: tuple, final: bool) -> list[LogMessage]:
        t, pos, sep, pair, err, cells = batch
        if t.size == 0:
            return []
        if self._t0 is None:
            self._t0 = float(t[0])
        rates = self.rates
        out = _fix_messages(t, pos, self._slots_start(t, rates.fix_period_s, final), self.names, self.epoch_ns,
                            self.geo, self.geodetic)
        idx = self._slots_start(t, rates.track_period_s, final)
        scene_idx = set(self._slots_start(t, rates.scene_period_s, final).tolist())
        # The swarm frame sits at the centroid in the world frame of /plan/scene (the plan plane);
        # positions given in another frame (the sim's) are brought there through geodetic.
        centroids = pos[idx].mean(axis=1)
        if self.geodetic is not None and self.geo is not None and idx.size:
            c_lat, c_lon, c_alt = self.geodetic(centroids)
            centroids = self.geo.from_geodetic(c_lat, c_lon, c_alt)
        # the samples since the last logged one (earlier batches) come first in each window
        offset = len(self._window[0]) if self._window is not None else 0
        sep_w, pair_w, err_w, cells_w = (a if self._window is None or a is None else np.concatenate([w, a])
                                         for w, a in zip(self._window or (None,) * 4, (sep, pair, err, cells)))
        start = 0
        for j, i in enumerate(idx.tolist()):
            ti = self.epoch_ns + int(round(t[i] * 1e9))
            lo, hi = start, offset + i + 1
            start = hi
            centroid = pos[i].mean(axis=0)
            out.append(LogMessage(rs.SIM_TF, ti, foxglove.frame_transform(ti, rs.WORLD_FRAME, rs.SWARM_FRAME,
                                                                          centroids[j])))
            w_err = None if err_w is None else _window_max(err_w[lo:hi])
            if w_err is not None and np.any(np.isfinite(w_err)):
                out.append(LogMessage(rs.SIM_FORMATION_ERROR, ti, _formation_error(
                    ti, float(t[i]), _window_cell(cells_w, lo, hi), w_err, self.tolerance_m)))
            wsep = sep_w[lo:hi]
            js = lo + int(np.nanargmin(wsep)) if np.any(np.isfinite(wsep)) else offset + i
            if math.isfinite(sep_w[js]):
                out.append(LogMessage(rs.SIM_SEPARATION, ti, {
                    "timestamp": foxglove.timestamp(ti), "t_s": float(t[i]), "min_m": float(sep_w[js]),
                    "pair": [int(pair_w[js, 0]), int(pair_w[js, 1])], "required_m": self.required_separation_m,
                    "ok": bool(sep_w[js] >= self.required_separation_m),
                }))
            if i in scene_idx:
                out.append(LogMessage(rs.SIM_SWARM, ti, _swarm_scene(ti, pos[i] - centroid, w_err, self.tolerance_m)))
        # the samples after the last logged one open the next window
        self._window = (None if start >= len(sep_w)
                        else tuple(None if a is None else a[start:] for a in (sep_w, pair_w, err_w, cells_w)))
        return out


def _fix_messages(t: np.ndarray, pos: np.ndarray, fix_idx: np.ndarray, names: Sequence[str], epoch_ns: int,
                  geo: Geodetic | None, geodetic: Callable[[np.ndarray], Any] | None) -> list[LogMessage]:
    """A ``foxglove.LocationFix`` per UAV at the samples ``fix_idx``, formatted directly (the hot
    path of a long flight; the repr of a finite float is valid JSON)."""
    if fix_idx.size == 0:
        return []
    fix_ids = [json.dumps(nm) for nm in names]
    if geodetic is None:
        lat, lon, alt = geo.to_geodetic(pos[fix_idx, :, 0], pos[fix_idx, :, 1], pos[fix_idx, :, 2])
    else:
        lat, lon, alt = geodetic(pos[fix_idx])
    lat, lon, alt = np.asarray(lat), np.asarray(lon), np.asarray(alt)
    out = []
    for j, i in enumerate(fix_idx.tolist()):
        ti = epoch_ns + int(round(t[i] * 1e9))
        sec, nsec = divmod(ti, foxglove.NS_PER_S)
        for u in range(pos.shape[1]):
            out.append(LogMessage(rs.SIM_FIX_PREFIX + names[u], ti, _FIX_FORMAT.format(
                sec, nsec, fix_ids[u], float(lat[j, u]), float(lon[j, u]), float(alt[j, u])).encode("ascii")))
    return out


def _window_max(win: np.ndarray) -> np.ndarray:
    """Per-UAV maximum of a window of formation errors (T, N); NaN for a UAV never held in it."""
    with np.errstate(all="ignore"):
        held = ~np.all(np.isnan(win), axis=0)
        return np.where(held, np.nanmax(np.where(np.isnan(win), -np.inf, win), axis=0), np.nan)


def _formation_error(ti: int, t_s: float, cell: int, w_err: np.ndarray, tolerance_m: float) -> dict[str, Any]:
    e = w_err[np.isfinite(w_err)]
    return {
        "timestamp": foxglove.timestamp(ti), "t_s": t_s,
        "cell": cell,
        "error_m": [float(x) if math.isfinite(x) else 0.0 for x in w_err.tolist()],
        "max_m": float(e.max()), "rms_m": float(np.sqrt(np.mean(e**2))),
        "tolerance_m": float(tolerance_m), "over_tolerance": int(np.sum(e > tolerance_m)),
    }


def _swarm_scene(ti: int, rel_m: np.ndarray, err: np.ndarray | None, tolerance_m: float) -> dict[str, Any]:
    spheres = []
    for u in range(rel_m.shape[0]):
        bad = err is not None and math.isfinite(err[u]) and err[u] > tolerance_m
        rgba = (0.84, 0.15, 0.16, 1.0) if bad else (0.17, 0.63, 0.17, 1.0)
        spheres.append(foxglove.sphere(rel_m[u], 1.0, rgba))
    return foxglove.scene_update([
        foxglove.scene_entity(ti, rs.SWARM_FRAME, "swarm", frame_locked=True, spheres=spheres,
                              metadata={"uavs": str(rel_m.shape[0]), "tolerance_m": f"{tolerance_m:g}"}),
    ])


_LOGGED_KIND = {"formation": "tolerance", "window": "window", "separation": "separation"}


def violation_text(v: Violation) -> str:
    """The line that says what went wrong (``/sim/violations.text`` and the ``/log`` warning)."""
    where = f"cell {v.cell}" if v.cell >= 0 else "transition"
    if v.kind == "separation":
        return f"separation violation at t = {v.t_max_s:.1f} s: {v.detail} (required {v.limit_m:g} m)"
    if v.kind == "window":
        return f"window violation, {where}: {v.detail}"
    value_m = float(v.size_m) if math.isfinite(v.size_m) else 0.0
    return (f"tolerance violation, {where}, UAV {v.uav}: {value_m * 1e3:.1f} mm over {v.t_start_s:.1f}-"
            f"{v.t_end_s:.1f} s (tolerance {v.limit_m * 1e3:.1f} mm)")


def violation_messages(violations: Iterable[Violation], *, epoch_ns: int, limit: int = 10000) -> list[LogMessage]:
    """``/sim/violations`` messages at the worst step (and a warning line on ``/log`` for the first 20).

    The logged ``kind`` of a formation violation is ``tolerance``; the logged ``uavs`` of a
    separation violation are the pair's UAV numbers (1-based, as in its text), those of a
    formation violation its UAV index (0-based), as the log has always had them.
    """
    out = []
    for n, v in enumerate(violations):
        if n >= limit:
            break
        ti = epoch_ns + int(round(v.t_max_s * 1e9))
        text = violation_text(v)
        uavs = [u + 1 for u in v.uavs] if v.kind == "separation" else [int(u) for u in v.uavs]
        out.append(LogMessage(rs.SIM_VIOLATIONS, ti, {
            "timestamp": foxglove.timestamp(ti), "t_s": float(v.t_max_s), "kind": _LOGGED_KIND.get(v.kind, "tolerance"),
            "cell": int(v.cell), "uavs": uavs, "value_m": float(v.size_m) if math.isfinite(v.size_m) else 0.0,
            "limit_m": float(v.limit_m), "text": text,
        }))
        if n < 20:
            out.append(log_line(LogLevel.WARNING, text, ti, name="sim"))
    return out


def cell_check_messages(checks: Iterable[CellCheck], *, tolerance_m: float, epoch_ns: int) -> list[LogMessage]:
    """``/sim/cells``: planned against achieved, one message per plan cell at the time it was left
    (``epoch_ns`` when its window never closed)."""
    out = []
    for c in checks:
        t_s = float(c.t_close_s) if c.t_close_s is not None and math.isfinite(c.t_close_s) else 0.0
        ti = epoch_ns + int(round(t_s * 1e9))
        max_m = float(c.max_m)
        out.append(LogMessage(rs.SIM_CELLS, ti, {
            "timestamp": foxglove.timestamp(ti), "k": int(c.cell), "ix": int(c.ix), "iy": int(c.iy),
            "pd_planned": float(c.pd_planned), "pd_planned_expected": float(c.pd_planned_expected),
            "pd_achieved": float(c.pd_achieved_max), "pd_baseline": float(c.pd_baseline),
            "max_error_m": _finite_or_none(max_m), "rms_error_m": _finite_or_none(c.rms_m),
            "tolerance_m": float(tolerance_m), "tolerance_ok": bool(max_m <= tolerance_m),
            "min_separation_m": _finite_or_none(c.min_separation_m),
        }))
    return out


def check_summary(r: Any) -> SimSummary:
    """The :class:`SimSummary` of a :class:`~sim.core.checks.CheckReport` (the sim's flight or a flown log's)."""
    d = r.to_dict(max_violations=0)
    rms = [c.rms_m for c in r.cells if c.rms_error_m and math.isfinite(c.rms_m)]
    return SimSummary(passed=bool(d["passed"]), tolerance_ok=bool(r.formation_ok), separation_ok=bool(r.separation_ok),
                      tolerance_m=float(r.tolerance_m), max_error_m=float(r.max_error_m),
                      rms_error_m=float(np.sqrt(np.mean(np.square(rms)))) if rms else float("nan"),
                      required_separation_m=float(r.required_separation_m),
                      min_separation_m=float(r.min_separation_m), violations=len(r.violations),
                      duration_s=float(r.t_end_s), pd_planned_max=d.get("max_pd_planned"),
                      pd_achieved_max=d.get("max_pd_achieved"), exit_status=int(r.status),
                      settings={"rate_hz": r.rate_hz, "disturbance": r.disturbance, "seed": r.seed,
                                "completed": r.completed, "wall_s": r.wall_s, "steps": r.steps})


def check_messages(r: Any, *, epoch_ns: int, time_ns: int) -> list[LogMessage]:
    """A check's violations, planned against achieved per cell, and its summary (the sim topics)."""
    return (violation_messages(r.violations, epoch_ns=epoch_ns)
            + cell_check_messages(r.cells, tolerance_m=r.tolerance_m, epoch_ns=epoch_ns)
            + [sim_summary_message(check_summary(r), time_ns)])


def sim_summary_message(s: SimSummary, time_ns: int) -> LogMessage:
    return LogMessage(rs.SIM_SUMMARY, time_ns, {
        "timestamp": foxglove.timestamp(time_ns), "passed": bool(s.passed), "tolerance_ok": bool(s.tolerance_ok),
        "separation_ok": bool(s.separation_ok), "tolerance_m": float(s.tolerance_m),
        "max_error_m": _finite_or_none(s.max_error_m), "rms_error_m": _finite_or_none(s.rms_error_m),
        "required_separation_m": float(s.required_separation_m), "min_separation_m": _finite_or_none(s.min_separation_m),
        "violations": int(s.violations), "duration_s": float(s.duration_s),
        "pd_planned_max": _finite_or_none(s.pd_planned_max), "pd_achieved_max": _finite_or_none(s.pd_achieved_max),
        "exit_status": int(s.exit_status), "settings": jsonable(dict(s.settings)),
    })


def _window_cell(cells: np.ndarray | None, lo: int, hi: int) -> int:
    """The last held cell (>= 0) among samples ``lo:hi``, -1 when none is held."""
    if cells is None:
        return -1
    held = cells[lo:hi][cells[lo:hi] >= 0]
    return int(held[-1]) if held.size else -1


def _decimate(t: np.ndarray, period_s: float) -> np.ndarray:
    """Indices of the samples at least ``period_s`` apart, always including the last one."""
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    slots = np.floor((t - t[0]) / period_s + 1e-9).astype(np.int64)
    first = np.flatnonzero(np.concatenate([[True], slots[1:] != slots[:-1]]))
    if first[-1] != t.size - 1:
        first = np.concatenate([first, [t.size - 1]])
    return first


# --------------------------------------------------------------------------------------------
# MAVLink and the upload.


def frame_message(rec: FrameRecord) -> LogMessage:
    """One MAVLink frame on ``/mavlink/<vehicle>`` at its wire time."""
    return LogMessage(rs.MAVLINK_PREFIX + _topic_safe(rec.vehicle), rec.time_ns, {
        "timestamp": foxglove.timestamp(rec.time_ns),
        "direction": rec.direction.value,
        "vehicle": rec.vehicle,
        "msg_name": rec.msg_name,
        "msg_id": int(rec.msg_id),
        "src_system": int(rec.src_system),
        "src_component": int(rec.src_component),
        "length": len(rec.raw),
        "raw_base64": base64.b64encode(bytes(rec.raw)).decode("ascii"),
        "fields": jsonable(rec.fields),
    })


def upload_messages(results: Iterable[UploadResult], *, target: str, backend: str, seconds: float, frames: int,
                    time_ns: int) -> list[LogMessage]:
    """Per-vehicle results and the swarm summary (``frames``: MAVLink frames logged so far)."""
    rows = list(results)
    out = [LogMessage(rs.UPLOAD_RESULTS, time_ns, {
        "timestamp": foxglove.timestamp(time_ns), "vehicle": r.vehicle, "endpoint": r.endpoint,
        "sysid": int(r.sysid), "items": int(r.items), "retries": int(r.retries),
        "seconds": float(r.seconds), "verified": bool(r.verified), "ok": bool(r.ok), "error": r.error,
    }) for r in rows]
    ok = sum(bool(r.ok) for r in rows)
    out.append(LogMessage(rs.UPLOAD_SUMMARY, time_ns, {
        "timestamp": foxglove.timestamp(time_ns), "target": target, "backend": backend, "vehicles": len(rows),
        "ok": ok, "failed": len(rows) - ok, "seconds": float(seconds), "frames": int(frames),
    }))
    return out


def _topic_safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)) or "unknown"


__all__ = [
    "Geodetic", "LogMessage", "MetadataRecord", "PlanFigures", "RadarSpan", "SimLogRates", "SimSummary",
    "UploadResult", "cell_check_messages", "dependency_versions", "dumps", "frame_message", "jsonable",
    "log_line", "mission_message", "mission_messages", "plan_messages", "run_metadata", "scenario_to_dict",
    "SimTrackStream", "sim_summary_message", "sim_track_messages", "upload_messages", "violation_messages", "violation_text",
]
