"""The run log: one MCAP file per run that tells the whole story, drawn by Foxglove as is.

:class:`RunLog` writes ``run.mcap`` with the official ``mcap`` library (zstd chunks, JSON
messages with ``jsonschema`` schemas, topics in :mod:`mavstealth.runlog.schemas`):

* metadata records: the run (tool, version, command line, seed, start time), the Python and
  dependency versions, the scenario (file verbatim and parsed), and the end of the run;
* the plan: trajectory (``foxglove.GeoJSON`` and ``foxglove.LocationFix``), radars, detection
  maps, one message per planned cell (formation offsets, phase bits, sectors, planned and
  expected suppression, the tolerance it needs), ant colony convergence and the Dijkstra gap;
* the missions: every UAV's item list;
* the sim: per-UAV ``foxglove.LocationFix`` tracks, a ``foxglove.SceneUpdate`` of the swarm
  around its centroid (frame ``swarm``, moved by ``foxglove.FrameTransform``) and of the radars,
  formation error per UAV, separation, violations, planned vs achieved Pd per cell;
* MAVLink: every frame sent or received, raw bytes (base64) and decoded fields, per vehicle, at
  the time it crossed the wire (:meth:`RunLog.frame_sink` hands a thread-safe ``FrameSink`` to
  the links);
* ``/log``: ``foxglove.Log`` lines (progress, warnings, the error that ended a failed run).

Crash safety: a background thread finishes the chunk in progress every ``flush_interval_s``
(``Writer.flush``), so a run killed with SIGKILL loses at most that much; used as a context
manager, the log is finished in ``finally`` (end record, summary, footer) whatever happens.
A file whose summary is missing is still read by :mod:`mavstealth.runlog.review`.

Times: ``log_time`` is wall-clock ns (``time.time_ns``) for plan, missions, MAVLink and logs;
sim messages are placed at ``sim_epoch_ns + t_s`` (the sim's time from the synchronized start,
``sim_epoch_ns`` the wall time the sim began unless given).
"""

from __future__ import annotations

import base64
import collections
import dataclasses
import enum
import json
import math
import os
import platform
import threading
import time
import traceback
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from mavstealth import __version__
from mavstealth.runlog import foxglove
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.foxglove import LogLevel
from mavstealth.model.frame_record import FrameRecord, FrameSink

FRAME_DRAIN_PERIOD_S = 0.2  # how often the background thread writes queued MAVLink frames
DEPENDENCIES = ("numpy", "scipy", "pymap3d", "rich", "matplotlib", "pymavlink", "mavsdk", "mcap", "zstandard")


class RunStatus(enum.Enum):
    """How a run ended (the ``status`` of the ``mavstealth.end`` metadata record)."""

    OK = "ok"  # finished, every check passed
    FAILED = "failed"  # finished, but a check failed (tolerance, separation, upload)
    ERROR = "error"  # an exception ended the run
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM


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
class CellCheck:
    """Planned against achieved in one planned cell (what ``/sim/cells`` carries)."""

    k: int
    ix: int
    iy: int
    pd_planned: float
    pd_planned_expected: float
    pd_achieved: float
    pd_baseline: float
    max_error_m: float
    rms_error_m: float
    tolerance_m: float
    min_separation_m: float | None = None
    t_s: float = 0.0  # sim time the cell was left (log time of the message)


@dataclass(frozen=True)
class Violation:
    t_s: float
    kind: str  # "tolerance" or "separation"
    cell: int
    uavs: tuple[int, ...]
    value_m: float
    limit_m: float
    text: str = ""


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


def scenario_to_dict(scenario: Any) -> Any:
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
    def of(cls, scenario: Any) -> "Geodetic":
        o = scenario.origin
        return cls(o.lat_deg, o.lon_deg, o.alt_m)

    def to_geodetic(self, east_m, north_m, up_m):
        """``(lat_deg, lon_deg, alt_m)`` arrays for plan-plane coordinates (broadcast).

        As the missions do (:func:`mavstealth.physics.geodesy.reference_to_geodetic`): latitude and
        longitude of the foot of the ellipsoid normal, altitude = origin altitude + up.
        """
        from mavstealth.physics.geodesy import reference_to_geodetic

        east, north, up = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float),
                                              np.asarray(up_m, float))
        lat, lon = reference_to_geodetic(east, north, self.lat0_deg, self.lon0_deg)
        return lat, lon, self.alt0_m + up

    def from_geodetic(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        """Inverse of :meth:`to_geodetic`: plan-plane ``(..., 3)`` east, north, up of geodetic points.

        The foot of the ellipsoid normal is found by fixed-point iteration on its height (the
        tangent-plane point's ``up`` goes to 0); four iterations reach well under a millimetre
        at 300 km from the origin.
        """
        import pymap3d

        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        h = np.zeros_like(lat)
        for _ in range(4):
            e, n, u = pymap3d.geodetic2enu(lat, lon, h, self.lat0_deg, self.lon0_deg, 0.0)
            h = h - np.asarray(u)
        return np.stack([np.asarray(e), np.asarray(n), np.asarray(alt_m, dtype=float) - self.alt0_m], axis=-1)


def _circle_lonlat(geo: Geodetic, center_m: Sequence[float], radius_m: float, points: int = 72) -> list[list[float]]:
    a = np.linspace(0.0, 2.0 * np.pi, points + 1)
    lat, lon, _ = geo.to_geodetic(center_m[0] + radius_m * np.cos(a), center_m[1] + radius_m * np.sin(a), 0.0)
    ring = np.stack([lon, lat], axis=-1)
    ring[-1] = ring[0]  # close the ring exactly
    return ring.tolist()


# --------------------------------------------------------------------------------------------
# The writer.


class RunLog:
    """Writer of one run's MCAP log.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create (its directory is created).
    chunk_size_bytes : int
        Uncompressed chunk size before a chunk is compressed (zstd) and written.
    flush_interval_s : float or None
        The chunk in progress is written at least this often (bounded loss on SIGKILL);
        ``None`` disables the background flush.
    clock_ns : callable
        Wall clock in ns (``time.time_ns``); tests pass their own.

    Use it as a context manager (``with RunLog(path) as log:``); ``__exit__`` finishes the file
    and records how the run ended. All methods are thread-safe.
    """

    def __init__(self, path: str | Path, *, chunk_size_bytes: int = 1 << 20, flush_interval_s: float | None = 1.0,
                 clock_ns: Callable[[], int] = time.time_ns, compression: CompressionType = CompressionType.ZSTD):
        self.path = Path(path)
        self._clock_ns = clock_ns
        self._lock = threading.RLock()
        self._stream = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._chunk_size = int(chunk_size_bytes)
        self._compression = compression
        self._flush_interval_s = flush_interval_s
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        self._dirty = False
        self._closed = False
        # MAVLink frames queue here and are written by the background thread: a link's hot
        # path never waits for the writer's lock (held while a chunk is compressed).
        self._frames: collections.deque[FrameRecord] = collections.deque()
        self.geo: Geodetic | None = None
        self.start_time_ns: int | None = None
        self.message_count = 0
        self.frame_count = 0
        self.dropped_frames = 0
        self.status: RunStatus | None = None
        self.exit_code: int | None = None

    # ---- life cycle ------------------------------------------------------------------------

    def open(self) -> "RunLog":
        with self._lock:
            if self._writer is not None:
                return self
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = open(self.path, "wb")
            self._writer = Writer(self._stream, chunk_size=self._chunk_size, compression=self._compression)
            self._writer.start(profile=rs.RUNLOG_PROFILE, library=f"mavstealth {__version__}")
            self._stream.flush()
            self.start_time_ns = self._clock_ns()
        if self._flush_interval_s:
            self._flusher = threading.Thread(target=self._flush_loop, name="runlog-flush", daemon=True)
            self._flusher.start()
        return self

    def __enter__(self) -> "RunLog":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            status = self.status or RunStatus.OK
            error = ""
        elif issubclass(exc_type, KeyboardInterrupt):
            status, error = RunStatus.INTERRUPTED, "interrupted (KeyboardInterrupt or SIGTERM)"
        else:
            status = RunStatus.ERROR
            error = f"{exc_type.__name__}: {exc}"
            try:
                self.log(LogLevel.FATAL, "".join(traceback.format_exception(exc_type, exc, tb)))
            except Exception:  # the log must still be finished below
                pass
        self.close(status, error=error)
        return False

    def close(self, status: RunStatus | None = None, *, exit_code: int | None = None, error: str = "") -> None:
        """Write the end record, the summary and the footer, and close the file (idempotent)."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            if not self._closed and self._writer is not None:
                self._drain_frames()
            if self._closed or self._writer is None:
                self._closed = True
                return
            status = status or self.status or RunStatus.OK
            if exit_code is None:
                exit_code = self.exit_code if self.exit_code is not None else (0 if status is RunStatus.OK else 1)
            try:
                end_ns = self._clock_ns()
                self._writer.add_metadata(rs.META_END, {
                    "status": status.value,
                    "exit_code": str(exit_code),
                    "error": error,
                    "end_time_ns": str(end_ns),
                    "duration_s": f"{(end_ns - (self.start_time_ns or end_ns)) / 1e9:.3f}",
                    "messages": str(self.message_count),
                    "mavlink_frames": str(self.frame_count),
                    "dropped_frames": str(self.dropped_frames),
                })
                self._writer.finish()
            finally:
                self._closed = True
                try:
                    self._stream.flush()
                    os.fsync(self._stream.fileno())
                finally:
                    self._stream.close()

    def set_outcome(self, status: RunStatus, exit_code: int) -> None:
        """What ``close`` records when the context ends without an exception."""
        self.status = status
        self.exit_code = exit_code

    def flush(self) -> None:
        """Write the queued frames and the chunk in progress now (the background thread's job)."""
        with self._lock:
            if self._writer is not None and not self._closed:
                self._drain_frames()
            if self._writer is not None and not self._closed and self._dirty:
                self._writer.flush()
                self._dirty = False

    def _flush_loop(self) -> None:
        period_s = min(self._flush_interval_s, FRAME_DRAIN_PERIOD_S)
        waited_s = 0.0
        while not self._stop.wait(period_s):
            waited_s += period_s
            try:
                if waited_s >= self._flush_interval_s:
                    waited_s = 0.0
                    self.flush()
                else:
                    with self._lock:
                        if self._writer is not None and not self._closed:
                            self._drain_frames()
            except Exception:  # a failing disk shows up in the main thread's writes
                return

    def _drain_frames(self) -> None:
        """Write every queued frame (caller holds the lock)."""
        while self._frames:
            rec = self._frames.popleft()
            try:
                self.log_frame(rec)
            except Exception:
                self.dropped_frames += 1

    @property
    def closed(self) -> bool:
        return self._closed

    # ---- low level ---------------------------------------------------------------------------

    def now_ns(self) -> int:
        return self._clock_ns()

    def _channel(self, topic: str, schema_name: str | None = None) -> int:
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        schema_name = schema_name or rs.schema_for_topic(topic)
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(schema_name, "jsonschema", rs.schema_bytes(schema_name))
            self._schema_ids[schema_name] = sid
        cid = self._writer.register_channel(topic, "json", sid)
        self._channel_ids[topic] = cid
        return cid

    def write(self, topic: str, message: Any, log_time_ns: int | None = None, *,
              publish_time_ns: int | None = None) -> None:
        """Add one JSON message to ``topic`` (its schema from :func:`runlog_schemas.schema_for_topic`)."""
        data = dumps(message)
        with self._lock:
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            t = self._clock_ns() if log_time_ns is None else int(log_time_ns)
            self._writer.add_message(self._channel(topic), log_time=t, data=data,
                                     publish_time=t if publish_time_ns is None else int(publish_time_ns))
            self.message_count += 1
            self._dirty = True

    def write_json_bytes(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Add a message already encoded as JSON (hot paths that format their own text)."""
        with self._lock:
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            self._writer.add_message(self._channel(topic), log_time=int(log_time_ns), data=data,
                                     publish_time=int(log_time_ns))
            self.message_count += 1
            self._dirty = True

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """An MCAP metadata record; values are stored as strings (JSON for non-strings)."""
        data = {str(k): v if isinstance(v, str) else dumps(v).decode("utf-8") for k, v in values.items()}
        with self._lock:
            if self._writer is None or self._closed:
                raise RuntimeError(f"run log {self.path} is not open")
            self._writer.add_metadata(name, data)
            self._dirty = True

    def log(self, level: LogLevel, message: str, *, time_ns: int | None = None, name: str = "mavstealth") -> None:
        """A ``foxglove.Log`` line on ``/log``."""
        t = self._clock_ns() if time_ns is None else int(time_ns)
        self.write(rs.LOG, foxglove.log(t, level, message, name=name), t)

    # ---- metadata ------------------------------------------------------------------------------

    def write_run_metadata(self, *, command: str, argv: Sequence[str], seed: int | None = None,
                           scenario: Any = None, scenario_path: str | Path | None = None,
                           scenario_text: str | None = None, extra: Mapping[str, Any] | None = None) -> None:
        """The run, versions and scenario metadata records (call once, right after opening)."""
        start = self.start_time_ns or self._clock_ns()
        run = {
            "tool": "mavstealth",
            "version": __version__,
            "log_format_version": rs.RUNLOG_VERSION,
            "command": command,
            "argv": list(argv),
            "command_line": " ".join(_shell_quote(a) for a in argv),
            "seed": "" if seed is None else str(seed),
            "start_time_ns": str(start),
            "start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(start / 1e9)),
            "cwd": os.getcwd(),
            "pid": str(os.getpid()),
        }
        run.update(extra or {})
        self.add_metadata(rs.META_RUN, run)
        self.add_metadata(rs.META_VERSIONS, dependency_versions())
        if scenario is not None or scenario_text is not None:
            if scenario_text is None and scenario_path is not None:
                scenario_text = Path(scenario_path).read_text(encoding="utf-8")
            self.add_metadata(rs.META_SCENARIO, {
                "path": "" if scenario_path is None else str(scenario_path),
                "name": getattr(scenario, "name", ""),
                "toml": scenario_text or "",
                "parsed_json": scenario_to_dict(scenario) if scenario is not None else {},
            })
        if scenario is not None:
            self.geo = Geodetic.of(scenario)

    def _geo(self, scenario: Any = None) -> Geodetic:
        if scenario is not None and self.geo is None:
            self.geo = Geodetic.of(scenario)
        if self.geo is None:
            raise RuntimeError("the run log needs the scenario origin: call write_run_metadata(scenario=...) first")
        return self.geo

    # ---- plan ----------------------------------------------------------------------------------

    def log_plan(self, plan: Any, scenario: Any, *, alternatives: Sequence[Any] = (),
                 detection_maps: Mapping[str, np.ndarray] | None = None, grid: Any = None,
                 threat: Any = None, cell_times_s: Sequence[float] | None = None,
                 dijkstra_cost: float | None = None, aco_cost: float | None = None,
                 time_ns: int | None = None) -> None:
        """Everything about the plan.

        Parameters
        ----------
        plan : mavstealth.model.plan.Plan
            The plan the missions are generated from.
        scenario : mavstealth.model.scenario.Scenario
        alternatives : sequence of Plan
            Other plans of the same scenario (e.g. the baseline one): drawn, not detailed.
        detection_maps : mapping of str to (ny, nx) arrays
            Per-cell combined Pd over the grid by mode (``baseline``, ``stealth`` ...).
        grid : mavstealth.planning.grid.Grid, optional
            Used for the region size and cell extents (otherwise derived from the scenario).
        threat : mavstealth.physics.threat.ThreatMap, optional
            Spans of every grid cell (node order); computed for the path cells when absent.
        cell_times_s : sequence of float, optional
            Planned time of each path cell from the synchronized start (LocationFix timestamps).
        dijkstra_cost, aco_cost : float, optional
            Override the costs found in ``plan.metrics``.
        """
        geo = self._geo(scenario)
        t0 = self._clock_ns() if time_ns is None else int(time_ns)
        tol = float(scenario.swarm.tolerance_m)
        cell_km = float(scenario.region.cell_size_km)
        cells = list(plan.cells)
        centers = np.array([c.center_m for c in cells], dtype=float).reshape(-1, 2)
        alt = float(scenario.swarm.altitude_m)
        lat, lon, h = geo.to_geodetic(centers[:, 0], centers[:, 1], np.full(len(cells), alt))
        lat, lon, h = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h)

        required = [c.required_tolerance_m for c in cells if math.isfinite(c.required_tolerance_m)]
        paths = [plan, *alternatives]
        self.write(rs.PLAN_SUMMARY, {
            "timestamp": foxglove.timestamp(t0),
            "scenario_name": plan.scenario_name,
            "mode": plan.mode,
            "uav_count": int(plan.uav_count),
            "cells": len(cells),
            "wavelength_m": float(scenario.swarm.wavelength_m),
            "tolerance_m": tol,
            "required_tolerance_m": min(required) if required else None,
            "metrics": jsonable(plan.metrics),
            "paths": [{
                "mode": p.mode,
                "cells": [[int(c.ix), int(c.iy)] for c in p.cells],
                "length_km": _path_length_km(p),
                "metrics": jsonable(p.metrics),
            } for p in paths],
            "start_km": [float(scenario.start.x_km), float(scenario.start.y_km)],
            "goal_km": [float(scenario.goal.x_km), float(scenario.goal.y_km)],
        }, t0)

        # Radars (with the incoherent swarm's Pd = 0.5 range) and the Map panel's GeoJSON.
        radar_rows, features = [], []
        from mavstealth.physics import detection

        baseline_rcs_m2 = scenario.swarm.uav_count * scenario.swarm.uav_rcs_m2
        for i, r in enumerate(scenario.radars):
            pos = r.position_m
            rlat, rlon, ralt = geo.to_geodetic(pos[0], pos[1], pos[2])
            try:
                r50 = float(detection.range_for_pd(r, scenario.swarm.wavelength_m, baseline_rcs_m2, 0.5,
                                                   scenario.detection.model, scenario.detection.albersheim_low_snr))
            except ValueError:
                r50 = None
            radar_rows.append({
                "index": i, "name": r.name, "position_m": [float(p) for p in pos],
                "latitude": float(rlat), "longitude": float(rlon), "altitude": float(ralt),
                "tx_power_w": float(r.tx_power_w), "gain_db": float(r.gain_db), "bandwidth_hz": float(r.bandwidth_hz),
                "pfa": float(r.pfa), "pulses": int(r.pulses), "range_pd50_baseline_m": r50,
            })
            features.append(_feature("Point", [float(rlon), float(rlat)],
                                     {"name": r.name, "kind": "radar", "style": {"color": "#d62728"}}))
            if r50:
                features.append(_feature("Polygon", [_circle_lonlat(geo, pos, r50)], {
                    "name": f"{r.name} Pd 0.5 (incoherent swarm)", "kind": "radar_range",
                    "style": {"color": "#d62728", "weight": 1, "opacity": 0.6, "fillOpacity": 0.08},
                }))
        self.write(rs.PLAN_RADARS, {"timestamp": foxglove.timestamp(t0), "radars": radar_rows}, t0)

        colors = {"stealth": "#1f77b4", "baseline": "#ff7f0e"}
        for p in paths:
            pc = np.array([c.center_m for c in p.cells], dtype=float).reshape(-1, 2)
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
        self.write(rs.PLAN_TRAJECTORY, foxglove.geojson({"type": "FeatureCollection", "features": features}), t0)

        # The planned path as LocationFix points (the Map panel draws a topic as a track).
        times = _cell_times(plan, scenario) if cell_times_s is None else [float(t) for t in cell_times_s]
        for k in range(len(cells)):
            tk = t0 + int(round(times[k] * 1e9)) if times else t0 + k
            self.write(rs.PLAN_PATH_FIX, foxglove.location_fix(tk, rs.WORLD_FRAME, lat[k], lon[k], h[k]), tk)

        # Detection maps.
        nx = int(math.ceil(scenario.region.width_km / cell_km - 1e-9))
        ny = int(math.ceil(scenario.region.height_km / cell_km - 1e-9))
        for mode, pd_map in (detection_maps or {}).items():
            arr = np.asarray(pd_map, dtype=float).reshape(ny, nx)
            self.write(rs.PLAN_DETECTION_MAP, {
                "timestamp": foxglove.timestamp(t0), "mode": str(mode), "nx": nx, "ny": ny,
                "cell_size_m": cell_km * 1e3, "width_m": scenario.region.width_km * 1e3,
                "height_m": scenario.region.height_km * 1e3,
                "pd": [None if not math.isfinite(v) else v for v in arr.reshape(-1).tolist()],
            }, t0)

        # Per-cell formation with its sectors.
        sectors = _sectors(cells, scenario, nx, threat)
        from mavstealth.physics.scattering import min_separation_m

        for k, c in enumerate(cells):
            req = c.required_tolerance_m
            self.write(rs.PLAN_CELLS, {
                "timestamp": foxglove.timestamp(t0),
                "k": k, "ix": int(c.ix), "iy": int(c.iy),
                "center_m": [float(c.center_m[0]), float(c.center_m[1])],
                "latitude": float(lat[k]), "longitude": float(lon[k]),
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
                "sectors": sectors[k],
                "min_separation_m": float(min_separation_m(c.offsets_m)) if len(c.offsets_m) > 1 else 0.0,
            }, t0)

        # Ant colony convergence and its gap to the exact optimum.
        aco, dij, gap = convergence_figures(plan.metrics or {}, plan.convergence)
        aco = aco_cost if aco_cost is not None else aco
        dij = dijkstra_cost if dijkstra_cost is not None else dij
        if aco_cost is not None or dijkstra_cost is not None:
            gap = (aco - dij) / dij * 100.0 if aco is not None and dij else None
        self.write(rs.PLAN_CONVERGENCE, {
            "timestamp": foxglove.timestamp(t0),
            "best_cost": [float(x) for x in plan.convergence],
            "iterations": len(plan.convergence),
            "aco_cost": _finite_or_none(aco), "dijkstra_cost": _finite_or_none(dij), "gap_percent": _finite_or_none(gap),
        }, t0)

        # The 3D panel: radars and the planned path in the world frame.
        self.write(rs.PLAN_SCENE, foxglove.scene_update([
            foxglove.scene_entity(t0, rs.WORLD_FRAME, "radars", cylinders=[
                foxglove.cylinder((r["position_m"][0], r["position_m"][1], r["position_m"][2] / 2.0),
                                  (500.0, 500.0, max(r["position_m"][2], 1.0) + 200.0), (0.84, 0.15, 0.16, 0.9))
                for r in radar_rows
            ], texts=[
                foxglove.text((r["position_m"][0], r["position_m"][1], r["position_m"][2] + 400.0), r["name"], 14.0)
                for r in radar_rows
            ]),
            foxglove.scene_entity(t0, rs.WORLD_FRAME, "planned_path", lines=[
                foxglove.line_strip([(x, y, alt) for x, y in centers.tolist()], 3.0, (0.12, 0.47, 0.71, 1.0))
            ]),
        ]), t0)

    # ---- missions ------------------------------------------------------------------------------

    def log_missions(self, missions: Iterable[Any], *, time_ns: int | None = None) -> int:
        """One ``mavstealth.Mission`` message per UAV on ``/missions/<name>``; returns the count."""
        t0 = self._clock_ns() if time_ns is None else int(time_ns)
        n = 0
        for m in missions:
            self.write(rs.MISSIONS_PREFIX + m.name, mission_message(m, t0), t0)
            n += 1
        return n

    # ---- sim -----------------------------------------------------------------------------------

    def log_sim_track(self, times_s, positions_m, *, tolerance_m: float, required_separation_m: float,
                      formation_error_m=None, cell=None, min_separation_m=None, separation_pair=None,
                      names: Sequence[str] | None = None, epoch_ns: int | None = None,
                      rates: SimLogRates = SimLogRates(), geodetic: Callable[[np.ndarray], Any] | None = None) -> int:
        """The simulated flight over time, decimated to ``rates``.

        Parameters
        ----------
        times_s : (T,) array
            Sim time of each sample from the synchronized start, s (increasing).
        positions_m : (T, N, 3) array
            ENU positions of the N UAVs, m.
        tolerance_m, required_separation_m : float
            Limits drawn next to the errors and distances.
        formation_error_m : (T, N) array, optional
            Per-UAV formation error (NaN outside held segments); omitted: not logged.
        cell : (T,) int array, optional
            Planned cell held at each sample, -1 in transitions.
        min_separation_m : (T,) array, optional
            Smallest inter-UAV distance at each sample (computed here when omitted).
        separation_pair : (T, 2) int array, optional
            The UAVs at that distance.
        names : sequence of str, optional
            Vehicle names (``uav-01`` ...), default from the UAV index.
        epoch_ns : int, optional
            Wall time of ``t_s = 0`` (default: now).
        geodetic : callable, optional
            ENU (..., 3) -> ``(lat_deg, lon_deg, alt_m)`` of the frame ``positions_m`` are in (the
            sim's own); default: the scenario's plan plane (:class:`Geodetic`).

        Returns
        -------
        int : number of logged track samples (formation error, separation, frame transform).
        """
        geo = self._geo() if geodetic is None else self.geo
        t = np.asarray(times_s, dtype=float).reshape(-1)
        pos = np.asarray(positions_m, dtype=float)
        if pos.ndim != 3 or pos.shape[0] != t.shape[0] or pos.shape[2] != 3:
            raise ValueError(f"positions_m has shape {pos.shape}: must be (T, N, 3) with T = {t.shape[0]}")
        n_uav = pos.shape[1]
        names = list(names) if names is not None else [f"uav-{i + 1:02d}" for i in range(n_uav)]
        epoch = self._clock_ns() if epoch_ns is None else int(epoch_ns)
        err = None if formation_error_m is None else np.asarray(formation_error_m, dtype=float).reshape(t.shape[0], n_uav)
        cells = None if cell is None else np.asarray(cell, dtype=np.int64).reshape(-1)
        if min_separation_m is None:
            sep, pair = _min_separation(pos)
        else:
            sep = np.asarray(min_separation_m, dtype=float).reshape(-1)
            pair = (np.zeros((t.shape[0], 2), dtype=np.int64) if separation_pair is None
                    else np.asarray(separation_pair, dtype=np.int64).reshape(-1, 2))

        # Sample indices at the track period; windows between them for max error / min distance.
        fix_ids = [json.dumps(nm) for nm in names]
        if not (np.all(np.isfinite(pos))):
            raise ValueError("positions_m holds NaN or infinite values")
        idx = _decimate(t, rates.track_period_s)
        scene_idx = set(_decimate(t, rates.scene_period_s).tolist())
        fix_idx = _decimate(t, rates.fix_period_s)
        if geodetic is None:
            lat, lon, alt = geo.to_geodetic(pos[fix_idx, :, 0], pos[fix_idx, :, 1], pos[fix_idx, :, 2])
        else:
            lat, lon, alt = geodetic(pos[fix_idx])
        lat, lon, alt = np.asarray(lat), np.asarray(lon), np.asarray(alt)
        for j, i in enumerate(fix_idx.tolist()):
            ti = epoch + int(round(t[i] * 1e9))
            sec, nsec = divmod(ti, foxglove.NS_PER_S)
            for u in range(n_uav):
                # foxglove.LocationFix, formatted directly (the hot path of a long flight); the
                # repr of a finite float is valid JSON.
                self.write_json_bytes(rs.SIM_FIX_PREFIX + names[u], _FIX_FORMAT.format(
                    sec, nsec, fix_ids[u], float(lat[j, u]), float(lon[j, u]), float(alt[j, u])).encode("ascii"), ti)
        # The swarm frame sits at the centroid in the world frame of /plan/scene (the plan plane);
        # positions given in another frame (the sim's) are brought there through geodetic.
        centroids = pos[idx].mean(axis=1)
        if geodetic is not None and geo is not None:
            c_lat, c_lon, c_alt = geodetic(centroids)
            centroids = geo.from_geodetic(c_lat, c_lon, c_alt)
        start = 0
        for j, i in enumerate(idx.tolist()):
            ti = epoch + int(round(t[i] * 1e9))
            stamp = foxglove.timestamp(ti)
            lo, hi = start, i + 1
            start = i + 1
            centroid = pos[i].mean(axis=0)
            self.write(rs.SIM_TF, foxglove.frame_transform(ti, rs.WORLD_FRAME, rs.SWARM_FRAME, centroids[j]), ti)
            w_err = None
            if err is not None:
                win = err[lo:hi]
                with np.errstate(all="ignore"):
                    held = ~np.all(np.isnan(win), axis=0)
                    w_err = np.where(held, np.nanmax(np.where(np.isnan(win), -np.inf, win), axis=0), np.nan)
                if np.any(np.isfinite(w_err)):
                    e = w_err[np.isfinite(w_err)]
                    self.write(rs.SIM_FORMATION_ERROR, {
                        "timestamp": stamp, "t_s": float(t[i]),
                        "cell": _window_cell(cells, lo, hi),
                        "error_m": [float(x) if math.isfinite(x) else 0.0 for x in w_err.tolist()],
                        "max_m": float(e.max()), "rms_m": float(np.sqrt(np.mean(e**2))),
                        "tolerance_m": float(tolerance_m), "over_tolerance": int(np.sum(e > tolerance_m)),
                    }, ti)
            wsep = sep[lo:hi]
            js = lo + int(np.nanargmin(wsep)) if np.any(np.isfinite(wsep)) else i
            if math.isfinite(sep[js]):
                self.write(rs.SIM_SEPARATION, {
                    "timestamp": stamp, "t_s": float(t[i]), "min_m": float(sep[js]),
                    "pair": [int(pair[js, 0]), int(pair[js, 1])], "required_m": float(required_separation_m),
                    "ok": bool(sep[js] >= required_separation_m),
                }, ti)
            if i in scene_idx:
                self._swarm_scene(ti, pos[i] - centroid, w_err, tolerance_m, names)
        return len(idx)

    def _swarm_scene(self, ti: int, rel_m: np.ndarray, err: np.ndarray | None, tolerance_m: float,
                     names: Sequence[str]) -> None:
        spheres = []
        for u in range(rel_m.shape[0]):
            bad = err is not None and math.isfinite(err[u]) and err[u] > tolerance_m
            rgba = (0.84, 0.15, 0.16, 1.0) if bad else (0.17, 0.63, 0.17, 1.0)
            spheres.append(foxglove.sphere(rel_m[u], 1.0, rgba))
        self.write(rs.SIM_SWARM, foxglove.scene_update([
            foxglove.scene_entity(ti, rs.SWARM_FRAME, "swarm", frame_locked=True, spheres=spheres,
                                  metadata={"uavs": str(rel_m.shape[0]), "tolerance_m": f"{tolerance_m:g}"}),
        ]), ti)

    def log_violations(self, violations: Iterable[Violation], *, epoch_ns: int | None = None, limit: int = 10000) -> int:
        """``/sim/violations`` messages (and a warning line on ``/log`` for the first few)."""
        epoch = self._clock_ns() if epoch_ns is None else int(epoch_ns)
        n = 0
        for v in violations:
            if n >= limit:
                break
            ti = epoch + int(round(v.t_s * 1e9))
            text_ = v.text or (f"{v.kind} violation at t = {v.t_s:.2f} s, cell {v.cell}, UAV(s) "
                               f"{', '.join(str(u) for u in v.uavs)}: {v.value_m:.4g} m (limit {v.limit_m:.4g} m)")
            self.write(rs.SIM_VIOLATIONS, {
                "timestamp": foxglove.timestamp(ti), "t_s": float(v.t_s), "kind": v.kind, "cell": int(v.cell),
                "uavs": [int(u) for u in v.uavs], "value_m": float(v.value_m), "limit_m": float(v.limit_m),
                "text": text_,
            }, ti)
            if n < 20:
                self.log(LogLevel.WARNING, text_, time_ns=ti, name="sim")
            n += 1
        return n

    def log_cell_checks(self, checks: Iterable[CellCheck], *, epoch_ns: int | None = None) -> int:
        epoch = self._clock_ns() if epoch_ns is None else int(epoch_ns)
        n = 0
        for c in checks:
            ti = epoch + int(round(c.t_s * 1e9))
            self.write(rs.SIM_CELLS, {
                "timestamp": foxglove.timestamp(ti), "k": int(c.k), "ix": int(c.ix), "iy": int(c.iy),
                "pd_planned": float(c.pd_planned), "pd_planned_expected": float(c.pd_planned_expected),
                "pd_achieved": float(c.pd_achieved), "pd_baseline": float(c.pd_baseline),
                "max_error_m": _finite_or_none(c.max_error_m), "rms_error_m": _finite_or_none(c.rms_error_m),
                "tolerance_m": float(c.tolerance_m), "tolerance_ok": bool(c.max_error_m <= c.tolerance_m),
                "min_separation_m": _finite_or_none(c.min_separation_m),
            }, ti)
            n += 1
        return n

    def log_sim_summary(self, s: SimSummary, *, time_ns: int | None = None) -> None:
        t0 = self._clock_ns() if time_ns is None else int(time_ns)
        self.write(rs.SIM_SUMMARY, {
            "timestamp": foxglove.timestamp(t0), "passed": bool(s.passed), "tolerance_ok": bool(s.tolerance_ok),
            "separation_ok": bool(s.separation_ok), "tolerance_m": float(s.tolerance_m),
            "max_error_m": _finite_or_none(s.max_error_m), "rms_error_m": _finite_or_none(s.rms_error_m),
            "required_separation_m": float(s.required_separation_m), "min_separation_m": _finite_or_none(s.min_separation_m),
            "violations": int(s.violations), "duration_s": float(s.duration_s),
            "pd_planned_max": _finite_or_none(s.pd_planned_max), "pd_achieved_max": _finite_or_none(s.pd_achieved_max),
            "exit_status": int(s.exit_status), "settings": jsonable(dict(s.settings)),
        }, t0)

    # ---- MAVLink -------------------------------------------------------------------------------

    def log_frame(self, rec: FrameRecord) -> None:
        """One MAVLink frame on ``/mavlink/<vehicle>`` at its wire time."""
        vehicle = _topic_safe(rec.vehicle)
        self.write(rs.MAVLINK_PREFIX + vehicle, {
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
        }, rec.time_ns)
        with self._lock:
            self.frame_count += 1

    def frame_sink(self) -> FrameSink:
        """A thread-safe ``FrameSink``: never raises into the link (a closed log drops and counts)."""

        if not self._flush_interval_s:  # no background thread: write in the caller

            def sink(rec: FrameRecord) -> None:
                try:
                    self.log_frame(rec)
                except Exception:
                    with self._lock:
                        self.dropped_frames += 1

            return sink

        def sink(rec: FrameRecord) -> None:
            if self._closed:
                self.dropped_frames += 1
            else:
                self._frames.append(rec)  # deque.append is atomic

        return sink

    def log_upload_results(self, results: Iterable[UploadResult], *, target: str, backend: str,
                           seconds: float, time_ns: int | None = None) -> tuple[int, int]:
        """Per-vehicle results and the swarm summary; returns ``(ok, failed)``."""
        with self._lock:  # count every frame of the upload in the summary
            if self._writer is not None and not self._closed:
                self._drain_frames()
        t0 = self._clock_ns() if time_ns is None else int(time_ns)
        ok = failed = 0
        rows = list(results)
        for r in rows:
            self.write(rs.UPLOAD_RESULTS, {
                "timestamp": foxglove.timestamp(t0), "vehicle": r.vehicle, "endpoint": r.endpoint,
                "sysid": int(r.sysid), "items": int(r.items), "retries": int(r.retries),
                "seconds": float(r.seconds), "verified": bool(r.verified), "ok": bool(r.ok), "error": r.error,
            }, t0)
            ok += bool(r.ok)
            failed += not r.ok
        self.write(rs.UPLOAD_SUMMARY, {
            "timestamp": foxglove.timestamp(t0), "target": target, "backend": backend, "vehicles": len(rows),
            "ok": ok, "failed": failed, "seconds": float(seconds), "frames": int(self.frame_count),
        }, t0)
        return ok, failed


# --------------------------------------------------------------------------------------------
# Helpers.


_FIX_FORMAT = ('{{"timestamp":{{"sec":{},"nsec":{}}},"frame_id":{},"latitude":{!r},"longitude":{!r},'
               '"altitude":{!r},"position_covariance":[0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0],'
               '"position_covariance_type":0}}')


def mission_message(m: Any, time_ns: int) -> dict[str, Any]:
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


def _feature(kind: str, coordinates: Any, properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coordinates}, "properties": properties}


def _path_length_km(plan: Any) -> float:
    c = np.array([cell.center_m for cell in plan.cells], dtype=float).reshape(-1, 2)
    return float(np.hypot(*np.diff(c, axis=0).T).sum() / 1e3) if len(c) > 1 else 0.0


def _cell_times(plan: Any, scenario: Any) -> list[float]:
    """Planned time of each cell centre at cruise speed along the path, s."""
    c = np.array([cell.center_m for cell in plan.cells], dtype=float).reshape(-1, 2)
    if len(c) < 2:
        return [0.0] * len(c)
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
    return (d / float(scenario.swarm.cruise_speed_m_s)).tolist()


def _sectors(cells: Sequence[Any], scenario: Any, nx: int, threat: Any) -> list[list[dict[str, Any]]]:
    """Per path cell, the spans of the radars it was synthesized against (or every visible one)."""
    from mavstealth.physics import threat as threat_mod

    c = float(scenario.region.cell_size_km)
    ix = np.array([cell.ix for cell in cells], dtype=float)
    iy = np.array([cell.iy for cell in cells], dtype=float)
    if threat is not None:
        nodes = (iy * nx + ix).astype(int)
        pick = {name: np.asarray(getattr(threat, name))[nodes] for name in (
            "az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible")}
    else:
        radars = np.array([r.position_m for r in scenario.radars], dtype=float)
        tm = threat_mod.spans(ix * c, np.minimum((ix + 1) * c, scenario.region.width_km), iy * c,
                              np.minimum((iy + 1) * c, scenario.region.height_km), scenario.swarm.altitude_m,
                              radars, scenario.planner.threat_range_km)
        pick = {name: getattr(tm, name) for name in (
            "az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible")}
    out = []
    for k, cell in enumerate(cells):
        radar_ids = list(cell.radars) if len(cell.radars) else np.flatnonzero(pick["visible"][k]).tolist()
        out.append([{
            "radar": int(r),
            "az_min_deg": math.degrees(pick["az_min_rad"][k, r]), "az_max_deg": math.degrees(pick["az_max_rad"][k, r]),
            "el_min_deg": math.degrees(pick["el_min_rad"][k, r]), "el_max_deg": math.degrees(pick["el_max_rad"][k, r]),
            "range_min_m": float(pick["range_min_m"][k, r]), "range_max_m": float(pick["range_max_m"][k, r]),
        } for r in radar_ids])
    return out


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


def _min_separation(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest pairwise distance (T,) and its pair (T, 2) of positions (T, N, 3)."""
    t_n, n = pos.shape[0], pos.shape[1]
    if n < 2:
        return np.full(t_n, np.inf), np.zeros((t_n, 2), dtype=np.int64)
    iu, ju = np.triu_indices(n, 1)
    sep = np.empty(t_n)
    pair = np.empty((t_n, 2), dtype=np.int64)
    step = max(1, 2_000_000 // max(1, len(iu)))
    for a in range(0, t_n, step):
        d = np.linalg.norm(pos[a:a + step, iu] - pos[a:a + step, ju], axis=-1)
        k = np.argmin(d, axis=1)
        sep[a:a + step] = d[np.arange(d.shape[0]), k]
        pair[a:a + step, 0] = iu[k]
        pair[a:a + step, 1] = ju[k]
    return sep, pair


def _topic_safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)) or "unknown"


def _shell_quote(arg: str) -> str:
    import shlex

    return shlex.quote(str(arg))


def open_run_log(path: str | Path, **kwargs: Any) -> RunLog:
    """``RunLog(path, **kwargs)``: use as ``with open_run_log(p) as log:``."""
    return RunLog(path, **kwargs)


__all__ = [
    "CellCheck", "Geodetic", "RunLog", "RunStatus", "SimLogRates", "SimSummary", "UploadResult", "Violation",
    "dependency_versions", "dumps", "jsonable", "mission_message", "open_run_log", "scenario_to_dict",
]
