"""Where every UAV is planned to be at any time after the start, from its encoded mission.

A mission's waypoints (``metadata["waypoint_seqs"]``) are reached at ``arrival_s`` and left at
``departure_s`` (the same timeline for every UAV, ``missions.build``); between them a UAV flies
a straight synchronized leg. The track is built from the *decoded* int32 positions, as the
autopilot flies them, in the local ENU frame at the scenario origin (metres), so the margins and
the escape planned on it hold for what is uploaded.

The *windows* of the flight are the held segments (one formation) and the formation changes
between them (the forming before cell 0 and the landing after the last cell included).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mavstealth.model.errors import MissionError
from mavstealth.model.mission_item import Mission
from mavstealth.physics.geodesy import decode_deg_e7, local_delta_enu, local_enu_to_geodetic


class WindowKind(enum.Enum):
    HELD = "held"  # a cell's held segment: entry to exit, one formation
    CHANGE = "change"  # a formation change: exit of a cell (or the start) to the next entry (or the landing hover)


@dataclass(frozen=True)
class Window:
    """One part of the flight: ``t0_s`` to ``t1_s``; ``cell`` the held cell (or the cell left, -1: forming)."""

    kind: WindowKind
    label: str
    cell: int
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class PlannedTrack:
    """Piecewise-linear planned positions of all UAVs.

    ``t_s`` (K,) breakpoint times (non-decreasing: a hold is two breakpoints at one position),
    ``p_m`` (K, N, 3) positions in the ENU frame at ``origin`` (metres), ``windows`` in time order,
    ``pads_m`` (N, 3) the launch pads at ground level, ``end_s`` the arrival over the landing pads (the landing window runs on to the end of the hover there).
    The origin's ENU frame keeps distances; for directions (up, along track) far from the origin
    use :meth:`local_configs`.
    """

    t_s: np.ndarray
    p_m: np.ndarray
    windows: tuple[Window, ...]
    pads_m: np.ndarray
    end_s: float
    origin: tuple[float, float, float]
    alt_m: np.ndarray  # (K, N) altitude above home at the breakpoints (the missions' relative altitudes)

    @property
    def uav_count(self) -> int:
        return self.p_m.shape[1]

    def _segment(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The track segment of each time in ``flat`` and the fraction along it, in [0, 1]."""
        idx = np.searchsorted(self.t_s, flat, side="right") - 1
        idx = np.clip(idx, 0, len(self.t_s) - 2)
        t0, t1 = self.t_s[idx], self.t_s[idx + 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(t1 > t0, (flat - t0) / (t1 - t0), 1.0)
        return idx, np.clip(s, 0.0, 1.0)

    def positions_m(self, t_s) -> np.ndarray:
        """Planned positions at times ``t_s`` (...,) -> (..., N, 3) (clamped to the track's ends)."""
        t = np.asarray(t_s, dtype=float)
        flat = t.reshape(-1)
        idx, s = self._segment(flat)
        s = s[:, None, None]
        p = self.p_m[idx] + s * (self.p_m[idx + 1] - self.p_m[idx])
        return p.reshape(t.shape + p.shape[1:])

    def uav_positions_m(self, t_s, uavs) -> np.ndarray:
        """Planned position of UAV ``uavs[r]`` at times ``t_s[..., r]``: (..., R), (R,) -> (..., R, 3)
        (:meth:`positions_m`'s interpolation, for one UAV per column instead of all of them)."""
        t = np.asarray(t_s, dtype=float)
        u = np.broadcast_to(np.asarray(uavs, dtype=int), t.shape).reshape(-1)
        flat = t.reshape(-1)
        idx, s = self._segment(flat)
        s = s[:, None]
        p = self.p_m[idx, u] + s * (self.p_m[idx + 1, u] - self.p_m[idx, u])
        return p.reshape(t.shape + (3,))

    def local_configs(self, t_s) -> np.ndarray:
        """The formation at times ``t_s`` (S,): positions relative to the centroid in the local ENU
        frame at the centroid (its own up and north), (S, N, 3) metres."""
        p = self.positions_m(np.asarray(t_s, dtype=float).reshape(-1))
        c = p.mean(axis=1)
        lat, lon, h = local_enu_to_geodetic(p, *self.origin)
        clat, clon, ch = local_enu_to_geodetic(c, *self.origin)
        return local_delta_enu(lat, lon, h, clat[:, None], clon[:, None], ch[:, None])

    def velocities_m_s(self, t_s) -> np.ndarray:
        """Planned velocities at ``t_s`` (...,) -> (..., N, 3) (the leg's constant velocity; 0 in holds)."""
        t = np.asarray(t_s, dtype=float)
        flat = t.reshape(-1)
        idx = np.clip(np.searchsorted(self.t_s, flat, side="right") - 1, 0, len(self.t_s) - 2)
        dt = self.t_s[idx + 1] - self.t_s[idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(dt[:, None, None] > 0, (self.p_m[idx + 1] - self.p_m[idx]) / dt[:, None, None], 0.0)
        inside = (flat >= self.t_s[0]) & (flat < self.t_s[-1])
        v = np.where(inside[:, None, None], v, 0.0)
        return v.reshape(t.shape + v.shape[1:])

    def track_direction(self, t_s) -> np.ndarray:
        """Unit direction of the swarm's mean velocity at ``t_s`` (...,) -> (..., 3) (zero in a hover)."""
        v = self.velocities_m_s(t_s).mean(axis=-2)
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 1e-9, v / n, 0.0)

    def breakpoints_in(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Breakpoint times inside ``[t0_s, t1_s]`` plus both ends, sorted and unique."""
        inner = self.t_s[(self.t_s > t0_s) & (self.t_s < t1_s)]
        return np.unique(np.concatenate([[t0_s], inner, [t1_s]]))


def _uav(i: int) -> str:
    return f"uav-{i + 1:02d}"


def planned_track(missions: Sequence[Mission], origin: tuple[float, float, float]) -> PlannedTrack:
    """The planned track of ``missions`` (one per UAV, as ``missions.build`` writes them).

    Parameters
    ----------
    missions : sequence of Mission
        In UAV order, each with ``metadata`` ``waypoint_seqs``, ``arrival_s``, ``departure_s``,
        ``waypoint_kinds`` and ``waypoint_cells``, and its held ``segments``.
    origin : (lat_deg, lon_deg, alt_m)
        The ENU frame's origin (the scenario origin; alt_m AMSL of home).

    Raises
    ------
    MissionError
        A mission lacks that metadata, or the UAVs' timelines differ.
    """
    if not missions:
        raise MissionError("planned track: no missions")
    first = missions[0].metadata
    for key in ("waypoint_seqs", "arrival_s", "departure_s", "waypoint_kinds", "waypoint_cells"):
        for m in missions:
            if key not in m.metadata:
                raise MissionError(f"{m.name}: metadata.{key} missing: the planned track needs the missions' timeline")
    arrival = np.asarray(first["arrival_s"], dtype=float)
    departure = np.asarray(first["departure_s"], dtype=float)
    for m in missions[1:]:
        if len(m.metadata["arrival_s"]) != len(arrival) or not np.allclose(m.metadata["arrival_s"], arrival, atol=1e-9):
            raise MissionError(f"{m.name}: metadata.arrival_s differs from {missions[0].name}'s: the missions are not "
                               "one synchronized set")
    lat0, lon0, alt0 = (float(v) for v in origin)
    pos, alts = [], []
    for m in missions:
        by_seq = {it.seq: it for it in m.items}
        seqs = m.metadata["waypoint_seqs"]
        if len(seqs) != len(arrival):
            raise MissionError(f"{m.name}: {len(seqs)} waypoint_seqs against {len(arrival)} arrival_s")
        try:
            items = [by_seq[int(s)] for s in seqs]
        except KeyError as exc:
            raise MissionError(f"{m.name}: metadata.waypoint_seqs names item {exc.args[0]}, not in the mission") from None
        lat = decode_deg_e7(np.array([it.x for it in items]))
        lon = decode_deg_e7(np.array([it.y for it in items]))
        h = float(m.home_alt_m) + np.array([it.z for it in items], dtype=float)
        pos.append(local_delta_enu(lat, lon, h, lat0, lon0, alt0))
        alts.append(np.array([it.z for it in items], dtype=float))
    p = np.stack(pos, axis=1)  # (M, N, 3)
    t = np.empty(2 * len(arrival))
    t[0::2], t[1::2] = arrival, departure
    pk = np.repeat(p, 2, axis=0)
    ak = np.repeat(np.stack(alts, axis=1), 2, axis=0)
    keep = t >= 0.0  # from the synchronized start t = 0 (the departure from the take-off hover)
    t, pk, ak = t[keep], pk[keep], ak[keep]
    pads = []
    for m in missions:
        lat = decode_deg_e7(np.array([m.items[_takeoff_index(m)].x]))
        lon = decode_deg_e7(np.array([m.items[_takeoff_index(m)].y]))
        pads.append(local_delta_enu(lat, lon, np.array([float(m.home_alt_m)]), lat0, lon0, alt0)[0])
    windows = _windows(missions[0], float(departure[-1]))  # the landing window ends with the hover before NAV_LAND
    return PlannedTrack(t, pk, windows, np.array(pads), float(arrival[-1]), (lat0, lon0, alt0), ak)


def _takeoff_index(m: Mission) -> int:
    for k, it in enumerate(m.items):
        if int(it.command) == 22:  # MAV_CMD_NAV_TAKEOFF
            return k
    raise MissionError(f"{m.name}: no NAV_TAKEOFF item: the launch pad is unknown")


def _windows(m: Mission, end_s: float) -> tuple[Window, ...]:
    segs = sorted(m.segments, key=lambda s: s.t_entry_s)
    if not segs:
        raise MissionError(f"{m.name}: no held segments")
    out = [Window(WindowKind.CHANGE, f"forming cell {segs[0].cell}", -1, 0.0, segs[0].t_entry_s)]
    for k, s in enumerate(segs):
        out.append(Window(WindowKind.HELD, f"cell {s.cell} held", s.cell, s.t_entry_s, s.t_exit_s))
        if k + 1 < len(segs):
            out.append(Window(WindowKind.CHANGE, f"cell {s.cell} -> cell {segs[k + 1].cell}", s.cell, s.t_exit_s,
                              segs[k + 1].t_entry_s))
    out.append(Window(WindowKind.CHANGE, f"landing from cell {segs[-1].cell}", segs[-1].cell, segs[-1].t_exit_s, end_s))
    return tuple(w for w in out if w.t1_s > w.t0_s)
