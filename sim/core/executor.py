"""Mission execution with autopilot semantics, for N vehicles at once.

The executor turns the uploaded ``MISSION_ITEM_INT`` lists (``mavstealth.model.mission_item``) into a
*reference* that the controller tracks: a point that moves along each leg at the commanded
ground speed. It never sees the planner's objects; only the items.

Semantics (ArduCopter-like; docs/sim.md has the full table):

* item 0 of an ArduPilot mission is home and is skipped; a mission starts at the item with
  ``current = 1`` (or the one given to :meth:`FleetExecutor.start`, as MISSION_START's param1);
* ``NAV_TAKEOFF``: vertical climb over the current position to ``z`` (relative to home) at
  ``takeoff_speed_m_s``;
* ``NAV_WAYPOINT``: straight leg to the waypoint; param1 hold (s) after arrival, param2
  acceptance radius (m, 0 = ``acceptance_radius_m``); lat = lon = 0 keeps the current position;
* ``DO_CHANGE_SPEED``: param1 0/1 air/ground speed (horizontal), 2 climb, 3 descent; param2 m/s
  (<= 0: unchanged); applies from the next leg on, clamped to the airframe limits;
* ``NAV_DELAY``: param1 seconds, or param1 = -1 and param2..4 UTC hour, minute, second (-1 =
  any) relative to the executor's ``epoch_utc``: the next instant with that time of day;
* ``NAV_LAND``: to the item's position (lat = lon = 0: here) at the current height, descent at
  ``descent_speed_m_s``, the last ``land_final_altitude_m`` at ``land_speed_m_s``; on the ground
  the vehicle disarms and is frozen;
* ``NAV_RETURN_TO_LAUNCH``: climb to ``rtl_altitude_m`` above home (if lower), fly home, land.

Timing (``VehicleParams.navigator``). ``IDEAL`` (default): a leg takes
``max(H / v_ground, |V| / v_vertical)``, with ``H`` and ``V`` the horizontal
and vertical parts of the leg in the local level frame. The reference does not stop at a
waypoint without hold: its time runs on into the next leg (pass-through), so a mission loses
and gains no time at waypoints and every UAV whose legs last equally long stays in step.
``ARDUCOPTER``: waypoint legs and take-offs follow ArduCopter's navigator
(``sim.core.navigator``: S-curve legs, slow-downs and corners at waypoints, lean and climb
limits, motor spool-up); a fast waypoint is reached at its turn mid-point without a radius
check, as on ArduCopter. Landings and RTL keep the ideal timing.

Reaching. A position item is *reached* when the reference arrives at it **and** the vehicle is
within the acceptance radius at that instant (interpolated between steps). If the vehicle is
not, the reference stops at the item, the item is reached when the vehicle enters the radius,
and the rest of the mission is flown that much later (only a ``NAV_DELAY`` to a UTC time
re-synchronizes). A take-off is reached within the radius of its top point, a landing when the
vehicle is within ``landed_tolerance_m`` of the ground.

Stepping. The runner asks for the reference over a block of steps (:meth:`FleetExecutor.reference`),
integrates the vehicles, and hands the positions back (:meth:`FleetExecutor.resolve`), which
checks every arrival in the block, emits the events and says how many steps hold (the block
is cut at the first arrival that changes the reference: a vehicle outside the radius, or a
wait that ends). Times are ``step * dt_s`` from the executor's start.
"""

from __future__ import annotations

import datetime as _dt
import enum
import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from mavstealth.model.errors import MissionError
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, Mission, MissionItem

from sim.core.navigator import NavLeg, Navigator, chain_trajectory, takeoff_profile
from sim.core.params import VehicleParams

DEFAULT_EPOCH_UTC = _dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=_dt.timezone.utc)
_RELATIVE_FRAMES = {MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT, 10, 11}
_ABSOLUTE_FRAMES = {MavFrame.GLOBAL, MavFrame.GLOBAL_INT}
_TIME_EPS_S = 1e-9
GUIDED_STEP_S = 0.1  # a GUIDED target's curved reference in chords this long


class EventKind(enum.Enum):
    REACHED = "reached"  # a position item reached (MISSION_ITEM_REACHED)
    WAITING = "waiting"  # the reference arrived but the vehicle is outside the radius
    LANDED = "landed"  # on the ground, disarmed
    COMPLETE = "complete"  # the last item is done
    SPEED_CLAMPED = "speed_clamped"  # a DO_CHANGE_SPEED beyond the airframe limit


@dataclass(frozen=True)
class MissionEvent:
    """Something that happened to one vehicle at ``t_s`` (s from the executor's start)."""

    t_s: float
    vehicle: int
    seq: int
    kind: EventKind
    detail: str = ""


class VehicleMode(enum.Enum):
    IDLE = "idle"  # on the ground, no mission running
    RUNNING = "running"
    WAITING = "waiting"  # reference stopped at an item the vehicle has not reached yet
    PAUSED = "paused"  # holding position (not running), the mission resumes where it stopped
    LANDED = "landed"  # mission ended on the ground
    LOITER = "loiter"  # mission ended in the air: holds the last position


class _Check(enum.IntEnum):
    NONE = 0
    RADIUS = 1
    LANDED = 2


@dataclass
class _Timeline:
    """Segments of one vehicle's reference: ``p(t) = p0 + vel (t - t0)`` for ``t0 <= t < t1``."""

    t0: np.ndarray  # (S,)
    t1: np.ndarray
    dur: np.ndarray
    p0: np.ndarray  # (S, 3)
    p1: np.ndarray
    vel: np.ndarray
    seq: np.ndarray  # current item while the segment runs
    reached: np.ndarray  # seq reported reached at the segment's end, -1 none
    check: np.ndarray  # _Check at the end
    radius: np.ndarray
    utc_period: np.ndarray  # > 0: a NAV_DELAY to a time of day (period s); 0 otherwise
    utc_tod: np.ndarray  # that time of day in s after the epoch's midnight
    final: int  # VehicleMode value index at the end: 0 loiter, 1 landed

    def __len__(self):
        return len(self.t0)

    def retime(self, start: int, t_s: float, epoch_tod_s: float) -> None:
        """Recompute ``t0, t1`` of segments ``start..`` from ``t_s`` (after a wait or pause)."""
        t = t_s
        for j in range(start, len(self.t0) - 1):
            self.t0[j] = t
            if self.utc_period[j] > 0:
                t = _next_time_of_day(t, self.utc_tod[j], self.utc_period[j], epoch_tod_s)
            else:
                t = t + self.dur[j]
            self.t1[j] = t
        self.t0[-1] = t
        self.t1[-1] = math.inf


def _next_time_of_day(t_s: float, tod_s: float, period_s: float, epoch_tod_s: float) -> float:
    """First sim time >= t_s whose time of day (mod period) is tod_s."""
    base = tod_s - epoch_tod_s
    n = math.ceil((t_s - base) / period_s - 1e-12)
    return base + n * period_s


@dataclass
class _Loaded:
    items: tuple[MissionItem, ...]
    autopilot: Autopilot
    enu: np.ndarray  # (n_items, 3), nan where the item has no position
    up: np.ndarray  # (n_items, 3) local vertical in the ENU frame (nan without position)


class FleetExecutor:
    """Mission logic for N vehicles in one local ENU frame.

    Parameters
    ----------
    n_vehicles : int
    params : VehicleParams
    origin_lat_deg, origin_lon_deg, origin_alt_m : float
        Origin of the ENU frame (WGS84, ellipsoidal height).
    dt_s : float
        Step of the simulation, s.
    epoch_utc : datetime, optional
        UTC time of ``t = 0`` (for NAV_DELAY to a time of day).
    """

    def __init__(self, n_vehicles: int, params: VehicleParams, origin_lat_deg: float, origin_lon_deg: float,
                 origin_alt_m: float, dt_s: float, epoch_utc: _dt.datetime | None = None):
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles = {n_vehicles}: must be >= 1")
        if not dt_s > 0:
            raise ValueError(f"dt_s = {dt_s}: must be > 0")
        self.n = n_vehicles
        self.params = params
        self.origin = (float(origin_lat_deg), float(origin_lon_deg), float(origin_alt_m))
        self.dt_s = float(dt_s)
        epoch = epoch_utc or DEFAULT_EPOCH_UTC
        if epoch.tzinfo is None:
            raise ValueError("epoch_utc must be timezone-aware (UTC)")
        self.epoch_utc = epoch.astimezone(_dt.timezone.utc)
        e = self.epoch_utc
        self._epoch_tod_s = e.hour * 3600 + e.minute * 60 + e.second + e.microsecond * 1e-6
        self.mode = [VehicleMode.IDLE] * n_vehicles
        self.home_geodetic = [self.origin] * n_vehicles  # (lat, lon, alt AMSL/ellipsoidal)
        self.home_enu = np.zeros((n_vehicles, 3))
        self._missions: list[_Loaded | None] = [None] * n_vehicles
        self._tl: list[_Timeline] = [self._hold_timeline(np.zeros(3), 0.0, -1) for _ in range(n_vehicles)]
        self._next = [0] * n_vehicles  # first segment whose end is not yet processed
        self._pending: list[tuple[_Timeline, int, float] | None] = [None] * n_vehicles  # wait/pause continuation
        self._wait_seq = [-1] * n_vehicles
        self._dirty = True
        self.events: list[MissionEvent] = []
        self._cur_seq = np.zeros(n_vehicles, dtype=int)
        self._t_commit = 0.0  # time of the last committed state

    # ------------------------------------------------------------------ geometry
    def geodetic_to_enu(self, lat_deg, lon_deg, alt_m) -> np.ndarray:
        """Geodetic (ellipsoidal height) -> ENU of this executor, (..., 3) metres."""
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, *self.origin)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    def enu_to_geodetic(self, enu_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU (..., 3) -> latitude, longitude (deg), ellipsoidal height (m)."""
        p = np.asarray(enu_m, dtype=float)
        lat, lon, h = pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], *self.origin)
        return np.asarray(lat), np.asarray(lon), np.asarray(h)

    def _up(self, lat_deg, lon_deg) -> np.ndarray:
        """Local vertical at (lat, lon) expressed in the ENU frame, (..., 3)."""
        lat = np.radians(lat_deg)
        lon = np.radians(lon_deg)
        up_ecef = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)
        la0, lo0 = math.radians(self.origin[0]), math.radians(self.origin[1])
        rot = np.array([
            [-math.sin(lo0), math.cos(lo0), 0.0],
            [-math.sin(la0) * math.cos(lo0), -math.sin(la0) * math.sin(lo0), math.cos(la0)],
            [math.cos(la0) * math.cos(lo0), math.cos(la0) * math.sin(lo0), math.sin(la0)],
        ])
        return up_ecef @ rot.T

    # ------------------------------------------------------------------ setup
    def set_home(self, i: int, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """Set vehicle ``i``'s home (ellipsoidal height); returns its ENU position (3,)."""
        self.home_geodetic[i] = (float(lat_deg), float(lon_deg), float(alt_m))
        self.home_enu[i] = self.geodetic_to_enu(lat_deg, lon_deg, alt_m)
        if self.mode[i] in (VehicleMode.IDLE, VehicleMode.LANDED):
            self._set_timeline(i, self._hold_timeline(self.home_enu[i], 0.0, -1, final=1))
        return self.home_enu[i].copy()

    def load_mission(self, i: int, mission: Mission | tuple[MissionItem, ...] | list[MissionItem],
                     autopilot: Autopilot | None = None, t_s: float = 0.0,
                     position_m: np.ndarray | None = None) -> None:
        """Load a mission (a :class:`Mission`, or its items) into vehicle ``i``.

        A :class:`Mission` also sets home (``home_*`` fields, or item 0 of an ArduPilot mission).
        A vehicle that is flying holds its position (``PAUSED`` at ``position_m``) until
        :meth:`start`; one on the ground stays there.

        Raises
        ------
        MissionError
            An item the sim cannot execute (command, frame), naming its seq.
        """
        if isinstance(mission, Mission):
            items = mission.items
            autopilot = mission.autopilot
            if mission.home_lat_deg or mission.home_lon_deg:
                self.set_home(i, mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_m)
            elif autopilot is Autopilot.ARDUPILOT and items and items[0].command == MavCmd.NAV_WAYPOINT:
                h = items[0].z if items[0].frame in _ABSOLUTE_FRAMES else self.origin[2] + items[0].z
                self.set_home(i, items[0].lat_deg, items[0].lon_deg, h)
        else:
            items = tuple(mission)
        autopilot = Autopilot(autopilot or Autopilot.PX4)
        home_h = self.home_geodetic[i][2]
        enu = np.full((len(items), 3), np.nan)
        up = np.full((len(items), 3), np.nan)
        lat = np.array([it.lat_deg for it in items])
        lon = np.array([it.lon_deg for it in items])
        h = np.zeros(len(items))
        has = np.zeros(len(items), dtype=bool)
        for k, it in enumerate(items):
            if autopilot is Autopilot.ARDUPILOT and k == 0:
                continue  # home placeholder
            try:
                cmd = MavCmd(it.command)
            except ValueError:
                raise MissionError(f"seq {it.seq}: command {it.command} is not executed by the sim "
                                   f"(supported: {', '.join(f'{c.name} ({c.value})' for c in SUPPORTED_COMMANDS)})") from None
            if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND):
                if it.frame in _RELATIVE_FRAMES:
                    h[k] = home_h + it.z
                elif it.frame in _ABSOLUTE_FRAMES:
                    h[k] = it.z
                else:
                    raise MissionError(f"seq {it.seq}: frame {it.frame} is not supported for {cmd.name} "
                                       f"(supported: 0, 3, 5, 6, 10, 11)")
                has[k] = it.x != 0 or it.y != 0
        if has.any():
            enu[has] = self.geodetic_to_enu(lat[has], lon[has], h[has])
            up[has] = self._up(lat[has], lon[has])
        for k, it in enumerate(items):  # take-off and position-less items keep their height
            if not has[k] and it.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND):
                enu[k, 2] = h[k]  # marker: height only (converted when the leg is built)
        self._missions[i] = _Loaded(tuple(items), autopilot, enu, up)
        self._cur_seq[i] = self._first_index(i)
        if self.mode[i] in (VehicleMode.RUNNING, VehicleMode.WAITING, VehicleMode.LOITER, VehicleMode.PAUSED):
            pos = self.reference_at(i, t_s) if position_m is None else np.asarray(position_m, float)
            self.mode[i] = VehicleMode.PAUSED
            self._pending[i] = None
            self._set_timeline(i, self._hold_timeline(pos, t_s, int(self._cur_seq[i]), final=0))

    def clear_mission(self, i: int, t_s: float = 0.0, position_m=None) -> None:
        """Remove vehicle ``i``'s mission (MISSION_CLEAR_ALL); a flying vehicle holds its position."""
        self._missions[i] = None
        self._cur_seq[i] = 0
        if self.mode[i] in (VehicleMode.RUNNING, VehicleMode.WAITING, VehicleMode.PAUSED, VehicleMode.LOITER):
            pos = self.reference_at(i, t_s) if position_m is None else np.asarray(position_m, float)
            self.mode[i] = VehicleMode.LOITER
            self._pending[i] = None
            self._set_timeline(i, self._hold_timeline(pos, t_s, 0, final=0))

    def _first_index(self, i: int) -> int:
        m = self._missions[i]
        if m is None or not m.items:
            return 0
        first = next((k for k, it in enumerate(m.items) if it.current == 1), 0)
        if m.autopilot is Autopilot.ARDUPILOT and first == 0:
            first = 1 if len(m.items) > 1 else 0
        return first

    def set_current(self, i: int, seq: int) -> None:
        """Set the item the next :meth:`start` begins with (MISSION_SET_CURRENT)."""
        m = self._missions[i]
        if m is None or not (0 <= seq < len(m.items)):
            raise MissionError(f"vehicle {i}: seq {seq} is not in the loaded mission")
        self._cur_seq[i] = seq

    def start(self, i: int, t_s: float, position_m, first_seq: int | None = None) -> None:
        """Start vehicle ``i``'s mission at ``t_s`` from ``position_m`` (MISSION_START).

        ``first_seq`` defaults to the current item.
        """
        m = self._missions[i]
        if m is None or not m.items:
            raise MissionError(f"vehicle {i}: no mission loaded")
        first = int(self._cur_seq[i] if first_seq is None else first_seq)
        if m.autopilot is Autopilot.ARDUPILOT and first == 0:
            first = 1
        if not 0 <= first < len(m.items):
            raise MissionError(f"vehicle {i}: first item {first} is not in the mission (0..{len(m.items) - 1})")
        tl = self._build(i, first, t_s, np.asarray(position_m, dtype=float))
        self.mode[i] = VehicleMode.RUNNING
        self._pending[i] = None
        self._set_timeline(i, tl)

    def pause(self, i: int, t_s: float, position_m=None) -> None:
        """Hold the reference where it is (not running); :meth:`resume` continues the mission.

        A vehicle ``WAITING`` for an item (its reference already there) brakes where it is,
        ``position_m`` (ArduCopter's BRAKE/LOITER); it has no continuation then: starting again
        flies from there to the current item (:meth:`start`).
        """
        if self.mode[i] is VehicleMode.WAITING and position_m is not None:
            self._pending[i] = None
            self.mode[i] = VehicleMode.PAUSED
            self._set_timeline(i, self._hold_timeline(np.asarray(position_m, dtype=float), t_s, int(self._wait_seq[i]), final=0))
            return
        if self.mode[i] is not VehicleMode.RUNNING:
            return
        tl = self._tl[i]
        j = self._segment_index(i, t_s)
        pos = self.reference_at(i, t_s)
        # Continuation: the rest of segment j from here, then the remaining segments.
        rest = _slice_timeline(tl, j)
        frac = 0.0 if not np.isfinite(tl.t1[j]) or tl.dur[j] <= 0 else (tl.t1[j] - t_s) / max(tl.t1[j] - tl.t0[j], 1e-300)
        rest.p0[0] = pos
        if rest.utc_period[0] <= 0:
            rest.dur[0] = tl.dur[j] * frac
        self._pending[i] = (rest, 0, t_s)
        self.mode[i] = VehicleMode.PAUSED
        self._set_timeline(i, self._hold_timeline(pos, t_s, int(tl.seq[j]), final=0))

    def guided(self, i: int, t_s: float, position_m, velocity_m_s, accel_m_s2, horizon_s: float = 3.0) -> None:
        """A GUIDED position target with its velocity and acceleration (ArduCopter's
        SET_POSITION_TARGET with all three): the reference runs ``p + v tau + a tau^2 / 2`` from
        ``t_s`` (chords ``GUIDED_STEP_S`` long) until the velocity reaches zero along ``v`` (a
        brake's end) or for ``horizon_s``, then holds. The vehicle is held (PAUSED: a mission
        started later flies from where it is); its mission's continuation is dropped."""
        p, v, a = (np.asarray(x, dtype=float).reshape(3) for x in (position_m, velocity_m_s, accel_m_s2))
        vv, aa = float(v @ v), float(a @ a)
        t_end = horizon_s
        if aa > 0 and float(v @ a) < 0:  # decelerating: until at rest along v
            t_end = min(t_end, -float(v @ a) / aa)
        elif aa == 0 and vv == 0:
            t_end = 0.0
        steps = int(math.ceil(t_end / GUIDED_STEP_S - 1e-9)) if t_end > 0 else 0
        tau = np.linspace(0.0, t_end, steps + 1) if steps else np.array([0.0])
        pts = p[None] + v[None] * tau[:, None] + 0.5 * a[None] * tau[:, None] ** 2
        n = len(pts)
        dur = np.append(np.diff(tau), math.inf)
        vel = np.zeros((n, 3))
        if n > 1:
            vel[:-1] = np.diff(pts, axis=0) / np.diff(tau)[:, None]
        t0 = t_s + np.concatenate([[0.0], np.cumsum(np.diff(tau))]) if n > 1 else np.array([t_s])
        seq = int(self._tl[i].seq[-1]) if len(self._tl[i]) else int(self._cur_seq[i])
        tl = _Timeline(
            t0=t0, t1=np.append(t0[1:], math.inf), dur=dur, p0=pts.copy(), p1=np.vstack([pts[1:], pts[-1:]]),
            vel=vel, seq=np.full(n, seq), reached=np.full(n, -1), check=np.zeros(n, dtype=int),
            radius=np.zeros(n), utc_period=np.zeros(n), utc_tod=np.zeros(n), final=0,
        )
        self.mode[i] = VehicleMode.PAUSED
        self._pending[i] = None
        self._set_timeline(i, tl)

    def resume(self, i: int, t_s: float) -> None:
        if self.mode[i] is not VehicleMode.PAUSED or self._pending[i] is None:
            return
        rest, _, _ = self._pending[i]
        self._pending[i] = None
        rest.retime(0, t_s, self._epoch_tod_s)
        self.mode[i] = VehicleMode.RUNNING
        self._set_timeline(i, rest)

    # ------------------------------------------------------------------ timelines
    def _hold_timeline(self, pos, t_s, seq, final=1) -> _Timeline:
        p = np.asarray(pos, dtype=float).reshape(1, 3)
        return _Timeline(
            t0=np.array([t_s]), t1=np.array([math.inf]), dur=np.array([math.inf]), p0=p.copy(), p1=p.copy(),
            vel=np.zeros((1, 3)), seq=np.array([seq]), reached=np.array([-1]), check=np.array([0]),
            radius=np.array([0.0]), utc_period=np.array([0.0]), utc_tod=np.array([0.0]), final=final,
        )

    def _set_timeline(self, i: int, tl: _Timeline) -> None:
        self._tl[i] = tl
        self._next[i] = 0
        self._dirty = True

    def _build(self, i: int, first: int, t_s: float, pos0: np.ndarray) -> _Timeline:
        """Compile items ``first..`` into reference segments starting at ``t_s`` from ``pos0``.

        Each command has its compiler in :data:`_COMPILERS`; a landing (NAV_LAND, RTL) ends the
        mission.
        """
        c = _Compiler(self, i, t_s, pos0)
        items = self._missions[i].items
        k = first
        while k < len(items):
            it = items[k]
            compile_item = _COMPILERS.get(it.command)
            if compile_item is None:
                raise MissionError(f"seq {it.seq}: command {it.command} is not executed by the sim")
            if it.command not in _CHAIN_COMMANDS:
                c.flush()  # the navigator stops before any other navigation command
            if compile_item(c, k, it):
                break
            k += 1
        c.flush()
        tl = c.timeline(items[min(k, len(items) - 1)].seq)
        tl.retime(0, t_s, self._epoch_tod_s)
        return tl

    def _target(self, i: int, k: int, pos: np.ndarray) -> np.ndarray:
        m = self._missions[i]
        if np.all(np.isfinite(m.enu[k])):
            return m.enu[k].copy()
        # lat = lon = 0: here, at the item's height
        lat, lon, _ = self.enu_to_geodetic(pos)
        return self.geodetic_to_enu(lat, lon, m.enu[k, 2])

    # ------------------------------------------------------------------ reference
    def _flatten(self) -> None:
        tls = self._tl
        self._counts = np.array([len(t) for t in tls])
        self._offsets = np.concatenate([[0], np.cumsum(self._counts)[:-1]])
        self._f_t0 = np.concatenate([t.t0 for t in tls])
        self._f_t1 = np.concatenate([t.t1 for t in tls])
        vel = np.concatenate([t.vel for t in tls])
        p0 = np.concatenate([t.p0 for t in tls])
        t0 = np.where(np.isfinite(self._f_t0), self._f_t0, 0.0)
        self._f_vel = vel.T.copy()  # (3, S)
        self._f_icpt = (p0 - vel * t0[:, None]).T.copy()  # p(t) = icpt + vel t
        self._f_vid = np.repeat(np.arange(self.n), self._counts)
        self._dirty = False

    def reference(self, k0: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity of every vehicle at steps ``k0 .. k0+steps-1``.

        Returns
        -------
        p_ref, v_ref : (3, N, steps) arrays
            Metres and m/s, axis-major.
        """
        if self._dirty:
            self._flatten()
        dt = self.dt_s
        t_block0 = k0 * dt
        span = steps * dt + 10.0
        big = 4.0 * span
        keys = self._f_vid * big + np.clip(self._f_t1 - t_block0, -1.0, 2.0 * span)
        t_rel = np.arange(steps) * dt
        t_abs = (k0 + np.arange(steps)) * dt
        base = np.arange(self.n) * big
        j0 = np.searchsorted(keys, base, side="right")
        j1 = np.searchsorted(keys, base + t_rel[-1], side="right")
        # Vehicles that stay on one segment through the block: one broadcast.
        p_ref = self._f_icpt[:, j0][:, :, None] + self._f_vel[:, j0][:, :, None] * t_abs
        vel = np.broadcast_to(self._f_vel[:, j0][:, :, None], (3, self.n, steps)).copy()
        cross = np.nonzero(j0 != j1)[0]
        if cross.size:
            query = (base[cross, None] + t_rel[None, :]).ravel()
            idx = np.searchsorted(keys, query, side="right")
            v_c = np.take(self._f_vel, idx, axis=1).reshape(3, cross.size, steps)
            p_c = np.take(self._f_icpt, idx, axis=1).reshape(3, cross.size, steps)
            p_c += v_c * t_abs
            p_ref[:, cross] = p_c
            vel[:, cross] = v_c
        return p_ref, vel

    def _segment_index(self, i: int, t_s: float) -> int:
        tl = self._tl[i]
        return int(min(np.searchsorted(tl.t1, t_s, side="right"), len(tl) - 1))

    def reference_at(self, i: int, t_s: float) -> np.ndarray:
        tl = self._tl[i]
        j = self._segment_index(i, t_s)
        return tl.p0[j] + tl.vel[j] * (t_s - tl.t0[j])

    def current_seq(self, i: int) -> int:
        """The item vehicle ``i`` is executing (MISSION_CURRENT)."""
        if self.mode[i] in (VehicleMode.RUNNING, VehicleMode.WAITING):
            tl = self._tl[i]
            return int(tl.seq[self._segment_index(i, self._t_commit)])
        return int(self._cur_seq[i])

    # ------------------------------------------------------------------ arrivals
    def resolve(self, k0: int, p: np.ndarray, valid: int) -> tuple[int, list[tuple[int, int]]]:
        """Check the arrivals of a block and commit it.

        Parameters
        ----------
        k0 : int
            Step of the block's first state.
        p : (3, N, K+1) array
            Positions (as the vehicles measure them) at steps ``k0 .. k0+K``.
        valid : int
            States ``0..valid`` of the block are trustworthy (the integrator's limit).

        Returns
        -------
        n_commit : int
            The block holds for steps ``k0 .. k0+n_commit`` (the state at ``k0+n_commit`` is
            the start of the next block).
        frozen : list of (vehicle, step within the block)
            Vehicles that landed; from that state on they stay where they are.
        """
        dt = self.dt_s
        t_first = k0 * dt
        t_last = (k0 + valid) * dt
        stop = valid
        decisions = []  # (k, kind, i, j): kind 0 pass, 1 fail, 2 wait ends
        limit = t_last + _TIME_EPS_S
        due = [i for i, (tl, nx, mode) in enumerate(zip(self._tl, self._next, self.mode))
               if mode is VehicleMode.WAITING or (mode is VehicleMode.RUNNING and nx < len(tl) - 1 and tl.t1[nx] <= limit)]
        for i in due:
            mode = self.mode[i]
            tl = self._tl[i]
            if mode is VehicleMode.WAITING:
                j = len(tl) - 1
                hit = self._condition(tl.check[j], tl.p1[j], tl.radius[j], p[:, i, 1:valid + 1], i)
                if hit.any():
                    k = int(np.argmax(hit)) + 1
                    decisions.append((k, 2, i, j))
                    stop = min(stop, k)
                continue
            if mode is not VehicleMode.RUNNING:
                continue
            j = self._next[i]
            while j < len(tl) - 1 and tl.t1[j] <= t_last + _TIME_EPS_S:
                t1 = tl.t1[j]
                k = max(0, math.ceil((t1 - t_first) / dt - 1e-7))
                if k > stop:
                    break
                chk = tl.check[j]
                ok = True
                if chk == _Check.RADIUS:
                    if k == 0:
                        at = p[:, i, 0]
                    else:
                        f = (t1 - (t_first + (k - 1) * dt)) / dt
                        at = p[:, i, k - 1] + f * (p[:, i, k] - p[:, i, k - 1])
                    ok = float(np.linalg.norm(at - tl.p1[j])) <= tl.radius[j] + 1e-9
                elif chk == _Check.LANDED:
                    ok = bool(self._condition(chk, tl.p1[j], 0.0, p[:, i, k:k + 1], i)[0])
                if ok:
                    decisions.append((k, 0, i, j))
                    j += 1
                else:
                    decisions.append((k, 1, i, j))
                    stop = min(stop, k)
                    break
        frozen: list[tuple[int, int]] = []
        decisions.sort(key=lambda d: (d[0], d[2]))
        for k, kind, i, j in decisions:
            if k > stop:
                continue
            tl = self._tl[i]
            t_k = (k0 + k) * dt
            if kind == 0:
                self._next[i] = j + 1
                if tl.reached[j] >= 0:
                    self.events.append(MissionEvent(float(tl.t1[j]), i, int(tl.reached[j]), EventKind.REACHED))
                if tl.check[j] == _Check.LANDED:
                    self._finish_landed(i, float(tl.t1[j]), k, frozen)
                elif j + 1 == len(tl) - 1:
                    self._finish(i, float(tl.t1[j]))
            elif kind == 1:
                if k < stop:
                    continue
                self._enter_wait(i, j, float(tl.t1[j]))
            else:
                if k < stop:
                    continue
                self._end_wait(i, t_k, k, frozen)
        self._t_commit = (k0 + stop) * dt
        for i in {d[2] for d in decisions}:
            if self.mode[i] in (VehicleMode.RUNNING, VehicleMode.WAITING):
                self._cur_seq[i] = self.current_seq(i)
        return stop, frozen

    def _condition(self, check, target, radius, pts, i) -> np.ndarray:
        """Whether positions pts (3, m) satisfy an arrival condition."""
        if check == _Check.LANDED:
            g = self.home_geodetic[i][2]
            lat, lon, h = self.enu_to_geodetic(pts.T)
            return np.abs(np.asarray(h) - g) <= self.params.landed_tolerance_m
        if check == _Check.RADIUS:
            d = pts - target[:, None]
            return np.sqrt((d * d).sum(axis=0)) <= radius + 1e-9
        return np.ones(pts.shape[1], dtype=bool)

    def _enter_wait(self, i: int, j: int, t_s: float) -> None:
        tl = self._tl[i]
        self._pending[i] = (_slice_timeline(tl, j + 1), 0, t_s)
        # the wait: hold at the item, its check pending, until met
        w = self._hold_timeline(tl.p1[j], t_s, int(tl.seq[j]), final=tl.final)
        w.check[0], w.radius[0], w.reached[0] = tl.check[j], tl.radius[j], tl.reached[j]
        self.mode[i] = VehicleMode.WAITING
        self._wait_seq[i] = int(tl.seq[j])
        self.events.append(MissionEvent(t_s, i, int(tl.seq[j]), EventKind.WAITING,
                                        "vehicle outside the acceptance radius when the reference arrived"))
        self._set_timeline(i, w)

    def _end_wait(self, i: int, t_s: float, k: int, frozen) -> None:
        w = self._tl[i]
        rest, _, _ = self._pending[i]
        self._pending[i] = None
        if w.reached[0] >= 0:
            self.events.append(MissionEvent(t_s, i, int(w.reached[0]), EventKind.REACHED))
        if w.check[0] == _Check.LANDED:
            self._finish_landed(i, t_s, k, frozen)
            return
        rest.retime(0, t_s, self._epoch_tod_s)
        self.mode[i] = VehicleMode.RUNNING
        self._set_timeline(i, rest)
        if len(rest) == 1:
            self._finish(i, t_s)

    def _finish(self, i: int, t_s: float) -> None:
        self.mode[i] = VehicleMode.LOITER
        tl = self._tl[i]
        self._cur_seq[i] = int(tl.seq[-1])
        self.events.append(MissionEvent(t_s, i, int(tl.seq[-1]), EventKind.COMPLETE))

    def _finish_landed(self, i: int, t_s: float, k: int, frozen) -> None:
        tl = self._tl[i]
        self.mode[i] = VehicleMode.LANDED
        self._cur_seq[i] = int(tl.seq[-1])
        self.events.append(MissionEvent(t_s, i, int(tl.seq[-1]), EventKind.LANDED))
        self.events.append(MissionEvent(t_s, i, int(tl.seq[-1]), EventKind.COMPLETE))
        frozen.append((i, k))

    def freeze(self, i: int, position_m, t_s: float) -> None:
        """Hold vehicle ``i``'s reference at ``position_m`` (a landed vehicle on the ground)."""
        self._set_timeline(i, self._hold_timeline(position_m, t_s, int(self._tl[i].seq[-1])))

    @property
    def active(self) -> np.ndarray:
        """Vehicles whose dynamics run (flying or about to): not idle and not landed, (N,) bool."""
        return np.array([m not in (VehicleMode.IDLE, VehicleMode.LANDED) for m in self.mode])

    def done(self) -> bool:
        """Every vehicle that was started has finished its mission."""
        return all(m in (VehicleMode.IDLE, VehicleMode.LANDED, VehicleMode.LOITER) for m in self.mode)


class _Compiler:
    """One vehicle's items compiled into reference segments: the state the commands share.

    ``rows`` are the segments so far, ``(dur, p0, p1, seq, reached, check, radius, utc_period,
    utc_tod)``; ``pos`` is where the reference stands after them, ``up`` the local vertical
    there; ``speed``, ``climb``, ``descent`` the current navigation speeds (DO_CHANGE_SPEED).
    """

    def __init__(self, ex: FleetExecutor, i: int, t_s: float, pos0: np.ndarray):
        p = ex.params
        self.ex, self.i, self.t_s, self.p = ex, i, t_s, p
        self.mission = ex._missions[i]
        self.rows: list[tuple] = []
        self.pos = pos0.copy()
        self.up = ex._up(ex.home_geodetic[i][0], ex.home_geodetic[i][1])
        self.speed = p.cruise_speed_m_s
        self.climb, self.descent = p.climb_speed_m_s, p.descent_speed_m_s
        self.final = 0
        self.nav = p.arducopter if p.navigator is Navigator.ARDUCOPTER else None
        self.chain: list[NavLeg] = []  # fast-waypoint legs not yet turned into segments
        self.chain_origin = self.pos.copy()
        if self.nav is not None:
            self.speed = min(self.nav.wp_speed_m_s, p.max_horizontal_speed_m_s)
            self.climb = min(self.nav.wp_speed_up_m_s, p.max_vertical_speed_m_s)
            self.descent = min(self.nav.wp_speed_dn_m_s, p.max_vertical_speed_m_s)

    # ---- the ArduCopter navigator: chains of waypoint legs
    def nav_leg(self, target, seq, radius) -> None:
        """A waypoint leg for the navigator; flown when the chain ends (:meth:`flush`)."""
        if not self.chain:
            self.chain_origin = self.pos.copy()
        d = self._autopilot_ned(target) - self._autopilot_ned(self.pos)
        self.chain.append(NavLeg(target.copy(), seq, self.speed, self.climb, self.descent, radius,
                                 float(np.linalg.norm(d))))
        self.pos = target.copy()

    def _autopilot_ned(self, point) -> np.ndarray:
        """Where ArduPilot puts an ENU point: north/east/up metres from home in its flat-earth frame
        (``Location::get_distance_NE``: 1e-7 deg = 0.011131884502145034 m, east scaled by the
        cosine of the mean latitude)."""
        lat, lon, h = self.ex.enu_to_geodetic(point)
        lat0, lon0, h0 = self.ex.home_geodetic[self.i]
        scale = 0.011131884502145034e7
        north = (float(lat) - lat0) * scale
        east = (float(lon) - lon0) * scale * max(math.cos(math.radians(0.5 * (float(lat) + lat0))), 0.01)
        return np.array([north, east, float(h) - h0])

    def flush(self) -> None:
        """Turn the pending chain (fast waypoints, a stop at its end) into segments."""
        if not self.chain:
            return
        legs, self.chain = self.chain, []
        res = chain_trajectory(self.chain_origin, legs, self.nav, self.up)
        last = legs[-1]
        self._append_points(res.t_s, res.p_m, res.reached_s, [lg.seq for lg in legs],
                            max(last.radius_m, self.nav.wp_radius_m))
        self.pos = res.p_m[-1].copy()

    def _append_points(self, t, pts, reached_s, seqs, radius) -> None:
        """Segments between timed target points; the item of each is the leg not yet reached,
        and a segment ends where a leg is reached (the last one checked against ``radius``)."""
        t = np.asarray(t, float)
        reached_s = np.asarray(reached_s, float)
        if t.size < 2:  # nothing to fly: the waypoint is reached at once
            t = np.array([0.0, 0.0])
            pts = np.repeat(np.asarray(pts, float)[:1], 2, axis=0)
        ends = t[1:]
        leg = np.minimum(np.searchsorted(reached_s, ends - 1e-9, side="left"), len(seqs) - 1)
        at_reach = np.abs(reached_s[leg] - ends) <= 1e-9
        seq_arr = np.asarray(seqs)[leg]
        check = np.zeros(ends.size, dtype=int)
        check[-1] = int(_Check.RADIUS)
        at_reach[-1] = True
        self.rows.append(_Block(np.diff(t), pts[:-1].copy(), pts[1:].copy(), seq_arr,
                                np.where(at_reach, seq_arr, -1), check, np.where(check > 0, radius, 0.0)))

    def move(self, target, seq, check=_Check.NONE, radius=0.0, reached=-1, h_speed=None, v_speed=None) -> None:
        """A straight leg to ``target``: ``max(H / v_ground, |V| / v_vertical)`` long."""
        d = target - self.pos
        v_part = float(d @ self.up)
        h_part = float(np.linalg.norm(d - v_part * self.up))
        vs = v_speed if v_speed is not None else (self.climb if v_part > 0 else self.descent)
        hs = self.speed if h_speed is None else h_speed
        dur = max(h_part / hs if h_part > 0 else 0.0, abs(v_part) / vs if v_part != 0 else 0.0)
        self.rows.append((dur, self.pos.copy(), target.copy(), seq, reached, int(check), radius, 0.0, 0.0))
        self.pos = target.copy()

    def hold(self, dur, seq, utc=None) -> None:
        """Stay ``dur`` seconds, or (``utc = (period_s, time_of_day_s)``) until a time of day."""
        period, tod = (0.0, 0.0) if utc is None else utc
        self.rows.append((dur, self.pos.copy(), self.pos.copy(), seq, -1, 0, 0.0, period, tod))

    def ground_below(self, point) -> np.ndarray:
        """ENU of the ground (home height) under an ENU point."""
        lat, lon, _ = self.ex.enu_to_geodetic(point)
        return self.ex.geodetic_to_enu(lat, lon, self.ex.home_geodetic[self.i][2])

    def land(self, seq, where=None) -> None:
        """Fly level to ``where`` (if given), descend, the last part slower; the mission ends landed."""
        p, up, pos = self.p, self.up, self.pos
        target = pos.copy() if where is None else where
        g = self.ground_below(target)
        height = float((pos - self.ground_below(pos)) @ up)
        if where is not None and np.linalg.norm((target - pos) - ((target - pos) @ up) * up) > 0.01:
            self.move(g + height * up, seq)
        final_h = min(p.land_final_altitude_m, max(height, 0.0))
        if height > final_h:
            self.move(g + final_h * up, seq, v_speed=p.land_descent_speed_m_s)
        self.move(g, seq, check=_Check.LANDED, reached=seq, v_speed=p.land_speed_m_s)
        self.final = 1

    def timeline(self, last_seq: int) -> _Timeline:
        """The segments as a :class:`_Timeline` (not yet timed), ending in a hold at ``pos``."""
        rows = []
        for r in self.rows:
            if isinstance(r, _Block):
                rows.extend(r.rows())
            else:
                rows.append(r)
        n_rows = len(rows) + 1
        tl = _Timeline(
            t0=np.zeros(n_rows), t1=np.zeros(n_rows), dur=np.zeros(n_rows),
            p0=np.zeros((n_rows, 3)), p1=np.zeros((n_rows, 3)), vel=np.zeros((n_rows, 3)),
            seq=np.zeros(n_rows, dtype=int), reached=np.full(n_rows, -1), check=np.zeros(n_rows, dtype=int),
            radius=np.zeros(n_rows), utc_period=np.zeros(n_rows), utc_tod=np.zeros(n_rows), final=self.final,
        )
        for j, (dur, a, b, seq, reached, check, radius, period, tod) in enumerate(rows):
            tl.dur[j], tl.p0[j], tl.p1[j], tl.seq[j], tl.reached[j] = dur, a, b, seq, reached
            tl.check[j], tl.radius[j], tl.utc_period[j], tl.utc_tod[j] = check, radius, period, tod
            if dur > 0:
                tl.vel[j] = (b - a) / dur
        tl.dur[-1] = math.inf
        tl.p0[-1] = tl.p1[-1] = self.pos
        tl.seq[-1] = last_seq
        return tl


@dataclass
class _Block:
    """Many segments at once (the navigator's): arrays of :class:`_Compiler` row fields."""

    dur: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    seq: np.ndarray
    reached: np.ndarray
    check: np.ndarray
    radius: np.ndarray

    def rows(self):
        for j in range(self.dur.size):
            yield (float(self.dur[j]), self.p0[j], self.p1[j], int(self.seq[j]), int(self.reached[j]),
                   int(self.check[j]), float(self.radius[j]), 0.0, 0.0)


# One compiler per command: ``compile(c, k, item)`` appends the item's segments to ``c`` and
# returns True where the mission ends (a landing).


def _compile_change_speed(c: _Compiler, k: int, it: MissionItem) -> bool:
    """DO_CHANGE_SPEED: param1 0/1 ground (horizontal), 2 climb, 3 descent; param2 m/s (<= 0: unchanged)."""
    p = c.p
    value = float(it.param2)
    if value > 0:
        kind = int(round(it.param1))
        if kind in (0, 1):
            limit = p.max_horizontal_speed_m_s
            c.speed = min(value, limit)
        elif kind == 2:
            limit = p.max_vertical_speed_m_s
            c.climb = min(value, limit)
        elif kind == 3:
            limit = p.max_vertical_speed_m_s
            c.descent = min(value, limit)
        else:
            raise MissionError(f"seq {it.seq}: DO_CHANGE_SPEED speed type {kind} (param1): allowed 0-3")
        if value > limit:
            c.ex.events.append(MissionEvent(c.t_s, c.i, it.seq, EventKind.SPEED_CLAMPED,
                                            f"{value:g} m/s clamped to {limit:g} m/s"))
    return False


def _compile_takeoff(c: _Compiler, k: int, it: MissionItem) -> bool:
    """NAV_TAKEOFF: vertical climb to ``z`` (or the default take-off altitude) at the take-off speed."""
    p = c.p
    alt = it.z if it.z > 0 else p.takeoff_altitude_m
    g = c.ground_below(c.pos)
    target = g + alt * c.up
    if c.nav is None:
        c.move(target, it.seq, _Check.RADIUS, p.acceptance_radius_m, it.seq, v_speed=p.takeoff_speed_m_s)
        return False
    if float((c.pos - g) @ c.up) <= p.landed_tolerance_m:
        c.hold(c.nav.takeoff_delay_s, it.seq)  # arming done: the motors spool up
    climb = takeoff_profile(float((target - c.pos) @ c.up), c.nav)
    leg = NavLeg(target, it.seq, c.speed, c.nav.wp_speed_up_m_s, c.nav.wp_speed_dn_m_s)
    res = chain_trajectory(c.pos, [leg], c.nav, c.up, curves=[climb])
    c._append_points(res.t_s, res.p_m, res.reached_s, [it.seq], p.acceptance_radius_m)
    c.pos = target.copy()
    return False


def _compile_waypoint(c: _Compiler, k: int, it: MissionItem) -> bool:
    """NAV_WAYPOINT: straight leg, param1 hold (s), param2 acceptance radius (m, 0: default)."""
    target = c.ex._target(c.i, k, c.pos)
    radius = float(it.param2) if it.param2 > 0 else c.p.acceptance_radius_m
    if c.nav is not None:
        c.nav_leg(target, it.seq, radius)
        if it.param1 > 0:  # a hold: the navigator stops here
            c.flush()
            c.hold(float(it.param1), it.seq)
    else:
        c.move(target, it.seq, _Check.RADIUS, radius, it.seq)
        if it.param1 > 0:
            c.hold(float(it.param1), it.seq)
    if np.all(np.isfinite(c.mission.up[k])):
        c.up = c.mission.up[k]
    return False


def _compile_delay(c: _Compiler, k: int, it: MissionItem) -> bool:
    """NAV_DELAY: param1 seconds, or param1 = -1 and param2..4 UTC hour, minute, second (-1 = any)."""
    if it.param1 >= 0:
        c.hold(float(it.param1), it.seq)
        return False
    hh, mm, ss = (int(round(x)) for x in (it.param2, it.param3, it.param4))
    ss = max(ss, 0)
    if hh >= 0:
        utc = (86400.0, hh * 3600.0 + max(mm, 0) * 60.0 + ss)
    elif mm >= 0:
        utc = (3600.0, mm * 60.0 + ss)
    else:
        utc = (60.0, float(ss))
    c.hold(0.0, it.seq, utc)
    return False


def _compile_land(c: _Compiler, k: int, it: MissionItem) -> bool:
    """NAV_LAND at the item's position (lat = lon = 0: here)."""
    where = None
    if it.x != 0 or it.y != 0:
        where = c.ex._target(c.i, k, c.pos)
    c.land(it.seq, where)
    return True


def _compile_rtl(c: _Compiler, k: int, it: MissionItem) -> bool:
    """NAV_RETURN_TO_LAUNCH: climb to the RTL altitude (if lower), fly home, land."""
    p, ex, seq = c.p, c.ex, it.seq
    g = c.ground_below(c.pos)
    height = float((c.pos - g) @ c.up)
    if height < p.rtl_altitude_m:
        c.move(g + p.rtl_altitude_m * c.up, seq)
        height = p.rtl_altitude_m
    home_up = ex._up(*ex.home_geodetic[c.i][:2])
    c.move(ex.home_enu[c.i] + height * home_up, seq)
    c.up = home_up
    c.land(seq)
    return True


_COMPILERS = {
    MavCmd.NAV_WAYPOINT: _compile_waypoint,
    MavCmd.NAV_TAKEOFF: _compile_takeoff,
    MavCmd.NAV_LAND: _compile_land,
    MavCmd.NAV_RETURN_TO_LAUNCH: _compile_rtl,
    MavCmd.NAV_DELAY: _compile_delay,
    MavCmd.DO_CHANGE_SPEED: _compile_change_speed,
}
SUPPORTED_COMMANDS = tuple(_COMPILERS)
_CHAIN_COMMANDS = (MavCmd.NAV_WAYPOINT, MavCmd.DO_CHANGE_SPEED)  # a fast-waypoint chain runs through these  # what the sim executes (load_mission refuses the rest)


def _slice_timeline(tl: _Timeline, start: int) -> _Timeline:
    s = slice(start, None)
    return _Timeline(
        t0=tl.t0[s].copy(), t1=tl.t1[s].copy(), dur=tl.dur[s].copy(), p0=tl.p0[s].copy(), p1=tl.p1[s].copy(),
        vel=tl.vel[s].copy(), seq=tl.seq[s].copy(), reached=tl.reached[s].copy(), check=tl.check[s].copy(),
        radius=tl.radius[s].copy(), utc_period=tl.utc_period[s].copy(), utc_tod=tl.utc_tod[s].copy(),
        final=tl.final,
    )
