"""An ArduCopter waypoint-navigator model: how AC_WPNav turns mission legs into a moving target.

The ideal executor (``sim.core.executor``) moves its reference along every leg at the
commanded speed and passes through waypoints without losing time. ArduCopter does not
(``AC_WPNav`` with ``SCurve`` legs, 4.x; ``shared/ardupilot-sitl``): this module computes the
position target its navigator produces, so the sim flies a mission as a real autopilot does.

What is modelled (parameter names as in ArduCopter 4.8, SI units):

* **Legs are jerk-limited S-curves**, planned from rest to rest. Along the track the jerk rises
  and falls as a raised cosine over ``tj`` (``tj = J pi / (2 S)``, the snap ``S`` derived from
  ``WP_JERK`` and ``ATC_INPUT_TC`` as ``J pi / (2 tc) / 2``), the acceleration is at most
  ``WP_ACC`` (horizontal) / ``WP_ACC_Z`` (vertical), the speed at most ``WP_SPD`` or the
  ``DO_CHANGE_SPEED`` in force, ``WP_SPD_UP`` / ``WP_SPD_DN`` vertically (the along-track limit
  is the tightest of these for the leg's direction). The acceleration half of a leg is planned
  over half its length: a short leg never reaches its commanded speed (a 25 m leg peaks near
  5 m/s with the defaults).
* **Lean limit.** The airframe cannot exceed the level speed its lean limit ``ATC_ANGLE_MAX``
  allows (observed on the SITL ``+`` quad: 10.4 m/s at 30 deg, 15.0 m/s at 45 deg, linear
  between and beyond); the navigator then slows its target to what the vehicle flies, so the
  leg speed is capped there.
* **Fast waypoints.** A waypoint without hold followed by another waypoint is not stopped at:
  the next leg's S-curve starts while this one decelerates, and the two motions add. The next
  leg is admitted on the first navigator tick (400 Hz) at which this leg is decelerating, its
  remaining time is no longer than the next leg's acceleration phase, and at the predicted turn
  mid-point (half the remaining time ahead) the blended target is within ``WP_RADIUS_M`` of
  the waypoint, slower than both legs' speed limits, and its horizontal / vertical
  acceleration below ``WP_ACC_CNR`` (0: twice ``WP_ACC``) / ``WP_ACC_Z``. The waypoint counts
  as reached at that mid-point (the next leg's elapsed time equals this leg's remaining time).
  If it is never admitted, the leg ends at rest and the next one starts from there.
* **Stops.** A waypoint with a hold, or the last of a chain, is stopped at; the hold starts when
  the target arrives.
* **Start sequence.** ``NAV_TAKEOFF`` from the ground: the motors spool up
  (``takeoff_delay_s``), then a vertical S-curve at ``WP_SPD_UP`` / ``WP_ACC_Z``.

Not modelled: ``DO_CHANGE_SPEED`` reshaping a leg already started (the new speed is the leg's
own from its start), the navigator's time scaling when the vehicle lags behind, spline and
arc legs, terrain. ``tests/bench/bench_navigator.py`` compares leg and entry times with SITL.

The model's output is a list of timed points (:func:`chain_trajectory`), straight between
them; ``sim.core.executor`` turns them into its reference segments.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

import numpy as np

TICK_S = 0.0025  # ArduCopter's main loop (400 Hz): when the next leg can be admitted
PROFILE_DT_S = 0.001  # integration step of one S-curve acceleration block
SAMPLE_DT_S = 0.1  # spacing of the reference points while a target accelerates


class Navigator(enum.Enum):
    """How the sim turns mission legs into its reference."""

    IDEAL = "ideal"  # the planned timeline: every leg at its commanded speed, no time lost at waypoints
    ARDUCOPTER = "arducopter"  # ArduCopter's AC_WPNav / SCurve (this module)


# (lean limit deg, level speed m/s) observed on the ArduCopter SITL ``+`` quad
OBSERVED_SPEED_AT_ANGLE = ((30.0, 10.4), (45.0, 15.0))


def lean_limited_speed_m_s(angle_max_deg: float) -> float:
    """Level speed the SITL ``+`` quad reaches at lean limit ``angle_max_deg`` (linear through
    :data:`OBSERVED_SPEED_AT_ANGLE`)."""
    (a0, v0), (a1, v1) = OBSERVED_SPEED_AT_ANGLE
    return v0 + (angle_max_deg - a0) * (v1 - v0) / (a1 - a0)


@dataclass(frozen=True)
class ArduCopterParams:
    """The ArduCopter parameters the navigator model uses (ArduCopter 4.8 defaults, SI).

    Attributes
    ----------
    wp_speed_m_s : float
        ``WP_SPD``: horizontal speed before any ``DO_CHANGE_SPEED``.
    wp_speed_up_m_s, wp_speed_dn_m_s : float
        ``WP_SPD_UP`` / ``WP_SPD_DN``: climb and descent limits of waypoint legs and take-off.
    wp_accel_m_s2, wp_accel_z_m_s2 : float
        ``WP_ACC`` / ``WP_ACC_Z``.
    wp_accel_corner_m_s2 : float
        ``WP_ACC_CNR``; 0 means twice ``WP_ACC``.
    wp_jerk_m_s3 : float
        ``WP_JERK``.
    wp_radius_m : float
        ``WP_RADIUS_M``: corner admission and stop-waypoint acceptance.
    input_tc_s : float
        ``ATC_INPUT_TC``: sets the snap limit with ``WP_JERK``.
    angle_max_deg : float
        ``ATC_ANGLE_MAX``: caps the speed (:func:`lean_limited_speed_m_s`).
    takeoff_jerk_m_s3 : float
        ``PSC_JERK_D``: jerk limit of the take-off climb.
    takeoff_delay_s : float
        From the start of a ``NAV_TAKEOFF`` on the ground to the climb (motor spool-up; fitted to
        SITL: a 20 m take-off completes 11.6-11.7 s after the switch to AUTO).
    """

    wp_speed_m_s: float = 10.0
    wp_speed_up_m_s: float = 2.5
    wp_speed_dn_m_s: float = 1.5
    wp_accel_m_s2: float = 2.5
    wp_accel_z_m_s2: float = 1.0
    wp_accel_corner_m_s2: float = 0.0
    wp_jerk_m_s3: float = 1.0
    wp_radius_m: float = 2.0
    input_tc_s: float = 0.15
    angle_max_deg: float = 30.0
    takeoff_jerk_m_s3: float = 5.0
    takeoff_delay_s: float = 2.2

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, (int, float)) and math.isfinite(value)
            ok = ok and (value >= 0 if f.name in ("wp_accel_corner_m_s2", "takeoff_delay_s") else value > 0)
            if not ok:
                raise ValueError(f"ArduCopterParams.{f.name} = {value!r}: must be a finite number "
                                 f"{'>= 0' if f.name in ('wp_accel_corner_m_s2', 'takeoff_delay_s') else '> 0'}")
        if not 0 < self.angle_max_deg < 80:
            raise ValueError(f"ArduCopterParams.angle_max_deg = {self.angle_max_deg!r}: allowed 0 < angle < 80")

    # ArduCopter's parameter names, for :meth:`from_autopilot`
    NAMES = {"WP_SPD": "wp_speed_m_s", "WP_SPD_UP": "wp_speed_up_m_s", "WP_SPD_DN": "wp_speed_dn_m_s",
             "WP_ACC": "wp_accel_m_s2", "WP_ACC_Z": "wp_accel_z_m_s2", "WP_ACC_CNR": "wp_accel_corner_m_s2",
             "WP_JERK": "wp_jerk_m_s3", "WP_RADIUS_M": "wp_radius_m", "ATC_INPUT_TC": "input_tc_s",
             "ATC_ANGLE_MAX": "angle_max_deg", "PSC_JERK_D": "takeoff_jerk_m_s3"}

    @classmethod
    def from_autopilot(cls, values: dict, **overrides) -> "ArduCopterParams":
        """From ArduCopter parameter values by name (``{"ATC_ANGLE_MAX": 45, ...}``); others default."""
        kw = {cls.NAMES[k]: float(v) for k, v in values.items() if k in cls.NAMES}
        kw.update(overrides)
        return cls(**kw)

    @property
    def jerk_m_s3(self) -> float:
        return self.wp_jerk_m_s3

    @property
    def snap_m_s4(self) -> float:
        """Snap limit: ``J pi / (2 max(tc, 0.1)) / 2`` (AC_WPNav's derivation)."""
        return self.wp_jerk_m_s3 * math.pi / (2.0 * max(self.input_tc_s, 0.1)) * 0.5

    @property
    def corner_accel_m_s2(self) -> float:
        return self.wp_accel_corner_m_s2 if self.wp_accel_corner_m_s2 > 0 else 2.0 * self.wp_accel_m_s2

    @property
    def speed_cap_m_s(self) -> float:
        """Horizontal speed the lean limit allows."""
        return lean_limited_speed_m_s(self.angle_max_deg)


def along_track_limit(direction, horizontal: float, up: float, down: float) -> float:
    """Largest magnitude along unit ``direction`` (ENU, (3,)) whose horizontal part stays within
    ``horizontal`` and vertical part within ``up`` (climbing) or ``down`` (descending)."""
    d = np.asarray(direction, dtype=float)
    h = math.hypot(d[0], d[1])
    lim = math.inf
    if h > 1e-9:
        lim = horizontal / h
    if d[2] > 1e-9:
        lim = min(lim, up / d[2])
    elif d[2] < -1e-9:
        lim = min(lim, down / -d[2])
    return lim


# ---------------------------------------------------------------------------- one S-curve leg
def _accel_phases(v_max: float, a_max: float, jerk: float, snap: float, half_m: float):
    """Durations of an acceleration block from rest: ``(tj, J, t2, t4, A)``.

    ``tj`` raised-cosine jerk ramp, ``J`` peak jerk, ``t2`` constant jerk, ``t4`` constant
    acceleration ``A``; the block is ramp-up (tj, t2, tj), t4, ramp-down (tj, t2, tj). It gains
    ``A (2 tj + t2 + t4)`` of speed over at most ``half_m`` metres.
    """
    tj = jerk * math.pi / (2.0 * snap)
    a = min(a_max, v_max / (2.0 * tj), half_m / (4.0 * tj * tj))
    if a <= 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    if a < jerk * tj:
        # the jerk ramp alone would overshoot: shorter ramps, jerk and acceleration to match
        tj = min(tj, (half_m * math.pi / (8.0 * snap)) ** 0.25, (v_max * math.pi / (4.0 * snap)) ** (1.0 / 3.0),
                 math.sqrt(a_max * math.pi / (2.0 * snap)))
        j = 2.0 * snap * tj / math.pi
        a = j * tj
        t2 = 0.0
        if v_max <= 2.0 * a * tj or half_m <= 4.0 * a * tj * tj:
            t4 = 0.0
        else:
            t4 = min((v_max - 2.0 * a * tj) / a, _t4_for_distance(a, 2.0 * tj, half_m))
        return tj, j, t2, max(t4, 0.0), a
    j = jerk
    ramp = 2.0 * tj + (a / j - tj)
    if v_max < a * ramp or half_m < a * ramp * ramp:
        # no constant-acceleration phase: the largest A with A (A/J + tj) <= v and A (A/J + tj)^2 <= L/2
        lo, hi = 0.0, a
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            r = mid / j + tj
            if mid * r <= v_max and mid * r * r <= half_m:
                lo = mid
            else:
                hi = mid
        a = lo
        return tj, j, max(a / j - tj, 0.0), 0.0, a
    t4 = min((v_max - a * ramp) / a, _t4_for_distance(a, ramp, half_m))
    return tj, j, a / j - tj, max(t4, 0.0), a


def _t4_for_distance(a: float, ramp: float, half_m: float) -> float:
    """Constant-acceleration time at which an acceleration block of ramps ``ramp`` covers ``half_m``:
    ``a (ramp + t4) (2 ramp + t4) / 2 = half_m``."""
    return 0.5 * (-3.0 * ramp + math.sqrt(ramp * ramp + 8.0 * half_m / a))


def _jerk_profile(t: np.ndarray, tj: float, j: float, t2: float, t4: float) -> np.ndarray:
    """Jerk of an acceleration block at times ``t`` (from its start)."""

    def ramp(tt, sign):  # one ramp of the acceleration: raised-cosine rise, constant, raised-cosine fall
        out = np.zeros_like(tt)
        if tj > 0:
            rise = (tt >= 0) & (tt < tj)
            out[rise] = 0.5 * j * (1.0 - np.cos(math.pi * tt[rise] / tj))
            hold = (tt >= tj) & (tt < tj + t2)
            out[hold] = j
            fall = (tt >= tj + t2) & (tt < 2 * tj + t2)
            out[fall] = 0.5 * j * (1.0 + np.cos(math.pi * (tt[fall] - tj - t2) / tj))
        return sign * out

    r = 2.0 * tj + t2
    return ramp(t, 1.0) + ramp(t - r - t4, -1.0)


@dataclass(frozen=True)
class SCurve:
    """A rest-to-rest S-curve along one straight leg.

    Attributes
    ----------
    length_m : float
    t_accel_s : float
        Duration of the acceleration block (= of the deceleration block).
    t_total_s : float
    v_peak_m_s : float
    v_limit_m_s, a_limit_m_s2 : float
        The leg's along-track speed and acceleration limits.
    """

    length_m: float
    t_accel_s: float
    t_total_s: float
    v_peak_m_s: float
    v_limit_m_s: float
    a_limit_m_s2: float
    _t: np.ndarray
    _s: np.ndarray
    _v: np.ndarray
    _a: np.ndarray

    @classmethod
    def plan(cls, length_m: float, v_max: float, a_max: float, jerk: float, snap: float) -> "SCurve":
        if length_m <= 0:
            z = np.zeros(1)
            return cls(0.0, 0.0, 0.0, 0.0, v_max, a_max, z, z, z, z)
        tj, j, t2, t4, a = _accel_phases(v_max, a_max, jerk, snap, 0.5 * length_m)
        t_acc = 4.0 * tj + 2.0 * t2 + t4
        n = max(2, int(math.ceil(t_acc / PROFILE_DT_S)) + 1)
        t = np.linspace(0.0, t_acc, n)
        jk = _jerk_profile(t, tj, j, t2, t4)
        dt = np.diff(t)
        acc = np.concatenate([[0.0], np.cumsum(0.5 * (jk[1:] + jk[:-1]) * dt)])
        vel = np.concatenate([[0.0], np.cumsum(0.5 * (acc[1:] + acc[:-1]) * dt)])
        pos = np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt + (acc[:-1] - acc[1:]) * dt * dt / 12)])
        v_peak = float(vel[-1])
        d_acc = float(pos[-1])
        if d_acc > 0.5 * length_m:  # integration rounding: scale onto the half length
            scale = 0.5 * length_m / d_acc
            pos, vel, acc = pos * scale, vel * scale, acc * scale
            v_peak, d_acc = float(vel[-1]), 0.5 * length_m
        cruise = (length_m - 2.0 * d_acc) / v_peak if v_peak > 0 else 0.0
        return cls(length_m, t_acc, 2.0 * t_acc + max(cruise, 0.0), v_peak, v_max, a_max, t, pos, vel, acc)

    @property
    def t_decel_start_s(self) -> float:
        return self.t_total_s - self.t_accel_s

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (m), speed (m/s), acceleration (m/s^2) along the leg at times ``t_s`` from its
        start (clipped to ``[0, t_total_s]``)."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.t_total_s)
        if self.length_m <= 0:
            z = np.zeros_like(t)
            return z, z.copy(), z.copy()
        ta, T = self.t_accel_s, self.t_total_s
        d_acc = float(self._s[-1])
        s = np.empty_like(t)
        v = np.empty_like(t)
        a = np.empty_like(t)
        acc = t < ta
        s[acc] = np.interp(t[acc], self._t, self._s)
        v[acc] = np.interp(t[acc], self._t, self._v)
        a[acc] = np.interp(t[acc], self._t, self._a)
        dec = t > T - ta
        back = T - t[dec]
        s[dec] = self.length_m - np.interp(back, self._t, self._s)
        v[dec] = np.interp(back, self._t, self._v)
        a[dec] = -np.interp(back, self._t, self._a)
        mid = ~acc & ~dec
        s[mid] = d_acc + self.v_peak_m_s * (t[mid] - ta)
        v[mid] = self.v_peak_m_s
        a[mid] = 0.0
        return s, v, a


# ---------------------------------------------------------------------------- chains of legs
@dataclass(frozen=True)
class NavLeg:
    """One waypoint leg of a chain: where it goes, the speeds in force, the item it flies to.

    ``hold_s`` > 0 (or the end of the chain) makes the waypoint a stop.
    """

    target_m: np.ndarray  # (3,) ENU
    seq: int
    speed_m_s: float  # horizontal speed in force (WP_SPD / DO_CHANGE_SPEED)
    climb_m_s: float
    descent_m_s: float
    radius_m: float = 0.0  # the item's acceptance radius (0: WP_RADIUS_M)


@dataclass(frozen=True)
class ChainResult:
    """The target of a chain of legs flown by the navigator.

    Attributes
    ----------
    t_s : (M,) array
        Times of the target points, from the chain's start (increasing, first 0).
    p_m : (M, 3) array
        Target positions (ENU) at ``t_s``; straight between them.
    reached_s : (n_legs,) array
        When each leg's waypoint counts as reached (fast: the turn mid-point; last: arrival).
    start_s : (n_legs,) array
        When each leg's S-curve starts.
    curves : tuple of SCurve
    """

    t_s: np.ndarray
    p_m: np.ndarray
    reached_s: np.ndarray
    start_s: np.ndarray
    curves: tuple


def plan_leg(origin_m, target_m, speed_m_s: float, climb_m_s: float, descent_m_s: float,
             ap: ArduCopterParams, up=(0.0, 0.0, 1.0)) -> tuple[SCurve, np.ndarray]:
    """The S-curve of one leg and its unit direction (ENU); ``up`` is the local vertical."""
    d = np.asarray(target_m, float) - np.asarray(origin_m, float)
    length = float(np.linalg.norm(d))
    if length <= 1e-9:
        return SCurve.plan(0.0, 1.0, 1.0, ap.jerk_m_s3, ap.snap_m_s4), np.zeros(3)
    u = d / length
    upv = np.asarray(up, float)
    vert = float(u @ upv)
    hz = u - vert * upv
    local = np.array([float(np.linalg.norm(hz)), 0.0, vert])  # (horizontal, 0, vertical) of the direction
    v_h = min(speed_m_s, ap.speed_cap_m_s)
    v_max = along_track_limit(local, v_h, climb_m_s, descent_m_s)
    a_max = along_track_limit(local, ap.wp_accel_m_s2, ap.wp_accel_z_m_s2, ap.wp_accel_z_m_s2)
    return SCurve.plan(length, v_max, a_max, ap.jerk_m_s3, ap.snap_m_s4), u


def _admit(this: SCurve, u1, nxt: SCurve, u2, ap: ArduCopterParams, radius_m: float, up) -> float | None:
    """Elapsed time of ``this`` leg at the first tick the next leg starts, or None (never)."""
    if nxt.t_total_s <= 0 or this.t_total_s <= 0:
        return None
    t_first = max(this.t_decel_start_s, this.t_total_s - nxt.t_accel_s)
    n = int(math.floor((this.t_total_s - t_first) / TICK_S)) + 1
    if n <= 0:
        return None
    # ticks on this leg's own clock (its start is a tick)
    e = math.ceil(t_first / TICK_S - 1e-9) * TICK_S + TICK_S * np.arange(n)
    e = e[e <= this.t_total_s]
    if e.size == 0:
        return None
    rem = this.t_total_s - e
    s1, v1, a1 = this.state(e + 0.5 * rem)
    s2, v2, a2 = nxt.state(0.5 * rem)
    pos = -(this.length_m - s1)[:, None] * u1 + s2[:, None] * u2
    vel = v1[:, None] * u1 + v2[:, None] * u2
    acc = a1[:, None] * u1 + a2[:, None] * u2
    upv = np.asarray(up, float)
    acc_v = acc @ upv
    acc_h = np.linalg.norm(acc - acc_v[:, None] * upv, axis=1)
    ok = ((np.linalg.norm(pos, axis=1) < radius_m)
          & (np.linalg.norm(vel, axis=1) < min(this.v_limit_m_s, nxt.v_limit_m_s))
          & (acc_h < ap.corner_accel_m_s2)
          & (np.abs(acc_v) < ap.wp_accel_z_m_s2))
    if not ok.any():
        return None
    return float(e[int(np.argmax(ok))])


def chain_trajectory(origin_m, legs, ap: ArduCopterParams, up=(0.0, 0.0, 1.0), curves=None) -> ChainResult:
    """The navigator's target through a chain of fast waypoints ending in a stop.

    Parameters
    ----------
    origin_m : (3,) array
        Where the chain starts, at rest (ENU).
    legs : sequence of NavLeg
        Every waypoint but the last is a fast waypoint.
    ap : ArduCopterParams
    up : (3,) array
        Local vertical (ENU) for the horizontal / vertical limits.
    curves : sequence of SCurve, optional
        The legs' profiles, if not planned from ``legs`` (the take-off's).

    Returns
    -------
    ChainResult
    """
    legs = list(legs)
    pts = [np.asarray(origin_m, float)] + [np.asarray(lg.target_m, float) for lg in legs]
    given = None if curves is None else list(curves)
    curves, dirs = [], []
    for k, lg in enumerate(legs):
        c, u = plan_leg(pts[k], pts[k + 1], lg.speed_m_s, lg.climb_m_s, lg.descent_m_s, ap, up)
        curves.append(c if given is None else given[k])
        dirs.append(u)
    n = len(legs)
    start = np.zeros(n)
    reached = np.zeros(n)
    for k in range(n):
        end_k = start[k] + curves[k].t_total_s
        if k + 1 < n:
            radius = legs[k].radius_m if legs[k].radius_m > 0 else ap.wp_radius_m
            e = _admit(curves[k], dirs[k], curves[k + 1], dirs[k + 1], ap, max(radius, ap.wp_radius_m), up)
            if e is None:
                start[k + 1] = end_k
                reached[k] = end_k
            else:
                start[k + 1] = start[k] + e
                reached[k] = 0.5 * (start[k + 1] + end_k)  # next elapsed = this remaining
        else:
            reached[k] = end_k
    # target points: dense where some leg accelerates or decelerates, sparse in cruise
    t_end = float(reached[-1]) if n else 0.0
    marks = [0.0, t_end]
    for k, c in enumerate(curves):
        if c.t_total_s <= 0:
            continue
        for a, b in ((start[k], start[k] + c.t_accel_s), (start[k] + c.t_decel_start_s, start[k] + c.t_total_s)):
            m = max(2, int(math.ceil((b - a) / SAMPLE_DT_S)) + 1)
            marks.extend(np.linspace(a, b, m))
    marks.extend(reached)
    t = np.unique(np.clip(np.round(np.asarray(marks, float), 9), 0.0, t_end))
    p = np.repeat(pts[0][None, :], t.size, axis=0)
    for k, c in enumerate(curves):
        if c.t_total_s <= 0:
            continue
        s, _, _ = c.state(t - start[k])
        p += s[:, None] * dirs[k][None, :]
    if n:
        p[-1] = pts[-1]  # the chain ends at rest on its last waypoint
    return ChainResult(t, p, reached, start, tuple(curves))


def takeoff_profile(height_m: float, ap: ArduCopterParams) -> SCurve:
    """The vertical S-curve of a take-off climb of ``height_m`` (``WP_SPD_UP``, ``WP_ACC_Z``,
    ``PSC_JERK_D``)."""
    j = ap.takeoff_jerk_m_s3
    return SCurve.plan(max(height_m, 0.0), ap.wp_speed_up_m_s, ap.wp_accel_z_m_s2, j,
                       j * math.pi / (2.0 * max(ap.input_tc_s, 0.1)) * 0.5)
