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
* ``/flown/separation``: the smallest distance between two vehicles' latest positions;

at ``scene_hz`` (wall time), once every vehicle reported a position. At the end of the
recording, :func:`flown_check_messages` adds the check of the whole recorded flight (the same
as ``check --flown``): ``/flown/cells`` (``mavstealth.CellCheck``), ``/flown/violations``,
``/flown/summary``.

Positions are the vehicles' own (int32 deg*1e7, mm); the latest position of each vehicle is
used as it is, so the scene mixes samples up to one telemetry period apart (the review's check
aligns them on one clock; this is the picture, not the measurement).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from mavstealth.model.frame_record import FrameRecord
from mavstealth.runlog import foxglove
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.messages import Geodetic, LogMessage, check_messages

MAV_TYPE_GCS = 6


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
    """

    def __init__(self, geo: Geodetic, names: Sequence[str], *, required_separation_m: float = 0.0,
                 fix_hz: float = 5.0, scene_hz: float = 1.0):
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
        self.fixes = 0
        self.scenes = 0

    def on_frame(self, rec: FrameRecord) -> list[LogMessage]:
        """The messages one frame gives (most give none)."""
        if rec.msg_name != "GLOBAL_POSITION_INT" or rec.direction.value != "received" or rec.vehicle not in self.names:
            return []
        f = rec.fields
        try:
            lat, lon, alt = f["lat"] * 1e-7, f["lon"] * 1e-7, f["alt"] * 1e-3
        except (KeyError, TypeError):
            return []
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            return []
        self._latest[rec.vehicle] = (lat, lon, alt)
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
        if math.isfinite(min_m):
            out.append(LogMessage(rs.FLOWN_SEPARATION, t, {
                "timestamp": foxglove.timestamp(t), "t_s": (t - self._t0_ns) * 1e-9, "min_m": min_m, "pair": [int(i), int(j)],
                "required_m": self.required_separation_m, "ok": bool(min_m >= self.required_separation_m)}))
        self.scenes += 1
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


def stream_for_missions(missions, scenario=None) -> FlownTrackStream:
    """The stream of a flight of ``missions``: world frame at the scenario's origin when known,
    else at the first mission's home."""
    if scenario is not None:
        geo = Geodetic.of(scenario)
        sep = scenario.swarm.min_separation_m
    else:
        m = missions[0]
        geo = Geodetic(m.home_lat_deg, m.home_lon_deg, m.home_alt_m)
        sep = 0.0
    return FlownTrackStream(geo, [m.name for m in missions], required_separation_m=sep)


__all__ = ["FlownTrackStream", "flown_check_messages", "stream_for_missions"]
