"""What the autopilot does on its own in flight: the geofence and the battery (the built-in sim's side).

Two guards, each a :class:`~sim.core.runner.BlockObserver` that also acts: :class:`FleetSim.run`
(``guards=``) advances at most ``chunk_s()`` between two calls of :meth:`apply`, which may
change a vehicle's mode, as ArduCopter's failsafes do. ``chunk_s`` is the time no vehicle can
reach the guard's limit in (the fence: the closest vehicle's distance to the polygon's edge or the
ceiling at the airframe's speed limits; the battery: the time to the next failsafe level), within
[1 s, 30 s]: a guard costs the sim little while every vehicle is far from its limits.

* :class:`FenceGuard`: the mission's inclusion polygon and ceiling (``Mission.fence``), checked
  on the true positions every ``sample_s`` (1 s), in geodetic coordinates (the executor's own
  ``enu_to_geodetic``, so the curvature of a 200 km flight does not fake a breach), with the
  altitude above each vehicle's home. A breach is recorded (time, vehicle, what); with an
  action other than report-only (``FENCE_ACTION`` 0) the vehicle brakes and holds where it is
  (ArduCopter 4 "Brake or Land"; 2 "Always Land" lands there).
* :class:`BatteryGuard`: the drain of the scenario's battery (``Vehicle.endurance_s``) while the
  vehicle flies (armed and off the ground), at the constant power the endurance is stated
  for; at ``battery_reserve_fraction`` left the low-battery failsafe (``BATT_FS_LOW_ACT``: 0 only
  warns), at half of it the critical one (``BATT_FS_CRT_ACT``: 1 lands where it is, 7 brakes).

Both keep a list of :class:`GuardEvent`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavstealth.model.mission_item import Autopilot, MavCmd, MissionItem

FENCE_REPORT_ONLY, FENCE_ALWAYS_LAND, FENCE_BRAKE_OR_LAND = 0, 2, 4
MIN_CHUNK_S, MAX_CHUNK_S = 1.0, 30.0
BATT_NONE, BATT_LAND, BATT_BRAKE_OR_LAND = 0, 1, 7


@dataclass(frozen=True)
class GuardEvent:
    """``t_s`` sim time, ``vehicle`` index, ``kind`` (fence_breach, battery_low, battery_critical),
    what happened and what the vehicle did."""

    t_s: float
    vehicle: int
    kind: str
    detail: str

    def to_dict(self) -> dict:
        return {"t_s": self.t_s, "vehicle": self.vehicle, "kind": self.kind, "detail": self.detail}


def land_here(sim, i: int) -> None:
    """Vehicle ``i`` lands where it is (ArduCopter LAND): a one-item mission, started now."""
    lat, lon, _rel, _h = sim.position_geodetic(i)
    item = MissionItem(seq=0, command=MavCmd.NAV_LAND, current=1, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=0.0)
    sim.load_mission(i, (item,), Autopilot.PX4)
    sim.start(i, first_seq=0)


def _inside(poly_x: np.ndarray, poly_y: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon, vectorized over points."""
    inside = np.zeros(x.shape, dtype=bool)
    j = len(poly_x) - 1
    for k in range(len(poly_x)):
        xi, yi, xj, yj = poly_x[k], poly_y[k], poly_x[j], poly_y[j]
        crosses = (yi > y) != (yj > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = xi + (y - yi) * (xj - xi) / (yj - yi)
        inside ^= crosses & (x < x_at)
        j = k
    return inside


class FenceGuard:
    """The geofence of the missions (see the module docstring).

    Parameters
    ----------
    fence : mavstealth.model.geofence.Geofence
    enu_to_geodetic : callable
        The executor's ``enu_to_geodetic`` (ENU (..., 3) -> lat, lon, h).
    home_h_m : array (N,)
        Each vehicle's home height (ellipsoidal, m): altitudes are above it.
    action : int
        ``FENCE_ACTION``.
    sample_s, rate_hz : float
        Check every ``sample_s`` of sim time, at the sim's rate.
    """

    def __init__(self, fence, enu_to_geodetic, home_h_m, action: int = FENCE_BRAKE_OR_LAND,
                 sample_s: float = 1.0, rate_hz: float = 50.0, max_speed_m_s: float = 20.0,
                 max_climb_m_s: float = 5.0):
        self.fence = fence
        self.enu_to_geodetic = enu_to_geodetic
        self.home_h_m = np.asarray(home_h_m, dtype=float)
        self.action = int(action)
        self.every = max(1, int(round(sample_s * rate_hz)))
        self._scale = math.cos(math.radians(fence.vertices_e7[0][0] * 1e-7))
        self._px = np.array([v[1] * 1e-7 * self._scale for v in fence.vertices_e7])
        self._py = np.array([v[0] * 1e-7 for v in fence.vertices_e7])
        self.events: list[GuardEvent] = []
        self.breached: set[int] = set()
        self._to_act: list[int] = []
        self.max_alt_m = np.full(len(self.home_h_m), -np.inf)
        self.max_speed_m_s, self.max_climb_m_s = float(max_speed_m_s), float(max_climb_m_s)
        self._reach_s = 0.0  # the soonest any vehicle could reach the fence, from the last sample

    def chunk_s(self) -> float:
        return min(MAX_CHUNK_S, max(MIN_CHUNK_S, self._reach_s))

    def _clearance(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """Distance (m, approximately: degrees at 111.32 km) of each point to the polygon's edges."""
        x, y = lon * self._scale, lat
        ax, ay = self._px, self._py
        bx, by = np.roll(ax, -1), np.roll(ay, -1)
        dx, dy = bx - ax, by - ay
        t = np.clip(((x[:, None] - ax) * dx + (y[:, None] - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        d = np.hypot(x[:, None] - (ax + t * dx), y[:, None] - (ay + t * dy))
        return d.min(axis=1) * 111_320.0

    def on_block(self, k_first, t_s, p, events) -> None:
        k = k_first + np.arange(len(t_s))
        sel = np.flatnonzero(k % self.every == 0)
        if sel.size == 0:
            return
        pts = np.moveaxis(p[:, :, sel], 0, -1)  # (N, m, 3)
        lat, lon, h = self.enu_to_geodetic(pts)
        alt = h - self.home_h_m[:, None]
        self.max_alt_m = np.maximum(self.max_alt_m, alt.max(axis=1))
        inside = _inside(self._px, self._py, lon * self._scale, lat)
        above = alt > self.fence.alt_max_m
        bad = ~inside | above
        last_in = inside[:, -1] & ~above[:, -1]
        side = np.where(last_in, self._clearance(lat[:, -1], lon[:, -1]), 0.0) / self.max_speed_m_s
        up = np.maximum(self.fence.alt_max_m - alt[:, -1], 0.0) / self.max_climb_m_s
        self._reach_s = float(np.min(np.minimum(side, up)))
        for i in np.flatnonzero(bad.any(axis=1)):
            if int(i) in self.breached:
                continue
            j = int(np.argmax(bad[i]))
            what = "ceiling" if above[i, j] else "polygon"
            self.breached.add(int(i))
            self._to_act.append(int(i))
            self.events.append(GuardEvent(float(t_s[sel[j]]), int(i), "fence_breach",
                                          f"{what} breached at {alt[i, j]:.1f} m above home, FENCE_ACTION {self.action}"))

    def apply(self, sim) -> None:
        for i in self._to_act:
            if sim.landed(i):
                continue
            if self.action == FENCE_ALWAYS_LAND:
                land_here(sim, i)
            elif self.action != FENCE_REPORT_ONLY:
                sim.pause(i)  # Brake: hold where it is
        self._to_act.clear()

    def summary(self) -> dict:
        return {"vertices": len(self.fence.vertices_e7), "alt_max_m": self.fence.alt_max_m,
                "highest_m": float(np.max(self.max_alt_m)) if self.max_alt_m.size else None,
                "breaches": [e.to_dict() for e in self.events], "action": self.action}


class BatteryGuard:
    """The battery drain and its two failsafes (see the module docstring).

    Parameters
    ----------
    n : int
        Vehicles.
    endurance_s : float
        Flight time on a full battery.
    reserve_fraction : float
        The low level (and twice the critical one).
    low_action, critical_action : int
        ``BATT_FS_LOW_ACT`` / ``BATT_FS_CRT_ACT``.
    """

    def __init__(self, n: int, endurance_s: float, reserve_fraction: float, low_action: int = BATT_NONE,
                 critical_action: int = BATT_LAND):
        if not (endurance_s > 0 and 0 <= reserve_fraction < 1):
            raise ValueError(f"battery: endurance_s = {endurance_s}, reserve_fraction = {reserve_fraction}")
        self.endurance_s = float(endurance_s)
        self.low = float(reserve_fraction)
        self.critical = 0.5 * float(reserve_fraction)
        self.low_action, self.critical_action = int(low_action), int(critical_action)
        self.flown_s = np.zeros(n)
        self.events: list[GuardEvent] = []
        self._state = np.zeros(n, dtype=int)  # 0 ok, 1 low, 2 critical
        self._last_t = 0.0

    def chunk_s(self) -> float:
        """Time to the next failsafe level of any vehicle still above it."""
        left = 1.0 - self.flown_s / self.endurance_s
        to_go = np.where(self._state == 0, left - self.low, np.where(self._state == 1, left - self.critical, np.inf))
        return min(MAX_CHUNK_S, max(MIN_CHUNK_S, float(np.min(to_go)) * self.endurance_s))

    def remaining(self) -> np.ndarray:
        """Fraction of the battery left, per vehicle."""
        return np.clip(1.0 - self.flown_s / self.endurance_s, 0.0, 1.0)

    def on_block(self, k_first, t_s, p, events) -> None:
        pass  # the drain is counted in apply (it needs the vehicles' modes)

    def apply(self, sim) -> None:
        t = sim.t_s
        dt, self._last_t = t - self._last_t, t
        for i in range(sim.n):
            if sim.landed(i):
                continue
            self.flown_s[i] += dt
            left = 1.0 - self.flown_s[i] / self.endurance_s
            if left <= self.critical and self._state[i] < 2:
                self._state[i] = 2
                self.events.append(GuardEvent(t, i, "battery_critical",
                                              f"{100 * left:.0f} % left, BATT_FS_CRT_ACT {self.critical_action}"))
                if self.critical_action == BATT_LAND:
                    land_here(sim, i)
                elif self.critical_action == BATT_BRAKE_OR_LAND:
                    sim.pause(i)
            elif left <= self.low and self._state[i] < 1:
                self._state[i] = 1
                self.events.append(GuardEvent(t, i, "battery_low",
                                              f"{100 * left:.0f} % left, BATT_FS_LOW_ACT {self.low_action}"))
                if self.low_action == BATT_LAND:
                    land_here(sim, i)
                elif self.low_action == BATT_BRAKE_OR_LAND:
                    sim.pause(i)

    def summary(self) -> dict:
        left = self.remaining()
        return {"endurance_s": self.endurance_s, "reserve_fraction": self.low,
                "min_remaining_fraction": float(left.min()) if left.size else None,
                "events": [e.to_dict() for e in self.events]}
