"""Failure injection for the sim's check: a vehicle lags, starts late, stops, lands, RTLs, loses GPS
or its link, and what that does to the separation and to the stealth.

Each injection is a list of timed actions on the :class:`sim.core.runner.FleetSim`
(``sim.core.checks.run_check(actions=...)``); the vehicle's own mission is replaced in flight,
as a ground station or its failsafe would, and the others fly on:

* ``lag`` ``uav@T:S``: the vehicle's mission is held (the reference stops) at ``T`` for ``S`` s and
  then continues, ``S`` late;
* ``skew`` ``uav:S``: its mission starts ``S`` after the others';
* ``stop``: held at ``T`` for good (a hover in the formation's path);
* ``land``: NAV_LAND where it is; ``rtl``: NAV_RETURN_TO_LAUNCH (ArduCopter's RTL);
* ``gps``: dead reckoning drifts it ``GPS_DRIFT_M_S`` sideways for ``GPS_DRIFT_S``, then its
  EKF/GPS failsafe is its planned escape;
* ``link``: the link failsafe is "continue" (the missions fly without a ground station): nothing
  changes, which the report shows.

With the escape on (``escape=True``, the onboard time-keeping's bound), a ``lag`` or ``skew``
past the UAV's margin (``AbortPlan.bound_s``) makes it leave by its planned escape once its lag
exceeds the bound, instead of catching up.

The escape flown here is the abort plan's single escape as mission items (the vehicle's velocity
kept while it moves ``lateral_m`` and climbs to its layer, a stop on the layer, level flight to
over its pad, NAV_LAND): the sim's own navigator and controller fly it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from mavstealth.model.abort_plan import AbortPlan
from mavstealth.model.mission_item import MavCmd, MavFrame, MissionItem
from mavstealth.model.scenario import Scenario

from sim.core import truth

GPS_DRIFT_S = 3.0  # dead reckoning before the EKF failsafe triggers
GPS_DRIFT_M_S = 1.0  # sideways drift rate meanwhile
SPEED_TYPE_GROUND, SPEED_TYPE_CLIMB = 1.0, 2.0


class FailKind(enum.Enum):
    LAG = "lag"
    SKEW = "skew"
    STOP = "stop"
    RTL = "rtl"
    LAND = "land"
    GPS = "gps"
    LINK = "link"


@dataclass(frozen=True)
class Injection:
    """One injected failure of UAV ``uav`` (0-based) at ``t_s`` (``value_s``: the lag or the skew)."""

    kind: FailKind
    uav: int
    t_s: float = 0.0
    value_s: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "kind", FailKind(self.kind))
        if not (math.isfinite(self.t_s) and self.t_s >= 0):
            raise ValueError(f"{self.describe()}: time {self.t_s!r} must be finite and >= 0 s")
        if self.kind in (FailKind.LAG, FailKind.SKEW) and not (math.isfinite(self.value_s) and self.value_s > 0):
            raise ValueError(f"{self.describe()}: {self.kind.value} {self.value_s!r} must be a finite number of seconds > 0")
        if self.uav < 0:
            raise ValueError(f"uav index {self.uav}: must be >= 0")

    @property
    def name(self) -> str:
        return f"uav-{self.uav + 1:02d}"

    def describe(self) -> str:
        if self.kind is FailKind.SKEW:
            return f"{self.name} starts {self.value_s:g} s late"
        if self.kind is FailKind.LAG:
            return f"{self.name} falls {self.value_s:g} s behind at t = {self.t_s:g} s"
        return f"{self.name}: {self.kind.value} at t = {self.t_s:g} s"


def _items_here(sim, i: int, points_enu, speeds_m_s, climb_m_s: float, holds_s, land_at=None) -> list[MissionItem]:
    """A PX4-flavoured item list (no home item) through ``points_enu`` (ENU of the sim) at the given
    ground speeds, ending with NAV_LAND at ``land_at`` (ENU, or None: no landing)."""
    home_h = sim.executor.home_geodetic[i][2]
    items: list[MissionItem] = []

    def add(**kw):
        items.append(MissionItem(seq=len(items), current=1 if not items else 0, **kw))

    add(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param1=SPEED_TYPE_CLIMB, param2=float(climb_m_s),
        param3=-1.0)
    for p, v, hold in zip(points_enu, speeds_m_s, holds_s):
        lat, lon, h = sim.executor.enu_to_geodetic(np.asarray(p, dtype=float))
        add(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param1=SPEED_TYPE_GROUND,
            param2=float(max(v, 0.1)), param3=-1.0)
        add(command=MavCmd.NAV_WAYPOINT, param1=float(hold), x=int(round(float(lat) * 1e7)),
            y=int(round(float(lon) * 1e7)), z=float(h) - home_h)
    if land_at is not None:
        lat, lon, _ = sim.executor.enu_to_geodetic(np.asarray(land_at, dtype=float))
        add(command=MavCmd.NAV_LAND, x=int(round(float(lat) * 1e7)), y=int(round(float(lon) * 1e7)), z=0.0)
    return items


def _fly(sim, i: int, items) -> None:
    sim.executor.load_mission(i, items, None, sim.t_s, sim.state.position_m[i])
    sim.executor.start(i, sim.t_s, sim.state.position_m[i], 0)


def escape_items(sim, i: int, plan: AbortPlan, t_plan_s: float) -> list[MissionItem]:
    """UAV ``i``'s planned single escape from where it is now, as items (module docstring).

    ``t_plan_s`` picks the abort plan's window (the exit of that moment of the mission).
    """
    p = sim.state.position_m[i].copy()
    v = sim.state.velocity_m_s[i].copy()
    lat, lon, h = sim.executor.enu_to_geodetic(p)
    up = np.array(sim.executor._up(float(lat), float(lon)), dtype=float)
    east = np.cross([0.0, 1.0, 0.0], up)
    east = east / np.linalg.norm(east) if np.linalg.norm(east) > 0 else np.array([1.0, 0.0, 0.0])
    north = np.cross(up, east)
    w = plan.window_at(t_plan_s)
    lateral = np.zeros(2) if w is None else w.lateral_m[i]
    lat_m = lateral[0] * east + lateral[1] * north
    v_h = v - (v @ up) * up
    speed = float(np.linalg.norm(v_h))
    alt = float(h) - sim.executor.home_geodetic[i][2]
    t_lat = max(float(np.linalg.norm(lateral)) / plan.lateral_speed_m_s, 0.0)
    dz = max(plan.layers_m[i] - alt, 0.0)
    t_climb = dz / plan.climb_speed_m_s
    pts, speeds, holds = [], [], []
    if t_lat > 0:
        w1 = p + v_h * t_lat + lat_m
        pts.append(w1), speeds.append(float(np.linalg.norm(v_h * t_lat + lat_m)) / t_lat), holds.append(0.0)
    else:
        w1 = p
    w2 = w1 + v_h * t_climb + dz * up
    pts.append(w2), speeds.append(max(speed, 0.1)), holds.append(0.0)
    stop = w2 + (v_h / speed * speed ** 2 / (2 * plan.brake_accel_m_s2) if speed > 0 else 0.0)
    pts.append(stop), speeds.append(max(speed, 0.1)), holds.append(1.0)
    pad = sim.executor.geodetic_to_enu(plan.pads_deg[i, 0], plan.pads_deg[i, 1], sim.executor.home_geodetic[i][2])
    plat, plon, _ = sim.executor.enu_to_geodetic(pad)
    over = sim.executor.geodetic_to_enu(float(plat), float(plon), sim.executor.home_geodetic[i][2] + plan.layers_m[i])
    pts.append(over), speeds.append(plan.transit_speed_m_s), holds.append(1.0)
    return _items_here(sim, i, pts, speeds, plan.climb_speed_m_s, holds, land_at=pad)


def actions(inj: Injection, plan: AbortPlan | None, *, escape: bool = False) -> list[tuple[float, object]]:
    """The timed actions of ``inj`` for ``run_check(actions=...)`` (module docstring)."""
    i = inj.uav
    bound = plan.bound_s[i] if plan is not None and plan.bound_s else math.inf
    leave = escape and plan is not None

    def start_late(sim, formation):
        sim.start(i)

    def leave_now(sim, formation):
        formation.drop(i)
        _fly(sim, i, escape_items(sim, i, plan, sim.t_s - (inj.value_s if inj.kind is FailKind.SKEW else 0.0)))

    def gone(then):
        def act(sim, formation):
            formation.drop(i)
            then(sim)
        return act

    if inj.kind is FailKind.SKEW:
        out = [(0.0, lambda sim, formation: {i}), (inj.value_s, start_late)]
        if leave and inj.value_s > bound:
            out.append((inj.value_s + 0.5, leave_now))  # started past its bound: leaves right away
        return out
    if inj.kind is FailKind.LAG:
        hold = (inj.t_s, lambda sim, formation: sim.pause(i))
        if leave and inj.value_s > bound:
            return [hold, (inj.t_s + bound, leave_now)]
        return [hold, (inj.t_s + inj.value_s, lambda sim, formation: sim.resume(i))]
    if inj.kind is FailKind.STOP:
        return [(inj.t_s, gone(lambda sim: sim.pause(i)))]
    if inj.kind is FailKind.LAND:
        return [(inj.t_s, gone(lambda sim: _fly(sim, i, [MissionItem(seq=0, command=MavCmd.NAV_LAND, current=1)])))]
    if inj.kind is FailKind.RTL:
        return [(inj.t_s, gone(lambda sim: _fly(sim, i, [MissionItem(seq=0, command=MavCmd.NAV_RETURN_TO_LAUNCH,
                                                                       frame=MavFrame.MISSION, current=1)])))]
    if inj.kind is FailKind.GPS:
        if plan is None:
            raise ValueError(f"{inj.describe()}: the GPS failsafe is the planned escape: no abort plan "
                             "(missions/abort.json, written by `mavstealth missions`)")

        def drift(sim, formation):
            formation.drop(i)
            p, v = sim.state.position_m[i].copy(), sim.state.velocity_m_s[i].copy()
            side = np.cross([0.0, 0.0, 1.0], v)
            side = side / np.linalg.norm(side) if np.linalg.norm(side) > 0 else np.array([1.0, 0.0, 0.0])
            end = p + v * GPS_DRIFT_S + side * GPS_DRIFT_M_S * GPS_DRIFT_S
            _fly(sim, i, _items_here(sim, i, [end], [float(np.linalg.norm(end - p)) / GPS_DRIFT_S],
                                     plan.climb_speed_m_s, [0.0]))

        return [(inj.t_s, drift), (inj.t_s + GPS_DRIFT_S, leave_now)]
    return []  # LINK: the failsafe choice is to continue the mission


def _airborne(p_enu_n3m, home_h_n, enu_to_geodetic) -> np.ndarray:
    _lat, _lon, h = enu_to_geodetic(np.transpose(p_enu_n3m, (2, 1, 0)))
    return (np.asarray(h) - np.asarray(home_h_n)[None, :]) > 0.5  # (M, N)


def pair_minima(t_s: np.ndarray, p: np.ndarray, after_s: float, home_h_n, enu_to_geodetic) -> np.ndarray:
    """Smallest distance of every pair over the records at or after ``after_s`` while both are in
    the air, (N, N) metres (``inf``: never both flying; the diagonal ``inf``)."""
    sel = t_s >= after_s
    q = p[..., sel]  # (3, N, M)
    n = q.shape[1]
    out = np.full((n, n), np.inf)
    if not sel.any():
        return out
    fly = _airborne(q, home_h_n, enu_to_geodetic)  # (M, N)
    x = np.transpose(q, (2, 1, 0))  # (M, N, 3)
    for a in range(n):
        d = np.linalg.norm(x[:, a + 1:] - x[:, a:a + 1], axis=-1)  # (M, N-a-1)
        both = fly[:, a:a + 1] & fly[:, a + 1:]
        d = np.where(both, d, np.inf)
        out[a, a + 1:] = d.min(axis=0)
        out[a + 1:, a] = out[a, a + 1:]
    return out


def stealth_without(monitor, scenario: Scenario, t_s: np.ndarray, p: np.ndarray, enu_to_geodetic,
                    gone: int) -> list[float]:
    """Per cell: the largest Pd of the flown positions with UAV ``gone`` removed (its array factor
    term dropped, :func:`sim.core.truth.track`), NaN where the window never opened."""
    radar_llh = truth.radar_geodetic(scenario)
    keep = np.delete(np.arange(p.shape[1]), gone)
    out = []
    for c, (t_open_s, t_close_s) in enumerate(monitor.windows):
        sel = (np.zeros(0, dtype=int) if t_open_s is None or t_close_s is None
               else np.nonzero((t_s >= t_open_s) & (t_s < t_close_s))[0])
        if sel.size == 0:
            out.append(float("nan"))
            continue
        lat, lon, h = enu_to_geodetic(np.transpose(p[:, keep][..., sel], (2, 1, 0)))
        llh = np.stack([np.asarray(lat), np.asarray(lon), np.asarray(h)], axis=-1)
        bits = monitor.plan.cells[c].phase_bits[monitor.slots[c]][keep]
        flown = truth.track(llh, bits, scenario, radar_llh, k_factor=scenario.propagation.k_factor)
        out.append(float(flown.pd_combined.max()))
    return out

