"""The formation brake: every UAV stopped together, the formation kept (the swarm abort's first phase).

Every UAV's velocity ``v_i`` is split into the common part ``c`` (the mean over the swarm) and its
own relative part ``r_i = v_i - c``. First the relative parts decelerate at ``accel_m_s2`` along
their own directions, each to zero (< 1 m/s in a formation change: a few tenths of a second, by
``T_r = max |r_i| / accel``) while the common part flies on; then the common part decelerates at
``accel_m_s2`` to rest (``t_c = |c| / accel``), so no UAV is ever asked for more than
``accel_m_s2``. At ``tau`` seconds after the start

    p_i(tau) = p_i + c (min(tau, T_r) + s(tau - T_r; t_c)) + r_i s(tau; t_r,i),
    s(tau; T) = min(tau, T) - min(tau, T)^2 / (2 T) for tau >= 0 (0 before)

(``T = |v| / accel``: constant deceleration to rest), so the UAVs' positions relative to one
another move only by their relative parts (at most ``|r_i|^2 / (2 accel)``, ~0.1 m), where each
UAV braking on its own along ``v_i`` (ArduCopter's BRAKE) moves them by
``(|v_i|^2 - |v_j|^2) / (2 accel)`` (metres at 15 m/s).

One profile for both: the sweep of the sim (:mod:`sim.core.contingency`) samples it, and
``mavstealth abort`` (:mod:`mavstealth.mavlink.abort`) streams it to the vehicles as GUIDED
position, velocity and acceleration targets, so the sweep's figure is the flown brake's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FormationBrake:
    """The brake from positions ``p0_m`` (N, 3) and velocities ``v0_m_s`` (N, 3), any one Cartesian
    frame (local ENU), at ``accel_m_s2`` (module docstring)."""

    p0_m: np.ndarray
    v0_m_s: np.ndarray
    accel_m_s2: float

    def __post_init__(self):
        p, v = np.asarray(self.p0_m, dtype=float), np.asarray(self.v0_m_s, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or v.shape != p.shape:
            raise ValueError(f"formation brake: p0_m {p.shape} and v0_m_s {v.shape} must both be (N, 3)")
        if not (np.isfinite(p).all() and np.isfinite(v).all()):
            raise ValueError("formation brake: p0_m and v0_m_s must be finite")
        if not (math.isfinite(self.accel_m_s2) and self.accel_m_s2 > 0):
            raise ValueError(f"formation brake: accel_m_s2 = {self.accel_m_s2!r}: must be a finite number > 0")
        object.__setattr__(self, "p0_m", p)
        object.__setattr__(self, "v0_m_s", v)

    @property
    def common_m_s(self) -> np.ndarray:
        return self.v0_m_s.mean(axis=0)

    @property
    def relative_m_s(self) -> np.ndarray:
        return self.v0_m_s - self.common_m_s

    @property
    def t_common_s(self) -> float:
        return float(np.linalg.norm(self.common_m_s)) / self.accel_m_s2

    @property
    def t_relative_s(self) -> np.ndarray:
        return np.linalg.norm(self.relative_m_s, axis=-1) / self.accel_m_s2

    @property
    def t_relative_stop_s(self) -> float:
        """When the last relative velocity is stopped (the common deceleration begins)."""
        tr = self.t_relative_s
        return float(tr.max()) if tr.size else 0.0

    @property
    def t_stop_s(self) -> float:
        return self.t_relative_stop_s + self.t_common_s

    def state(self, tau_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at ``tau_s`` (S,) after the start: (S, N, 3) each
        (at rest, acceleration 0, from ``t_stop_s`` on; negative ``tau_s`` is the start)."""
        tau = np.maximum(np.asarray(tau_s, dtype=float).reshape(-1), 0.0)
        c, r, a = self.common_m_s, self.relative_m_s, self.accel_m_s2
        t_c, t_r = self.t_common_s, self.t_relative_s  # (), (N,)
        t_first = self.t_relative_stop_s
        cruise = np.minimum(tau, t_first)[:, None, None]  # the common part flies on meanwhile
        tau_c = np.maximum(tau - t_first, 0.0)
        sc = np.minimum(tau_c, t_c)[:, None, None]  # (S, 1, 1)
        sr = np.minimum(tau[:, None], t_r[None, :])[..., None]  # (S, N, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            fc = np.where(t_c > 0, sc - 0.5 * sc ** 2 / max(t_c, 1e-300), 0.0)
            fr = np.where(t_r[None, :, None] > 0, sr - 0.5 * sr ** 2 / np.maximum(t_r, 1e-300)[None, :, None], 0.0)
            uc = c / max(float(np.linalg.norm(c)), 1e-300)
            nr = np.linalg.norm(r, axis=-1, keepdims=True)
            ur = np.where(nr > 0, r / np.where(nr > 0, nr, 1.0), 0.0)
        p = self.p0_m[None] + c[None, None] * (cruise + fc) + r[None] * fr
        on_c = ((tau >= t_first) & (tau_c < t_c))[:, None, None]
        on_r = (tau[:, None] < t_r[None, :])[..., None]
        v = c[None, None] * (1.0 - sc / max(t_c, 1e-300)) * (t_c > 0) \
            + r[None] * np.where(t_r[None, :, None] > 0, 1.0 - sr / np.maximum(t_r, 1e-300)[None, :, None], 0.0)
        acc = -a * (uc[None, None] * on_c + ur[None] * on_r)
        return p, v, acc

    def sample(self, dt_s: float) -> np.ndarray:
        """Positions (S, N, 3) every ``dt_s`` from the start to the first sample at rest or past it."""
        tau = np.arange(0.0, self.t_stop_s + dt_s, dt_s)
        return self.state(tau)[0]


CLIMB_ACCEL_M_S2 = 1.0  # the synchronized climb's vertical acceleration (ArduCopter's WPNAV_ACCEL_Z default)


@dataclass(frozen=True)
class SynchronizedClimb:
    """Every UAV from ``p0_m`` (N, 3) straight up or down by ``dz_m`` (N,), all along one common
    progress ``s(tau)`` from 0 to 1: the UAV with the largest ``|dz|`` flies a trapezoid of
    ``speed_m_s`` and ``accel_m_s2``, every other one the same ``s`` scaled by its own ``dz``.
    Every configuration on the way is ``p0 + s dz`` (what ``sim.core.contingency`` checks), whatever
    the time shape of ``s``; streamed with velocity and acceleration, so a late target changes
    nothing (``mavstealth abort``)."""

    p0_m: np.ndarray
    dz_m: np.ndarray
    speed_m_s: float
    accel_m_s2: float = CLIMB_ACCEL_M_S2

    def __post_init__(self):
        p, dz = np.asarray(self.p0_m, dtype=float), np.asarray(self.dz_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or dz.shape != (p.shape[0],):
            raise ValueError(f"synchronized climb: p0_m {p.shape} must be (N, 3) and dz_m {dz.shape} (N,)")
        if not (np.isfinite(p).all() and np.isfinite(dz).all()):
            raise ValueError("synchronized climb: p0_m and dz_m must be finite")
        for name in ("speed_m_s", "accel_m_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"synchronized climb: {name} = {v!r}: must be a finite number > 0")
        object.__setattr__(self, "p0_m", p)
        object.__setattr__(self, "dz_m", dz)

    @property
    def distance_m(self) -> float:
        return float(np.abs(self.dz_m).max()) if self.dz_m.size else 0.0

    def _trapezoid(self):
        d, v, a = self.distance_m, self.speed_m_s, self.accel_m_s2
        v_peak = min(v, math.sqrt(a * d))  # a triangle when the climb is short
        t_acc = v_peak / a
        t_cruise = (d - v_peak * t_acc) / v_peak if v_peak > 0 else 0.0
        return v_peak, t_acc, max(t_cruise, 0.0)

    @property
    def duration_s(self) -> float:
        if self.distance_m == 0:
            return 0.0
        _v, t_acc, t_cruise = self._trapezoid()
        return 2 * t_acc + t_cruise

    def progress(self, tau_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s``, ``ds/dtau``, ``d2s/dtau2`` at ``tau_s`` (S,)."""
        tau = np.clip(np.asarray(tau_s, dtype=float).reshape(-1), 0.0, self.duration_s)
        d = self.distance_m
        if d == 0:
            z = np.zeros_like(tau)
            return np.ones_like(tau), z, z
        v, t_acc, t_cruise = self._trapezoid()
        a = v / t_acc
        t2 = t_acc + t_cruise
        t_end = t2 + t_acc
        x = np.where(tau < t_acc, 0.5 * a * tau ** 2,
                     np.where(tau < t2, 0.5 * a * t_acc ** 2 + v * (tau - t_acc),
                              d - 0.5 * a * (t_end - tau) ** 2))
        xd = np.where(tau < t_acc, a * tau, np.where(tau < t2, v, a * (t_end - tau)))
        xdd = np.where(tau < t_acc, a, np.where(tau < t2, 0.0, -a))
        xdd = np.where(tau >= t_end, 0.0, xdd)
        return x / d, xd / d, xdd / d

    def state(self, tau_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities, accelerations at ``tau_s`` (S,): (S, N, 3) each."""
        s, sd, sdd = self.progress(tau_s)
        up = np.zeros_like(self.p0_m)
        up[:, 2] = self.dz_m
        return (self.p0_m[None] + s[:, None, None] * up[None], sd[:, None, None] * up[None],
                sdd[:, None, None] * up[None])
