"""Served vehicles fly with the sim core: one :class:`sim.core.runner.FleetSim` for all of them.

:class:`FleetFlight` owns the fleet sim (vectorized, N vehicles in lockstep) and hands each
endpoint a :class:`VehicleFlight`, a view of one vehicle that implements
:class:`sim.mavlink.endpoint.Flight`. ``sim.mavlink.serve.SimServer`` advances the fleet once per loop
pass (``FleetFlight.advance``); the endpoints then read positions and events from their views.
No flight model lives here: this is only the adapter between MAVLink state (armed, mode,
current item) and the executor's start/pause/resume.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pymap3d

from mavstealth.model.errors import MissionError
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, MissionItem

from sim.core.executor import EventKind, MissionEvent, VehicleMode
from sim.mavlink.endpoint import FlightEvent, FlightState
from sim.core.params import VehicleParams
from sim.core.runner import FleetSim

_STARTABLE = (VehicleMode.IDLE, VehicleMode.LANDED, VehicleMode.LOITER)
_EVENT_KINDS = {EventKind.REACHED: FlightEvent.REACHED, EventKind.LANDED: FlightEvent.LANDED,
                EventKind.COMPLETE: FlightEvent.COMPLETE}


class FleetFlight:
    """The flight of ``n`` served vehicles.

    Parameters
    ----------
    n_vehicles : int
    params : VehicleParams
    origin : (lat_deg, lon_deg, alt_m)
        ENU origin of the fleet sim (e.g. the first vehicle's home).
    homes : sequence of (lat_deg, lon_deg, alt_m)
        Home of each vehicle (where it stands until a mission moves it).
    rate_hz : float
        Sim rate of the fleet (50 Hz default).
    **fleet_kwargs
        Passed to :class:`FleetSim` (``disturbance``, ``rng``, ``epoch_utc``).
    """

    def __init__(self, n_vehicles: int, params: VehicleParams, origin: tuple[float, float, float],
                 homes, rate_hz: float = 50.0, **fleet_kwargs):
        self.sim = FleetSim(n_vehicles, params, origin, rate_hz=rate_hz, **fleet_kwargs)
        self.homes = [tuple(map(float, h)) for h in homes]
        if len(self.homes) != n_vehicles:
            raise ValueError(f"homes: {len(self.homes)} given for {n_vehicles} vehicles")
        for i, (lat, lon, alt) in enumerate(self.homes):
            self.sim.set_home(i, lat, lon, alt)
        self._events: dict[int, list[MissionEvent]] = defaultdict(list)
        self._version = 0  # bumped whenever positions may have changed
        self._cache_version = -1
        self._geo = self._vel_ned = None
        self.views = [VehicleFlight(self, i) for i in range(n_vehicles)]

    @property
    def step_s(self) -> float:
        return self.sim.dt_s

    def advance(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` of sim time (whole steps) and sort the events."""
        steps = int(round(dt_s / self.sim.dt_s))
        if steps <= 0:
            return
        self._version += 1
        if not self.sim.executor.active.any():
            # Everyone idle on the ground: nothing moves, only the clock (NAV_DELAY to UTC) runs.
            self.sim.k += steps
            return
        for event in self.sim.step(steps):
            self._events[event.vehicle].append(event)

    def touched(self) -> None:
        """Positions may have changed outside :meth:`advance` (a mission loaded, a start)."""
        self._version += 1

    def geodetic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Latitude, longitude (deg), height above home (m) and NED velocity (N, 3) of every
        vehicle, computed once per change for the whole fleet (vectorized pymap3d)."""
        if self._cache_version != self._version:
            exe = self.sim.executor
            p = self.sim.state.position_m
            lat, lon, h = exe.enu_to_geodetic(p)
            lat, lon, h = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h)
            home_h = np.array([g[2] for g in exe.home_geodetic])
            v = self.sim.state.velocity_m_s
            u, vv, w = pymap3d.enu2uvw(v[:, 0], v[:, 1], v[:, 2], exe.origin[0], exe.origin[1])
            e, n, up = pymap3d.uvw2enu(u, vv, w, lat, lon)
            self._geo = (lat, lon, h - home_h)
            self._vel_ned = np.stack([np.atleast_1d(n), np.atleast_1d(e), -np.atleast_1d(up)], axis=1)
            self._cache_version = self._version
        return (*self._geo, self._vel_ned)


class VehicleFlight:
    """Vehicle ``index`` of a :class:`FleetFlight` (the ``Flight`` of one endpoint)."""

    def __init__(self, fleet: FleetFlight, index: int):
        self.fleet = fleet
        self.index = index
        self._autopilot = Autopilot.PX4
        self._first_seq = 0
        self._heading_deg = 0.0
        self._finished = False
        self._has_mission = False
        self._jump = False

    @property
    def _sim(self) -> FleetSim:
        return self.fleet.sim

    def load_mission(self, items: tuple[MissionItem, ...], autopilot: Autopilot) -> None:
        """Load ``items`` (a vehicle in the air holds position until started again).

        Raises MissionError when the executor cannot fly an item."""
        self._autopilot = autopilot
        self._finished = False
        self._has_mission = bool(items)
        if not items:
            self._sim.clear_mission(self.index)  # in the air: holds where it is
            return
        self._sim.load_mission(self.index, tuple(items), autopilot)
        self.fleet.touched()
        self._first_seq = self._sim.current_seq(self.index)

    def set_current(self, seq: int) -> None:
        try:
            self._sim.set_current(self.index, seq)
        except MissionError:
            return
        self._jump = True  # a paused mission restarts from here instead of resuming

    def set_running(self, running: bool) -> None:
        """Run the mission (start, resume, or restart after completion) or hold position."""
        if not self._has_mission:
            return
        mode = self._sim.mode(self.index)
        if not running:
            if mode in (VehicleMode.RUNNING, VehicleMode.WAITING):
                self._sim.pause(self.index)
            return
        if mode is VehicleMode.PAUSED and not self._jump:
            self._sim.resume(self.index)
            if self._sim.mode(self.index) is VehicleMode.PAUSED:  # nothing to resume: start
                self._sim.start(self.index)
        elif mode is VehicleMode.PAUSED or mode in _STARTABLE:
            if self._finished and not self._jump:
                self._sim.set_current(self.index, self._first_seq)  # a finished mission restarts
            self._sim.start(self.index)
        else:
            return
        self._finished = False
        self._jump = False

    def restart(self, first_seq: int | None) -> None:
        """MISSION_START: run from ``first_seq`` (or the current item) now."""
        if not self._has_mission:
            return
        self._finished = False
        self._jump = False
        self._sim.start(self.index, first_seq=first_seq)

    def land_here(self) -> None:
        """ArduCopter LAND / PX4 AUTO.LAND: a NAV_LAND where the vehicle is, flown now (the
        endpoint loads its stored mission again once it landed)."""
        lat, lon, _alt, _vel = self.fleet.geodetic()
        item = MissionItem(seq=0, command=MavCmd.NAV_LAND, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, current=1,
                           x=round(float(lat[self.index]) * 1e7), y=round(float(lon[self.index]) * 1e7), z=0.0)
        self._sim.load_mission(self.index, (item,), Autopilot.PX4)
        self.fleet.touched()
        self._has_mission = True
        self._finished = False
        self._sim.start(self.index)

    def guided_target(self, lat_deg: float, lon_deg: float, alt_rel_m: float, vel_ned_m_s, acc_ned_m_s2) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED: position (above home), NED velocity and
        acceleration, flown from now (False: on the ground, nothing to follow)."""
        i = self.index
        if self._sim.executor.mode[i] in (VehicleMode.IDLE, VehicleMode.LANDED):
            return False
        exe = self._sim.executor
        p = exe.geodetic_to_enu(lat_deg, lon_deg, exe.home_geodetic[i][2] + alt_rel_m)

        def to_enu(ned):  # NED at the target -> the sim's ENU at its origin
            n, e, d = (float(x) for x in ned)
            u, v, w = pymap3d.enu2uvw(e, n, -d, lat_deg, lon_deg)
            return np.array(pymap3d.uvw2enu(u, v, w, exe.origin[0], exe.origin[1]), dtype=float)

        self._sim.guided(i, np.asarray(p, dtype=float).reshape(3), to_enu(vel_ned_m_s), to_enu(acc_ned_m_s2))
        self.fleet.touched()
        self._finished = False
        return True

    def pop_events(self) -> list[tuple[FlightEvent, int]]:
        events = self.fleet._events.pop(self.index, [])
        out = []
        for e in events:
            kind = _EVENT_KINDS.get(e.kind)
            if kind is FlightEvent.COMPLETE:
                self._finished = True
            if kind is not None:
                out.append((kind, e.seq))
        return out

    def current_seq(self) -> int:
        return self._sim.current_seq(self.index)

    def state(self) -> FlightState:
        i = self.index
        lat_a, lon_a, alt_a, vel = self.fleet.geodetic()
        lat, lon, alt_rel = float(lat_a[i]), float(lon_a[i]), float(alt_a[i])
        vn, ve, vd = (float(x) for x in vel[i])
        if math.hypot(vn, ve) > 0.3:
            self._heading_deg = math.degrees(math.atan2(ve, vn)) % 360.0
        return FlightState(lat_deg=lat, lon_deg=lon, alt_rel_m=alt_rel, vel_ned_m_s=(vn, ve, vd),
                           heading_deg=self._heading_deg, current_seq=self._sim.current_seq(i),
                           landed=self._sim.landed(i), finished=self._finished, time_s=self._sim.t_s,
                           unix_s=self._sim.executor.epoch_utc.timestamp() + self._sim.t_s)


def default_params() -> VehicleParams:
    """The sim core's defaults (a served vehicle without a scenario)."""
    return VehicleParams()


def origin_of(homes) -> tuple[float, float, float]:
    """A common ENU origin: the mean home (vehicles of one swarm stand close together)."""
    arr = np.asarray(homes, dtype=float).reshape(-1, 3)
    return (float(arr[:, 0].mean()), float(arr[:, 1].mean()), float(arr[:, 2].mean()))
