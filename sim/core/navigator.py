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
  allows (observed on the SITL ``+`` quad: 10.36 m/s at 30 deg (held legs, default flight), 15.0 m/s at 45 deg, linear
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
  the target arrives. A leg that starts from rest starts ``leg_start_delay_s`` late (fitted).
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
LAG_SPEED_MIN_M_S = 4.0  # below this the start delay (leg_start_delay_s) stands for the lag


class Navigator(enum.Enum):
    """How the sim turns mission legs into its reference."""

    IDEAL = "ideal"  # the planned timeline: every leg at its commanded speed, no time lost at waypoints
    ARDUCOPTER = "arducopter"  # ArduCopter's AC_WPNav / SCurve (this module)


# (lean limit deg, level speed m/s) observed on the ArduCopter SITL ``+`` quad
OBSERVED_SPEED_AT_ANGLE = ((30.0, 10.36), (45.0, 15.0))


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
    leg_start_delay_s : float
        Time lost when a leg starts from rest: the navigator's progress clock (its time scale
        ``_track_dt_scalar``, slowed while the vehicle lags its target) starts slowly. Fitted to
        SITL: 0.55 s at each of the first three items of the shipped missions.
    accel_lag_s : float
        While the target accelerates, the vehicle lags it and the navigator's clock runs at
        ``1.05 - accel_lag_s * a / v`` (at most 1; ``a`` along the path, ``v`` the target speed,
        above 1 m/s): ``_track_dt_scalar`` with the lag written as ``accel_lag_s * a``. Fitted to
        SITL (0 turns it off).
    takeoff_jerk_m_s3 : float
        ``PSC_JERK_D``: jerk limit of the take-off climb.
    takeoff_delay_s : float
        From the start of a ``NAV_TAKEOFF`` on the ground to the climb (motor spool-up), once
        ArduCopter's 2 s arming delay has passed, as the upload's start gate ensures. Fitted to
        SITL's truth (``tests/bench/bench_start_gate.py``: ``SIM2``, three vehicles x5, the gate
        on): a 20 m take-off is within 0.5 m of its altitude 9.04-9.06 s after MISSION_START
        (through 0.5 m at 1.93 s); the sim with 1.1 s: 9.00 s (0.5 m at 2.52 s: its climb is
        0.6 s quicker than SITL's). The earlier 2.2 s was fitted when MISSION_START came right
        after the ARM, so it held ArduCopter's arming delay too (20 m reached 11.6-11.7 s after AUTO).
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
    leg_start_delay_s: float = 0.55
    accel_lag_s: float = 0.4
    takeoff_jerk_m_s3: float = 5.0
    takeoff_delay_s: float = 1.1

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, (int, float)) and math.isfinite(value)
            zero_ok = f.name in ("wp_accel_corner_m_s2", "takeoff_delay_s", "leg_start_delay_s", "accel_lag_s")
            ok = ok and (value >= 0 if zero_ok else value > 0)
            if not ok:
                raise ValueError(f"ArduCopterParams.{f.name} = {value!r}: must be a finite number "
                                 f"{'>= 0' if zero_ok else '> 0'}")
        if not 0 < self.angle_max_deg < 80:
            raise ValueError(f"ArduCopterParams.angle_max_deg = {self.angle_max_deg!r}: allowed 0 < angle < 80")
        for name, high in self.UPPER_BOUNDS.items():
            if getattr(self, name) > high:  # a finite 1e308 m/s leg never ends in the sim's step loop
                raise ValueError(f"ArduCopterParams.{name} = {getattr(self, name)!r}: allowed <= {high:g}")
        for name, low in self.LOWER_BOUNDS.items():
            if getattr(self, name) < low:  # 1e-9 m/s^2: legs of years, a check that never ends
                raise ValueError(f"ArduCopterParams.{name} = {getattr(self, name)!r}: allowed >= {low:g}")

    # Upper bounds, generous against ArduCopter's documented ranges (WP_SPD <= 20 m/s, WP_ACC <= 10,
    # WP_JERK <= 20, ATC_INPUT_TC <= 1 s, ...), so that no value a vehicle could hold is refused
    UPPER_BOUNDS = {"wp_speed_m_s": 50.0, "wp_speed_up_m_s": 25.0, "wp_speed_dn_m_s": 25.0,
                    "wp_accel_m_s2": 30.0, "wp_accel_z_m_s2": 30.0, "wp_accel_corner_m_s2": 30.0,
                    "wp_jerk_m_s3": 100.0, "wp_radius_m": 100.0, "input_tc_s": 5.0,
                    "leg_start_delay_s": 60.0, "accel_lag_s": 10.0, "takeoff_jerk_m_s3": 200.0,
                    "takeoff_delay_s": 60.0}
    # Lower bounds: ArduCopter's documented minimums (WP_ACC, WP_ACC_Z 0.5 m/s^2, WP_JERK 1 m/s^3;
    # speeds 0.1 m/s, PSC_JERK_D 5 m/s^3 halved)
    LOWER_BOUNDS = {"wp_speed_m_s": 0.1, "wp_speed_up_m_s": 0.1, "wp_speed_dn_m_s": 0.1,
                    "wp_accel_m_s2": 0.5, "wp_accel_z_m_s2": 0.5, "wp_jerk_m_s3": 1.0,
                    "takeoff_jerk_m_s3": 2.5}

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


def _block(v0: float, dv: float, tj: float, j: float, t2: float, t4: float):
    """One speed-change block from ``v0`` by ``dv`` (either sign) with the phases of
    :func:`_accel_phases`: times (from the block's start), distance, speed, acceleration arrays."""
    t_end = 4.0 * tj + 2.0 * t2 + t4
    n = max(2, int(math.ceil(t_end / PROFILE_DT_S)) + 1)
    t = np.linspace(0.0, t_end, n)
    jk = _jerk_profile(t, tj, j, t2, t4)
    dt = np.diff(t)
    acc = np.concatenate([[0.0], np.cumsum(0.5 * (jk[1:] + jk[:-1]) * dt)])
    vel = np.concatenate([[0.0], np.cumsum(0.5 * (acc[1:] + acc[:-1]) * dt)])
    pos = np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt + (acc[:-1] - acc[1:]) * dt * dt / 12)])
    if vel[-1] > 0:  # integration rounding: the block changes the speed by exactly |dv|
        k = abs(dv) / vel[-1]
        acc, vel, pos = acc * k, vel * k, pos * k
    sign = 1.0 if dv >= 0 else -1.0
    return t, v0 * t + sign * pos, v0 + sign * vel, sign * acc


@dataclass(frozen=True)
class _Piece:
    """Part of a profile from ``t0`` to ``t1``: a table (times from ``t0``) or a cruise at ``v``."""

    t0: float
    t1: float
    s0: float
    v: float = 0.0
    table: tuple | None = None  # (t, s, v, a) of a block, s from the block's start

    def s_end(self) -> float:
        if self.table is None:
            return self.s0 + self.v * (self.t1 - self.t0)
        return self.s0 + float(self.table[1][-1])

    def v_end(self) -> float:
        return self.v if self.table is None else float(self.table[2][-1])


@dataclass(frozen=True)
class SCurve:
    """An S-curve along one straight leg, at rest at both ends.

    Attributes
    ----------
    length_m : float
    t_accel_s : float
        End of the acceleration block (the next leg's admission compares with it).
    t_total_s : float
    t_decel_start_s : float
        Start of the deceleration block.
    v_peak_m_s : float
        Cruise speed (the speed reached by the acceleration block).
    v_limit_m_s, a_limit_m_s2 : float
        The leg's along-track speed and acceleration limits.
    """

    length_m: float
    t_accel_s: float
    t_total_s: float
    t_decel_start_s: float
    v_peak_m_s: float
    v_limit_m_s: float
    a_limit_m_s2: float
    jerk_m_s3: float
    snap_m_s4: float
    pieces: tuple

    @classmethod
    def plan(cls, length_m: float, v_max: float, a_max: float, jerk: float, snap: float) -> "SCurve":
        """Rest to rest over ``length_m``: accelerate over at most half of it, cruise, decelerate."""
        if length_m <= 0:
            return cls(0.0, 0.0, 0.0, 0.0, 0.0, v_max, a_max, jerk, snap, ())
        tj, j, t2, t4, a = _accel_phases(v_max, a_max, jerk, snap, 0.5 * length_m)
        acc = _block(0.0, a * (2 * tj + t2 + t4), tj, j, t2, t4)
        d_acc = float(acc[1][-1])
        if d_acc > 0.5 * length_m:  # rounding: scale onto the half length
            k = 0.5 * length_m / d_acc
            acc = (acc[0], acc[1] * k, acc[2] * k, acc[3] * k)
            d_acc = 0.5 * length_m
        v_peak = float(acc[2][-1])
        t_acc = float(acc[0][-1])
        return cls._assemble(length_m, [_Piece(0.0, t_acc, 0.0, table=acc)], v_peak, t_acc, v_max, a_max, jerk, snap)

    @classmethod
    def _assemble(cls, length_m, head, v_cruise, t_accel, v_max, a_max, jerk, snap) -> "SCurve":
        """``head`` pieces, then a cruise at ``v_cruise`` and the deceleration to rest at ``length_m``."""
        tj, j, t2, t4, a = _accel_phases(v_cruise, a_max, jerk, snap, math.inf)
        dec = _block(v_cruise, -v_cruise, tj, j, t2, t4) if v_cruise > 0 else None
        d_dec = float(dec[1][-1]) if dec is not None else 0.0
        s_head, t_head = head[-1].s_end(), head[-1].t1
        cruise = max(0.0, (length_m - s_head - d_dec) / v_cruise) if v_cruise > 0 else 0.0
        pieces = list(head)
        if cruise > 0:
            pieces.append(_Piece(t_head, t_head + cruise, s_head, v=v_cruise))
        t_dec = t_head + cruise
        if dec is not None:
            s_dec0 = length_m - d_dec  # the deceleration ends exactly at the waypoint
            pieces.append(_Piece(t_dec, t_dec + float(dec[0][-1]), s_dec0, table=dec))
            t_end = t_dec + float(dec[0][-1])
        else:
            t_end = t_dec
        return cls(length_m, t_accel, t_end, t_dec, v_cruise, v_max, a_max, jerk, snap, tuple(pieces))

    def with_speed(self, elapsed_s: float, v_max: float) -> "SCurve":
        """The leg after its speed limit changes to ``v_max`` at ``elapsed_s`` (a DO_CHANGE_SPEED at
        the hand-over to this leg, which the navigator had preloaded at the previous speed).

        Not yet started: planned afresh. Accelerating or cruising: a speed-change block follows
        the acceleration block (or starts now, in the cruise), if the cruise is long enough for
        it (ArduPilot's rule: 12 jerk times at the cruise speed), then cruise and deceleration
        from the new speed. Decelerating: unchanged but for the limit.
        """
        if self.length_m <= 0 or abs(v_max - self.v_limit_m_s) < 1e-9:
            return self
        if elapsed_s <= 0:
            return SCurve.plan(self.length_m, v_max, self.a_limit_m_s2, self.jerk_m_s3, self.snap_m_s4)
        same = SCurve(self.length_m, self.t_accel_s, self.t_total_s, self.t_decel_start_s, self.v_peak_m_s,
                      v_max, self.a_limit_m_s2, self.jerk_m_s3, self.snap_m_s4, self.pieces)
        if elapsed_s >= self.t_decel_start_s:
            return same
        v0 = self.v_peak_m_s
        t_s = max(elapsed_s, self.t_accel_s)
        s_at = float(self.state(np.array([t_s]))[0][0])
        cruise_m = self.length_m - s_at - (self.length_m - self._s_decel_start())
        dv = v_max - v0
        if abs(dv) < 1e-6 or cruise_m <= 0:
            return same
        snap, jerk = self.snap_m_s4, self.jerk_m_s3
        jerk_time = min((abs(dv) * math.pi / (4.0 * snap)) ** (1.0 / 3.0), jerk * math.pi / (2.0 * snap))
        if dv > 0:
            if cruise_m / (jerk_time * 12.0) <= v0:
                return same
            dv = min(v_max, cruise_m / (jerk_time * 12.0)) - v0
        remaining = self.length_m - s_at
        lo, hi = 0.0, abs(dv)
        best = None
        for _ in range(30):  # the largest change that still leaves room to stop
            mag = hi if best is None and lo == 0.0 else 0.5 * (lo + hi)
            d = math.copysign(mag, dv)
            tj, j, t2, t4, _a = _accel_phases(abs(d), self.a_limit_m_s2, jerk, snap, math.inf)
            blk = _block(v0, d, tj, j, t2, t4)
            v1 = v0 + d
            tj2, j2, t22, t42, _ = _accel_phases(v1, self.a_limit_m_s2, jerk, snap, math.inf)
            d_dec = float(_block(v1, -v1, tj2, j2, t22, t42)[1][-1])
            if float(blk[1][-1]) + d_dec <= remaining:
                best = (blk, v1)
                lo = mag
                if mag == abs(dv):
                    break
            else:
                hi = mag
        if best is None or best[1] <= 0:
            return same
        blk, v1 = best
        head = [pc for pc in self.pieces if pc.t0 < t_s - 1e-12]
        if head and head[-1].t1 > t_s:  # cut the cruise at the change
            pc = head[-1]
            head[-1] = _Piece(pc.t0, t_s, pc.s0, v=pc.v)
        head.append(_Piece(t_s, t_s + float(blk[0][-1]), s_at, table=blk))
        return SCurve._assemble(self.length_m, head, v1, self.t_accel_s, v_max, self.a_limit_m_s2, jerk, snap)

    def _s_decel_start(self) -> float:
        return self.pieces[-1].s0 if self.pieces and self.pieces[-1].table is not None else self.length_m

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (m), speed (m/s), acceleration (m/s^2) along the leg at times ``t_s`` from its
        start (clipped to ``[0, t_total_s]``)."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.t_total_s)
        s = np.zeros_like(t)
        v = np.zeros_like(t)
        a = np.zeros_like(t)
        if self.length_m <= 0:
            return s, v, a
        for k, pc in enumerate(self.pieces):
            last = k == len(self.pieces) - 1
            sel = (t >= pc.t0) & ((t <= pc.t1) if last else (t < pc.t1))
            if not sel.any():
                continue
            tt = t[sel] - pc.t0
            if pc.table is None:
                s[sel] = pc.s0 + pc.v * tt
                v[sel] = pc.v
                a[sel] = 0.0
            else:
                tb, sb, vb, ab = pc.table
                s[sel] = pc.s0 + np.interp(tt, tb, sb)
                v[sel] = np.interp(tt, tb, vb)
                a[sel] = np.interp(tt, tb, ab)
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
    ap_length_m: float = 0.0  # the leg's length in ArduPilot's flat-earth frame (0: the true length)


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
             ap: ArduCopterParams, up=(0.0, 0.0, 1.0), ap_length_m: float = 0.0) -> tuple[SCurve, np.ndarray]:
    """The S-curve of one leg and its unit direction (ENU); ``up`` is the local vertical.

    ``ap_length_m`` > 0: the length the autopilot plans with (its flat-earth frame), else the
    true one.
    """
    d = np.asarray(target_m, float) - np.asarray(origin_m, float)
    length = float(np.linalg.norm(d))
    if length <= 1e-9:
        return SCurve.plan(0.0, 1.0, 1.0, ap.jerk_m_s3, ap.snap_m_s4), np.zeros(3)
    u = d / length
    if ap_length_m > 0:
        length = ap_length_m
    v_max, a_max = _leg_limits(u, speed_m_s, climb_m_s, descent_m_s, ap, up)
    return SCurve.plan(length, v_max, a_max, ap.jerk_m_s3, ap.snap_m_s4), u


def _leg_limits(u, speed_m_s, climb_m_s, descent_m_s, ap: ArduCopterParams, up) -> tuple[float, float]:
    """Along-track speed and acceleration limits of a leg along unit ``u``."""
    upv = np.asarray(up, float)
    vert = float(np.asarray(u) @ upv)
    hz = np.asarray(u) - vert * upv
    local = np.array([float(np.linalg.norm(hz)), 0.0, vert])  # (horizontal, 0, vertical) of the direction
    v_h = min(speed_m_s, ap.speed_cap_m_s)
    return (along_track_limit(local, v_h, climb_m_s, descent_m_s),
            along_track_limit(local, ap.wp_accel_m_s2, ap.wp_accel_z_m_s2, ap.wp_accel_z_m_s2))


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
        # a leg after a fast waypoint is preloaded at the speeds in force on the leg before it;
        # its own DO_CHANGE_SPEED applies at the hand-over (below)
        pre = legs[k - 1] if k > 0 else lg
        c, u = plan_leg(pts[k], pts[k + 1], pre.speed_m_s, pre.climb_m_s, pre.descent_m_s, ap, up, lg.ap_length_m)
        curves.append(c if given is None else given[k])
        dirs.append(u)
    n = len(legs)
    start = np.zeros(n)
    reached = np.zeros(n)
    for k in range(n):
        if k > 0 and given is None:
            lg = legs[k]
            v_max, _ = _leg_limits(dirs[k], lg.speed_m_s, lg.climb_m_s, lg.descent_m_s, ap, up)
            curves[k] = curves[k].with_speed(reached[k - 1] - start[k], v_max)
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
        for pc in c.pieces:  # every speed change (the cruise is straight)
            if pc.table is None:
                continue
            a, b = start[k] + pc.t0, start[k] + pc.t1
            m = max(2, int(math.ceil((b - a) / SAMPLE_DT_S)) + 1)
            marks.extend(np.linspace(a, b, m))
    marks.extend(reached)
    t = np.unique(np.clip(np.round(np.asarray(marks, float), 9), 0.0, t_end))
    p = np.repeat(pts[0][None, :], t.size, axis=0)
    vel = np.zeros_like(p)
    acc = np.zeros_like(p)
    for k, c in enumerate(curves):
        if c.t_total_s <= 0:
            continue
        s, v, a = c.state(t - start[k])
        true_m = float(np.linalg.norm(pts[k + 1] - pts[k]))
        p += (s * (true_m / c.length_m))[:, None] * dirs[k][None, :]
        vel += v[:, None] * dirs[k][None, :]
        acc += a[:, None] * dirs[k][None, :]
    if n:
        p[-1] = pts[-1]  # the chain ends at rest on its last waypoint
    if ap.accel_lag_s > 0 and given is None and t.size > 1:
        # the navigator's clock slows while the vehicle lags an accelerating target
        speed = np.linalg.norm(vel, axis=1)
        a_along = np.einsum("ij,ij->i", acc, vel) / np.maximum(speed, 1e-9)
        rate = np.where(speed > LAG_SPEED_MIN_M_S, np.clip(1.05 - ap.accel_lag_s * a_along / np.maximum(speed, 1e-9), 0.2, 1.0), 1.0)
        inv = 1.0 / rate
        t_new = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(t))])
        reached = np.interp(reached, t, t_new)
        start = np.interp(start, t, t_new)
        t = t_new
    delay = ap.leg_start_delay_s if given is None else 0.0
    if delay > 0:  # the chain starts from rest: its clock starts late
        t = np.concatenate([[0.0], t + delay])
        p = np.concatenate([p[:1], p])
        reached, start = reached + delay, start + delay
    return ChainResult(t, p, reached, start, tuple(curves))


def takeoff_profile(height_m: float, ap: ArduCopterParams) -> SCurve:
    """The vertical S-curve of a take-off climb of ``height_m`` (``WP_SPD_UP``, ``WP_ACC_Z``,
    ``PSC_JERK_D``)."""
    j = ap.takeoff_jerk_m_s3
    return SCurve.plan(max(height_m, 0.0), ap.wp_speed_up_m_s, ap.wp_accel_z_m_s2, j,
                       j * math.pi / (2.0 * max(ap.input_tc_s, 0.1)) * 0.5)
