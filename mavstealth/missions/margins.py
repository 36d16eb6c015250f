"""How far each UAV may fall behind, or start late, before a pair falls under the minimum separation.

Two perturbations of one UAV ``i``, everyone else on its planned track ``p_j(t)``
(:mod:`mavstealth.missions.planned_track`):

* **along-track lag** ``L`` (metres): ``q_i(t) = p_i(t) - L u(t)``, with ``u`` the swarm's unit
  track direction (a vehicle that flies its offsets on time but sits ``L`` behind them; in
  seconds ``L / v``, ``v`` the swarm's speed in the window);
* **start skew** ``tau`` (seconds): ``q_i(t) = p_i(t - tau)`` (its whole timeline late, so it
  also changes formation ``tau`` late).

The margin of UAV ``i`` in a window (a held segment or a formation change) is the largest
perturbation for which every pair ``(i, j)`` keeps at least ``min(d_min, its planned minimum in
the window)``, found on a grid up to :data:`MAX_LAG_S` of the window's speed (or
:data:`MAX_SKEW_S`), :data:`GRID_STEP_M` apart at the most (a lagging UAV that would pass through a
neighbour cannot skip it), and refined by bisection to :data:`RESOLUTION_S`. A pair that the plan already
flies at the minimum (formations are synthesized on it) therefore allows only the motion that
opens it: a margin can be 0 where a neighbour sits behind on the track. Distances come from the
one separation module (:func:`mavstealth.physics.separation.cross_distances_m`), sampled: every
:data:`CHANGE_STEP_S` in a change (:data:`SPEED_CHANGE_STEP_S` where the swarm changes speed), densely only where a skew reaches across the ends of a held
segment (inside it the geometry is constant).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mavstealth.missions.planned_track import PlannedTrack, Window, WindowKind
from mavstealth.physics.separation import cross_distances_m

MAX_SKEW_S = 2.0  # margins are searched up to this skew ...
MAX_LAG_S = 2.0  # ... and this lag, in seconds of the window's speed (reported as ">=" when not reached)
RESOLUTION_S = 0.005  # bisection stops at this (5 ms: 7.5 cm at 15 m/s)
CHANGE_STEP_S = 0.5  # time step of the sampled check in a formation change at one speed (relative motion
# <= a tau = 0.9 m/s: a minimum between samples is missed by < 1 cm) ...
SPEED_CHANGE_STEP_S = 0.1  # ... and where the swarm changes speed (a late UAV closes at up to the speed step)
EDGE_STEP_S = 0.1  # ... and near the ends of a held segment
GRID_FRACTIONS = (0.0, 0.002, 0.005, 0.01, 0.02)  # x the search limit, then steps of GRID_STEP_M at the most
# grid step: a lagging UAV that passes through a neighbour's 3 m sphere between two grid points
# grazes it by less than 3 - sqrt(3^2 - 0.5^2) = 4 cm
GRID_STEP_M = 1.0


@dataclass(frozen=True)
class WindowMargin:
    """Margins of every UAV in one window.

    ``lag_m`` / ``lag_s`` / ``skew_s`` (N,): the largest along-track lag (metres, and seconds at
    ``speed_m_s``) and start skew (s) each UAV can take; ``limited_by`` (N,) the other UAV
    (0-based) of the pair that closes first under the skew (-1: the search limit was reached).
    """

    window: Window
    speed_m_s: float
    lag_m: np.ndarray
    lag_s: np.ndarray
    skew_s: np.ndarray
    limited_by: np.ndarray
    lag_limit_m: float
    skew_limit_s: float

    @property
    def worst_uav(self) -> int:
        return int(np.argmin(np.minimum(self.skew_s, np.where(np.isfinite(self.lag_s), self.lag_s, np.inf))))

    @property
    def min_lag_s(self) -> float:
        return float(np.min(self.lag_s))

    @property
    def min_skew_s(self) -> float:
        return float(np.min(self.skew_s))


@dataclass(frozen=True)
class Margins:
    """Every window's margins, and the per-UAV minimum over the flight (the onboard bound)."""

    windows: tuple[WindowMargin, ...]
    min_separation_m: float

    def uav_bound_s(self, i: int) -> float:
        """UAV ``i``'s smallest lag or skew over the flight, seconds."""
        return float(min(min(w.lag_s[i], w.skew_s[i]) for w in self.windows))

    def worst_text(self) -> str:
        """One line: the smallest lag and skew margins, where and whose."""
        lag, skew = self.worst_lag, self.worst_skew
        i, k = int(np.argmin(lag.lag_s)), int(np.argmin(skew.skew_s))
        return (f"lag {lag.lag_s[i] * 1e3:.0f} ms ({lag.lag_m[i]:.2f} m) for uav-{i + 1:02d} in {lag.window.label}, "
                f"start skew {skew.skew_s[k] * 1e3:.0f} ms for uav-{k + 1:02d} in {skew.window.label}"
                + ("" if skew.limited_by[k] < 0 else f" (closes on uav-{skew.limited_by[k] + 1:02d})"))

    @property
    def worst_lag(self) -> WindowMargin:
        return min(self.windows, key=lambda w: w.min_lag_s)

    @property
    def worst_skew(self) -> WindowMargin:
        return min(self.windows, key=lambda w: w.min_skew_s)

    def uav_dict(self, i: int) -> dict:
        """UAV ``i``'s margins per window, JSON-ready (the mission JSON's ``margins``)."""
        return {
            "min_separation_m": self.min_separation_m,
            "bound_s": self.uav_bound_s(i),
            "definition": "largest along-track lag (m, and s at the window's speed) and start skew (s) of this UAV "
                          "alone before a pair with it falls under min(min_separation_m, the pair's planned minimum)",
            "windows": [
                {"kind": w.window.kind.value, "label": w.window.label, "cell": w.window.cell,
                 "t0_s": w.window.t0_s, "t1_s": w.window.t1_s, "lag_m": _finite(w.lag_m[i]),
                 "lag_s": _finite(w.lag_s[i]), "skew_s": _finite(w.skew_s[i]), "lag_search_limit_m": w.lag_limit_m,
                 "skew_search_limit_s": w.skew_limit_s,
                 "skew_closes_on": None if w.limited_by[i] < 0 else f"uav-{w.limited_by[i] + 1:02d}"}
                for w in self.windows
            ],
        }


def _finite(x) -> float | None:
    """JSON has no infinity: a margin without a track to lag along (a hover) is None."""
    x = float(x)
    return x if np.isfinite(x) else None


def _samples(track: PlannedTrack, w: Window, reach_s: float) -> np.ndarray:
    """Sample times of a window: every change step in a change; the ends plus a dense strip of
    ``reach_s`` after the entry of a held segment (where a late UAV is still in the change before)."""
    if w.kind is WindowKind.CHANGE:
        probe = np.linspace(w.t0_s, w.t1_s, 64)
        v = np.linalg.norm(track.velocities_m_s(probe).mean(axis=1), axis=-1)
        step = SPEED_CHANGE_STEP_S if np.ptp(v) > 1.0 else CHANGE_STEP_S
        n = max(2, int(np.ceil((w.t1_s - w.t0_s) / step)) + 1)
        t = np.linspace(w.t0_s, w.t1_s, n)
    else:
        edge = np.arange(w.t0_s, min(w.t1_s, w.t0_s + reach_s + EDGE_STEP_S), EDGE_STEP_S)
        t = np.concatenate([edge, np.linspace(w.t0_s, w.t1_s, 5)])
    return np.unique(np.concatenate([t, track.breakpoints_in(w.t0_s, w.t1_s)]))


def _pair_distances(q_m: np.ndarray, p_m: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """Distance of each perturbed UAV ``q[:, i]`` (``i`` in ``rows``, default all) to every other
    planned UAV ``p[:, j]``: (T, R, N), from the separation kernel; a UAV's distance to itself is ``inf``.
    """
    n = p_m.shape[1]
    rows = np.arange(n) if rows is None else np.asarray(rows)
    d = cross_distances_m(q_m[:, rows], p_m)
    d[:, np.arange(len(rows)), rows] = np.inf
    return d


def _search(ok, limit: float, n: int, resolution: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Largest perturbation per UAV, true from 0 up to it: ``ok(x (R,), rows (R,)) -> (passed (R,),
    closing (R,))`` checks UAVs ``rows`` at perturbations ``x``. The grid is fine near 0 and then
    ``step`` apart (a pair can close and open again: it must not fall between two grid points)."""
    head = np.array(GRID_FRACTIONS) * limit
    grid = np.unique(np.concatenate([head, np.arange(head[-1], limit, step), [limit]]))
    good = np.zeros(n)
    bad = np.full(n, np.inf)
    closing = np.full(n, -1)
    for x in grid[1:]:
        rows = np.flatnonzero(~np.isfinite(bad))
        if not rows.size:
            break
        passed, who = ok(np.full(rows.size, x), rows)
        bad[rows[~passed]] = x
        closing[rows[~passed]] = who[~passed]
        good[rows[passed]] = x
    while True:  # bisection between the last good and the first bad grid point
        rows = np.flatnonzero(np.isfinite(bad) & (bad - good > resolution))
        if not rows.size:
            return good, closing
        mid = 0.5 * (good[rows] + bad[rows])
        passed, who = ok(mid, rows)
        good[rows[passed]] = mid[passed]
        bad[rows[~passed]] = mid[~passed]
        closing[rows[~passed]] = who[~passed]


def window_margins(track: PlannedTrack, w: Window, min_separation_m: float) -> WindowMargin:
    """The margins of every UAV in window ``w`` (module docstring)."""
    n = track.uav_count
    t = _samples(track, w, MAX_SKEW_S)
    if w.t1_s >= track.t_s[-1]:  # the last window: a late UAV is still arriving while the others hover
        t = np.concatenate([t, np.arange(w.t1_s, w.t1_s + MAX_SKEW_S + CHANGE_STEP_S, CHANGE_STEP_S)])
    p = track.positions_m(t)  # (T, N, 3)
    nominal = _pair_distances(p, p).min(axis=0)  # (N, N) planned minimum of each pair in the window
    need = np.minimum(min_separation_m, nominal) - 1e-9
    eps = 1e-6 * max(w.t1_s - w.t0_s, 1e-3)  # at the window's ends, the direction of the legs inside it
    u = track.track_direction(np.clip(t, w.t0_s + eps, w.t1_s - eps))  # (T, 3)
    v = track.velocities_m_s(t).mean(axis=1)
    speed = float(np.linalg.norm(v, axis=-1).max()) if len(t) else 0.0

    def check(q, rows):
        d = _pair_distances(q, p, rows).min(axis=0)  # (R, N): the closest each perturbed UAV comes to each other
        short = (d < need[rows]).any(axis=1)
        return ~short, np.where(short, np.argmin(d - need[rows], axis=1), -1)

    def ok_skew(tau, rows):
        q = np.zeros_like(p)
        q[:, rows] = track.uav_positions_m(t[:, None] - tau[None, :], rows)
        return check(q, rows)

    def ok_lag(lag_m, rows):
        q = np.zeros_like(p)
        q[:, rows] = p[:, rows] - lag_m[None, :, None] * u[:, None, :]
        return check(q, rows)

    rel_speed = max(float(np.linalg.norm(track.velocities_m_s(t), axis=-1).max()), 1.0)  # a skew moves a UAV this fast
    skew_s, closing = _search(ok_skew, MAX_SKEW_S, n, RESOLUTION_S, GRID_STEP_M / rel_speed)
    if speed > 1e-6:
        lag_limit_m = MAX_LAG_S * speed
        lag_m, _ = _search(ok_lag, lag_limit_m, n, RESOLUTION_S * speed, GRID_STEP_M)
        lag_s = lag_m / speed
    else:  # a hover: no track to lag along
        lag_limit_m = 0.0
        lag_m = np.full(n, np.inf)
        lag_s = np.full(n, np.inf)
    return WindowMargin(w, speed, lag_m, lag_s, skew_s, closing, lag_limit_m, MAX_SKEW_S)


def mission_margins(track: PlannedTrack, min_separation_m: float,
                    windows: Sequence[Window] | None = None) -> Margins:
    """Margins of every window of ``track`` (or of ``windows``)."""
    ws = track.windows if windows is None else tuple(windows)
    return Margins(tuple(window_margins(track, w, min_separation_m) for w in ws), float(min_separation_m))
