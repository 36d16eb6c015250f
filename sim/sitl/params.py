"""The ArduCopter parameters a set of missions needs, derived from the missions themselves.

Every vehicle of a fleet gets the same values (the fleet-wide worst case), so identical
airframes fly identical commands identically. Each value comes with the reason it was chosen,
so the harness and ``mavstealth sitl serve`` can say where a parameter comes from.

Observed on ArduCopter 4.8.0-dev SITL, ``+`` quad (``shared/ardupilot-sitl/README.md``):
the default lean limit ``ATC_ANGLE_MAX`` = 30 deg caps the level speed at about 10.4 m/s,
45 deg reaches 15.0 m/s; the default climb limit ``WP_SPD_UP`` is 2.5 m/s, the descent limit
``WP_SPD_DN`` 1.5 m/s; 4.8 names the waypoint group ``WP_*`` (speeds in m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavstealth.model.mission_item import MavCmd, Mission

# (level speed m/s, lean angle deg) observed on this airframe; linear between, and beyond
OBSERVED_SPEED_AT_ANGLE = ((10.4, 30.0), (15.0, 45.0))
DEFAULT_ANGLE_MAX_DEG = 30.0
MAX_ANGLE_MAX_DEG = 70.0  # ATC_ANGLE_MAX's documented upper end is 80
DEFAULT_WP_SPD_UP_M_S = 2.5
DEFAULT_WP_SPD_DN_M_S = 1.5
VERTICAL_MARGIN = 1.25  # the navigator needs headroom above the mean vertical rate of a leg


@dataclass(frozen=True)
class SitlParam:
    """One parameter: ``name``, ``value`` (in the parameter's own unit) and why."""

    name: str
    value: float
    reason: str

    def line(self) -> str:
        """The parameter-file line (``NAME VALUE``)."""
        return f"{self.name} {self.value:g}"


def lean_angle_for_speed_deg(speed_m_s: float) -> float:
    """Lean limit (deg, whole degrees up) at which the SITL ``+`` quad reaches ``speed_m_s``.

    Linear through the two observed points :data:`OBSERVED_SPEED_AT_ANGLE`, never below the
    default 30 deg nor above :data:`MAX_ANGLE_MAX_DEG`.
    """
    (v0, a0), (v1, a1) = OBSERVED_SPEED_AT_ANGLE
    angle = a0 + (speed_m_s - v0) * (a1 - a0) / (v1 - v0)
    return float(min(MAX_ANGLE_MAX_DEG, max(DEFAULT_ANGLE_MAX_DEG, math.ceil(round(angle, 6)))))


def _up_to(value: float, step: float) -> float:
    return math.ceil(round(value / step, 6)) * step


def _waypoint_legs(mission: Mission):
    """(vertical change m, leg time s, commanded speed m/s) of each timed waypoint leg."""
    seqs = mission.metadata.get("waypoint_seqs")
    if not seqs or len(mission.leg_times_s) != len(seqs) - 1:
        return
    items = mission.items
    for j, leg_s in enumerate(mission.leg_times_s):
        a, b = items[seqs[j]], items[seqs[j + 1]]
        speed = items[seqs[j + 1] - 1]
        v = speed.param2 if int(speed.command) == int(MavCmd.DO_CHANGE_SPEED) else float("nan")
        yield b.z - a.z, float(leg_s), v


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
    speed = max((it.param2 for m in missions for it in m.items
                 if int(it.command) == int(MavCmd.DO_CHANGE_SPEED) and it.param2 > 0), default=0.0)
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
