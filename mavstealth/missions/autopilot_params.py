"""The ArduCopter parameters a set of missions needs, and whether a vehicle's values can fly them.

Two uses of the same derivation:

* :func:`mission_params`: the values to *give* a vehicle (the fleet-wide worst case, with
  margins, rounded up), each with its reason; ``mavstealth sitl serve`` writes them into the
  SITL parameter file, ``mavstealth upload --set-params`` sends them with PARAM_SET;
* :func:`mission_limits` and :func:`check_limits`: what a vehicle's *current* values must
  reach for the missions to be flown as planned (no margin), and the refusals, each naming the
  parameter, its value and what the mission needs.

Observed on ArduCopter 4.8.0-dev SITL, ``+`` quad (``shared/ardupilot-sitl/README.md``): the
default lean limit ``ATC_ANGLE_MAX`` = 30 deg caps the level speed at about 10.4 m/s, 45 deg
reaches 15.0 m/s; the default climb limit ``WP_SPD_UP`` is 2.5 m/s, the descent limit
``WP_SPD_DN`` 1.5 m/s; 4.8 names the waypoint group ``WP_*`` (speeds in m/s, ``WPNAV_*`` names
are ignored) and the lean limit ``ATC_ANGLE_MAX`` (deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from mavstealth.model.mission_item import MavCmd, Mission

# (level speed m/s, lean angle deg) observed on this airframe; linear between, and beyond
OBSERVED_SPEED_AT_ANGLE = ((10.4, 30.0), (15.0, 45.0))
DEFAULT_ANGLE_MAX_DEG = 30.0
MAX_ANGLE_MAX_DEG = 70.0  # ATC_ANGLE_MAX's documented upper end is 80
DEFAULT_WP_SPD_UP_M_S = 2.5
DEFAULT_WP_SPD_DN_M_S = 1.5
VERTICAL_MARGIN = 1.25  # the navigator needs headroom above the mean vertical rate of a leg

# What the missions depend on and a check reads (ArduCopter 4.8 names). CHECKED_PARAMS are
# checked against the missions (mission_limits); the others are read and reported.
CHECKED_PARAMS = ("ATC_ANGLE_MAX", "WP_SPD_UP", "WP_SPD_DN")
READ_PARAMS = ("ATC_ANGLE_MAX", "WP_SPD", "WP_SPD_UP", "WP_SPD_DN", "WP_ACC", "WP_ACC_Z", "WP_JERK",
               "WP_RADIUS_M")
UNITS = {"ATC_ANGLE_MAX": "deg", "WP_SPD": "m/s", "WP_SPD_UP": "m/s", "WP_SPD_DN": "m/s",
         "WP_ACC": "m/s/s", "WP_ACC_Z": "m/s/s", "WP_JERK": "m/s/s/s", "WP_RADIUS_M": "m"}


@dataclass(frozen=True)
class SitlParam:
    """One parameter: ``name``, ``value`` (in the parameter's own unit) and why."""

    name: str
    value: float
    reason: str

    def line(self) -> str:
        """The parameter-file line (``NAME VALUE``)."""
        return f"{self.name} {self.value:g}"


@dataclass(frozen=True)
class Limit:
    """What the missions need of one parameter: the vehicle's value must be >= ``needed``.

    ``what`` says it in the mission's terms (``"15.89 m/s"``), ``where`` names the item or leg.
    """

    name: str
    needed: float
    what: str
    where: str


def lean_angle_for_speed_deg(speed_m_s: float) -> float:
    """Lean limit (deg, whole degrees up) at which the SITL ``+`` quad reaches ``speed_m_s``.

    Linear through the two observed points :data:`OBSERVED_SPEED_AT_ANGLE`, never below the
    default 30 deg nor above :data:`MAX_ANGLE_MAX_DEG`.
    """
    return float(min(MAX_ANGLE_MAX_DEG, max(DEFAULT_ANGLE_MAX_DEG, math.ceil(round(_angle_deg(speed_m_s), 6)))))


def _angle_deg(speed_m_s: float) -> float:
    (v0, a0), (v1, a1) = OBSERVED_SPEED_AT_ANGLE
    return a0 + (speed_m_s - v0) * (a1 - a0) / (v1 - v0)


def speed_cap_m_s(angle_max_deg: float) -> float:
    """Level speed (m/s) the lean limit ``angle_max_deg`` allows (the inverse of the line above)."""
    (v0, a0), (v1, a1) = OBSERVED_SPEED_AT_ANGLE
    return v0 + (angle_max_deg - a0) * (v1 - v0) / (a1 - a0)


def _up_to(value: float, step: float) -> float:
    return math.ceil(round(value / step, 6)) * step


def _waypoint_legs(mission: Mission):
    """(vertical change m, leg time s, commanded speed m/s) of each timed waypoint leg."""
    seqs = mission.metadata.get("waypoint_seqs")
    items = mission.items
    if not seqs or len(mission.leg_times_s) != len(seqs) - 1 or max(seqs) >= len(items):
        return
    for j, leg_s in enumerate(mission.leg_times_s):
        a, b = items[seqs[j]], items[seqs[j + 1]]
        speed = items[seqs[j + 1] - 1]
        v = speed.param2 if int(speed.command) == int(MavCmd.DO_CHANGE_SPEED) else float("nan")
        yield b.z - a.z, float(leg_s), v


def _fastest(missions) -> tuple[float, str]:
    speed, where = 0.0, ""
    for m in missions:
        for it in m.items:
            if int(it.command) == int(MavCmd.DO_CHANGE_SPEED) and it.param2 > speed:
                speed, where = float(it.param2), f"{m.name} item {it.seq}"
    return speed, where


def _steepest(missions) -> tuple[float, str, float, str]:
    up = down = 0.0
    up_where = down_where = ""
    for m in missions:
        for j, (dz, leg_s, _v) in enumerate(_waypoint_legs(m)):
            if leg_s <= 0:
                continue
            if dz / leg_s > up:
                up, up_where = dz / leg_s, f"{m.name} leg {j}: {dz:.1f} m in {leg_s:.1f} s"
            if -dz / leg_s > down:
                down, down_where = -dz / leg_s, f"{m.name} leg {j}: {-dz:.1f} m in {leg_s:.1f} s"
    return up, up_where, down, down_where


def mission_params(missions) -> tuple[SitlParam, ...]:
    """The flight parameters (beyond ``MAV_SYSID``) that ``missions`` need, fleet-wide.

    - ``ATC_ANGLE_MAX`` (deg): the lean angle that reaches the fastest ``DO_CHANGE_SPEED``
      ground speed (:func:`lean_angle_for_speed_deg`);
    - ``WP_SPD`` (m/s): the fastest commanded speed rounded up to 0.5 m/s, so no cap applies
      before a ``DO_CHANGE_SPEED``;
    - ``WP_SPD_UP`` / ``WP_SPD_DN`` (m/s): the steepest mean climb / descent of a timed waypoint
      leg x :data:`VERTICAL_MARGIN`, rounded up to 0.5 m/s, never below ArduCopter's defaults.

    Parameters
    ----------
    missions : iterable of Mission

    Returns
    -------
    tuple of SitlParam
    """
    missions = tuple(missions)
    speed, _ = _fastest(missions)
    up, up_where, down, down_where = _steepest(missions)
    out = []
    if speed > 0:
        angle = lean_angle_for_speed_deg(speed)
        out.append(SitlParam("ATC_ANGLE_MAX", angle,
                             f"fastest DO_CHANGE_SPEED {speed:.2f} m/s (30 deg caps ~10.4 m/s, 45 deg reaches 15.0)"))
        out.append(SitlParam("WP_SPD", _up_to(speed, 0.5), f"fastest DO_CHANGE_SPEED {speed:.2f} m/s"))
    out.append(SitlParam("WP_SPD_UP", max(DEFAULT_WP_SPD_UP_M_S, _up_to(up * VERTICAL_MARGIN, 0.5)),
                         f"steepest climb {up:.2f} m/s ({up_where})" if up_where else "no climbing leg: default"))
    out.append(SitlParam("WP_SPD_DN", max(DEFAULT_WP_SPD_DN_M_S, _up_to(down * VERTICAL_MARGIN, 0.5)),
                         f"steepest descent {down:.2f} m/s ({down_where})" if down_where else "no descending leg: default"))
    return tuple(out)


def mission_limits(missions: Iterable[Mission]) -> tuple[Limit, ...]:
    """What a vehicle's parameters must reach so that ``missions`` are flown as timed (no margin).

    - ``ATC_ANGLE_MAX`` >= the lean angle whose speed cap (:func:`speed_cap_m_s`) is the fastest
      ``DO_CHANGE_SPEED``;
    - ``WP_SPD_UP`` / ``WP_SPD_DN`` >= the steepest mean climb / descent of a timed waypoint leg.

    ``WP_SPD`` is not a limit: every timed leg follows a ``DO_CHANGE_SPEED``, which replaces it.
    """
    missions = tuple(missions)
    speed, where = _fastest(missions)
    up, up_where, down, down_where = _steepest(missions)
    out = []
    if speed > 0:
        out.append(Limit("ATC_ANGLE_MAX", _angle_deg(speed), f"{speed:.1f} m/s", where))
    if up > 0:
        out.append(Limit("WP_SPD_UP", up, f"a climb of {up:.2f} m/s", up_where))
    if down > 0:
        out.append(Limit("WP_SPD_DN", down, f"a descent of {down:.2f} m/s", down_where))
    return tuple(out)


def check_limits(vehicle: str, values: Mapping[str, float], limits: Iterable[Limit]) -> list[str]:
    """The refusals of ``limits`` by a vehicle whose parameters are ``values`` (by name).

    Each names the parameter, its value and what the mission needs, e.g.
    ``uav-02: ATC_ANGLE_MAX = 30 deg caps the speed near 10.4 m/s, the mission commands 15.9 m/s
    (uav-02 item 57)``. A limit whose parameter is missing from ``values`` is a refusal too.
    """
    out = []
    for lim in limits:
        if lim.name not in values:
            out.append(f"{vehicle}: {lim.name} not read: cannot check {lim.what} ({lim.where})")
            continue
        have = float(values[lim.name])
        if have + 1e-6 >= lim.needed:
            continue
        if lim.name == "ATC_ANGLE_MAX":
            out.append(f"{vehicle}: ATC_ANGLE_MAX = {have:g} deg caps the speed near "
                       f"{speed_cap_m_s(have):.1f} m/s, the mission commands {lim.what} ({lim.where})")
        else:
            kind = "climb" if lim.name == "WP_SPD_UP" else "descent"
            out.append(f"{vehicle}: {lim.name} = {have:g} m/s caps the {kind}, the mission needs "
                       f"{lim.what} ({lim.where})")
    return out
