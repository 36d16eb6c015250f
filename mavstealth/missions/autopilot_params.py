"""The ArduCopter parameters a set of missions needs, and whether a vehicle's values can fly them.

Two uses of the same derivation:

* :func:`mission_params`: the values to *give* a vehicle (:func:`flight_params`, and
  :func:`safety_params`: the fence and the failsafes chosen for a swarm, :data:`FAILSAFES`) (the fleet-wide worst case, with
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
    v = float("nan")  # the speed in force: the last DO_CHANGE_SPEED before the leg's waypoint (merged speeds
    for j, leg_s in enumerate(mission.leg_times_s):  # leave a leg without its own, missions.build)
        a, b = items[seqs[j]], items[seqs[j + 1]]
        for it in items[seqs[j] + 1:seqs[j + 1]]:
            if int(it.command) == int(MavCmd.DO_CHANGE_SPEED):
                v = float(it.param2)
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
    """Every parameter ``missions`` need, fleet-wide: :func:`flight_params` and :func:`safety_params`
    (the fence and the failsafes chosen for a swarm). ``sitl serve`` boots its instances with
    them, ``upload --set-params`` writes them."""
    missions = tuple(missions)
    return flight_params(missions) + safety_params(missions)


def flight_params(missions) -> tuple[SitlParam, ...]:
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


# ---- geofence and failsafes ------------------------------------------------------------------
#
# ArduCopter 4.8's own values (read from the SITL, shared/ardupilot-sitl) of the parameters below:
# no action on a low battery, land in place on an EKF failure, RTL on an RC loss, no fence.
ARDUCOPTER_SAFETY_DEFAULTS = {
    "FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0, "FENCE_ALT_MAX": 100.0, "FENCE_ALT_MIN": -10.0,
    "FENCE_MARGIN": 2.0, "FS_EKF_ACTION": 1.0, "FS_GCS_ENABLE": 0.0, "FS_THR_ENABLE": 1.0, "FS_OPTIONS": 16.0,
    "BATT_FS_LOW_ACT": 0.0, "BATT_FS_CRT_ACT": 0.0, "BATT_CAPACITY": 3300.0,
}
FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON, FENCE_TYPE_ALT_MIN = 1, 2, 4, 8
FS_OPTIONS_CONTINUE_AUTO_RC = 1  # bit 0: continue if in Auto on RC failsafe
FS_OPTIONS_CONTINUE_AUTO_GCS = 2  # bit 1: continue if in Auto on GCS failsafe
FS_OPTIONS_CONTINUE_GUIDED_RC = 4  # bit 2: continue if in Guided on RC failsafe
FS_OPTIONS_CONTINUE_LANDING = 8  # bit 3: continue if landing on any failsafe
FS_OPTIONS_DEFAULT = 16  # bit 4 (ArduCopter's default): continue in pilot-controlled modes on GCS failsafe


@dataclass(frozen=True)
class Failsafe:
    """One failsafe's choice for a vehicle flying inside the formation.

    ``parameter`` = ``value`` is what ``upload --set-params`` writes; ``allowed`` the values
    ``--param-check`` accepts (anything else would fly the vehicle through the formation, as
    ``refused`` says); ``action`` ArduCopter's name of the value, ``why`` the reason.
    """

    failsafe: str
    parameter: str
    value: float
    action: str
    why: str
    allowed: tuple[float, ...]
    refused: str

    def to_dict(self) -> dict:
        return {"failsafe": self.failsafe, "parameter": self.parameter, "value": self.value,
                "action": self.action, "why": self.why, "allowed": list(self.allowed), "refused": self.refused}


# FS_OPTIONS: continue the mission in AUTO on an RC or GCS failsafe, and in GUIDED on an RC failsafe
# (the time-keeping flies every held segment in GUIDED: on SITL an RC loss there was an RTL out of
# the slot, tests/sitl/test_sitl_failures.py), and keep landing when landing.
SWARM_FS_OPTIONS = float(FS_OPTIONS_DEFAULT | FS_OPTIONS_CONTINUE_AUTO_RC | FS_OPTIONS_CONTINUE_GUIDED_RC
                         | FS_OPTIONS_CONTINUE_AUTO_GCS | FS_OPTIONS_CONTINUE_LANDING)

FAILSAFES = (
    Failsafe("GCS link", "FS_GCS_ENABLE", 0.0, "disabled: the mission goes on",
             "the missions are autonomous and time-synchronized: a vehicle that loses the ground station keeps "
             "its slot; any action would take it out of the moving formation",
             (0.0, 1.0, 3.0, 4.0, 5.0, 6.0, 7.0),
             "any action other than 0 needs FS_OPTIONS bit 1 (continue in Auto): without it 1 RTL, 3-4 SmartRTL, "
             "5 Land, 6 DO_LAND_START/RTL and 7 Brake leave the slot while the others fly on (RTL climbs to "
             "RTL_ALT and flies straight home through them)"),
    Failsafe("RC / throttle", "FS_THR_ENABLE", 1.0, "RTL, but continue the mission in AUTO (FS_OPTIONS bit 0)",
             "in AUTO the vehicle keeps its slot (FS_OPTIONS continues the mission); a vehicle flown by hand "
             "outside the swarm's mission still gets ArduCopter's RTL",
             (0.0, 1.0, 3.0, 4.0, 5.0, 6.0, 7.0), "any action other than 0 needs FS_OPTIONS bit 0 (continue in "
                                                   "Auto): without it RTL climbs and flies home through the formation"),
    Failsafe("failsafe options", "FS_OPTIONS", SWARM_FS_OPTIONS,
             "continue in Auto on RC (bit 0) and GCS (bit 1) failsafes, in Guided on an RC failsafe (bit 2: the "
             "time-keeping's held segments), continue a landing (bit 3), ArduCopter's default bit 4",
             "the failsafes above continue the mission instead of leaving the slot; a vehicle landing on its own "
             "pad keeps landing there instead of climbing back into the traffic",
             (), "checked with FS_THR_ENABLE and FS_GCS_ENABLE"),
    Failsafe("EKF / GPS", "FS_EKF_ACTION", 2.0, "AltHold",
             "without a position estimate the vehicle cannot keep its slot; AltHold keeps its altitude layer "
             "(drifting with the wind at its own height) instead of descending through the vehicles below it",
             (2.0,), "1 Land and 3 Land-even-in-Stabilize descend straight down through the formation's lower layers"),
    Failsafe("battery low", "BATT_FS_LOW_ACT", 0.0, "none: warn and go on",
             "`upload --start` refuses a mission the battery cannot fly with its reserve, so the low level comes "
             "after the landing; a vehicle that reaches it earlier warns the ground station (the operator's "
             "answer is the swarm-wide abort) instead of leaving its slot alone",
             (0.0,), "1 Land descends through the layers below, 2/3/6 RTL climb and fly home through the "
                     "formation, 4 SmartRTL retraces the path the formation follows, 5 Terminate falls, "
                     "7 Brake stops in the path of the vehicles behind"),
    Failsafe("battery critical", "BATT_FS_CRT_ACT", 1.0, "Land",
             "a vehicle at critical charge cannot finish: a controlled descent is less bad than a fall; no value "
             "keeps it clear of the layers below, so the low-battery warning before it is where the abort starts; "
             "it fires only with the pack's BATT_CRT_VOLT or BATT_CRT_MAH set (ArduCopter's default 0 for both "
             "leaves it off: on SITL it never fired until BATT_CRT_VOLT was set)",
             (0.0, 1.0, 7.0), "2/3/6 RTL climb to RTL_ALT and fly home through the formation, 4 SmartRTL retraces "
                              "the formation's path, 5 Terminate falls through it"),
    Failsafe("fence", "FENCE_ACTION", 4.0, "Brake or Land",
             "outside the fence a vehicle is at least the fence buffer from every planned position: stopping "
             "(or landing) there keeps it away from the formation",
             (2.0, 4.0), "0 only reports (the vehicle keeps leaving), 1 RTL, 3 SmartRTL/RTL and 5 SmartRTL/Land "
                         "fly back across the corridor the formation flies"),
)


def failsafe_table() -> list[dict]:
    """The failsafe choices as JSON-ready rows (the mission JSON's ``metadata.failsafes``)."""
    return [f.to_dict() for f in FAILSAFES]


def fence_params(fence) -> tuple[SitlParam, ...]:
    """The FENCE_* parameters of a :class:`~mavstealth.model.geofence.Geofence`."""
    kinds = FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON
    return (
        SitlParam("FENCE_ENABLE", 1.0, "the missions' geofence (MISSION_TYPE_FENCE) is enforced"),
        SitlParam("FENCE_TYPE", float(kinds), "ceiling (1) + polygon (4); no circle (2: its radius would cut a "
                                              "km mission), no floor (8: it would act on the final descent)"),
        SitlParam("FENCE_ACTION", 4.0, "Brake or Land (see the failsafe table)"),
        SitlParam("FENCE_ALT_MAX", float(fence.alt_max_m), "ceiling above the highest planned altitude"),
        SitlParam("FENCE_ALT_MIN", float(fence.alt_min_m), "floor below the lowest formation altitude (written; "
                                                           "FENCE_TYPE leaves it off)"),
        SitlParam("FENCE_MARGIN", float(fence.margin_m), "distance the autopilot keeps inside the fence"),
    )


def safety_params(missions) -> tuple[SitlParam, ...]:
    """What ``upload --set-params`` writes beyond :func:`flight_params`: the fleet's fence
    parameters (when the missions carry a fence) and the failsafes of :data:`FAILSAFES`."""
    missions = tuple(missions)
    out = list(fence_params(missions[0].fence)) if missions and missions[0].fence is not None else []
    out += [SitlParam(f.parameter, f.value, f"{f.failsafe}: {f.action}") for f in FAILSAFES
            if f.parameter != "FENCE_ACTION"]  # with a fence, fence_params wrote it
    return tuple(out)


SAFETY_READ_PARAMS = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_ALT_MAX", "FENCE_ALT_MIN",
                      "FENCE_MARGIN", "FS_EKF_ACTION", "FS_GCS_ENABLE", "FS_THR_ENABLE", "FS_OPTIONS",
                      "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT", "BATT_CAPACITY")


def _highest_planned_alt_m(mission: Mission) -> float:
    return max((float(it.z) for it in mission.items if int(it.frame) in (3, 6)), default=0.0)


def check_safety(vehicle: str, values: Mapping[str, float], mission: Mission) -> list[str]:
    """The refusals of a vehicle whose fence or failsafe parameters would fly it through the formation.

    Fence (when ``mission.fence`` is set): ``FENCE_ENABLE`` 1, ``FENCE_TYPE`` with the ceiling and
    polygon bits, ``FENCE_ALT_MAX`` above the highest planned altitude plus ``FENCE_MARGIN``,
    ``FENCE_ACTION`` in the table's allowed values. Failsafes (when the mission carries the table,
    ``metadata["failsafes"]``): each of :data:`FAILSAFES` in its allowed values, with the
    FS_OPTIONS "continue in Auto" bit that an RC or GCS action needs. A parameter the vehicle did
    not answer is a refusal too (fail closed).
    """
    out: list[str] = []

    def have(name: str) -> float | None:
        if name not in values:
            out.append(f"{vehicle}: {name} not read: cannot check the vehicle's fence and failsafes")
            return None
        return float(values[name])

    by_name = {f.parameter: f for f in FAILSAFES}
    if mission.fence is not None:
        enable, kinds, alt_max, margin = (have(n) for n in ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ALT_MAX", "FENCE_MARGIN"))
        if enable is not None and enable != 1.0:
            out.append(f"{vehicle}: FENCE_ENABLE = {enable:g}: the mission's geofence needs 1")
        if kinds is not None and (int(kinds) & (FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON)) != (FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON):
            out.append(f"{vehicle}: FENCE_TYPE = {kinds:g}: needs the ceiling (1) and polygon (4) bits")
        if kinds is not None and int(kinds) & FENCE_TYPE_CIRCLE:
            out.append(f"{vehicle}: FENCE_TYPE = {kinds:g}: the circle bit (2) would breach at FENCE_RADIUS, "
                       "not at the mission's polygon")
        top = _highest_planned_alt_m(mission)
        if alt_max is not None and margin is not None and alt_max < top + margin:
            out.append(f"{vehicle}: FENCE_ALT_MAX = {alt_max:g} m: the mission climbs to {top:.1f} m, which with "
                       f"FENCE_MARGIN {margin:g} m breaches its own ceiling")
    if mission.metadata.get("failsafes") is None:
        checked = ("FENCE_ACTION",) if mission.fence is not None else ()
    else:
        checked = tuple(f.parameter for f in FAILSAFES if f.allowed and (f.parameter != "FENCE_ACTION" or mission.fence is not None))
    options = None
    for name in checked:
        f = by_name[name]
        v = have(name)
        if v is None or v in f.allowed:
            continue
        out.append(f"{vehicle}: {name} = {v:g} would fly it through the formation on a {f.failsafe} failsafe "
                   f"({f.refused}); the missions want {f.value:g} ({f.action})")
    if mission.metadata.get("failsafes") is not None:
        options = have("FS_OPTIONS")
        for name, bit, what, where in (("FS_THR_ENABLE", FS_OPTIONS_CONTINUE_AUTO_RC, "RC", "Auto"),
                                       ("FS_THR_ENABLE", FS_OPTIONS_CONTINUE_GUIDED_RC, "RC",
                                        "Guided, as the time-keeping flies the held segments"),
                                       ("FS_GCS_ENABLE", FS_OPTIONS_CONTINUE_AUTO_GCS, "GCS", "Auto")):
            v = values.get(name)
            if v is not None and v != 0.0 and options is not None and not int(options) & bit:
                out.append(f"{vehicle}: {name} = {v:g} without FS_OPTIONS bit {bit.bit_length() - 1} (continue in "
                           f"{where}; FS_OPTIONS = {options:g}): an {what} loss takes it out of its slot (RTL climbs "
                           "and flies home through the formation)")
    return out
