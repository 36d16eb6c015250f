"""A recorded flight's Foxglove channels, decoded from the vehicles' telemetry as it arrives.

``mavstealth upload --start --log RUN.mcap --record S`` logs every MAVLink frame; with
:class:`FlownTrackStream` attached to the run log (:meth:`RunLog.add_frame_observer`) it also
writes, as the frames are drained into the log (every 0.2 s), the channels the sim's run log
has, so that Foxglove's Map and 3D panels draw the real flight:

* ``/flown/fix/<vehicle>``: ``foxglove.LocationFix`` of each received GLOBAL_POSITION_INT (at most
  ``fix_hz`` per vehicle, wall time), at the frame's receive time;
* ``/flown/tf``: ``foxglove.FrameTransform`` ``world`` -> ``swarm`` at the centroid of the latest
  positions (``world`` = the plan plane of the scenario origin, as ``/plan/scene``);
* ``/flown/swarm``: ``foxglove.SceneUpdate``, the vehicles as spheres about the centroid;
* ``/flown/separation``: the smallest distance between two vehicles, at one instant (below);
* ``/flown/formation`` (with the plan): in a held window (every vehicle entered the cell's
  segment, none left it: the time-keeping's ``MSTK2``/``MSTK3`` or the items reached, an item
  counting as reached once a later one is reached or current), each
  vehicle's and each pair's formation error against the planned offsets, in the local level
  frame at the centroid, and the vehicle furthest behind its slot;
* ``/flown/log`` (``foxglove.Log``): alerts, a vehicle over the tolerance in a window, the
  separation below the minimum (once per episode), the vehicles' STATUSTEXT warnings, a mode
  change out of AUTO/GUIDED;

at ``scene_hz`` (wall time), once every vehicle reported a position. At the end of the
recording, :func:`flown_check_messages` adds the check of the whole recorded flight (the same
as ``check --flown``): ``/flown/cells`` (``mavstealth.CellCheck``), ``/flown/violations``,
``/flown/summary``.

Positions are the vehicles' own (int32 deg*1e7, mm). The scene, the separation and the formation
error bring each vehicle's latest position to the newest frame's receive time with the velocity it
reported (GLOBAL_POSITION_INT vx, vy, vz; times its clock's rate against the wall
clock, estimated from ``time_boot_ms``), so the receive times' jitter is in it, times that rate
(SITL at x5: 1 ms of jitter is 75 mm at 15 m/s): the
picture of the flight as it happens, while the review's check is the measurement.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import pymap3d

from mavstealth.model.frame_record import FrameRecord
from mavstealth.runlog import foxglove
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.foxglove import LogLevel
from mavstealth.runlog.messages import Geodetic, LogMessage, check_messages

MAV_TYPE_GCS = 6
COPTER_MODES = {3: "AUTO", 4: "GUIDED"}  # the modes a mission flies in (AUTO, the time-keeping's GUIDED)
MAV_SEVERITY_WARNING = 4
RATE_BASELINE_S = 2.0  # wall seconds of telemetry before a vehicle's clock rate is estimated


class FlownTrackStream:
    """Builds the ``/flown/*`` Foxglove messages of received telemetry frames (see the module).

    Parameters
    ----------
    geo : Geodetic
        The world frame (the scenario's plan plane, or the first mission's home).
    names : sequence of str
        The vehicles of the flight (``uav-01`` ...): the formation is drawn once each reported.
    required_separation_m : float
        Drawn with the separation.
    fix_hz, scene_hz : float
        Largest rates of the fixes per vehicle and of the formation messages (wall time).
    plan, missions : optional
        The plan and the missions of ``names`` (same order): the formation error in the held
        windows (``/flown/formation``) and its alerts.
    tolerance_m : float
        The formation tolerance (with ``plan``).
    """

    def __init__(self, geo: Geodetic, names: Sequence[str], *, required_separation_m: float = 0.0,
                 fix_hz: float = 5.0, scene_hz: float = 1.0, plan=None, missions=None, tolerance_m: float = math.nan):
        if not (fix_hz > 0 and scene_hz > 0):
            raise ValueError(f"fix_hz {fix_hz!r} and scene_hz {scene_hz!r}: must be > 0")
        self.geo = geo
        self.names = list(names)
        self.required_separation_m = float(required_separation_m)
        self._fix_period_ns = int(1e9 / fix_hz)
        self._scene_period_ns = int(1e9 / scene_hz)
        self._last_fix_ns: dict[str, int] = {}
        self._last_scene_ns: int | None = None
        self._latest: dict[str, tuple[float, float, float]] = {}
        self._t0_ns: int | None = None
        self._state: dict[str, tuple[int, np.ndarray]] = {}  # receive ns, velocity ENU m per wall s
        self._first: dict[str, tuple[float, int]] = {}  # first (boot s, receive ns) per vehicle
        self.fixes = 0
        self.scenes = 0
        self.tolerance_m = float(tolerance_m)
        self._segments = None
        if plan is not None and missions is not None:
            # per vehicle: cell -> (entry seq, exit seq, slot); per cell the planned offsets about their centroid
            self._segments = [{seg.cell: seg for seg in m.segments} for m in missions]
            self._planned = {}
            for c, cell in enumerate(plan.cells):
                slots = [self._segments[i][c].slot for i in range(len(missions)) if c in self._segments[i]]
                if len(slots) == len(missions):
                    off = np.asarray(cell.offsets_m, dtype=float)[slots]
                    self._planned[c] = off - off.mean(axis=0)
            self._entered: list[set[int]] = [set() for _ in missions]
            self._left: list[set[int]] = [set() for _ in missions]
        self._alerted: set[tuple] = set()
        self._sep_low = False
        self._mode: dict[str, str] = {}
        self.alerts = 0

    def topics(self) -> list[str]:
        """Every topic this stream can write (a live server advertises them up front)."""
        out = [rs.FLOWN_FIX_PREFIX + n for n in self.names] + [rs.FLOWN_TF, rs.FLOWN_SWARM, rs.FLOWN_SEPARATION,
                                                               rs.FLOWN_LOG]
        return out + ([rs.FLOWN_FORMATION] if self._segments is not None else [])

    def on_frame(self, rec: FrameRecord) -> list[LogMessage]:
        """The messages one frame gives (most give none)."""
        if rec.direction.value != "received" or rec.vehicle not in self.names:
            return []
        if rec.msg_name != "GLOBAL_POSITION_INT":
            return self._event(rec)
        f = rec.fields
        try:
            lat, lon, alt = f["lat"] * 1e-7, f["lon"] * 1e-7, f["alt"] * 1e-3
            vel = np.array([f.get("vy", 0), f.get("vx", 0), -f.get("vz", 0)], dtype=float) * 0.01  # NED cm/s -> ENU m/s
        except (KeyError, TypeError):
            return []
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            return []
        self._latest[rec.vehicle] = (lat, lon, alt)
        # the vehicle's clock rate against ours (SITL's --speedup, a sim's time factor): its velocity
        # is per second of its own time; estimated from the first frame on (boot ms against receive ns)
        boot_s = f.get("time_boot_ms", 0) * 1e-3
        first = self._first.setdefault(rec.vehicle, (boot_s, int(rec.time_ns)))
        wall_s = (int(rec.time_ns) - first[1]) * 1e-9
        rate = (boot_s - first[0]) / wall_s if wall_s > RATE_BASELINE_S else 1.0
        self._state[rec.vehicle] = (int(rec.time_ns), vel * (rate if rate > 0 else 1.0))
        out = []
        t = int(rec.time_ns)
        if self._t0_ns is None:
            self._t0_ns = t
        last = self._last_fix_ns.get(rec.vehicle)
        if last is None or t - last >= self._fix_period_ns:
            self._last_fix_ns[rec.vehicle] = t
            out.append(LogMessage(rs.FLOWN_FIX_PREFIX + rec.vehicle, t,
                                  foxglove.location_fix(t, rec.vehicle, lat, lon, alt)))
            self.fixes += 1
        if len(self._latest) == len(self.names) and (
                self._last_scene_ns is None or t - self._last_scene_ns >= self._scene_period_ns):
            self._last_scene_ns = t
            out.extend(self._formation(t))
        return out

    def _formation(self, t: int) -> list[LogMessage]:
        lat, lon, alt = (np.array([self._latest[n][k] for n in self.names]) for k in range(3))
        enu = np.asarray(self.geo.from_geodetic(lat, lon, alt), dtype=float).reshape(len(self.names), 3)
        for k, name in enumerate(self.names):  # each to the newest frame's time, by its velocity: at x10
            t_rx, vel = self._state[name]        # a quarter-second-old position is 25 m behind
            enu[k] += vel * (t - t_rx) * 1e-9
        centroid = enu.mean(axis=0)
        rel = enu - centroid
        d = np.sqrt(((enu[:, None, :] - enu[None, :, :]) ** 2).sum(axis=2))
        np.fill_diagonal(d, np.inf)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape) if len(self.names) > 1 else (0, 0)
        min_m = float(d[i, j]) if len(self.names) > 1 else math.inf
        spheres = [foxglove.sphere(r, 1.0, (0.12, 0.47, 0.71, 1.0)) for r in rel]
        texts = [foxglove.text((r[0], r[1], r[2] + 1.0), n, 12.0) for r, n in zip(rel, self.names)]
        out = [
            LogMessage(rs.FLOWN_TF, t, foxglove.frame_transform(t, rs.WORLD_FRAME, rs.SWARM_FRAME, centroid)),
            LogMessage(rs.FLOWN_SWARM, t, foxglove.scene_update([foxglove.scene_entity(
                t, rs.SWARM_FRAME, "flown-swarm", frame_locked=True, spheres=spheres, texts=texts,
                metadata={"vehicles": str(len(self.names))})])),
        ]
        if math.isfinite(min_m) and self.required_separation_m > 0:
            low = min_m < self.required_separation_m
            if low and not self._sep_low:
                out.append(self._alert(t, LogLevel.WARNING, f"separation {min_m:.2f} m < {self.required_separation_m:g} m "
                                                           f"between {self.names[i]} and {self.names[j]}"))
            self._sep_low = low
        out.extend(self._formation_error(t))
        if math.isfinite(min_m):
            out.append(LogMessage(rs.FLOWN_SEPARATION, t, {
                "timestamp": foxglove.timestamp(t), "t_s": (t - self._t0_ns) * 1e-9, "min_m": min_m, "pair": [int(i), int(j)],
                "required_m": self.required_separation_m, "ok": bool(min_m >= self.required_separation_m)}))
        self.scenes += 1
        return out


    # ---- held windows and alerts -------------------------------------------------------------

    def _event(self, rec: FrameRecord) -> list[LogMessage]:
        f, t, i = rec.fields, int(rec.time_ns), self.names.index(rec.vehicle)
        kind = rec.msg_name
        if kind == "NAMED_VALUE_FLOAT" and self._segments is not None:
            name, cell = str(f.get("name", "")), int(round(f.get("value", -1)))
            if name == "MSTK2":
                self._entered[i].add(cell)
            elif name in ("MSTK3", "MSTK4"):
                self._left[i].add(cell)
        elif kind in ("MISSION_ITEM_REACHED", "MISSION_CURRENT") and self._segments is not None:
            # an item counts as reached once it or any later one is (the missions run straight through):
            # ArduCopter keeps one reached index per link and sends it deferred, so a waypoint followed by
            # a DO item (verified at once) is reported as the DO item (4.8 SITL: 1, 3, 5, ... for 2, 4, ...);
            # MISSION_CURRENT (streamed) says every item before the current one was reached, so a lost
            # MISSION_ITEM_REACHED (sent once) opens the window a stream period late instead of never
            seq = int(f.get("seq", -1)) - (kind == "MISSION_CURRENT")
            for c, seg in self._segments[i].items():
                if seq >= seg.entry_seq:
                    self._entered[i].add(c)
                if seq >= seg.exit_seq:
                    self._left[i].add(c)
        elif kind == "STATUSTEXT" and int(f.get("severity", 7)) <= MAV_SEVERITY_WARNING:
            return [self._alert(t, LogLevel.WARNING, f"{rec.vehicle}: {f.get('text', '')}")]
        elif kind == "HEARTBEAT" and f.get("type") != MAV_TYPE_GCS and rec.src_component == 1:
            mode = COPTER_MODES.get(int(f.get("custom_mode", -1)), f"mode {f.get('custom_mode')}")
            before = self._mode.get(rec.vehicle)
            self._mode[rec.vehicle] = mode
            if before in COPTER_MODES.values() and mode not in COPTER_MODES.values():
                return [self._alert(t, LogLevel.WARNING, f"{rec.vehicle}: left {before} for {mode}")]
        return []

    def _alert(self, t: int, level: LogLevel, text: str) -> LogMessage:
        self.alerts += 1
        return LogMessage(rs.FLOWN_LOG, t, foxglove.log(t, level, text, name="flown"))

    def _held_cell(self) -> int | None:
        """The cell every vehicle has entered and none has left, if any."""
        common = set.intersection(*self._entered) - set.union(*self._left)
        return max(common) if common else None

    def _formation_error(self, t: int) -> list[LogMessage]:
        if self._segments is None:
            return []
        c = self._held_cell()
        if c is None or c not in self._planned:
            return []
        lat, lon, alt = (np.array([self._latest[n][k] for n in self.names]) for k in range(3))
        lat0, lon0, alt0 = float(lat.mean()), float(lon.mean()), float(alt.mean())
        e, n_, u = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)  # local level at the centroid
        p = np.stack([e, n_, u], axis=1)
        for k, name in enumerate(self.names):  # each vehicle to the newest frame's time, by its velocity
            t_rx, vel = self._state[name]
            p[k] += vel * (t - t_rx) * 1e-9
        rel = p - p.mean(axis=0)
        err = rel - self._planned[c]
        v = np.mean([self._state[name][1] for name in self.names], axis=0)
        speed = float(np.linalg.norm(v))
        along = err @ (v / speed) if speed > 0.5 else np.zeros(len(self.names))
        norm = np.sqrt((err ** 2).sum(axis=1))
        iu, ju = np.triu_indices(len(self.names), 1)
        pair = np.sqrt(((err[ju] - err[iu]) ** 2).sum(axis=1))
        w = int(np.argmax(pair)) if pair.size else 0
        b = int(np.argmin(along))
        out = [LogMessage(rs.FLOWN_FORMATION, t, {
            "timestamp": foxglove.timestamp(t), "cell": int(c), "vehicles": list(self.names),
            "error_m": norm.tolist(), "along_m": along.tolist(),
            "pairs": [[int(a), int(bb)] for a, bb in zip(iu, ju)], "pair_error_m": pair.tolist(),
            "max_m": float(norm.max()), "worst_pair": [int(iu[w]), int(ju[w])] if pair.size else [0, 0],
            "worst_pair_m": float(pair[w]) if pair.size else 0.0, "tolerance_m": self.tolerance_m,
            "behind": self.names[b], "behind_m": float(along[b]),
        })]
        for k in np.nonzero(norm > self.tolerance_m)[0]:
            key = ("tolerance", c, int(k))
            if key not in self._alerted:
                self._alerted.add(key)
                out.append(self._alert(t, LogLevel.WARNING, f"cell {c}: {self.names[k]} {norm[k] * 1e3:.0f} mm from its "
                                                           f"slot (tolerance {self.tolerance_m * 1e3:.0f} mm)"))
        return out


def flown_check_messages(report: Any, *, epoch_ns: int, time_ns: int) -> list[LogMessage]:
    """The check of the recorded flight (:func:`sim.core.flown.check_flown`) on the ``/flown/``
    topics: the sim's ``/sim/cells``, ``/sim/violations`` and ``/sim/summary`` messages, moved."""
    moved = {rs.SIM_CELLS: rs.FLOWN_CELLS, rs.SIM_VIOLATIONS: rs.FLOWN_VIOLATIONS, rs.SIM_SUMMARY: rs.FLOWN_SUMMARY}
    out = []
    for m in check_messages(report, epoch_ns=epoch_ns, time_ns=time_ns):
        if m.topic in moved:
            out.append(dataclasses.replace(m, topic=moved[m.topic]))
    return out


def stream_for_missions(missions, scenario=None, plan=None) -> FlownTrackStream:
    """The stream of a flight of ``missions``: world frame at the scenario's origin when known,
    else at the first mission's home; the formation error in the held windows with ``plan``."""
    if scenario is not None:
        return FlownTrackStream(Geodetic.of(scenario), [m.name for m in missions],
                                required_separation_m=scenario.swarm.min_separation_m, plan=plan,
                                missions=missions if plan is not None else None, tolerance_m=scenario.swarm.tolerance_m)
    m = missions[0]
    return FlownTrackStream(Geodetic(m.home_lat_deg, m.home_lon_deg, m.home_alt_m), [m.name for m in missions])


__all__ = ["FlownTrackStream", "flown_check_messages", "stream_for_missions"]
