"""The abort plan: every UAV's planned way out of the formation, from any moment of the flight.

Written by the missions stage (:mod:`mavstealth.missions.escape`) next to the missions, read by
the sim's sweep (:mod:`sim.core.contingency`) and by ``mavstealth abort``. Two procedures:

* **swarm abort** (every UAV at once): the formation brake to a stop (the UAVs' relative
  velocities stopped first, the common velocity decelerated at ``brake_accel_m_s2`` for all
  alike, so the formation is kept; each UAV braking on its own from inside a formation change
  closes pairs, ``sim.core.contingency``); climb, all in one
  synchronized vertical move, to the altitude layers ``layers_m``, the lowest UAV to the lowest
  layer and so on (the vertical order is kept, so no pair closes during the climb); fly level to
  over the own launch pad; once every UAV is over its pad, descend onto it, lowest layer first,
  ``descent_gap_s`` apart;
* **single escape** (one UAV while the others fly on): keep the formation's velocity and move in
  the formation's frame by the window's ``lateral_m`` (a free column), climb to the UAV's own
  layer ``layers_m[uav]`` (above everything the formation ever flies), then BRAKE, fly level to
  over the own pad and descend.

Layers lie ``layer_spacing_m`` apart (at least the minimum separation plus a margin), the lowest
``layer_spacing_m`` above ``band_top_m``, the highest point the formation flies. Altitudes are
metres above home (the origin's height); pads are WGS84 degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class EscapeWindow:
    """The single-escape exits of every UAV in one window of the flight (``t0_s`` to ``t1_s``).

    ``lateral_m`` (N, 2): east/north move in the formation's frame before the climb (0: straight
    up); ``clearance_m`` (N,): the closest the exit comes to any other planned UAV; ``blocked``
    (N,): no exit keeps the minimum separation (the swarm abort is that UAV's escape).
    """

    label: str
    t0_s: float
    t1_s: float
    lateral_m: np.ndarray
    clearance_m: np.ndarray
    blocked: np.ndarray
    kind: str = "held"  # "held" (one formation) or "change" (a formation change, the forming, the landing)

    def __post_init__(self):
        if self.kind not in ("held", "change"):
            raise ValueError(f"{self.label}: kind = {self.kind!r}: must be 'held' or 'change'")
        lat = np.asarray(self.lateral_m, dtype=float)
        if lat.ndim != 2 or lat.shape[1] != 2 or not np.isfinite(lat).all():
            raise ValueError(f"{self.label}: lateral_m must be finite (N, 2) east/north metres, got shape {lat.shape}")
        if not (math.isfinite(self.t0_s) and math.isfinite(self.t1_s) and self.t1_s >= self.t0_s):
            raise ValueError(f"{self.label}: t0_s = {self.t0_s}, t1_s = {self.t1_s}: need finite t0_s <= t1_s")
        object.__setattr__(self, "lateral_m", lat)
        object.__setattr__(self, "clearance_m", np.asarray(self.clearance_m, dtype=float))
        object.__setattr__(self, "blocked", np.asarray(self.blocked, dtype=bool))


@dataclass(frozen=True)
class AbortPlan:
    """See the module docstring. ``pads_deg`` (N, 2) launch pads (lat, lon); ``sysids`` (N,)."""

    min_separation_m: float
    layer_spacing_m: float
    band_top_m: float
    layers_m: tuple[float, ...]
    pads_deg: np.ndarray
    sysids: tuple[int, ...]
    home_alt_m: float
    brake_accel_m_s2: float
    climb_speed_m_s: float
    lateral_speed_m_s: float
    transit_speed_m_s: float
    descent_speed_m_s: float
    descent_gap_s: float
    windows: tuple[EscapeWindow, ...]
    bound_s: tuple[float, ...] = ()  # per UAV: the lag/skew margin past which it leaves (missions.margins)

    def __post_init__(self):
        n = len(self.layers_m)
        pads = np.asarray(self.pads_deg, dtype=float)
        if n < 1 or pads.shape != (n, 2) or len(self.sysids) != n:
            raise ValueError(f"abort plan: {n} layers, pads of shape {pads.shape}, {len(self.sysids)} sysids: "
                             "one of each per UAV")
        for name in ("min_separation_m", "layer_spacing_m", "brake_accel_m_s2", "climb_speed_m_s", "lateral_speed_m_s",
                     "transit_speed_m_s", "descent_speed_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"abort plan: {name} = {v!r}: must be a finite number > 0")
        if not (math.isfinite(self.descent_gap_s) and self.descent_gap_s >= 0):
            raise ValueError(f"abort plan: descent_gap_s = {self.descent_gap_s!r}: must be finite and >= 0")
        gaps = np.diff(np.asarray(self.layers_m, dtype=float))
        if gaps.size and gaps.min() < self.min_separation_m:
            raise ValueError(f"abort plan: layers_m {gaps.min():.3f} m apart, less than min_separation_m = "
                             f"{self.min_separation_m:g}")
        for w in self.windows:
            if w.lateral_m.shape[0] != n:
                raise ValueError(f"abort plan: window {w.label}: {w.lateral_m.shape[0]} exits for {n} UAVs")
        if self.bound_s and len(self.bound_s) != n:
            raise ValueError(f"abort plan: {len(self.bound_s)} bounds for {n} UAVs")
        object.__setattr__(self, "pads_deg", pads)
        object.__setattr__(self, "layers_m", tuple(float(x) for x in self.layers_m))

    @property
    def uav_count(self) -> int:
        return len(self.layers_m)

    def subset(self, uavs) -> "AbortPlan":
        """The plan for the UAVs ``uavs`` (0-based, in that order) flying alone (a partial fleet):
        their pads, sysids, exits and bounds; the lowest ``len(uavs)`` layers (the swarm abort
        ranks them by altitude among these UAVs)."""
        idx = [int(i) for i in uavs]
        if not idx or len(set(idx)) != len(idx) or not all(0 <= i < self.uav_count for i in idx):
            raise ValueError(f"abort plan subset {idx}: distinct UAV indices in 0..{self.uav_count - 1} needed")
        windows = tuple(EscapeWindow(w.label, w.t0_s, w.t1_s, w.lateral_m[idx], w.clearance_m[idx], w.blocked[idx],
                                     w.kind) for w in self.windows)
        return replace(self, layers_m=self.layers_m[:len(idx)], pads_deg=self.pads_deg[idx],
                       sysids=tuple(self.sysids[i] for i in idx), windows=windows,
                       bound_s=tuple(self.bound_s[i] for i in idx) if self.bound_s else ())

    def layer_ranks(self, altitudes_m) -> np.ndarray:
        """Swarm abort: the layer index of every UAV from its altitude now (lowest -> layer 0; ties by UAV)."""
        z = np.asarray(altitudes_m, dtype=float)
        order = np.lexsort((np.arange(len(z)), z))
        ranks = np.empty(len(z), dtype=int)
        ranks[order] = np.arange(len(z))
        return ranks

    def window_at(self, t_s: float) -> EscapeWindow | None:
        """The escape window holding time ``t_s`` (the last one after the flight; None before t = 0)."""
        if not self.windows or t_s < self.windows[0].t0_s:
            return None
        for w in self.windows:
            if t_s <= w.t1_s:
                return w
        return self.windows[-1]
