"""What the sim checks: formation tolerance, separation, and the stealth actually achieved.

Formation tolerance. A cell's *held window* opens when the last UAV reaches its entry waypoint
and closes when the first UAV reaches its exit waypoint (the ``HeldSegment`` items of each
mission, from the sim's own MISSION_ITEM_REACHED events). In the window, at every step, UAV
``i``'s formation error is ``(p_i - centroid) - (planned_i - planned_centroid)``, with the
simulated relative positions turned into the local level frame at the centroid (the frame in
which mission generation lays out the offsets) and ``planned_i`` the cell's offset of the
UAV's slot. Max and RMS per UAV per cell; every stretch above the tolerance is a violation
(time, cell, UAV, size). A window that never opens (a UAV never reaches the entry before
another leaves) is a violation of the whole cell.

Separation. The smallest 3D distance between any two UAVs at every step of the flight
(transitions, take-off and landing included), from
:func:`mavstealth.physics.separation.min_pair_distance`: pairs are pruned per 64-step chunk with
a lower bound (distance at the chunk start minus the largest relative moves), so the minimum is
exact without computing all pairs at every step.

Achieved stealth. The truth, not the planner's geometry (:mod:`sim.core.truth`, pymap3d only):
the recorded positions in each window are converted to WGS84, and every radar that is above
the horizon is seen at its true direction and range from the flown swarm (4/3-earth or the
scenario's ``k_factor``); ``|AF|^2`` of the flown formation there (the cell's phase bit of each
UAV's slot), Pd with the scenario's model, combined over radars; next to the same computation
with the planned formation on the flown track, and the plan's own values. A planner whose
frame is off by a degree shows here as achieved Pd far above the planned one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np
import pymap3d

from mavstealth.physics import scattering
from mavstealth.physics.separation import min_pair_distance
from mavstealth.model.check_result import CellCheck, CellStealth, Violation, pd_exceeds
from mavstealth.model.mission_item import Mission
from mavstealth.model.plan import Plan
from mavstealth.model.scenario import Scenario

from sim.core import truth
from sim.core.disturbance import DisturbanceConfig
from sim.core.executor import EventKind, MissionEvent
from sim.core.guards import BatteryGuard, FenceGuard
from sim.core.params import VehicleParams
from sim.core.runner import ExitStatus, FleetSim, Recorder, RunResult

CHUNK_STEPS = 64
SERIES_HZ = 5.0


def enu_rotation(lat_deg, lon_deg) -> np.ndarray:
    """Rows east, north, up of the local level frame at (lat, lon), in ECEF: (..., 3, 3).

    ``pymap3d.uvw2enu`` of the ECEF unit vectors (its rotation, as a matrix to apply per chunk)."""
    lat = np.asarray(lat_deg, dtype=float)[..., None]
    lon = np.asarray(lon_deg, dtype=float)[..., None]
    return np.stack(pymap3d.uvw2enu(*np.eye(3), lat, lon), axis=-2)


class FormationMonitor:
    """Formation error of every UAV in every held window (a ``BlockObserver``).

    Parameters
    ----------
    plan : Plan
    missions : sequence of Mission
        ``missions[i]`` flown by vehicle ``i``, with ``segments`` (one per plan cell).
    tolerance_m : float
    enu_to_geodetic : callable
        ENU (..., 3) -> (lat, lon, h) of the sim's frame (``FleetExecutor.enu_to_geodetic``).
    origin : (lat_deg, lon_deg, alt_m)
    """

    def __init__(self, plan: Plan, missions: Sequence[Mission], tolerance_m: float, enu_to_geodetic,
                 origin: tuple[float, float, float]):
        self.plan = plan
        self.n = len(missions)
        self.tol = float(tolerance_m)
        self.enu_to_geodetic = enu_to_geodetic
        self._rot0_t = enu_rotation(np.array(origin[0]), np.array(origin[1])).T  # ENU -> ECEF
        n_cells = len(plan.cells)
        self.entry = np.full((n_cells, self.n), np.nan)
        self.exit = np.full((n_cells, self.n), np.nan)
        self._entry_key: dict[tuple[int, int], list[int]] = {}
        self._exit_key: dict[tuple[int, int], list[int]] = {}
        slots = np.zeros((n_cells, self.n), dtype=int)
        for i, m in enumerate(missions):
            if len(m.segments) != n_cells:
                raise ValueError(f"mission of UAV {i} has {len(m.segments)} held segments: the plan has {n_cells} cells")
            for s in m.segments:
                self._entry_key.setdefault((i, s.entry_seq), []).append(s.cell)
                self._exit_key.setdefault((i, s.exit_seq), []).append(s.cell)
                slots[s.cell, i] = s.slot
        self.slots = slots
        self.planned_rel = np.zeros((n_cells, 3, self.n))
        for c, cell in enumerate(plan.cells):
            off = cell.offsets_m[slots[c]]  # (N, 3)
            self.planned_rel[c] = (off - off.mean(axis=0)).T
        self.n_cells = n_cells
        self._planned_duration_s = [float(np.median([m.segments[c].t_exit_s - m.segments[c].t_entry_s
                                                     for m in missions])) for c in range(n_cells)]
        self._violation_steps = np.zeros(n_cells, dtype=int)
        self.windows: list[tuple[float | None, float | None]] = []  # per cell (open, close), by finish()
        self._max = np.zeros((n_cells, self.n))
        self._sumsq = np.zeros((n_cells, self.n))
        self._count = np.zeros(n_cells, dtype=int)
        self._last_violation_t = np.full(n_cells, np.nan)
        self._open_run: dict[tuple[int, int], list] = {}  # (cell, uav) -> [t_start, t_end, t_max, size]
        self.violations: list[Violation] = []
        self.series_t: list[np.ndarray] = []
        self.series_err: list[np.ndarray] = []
        self.series_cell: list[np.ndarray] = []
        self.keep = np.ones(self.n, dtype=bool)  # UAVs still in the formation (``drop``)

    def drop(self, i: int) -> None:
        """UAV ``i`` has left the formation (an injected failure, its escape): from now on the
        windows and the formation error are those of the others."""
        self.keep[i] = False

    # -------------------------------------------------------------------- events
    def _events(self, events: Sequence[MissionEvent]) -> None:
        for e in events:
            if e.kind is not EventKind.REACHED:
                continue
            for c in self._entry_key.get((e.vehicle, e.seq), ()):
                if np.isnan(self.entry[c, e.vehicle]):
                    self.entry[c, e.vehicle] = e.t_s
            for c in self._exit_key.get((e.vehicle, e.seq), ()):
                if np.isnan(self.exit[c, e.vehicle]):
                    self.exit[c, e.vehicle] = e.t_s

    def window(self, c: int) -> tuple[float, float]:
        """(open, close) of cell c so far: open = last entry, close = first exit (nan/inf if unknown)."""
        ent = self.entry[c][self.keep]
        t_open = float(ent.max()) if not np.isnan(ent).any() else math.nan
        ex = self.exit[c][self.keep]
        t_close = float(np.nanmin(ex)) if not np.isnan(ex).all() else math.inf
        return t_open, t_close

    # -------------------------------------------------------------------- blocks
    def on_block(self, k_first: int, t_s: np.ndarray, p: np.ndarray, events: Sequence[MissionEvent]) -> None:
        self._events(events)
        t_a, t_b = float(t_s[0]), float(t_s[-1])
        for c in range(self.n_cells):
            t_open, t_close = self.window(c)
            if math.isnan(t_open) or t_open > t_b or t_close <= t_a or t_close <= t_open:
                continue
            sel = np.nonzero((t_s >= t_open) & (t_s < t_close))[0]
            if sel.size == 0:
                continue
            self._accumulate(c, t_s[sel[0]:sel[-1] + 1], p[..., sel[0]:sel[-1] + 1])

    def errors(self, c: int, p: np.ndarray) -> np.ndarray:
        """Formation error vectors (3, N, m) of positions ``p`` (3, N, m) against cell ``c``."""
        m = p.shape[-1]
        keep = self.keep
        centroid = p[:, keep].mean(axis=1)  # (3, m)
        starts = np.arange(0, m, CHUNK_STEPS)
        mids = np.minimum(starts + CHUNK_STEPS // 2, m - 1)
        lat, lon, _ = self.enu_to_geodetic(centroid[:, mids].T)
        rots = enu_rotation(np.atleast_1d(lat), np.atleast_1d(lon)) @ self._rot0_t  # (chunks, 3, 3)
        rel = p - centroid[:, None, :]
        out = np.empty_like(rel)
        for rot, a in zip(rots, starts):
            b = min(m, a + CHUNK_STEPS)
            out[..., a:b] = (rot @ rel[..., a:b].reshape(3, -1)).reshape(3, -1, b - a)
        planned = self.planned_rel[c]
        if not keep.all():  # the formation of the UAVs still in it, about its own centroid
            planned = planned - planned[:, keep].mean(axis=1, keepdims=True)
        out -= planned[:, :, None]
        out[:, ~keep] = 0.0
        return out

    def _accumulate(self, c: int, t: np.ndarray, p: np.ndarray) -> None:
        err = self.errors(c, p)
        norm = np.sqrt((err * err).sum(axis=0))  # (N, m)
        self._max[c] = np.maximum(self._max[c], norm.max(axis=1))
        self._sumsq[c] += (norm * norm).sum(axis=1)
        self._count[c] += norm.shape[1]
        worst = norm.max(axis=0)
        every = max(1, int(round(1.0 / (SERIES_HZ * (t[1] - t[0])))) if len(t) > 1 else 1)
        # decimated series of the worst UAV (max over each decimation bin)
        nb = len(t) // every
        if nb > 0:
            self.series_t.append(t[:nb * every:every])
            self.series_err.append(worst[:nb * every].reshape(nb, every).max(axis=1))
            self.series_cell.append(np.full(nb, c))
        over = norm > self.tol
        self._violation_steps[c] += int(over.any(axis=0).sum())
        if not over.any():
            for key in [k for k in self._open_run if k[0] == c]:
                self._close_run(key)
            return
        self._last_violation_t[c] = float(t[np.nonzero(over.any(axis=0))[0][-1]])
        for i in range(self.n):
            key = (c, i)
            row = over[i]
            if not row.any():
                if key in self._open_run:
                    self._close_run(key)
                continue
            # runs of consecutive steps above the tolerance
            d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
            starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
            for s, e in zip(starts, ends):
                j = s + int(np.argmax(norm[i, s:e]))
                run = [float(t[s]), float(t[e - 1]), float(t[j]), float(norm[i, j])]
                if s == 0 and key in self._open_run:
                    prev = self._open_run[key]
                    prev[1] = run[1]
                    if run[3] > prev[3]:
                        prev[2], prev[3] = run[2], run[3]
                else:
                    if key in self._open_run:
                        self._close_run(key)
                    self._open_run[key] = run
                if e < len(row):
                    self._close_run(key)
            if row[-1] == 0 and key in self._open_run:
                self._close_run(key)

    def _close_run(self, key) -> None:
        t0, t1, tm, size = self._open_run.pop(key)
        self.violations.append(Violation("formation", key[0], (key[1],), t0, t1, tm, size, self.tol))

    # -------------------------------------------------------------------- result
    def finish(self) -> None:
        """End of the flight: close the open runs, fix the held windows (:attr:`windows`), and
        add a violation for every cell without one."""
        for key in list(self._open_run):
            self._close_run(key)
        self.windows = []
        for c in range(self.n_cells):
            t_open, t_close = self.window(c)
            self.windows.append((None if math.isnan(t_open) else t_open,
                                 None if not math.isfinite(t_close) else t_close))
            if self._count[c] == 0:
                ent = self.entry[c]
                missing = [int(i) for i in np.nonzero(np.isnan(ent))[0]]
                why = (f"UAVs {missing[:8]} never reached the entry" if missing
                       else "a UAV left the cell before the last one entered")
                self.violations.append(Violation("window", c, (), float(np.nanmin(ent)) if not np.isnan(ent).all() else 0.0,
                                                 t_close if math.isfinite(t_close) else 0.0, 0.0, math.inf, self.tol,
                                                 f"no common held window: {why}"))
        self.violations.sort(key=lambda v: (v.t_start_s, v.cell, v.uav))

    def cell_checks(self, min_separation_m: Sequence[float], stealth: Sequence[CellStealth]) -> list[CellCheck]:
        """The per-cell records (after :meth:`finish`), with each cell's minimum separation
        (:func:`cell_separation`) and achieved stealth (:func:`achieved_stealth`)."""
        out = []
        for c, cell in enumerate(self.plan.cells):
            t_open_s, t_close_s = self.windows[c]
            ent = self.entry[c]
            count = int(self._count[c])
            held = count > 0
            settled = not np.isnan(self._last_violation_t[c]) and t_open_s is not None
            out.append(CellCheck(
                cell=c, ix=cell.ix, iy=cell.iy, t_open_s=t_open_s, t_close_s=t_close_s,
                planned_duration_s=self._planned_duration_s[c],
                entry_spread_s=float(ent.max() - ent.min()) if not np.isnan(ent).any() else 0.0,
                max_error_m=tuple(self._max[c].tolist()) if held else (),
                rms_error_m=tuple(np.sqrt(self._sumsq[c] / count).tolist()) if held else (),
                steps=count, violation_steps=int(self._violation_steps[c]),
                settle_s=float(self._last_violation_t[c] - t_open_s) if settled else 0.0,
                min_separation_m=min_separation_m[c], pd_planned=cell.pd_stealth,
                pd_planned_expected=cell.pd_stealth_expected, pd_baseline=cell.pd_baseline,
                **dataclasses.asdict(stealth[c])))
        return out

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, worst formation error m, cell) at about 5 Hz over the held windows."""
        if not self.series_t:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
        return np.concatenate(self.series_t), np.concatenate(self.series_err), np.concatenate(self.series_cell)


class SeparationMonitor:
    """Minimum 3D distance between any two UAVs at every step (a ``BlockObserver``)."""

    def __init__(self, min_separation_m: float):
        self.required_m = float(min_separation_m)
        self.min_m = math.inf
        self.t_min_s = math.nan
        self.pair = (-1, -1)
        self.violations: list[Violation] = []
        self._run: list | None = None
        self.block_t: list[float] = []
        self.block_min: list[float] = []

    def on_block(self, k_first, t_s, p, events) -> None:
        d, i, j, s = min_pair_distance(p, CHUNK_STEPS)
        if not math.isfinite(d):
            return
        self.block_t.append(float(t_s[s]))
        self.block_min.append(d)
        if d < self.min_m:
            self.min_m, self.t_min_s, self.pair = d, float(t_s[s]), (i, j)
        if d < self.required_m:
            if self._run is None:
                self._run = [float(t_s[0]), float(t_s[-1]), float(t_s[s]), d, i, j]
            else:
                self._run[1] = float(t_s[-1])
                if d < self._run[3]:
                    self._run[2:] = [float(t_s[s]), d, i, j]
        elif self._run is not None:
            self._close()

    def _close(self) -> None:
        t0, t1, tm, d, i, j = self._run
        self._run = None
        self.violations.append(Violation("separation", -1, (i, j), t0, t1, tm, d, self.required_m,
                                         f"UAVs {i + 1} and {j + 1} at {d:.3f} m"))

    def finish(self) -> None:
        if self._run is not None:
            self._close()


def cell_separation(monitor: FormationMonitor, t_s: np.ndarray, p: np.ndarray) -> list[float]:
    """Minimum separation inside each cell's window from recorded positions (3, N, M), m
    (``inf`` where no recorded sample falls in the window)."""
    out = []
    for t_open_s, t_close_s in monitor.windows:
        sel = None if t_open_s is None or t_close_s is None else (t_s >= t_open_s) & (t_s < t_close_s)
        out.append(min_pair_distance(p[..., sel], CHUNK_STEPS)[0] if sel is not None and sel.any() else math.inf)
    return out


def achieved_stealth(monitor: FormationMonitor, scenario: Scenario, t_s: np.ndarray, p: np.ndarray,
                     enu_to_geodetic) -> list[CellStealth]:
    """The stealth achieved in every cell's window, from recorded positions ``p`` (3, N, M) at ``t_s``.

    The truth of :mod:`sim.core.truth`, not the planner's geometry: the flown positions go to
    WGS84 through the sim's own frame (``enu_to_geodetic``), the radars to their geodetic
    positions (:func:`sim.core.truth.radar_geodetic`), and :func:`sim.core.truth.track` takes
    every radar's direction and range with pymap3d, the scenario's ``[propagation] k_factor``
    and the radar horizon. ``pd_ideal_track_max`` is the same along the flown track with the
    cell's planned offsets laid out in the local ENU at each flown centroid.
    """
    radar_llh = truth.radar_geodetic(scenario)
    k_factor = scenario.propagation.k_factor
    n = scenario.swarm.uav_count
    out = []
    for c, (t_open_s, t_close_s) in enumerate(monitor.windows):
        sel = (np.zeros(0, dtype=int) if t_open_s is None or t_close_s is None
               else np.nonzero((t_s >= t_open_s) & (t_s < t_close_s))[0])
        if sel.size == 0:
            out.append(CellStealth())
            continue
        lat, lon, h = enu_to_geodetic(np.transpose(p[..., sel], (2, 1, 0)))  # (m, N) each
        flown_llh = np.stack([np.asarray(lat), np.asarray(lon), np.asarray(h)], axis=-1)
        bits = monitor.plan.cells[c].phase_bits[monitor.slots[c]]
        flown = truth.track(flown_llh, bits, scenario, radar_llh, k_factor=k_factor)
        centroid, _ = truth.track_frames(flown_llh)  # (m, 3)
        ideal = monitor.planned_rel[c]  # (3, N), centred
        plat, plon, ph = pymap3d.enu2geodetic(ideal[0][None], ideal[1][None], ideal[2][None], centroid[:, :1],
                                              centroid[:, 1:2], centroid[:, 2:])
        planned_llh = np.stack([np.asarray(plat), np.asarray(plon), np.asarray(ph)], axis=-1)
        planned = truth.track(planned_llh, bits, scenario, radar_llh, k_factor=k_factor)
        seen = flown.power[flown.visible]
        rel_db = (float(10 * np.log10(scattering.relative_to_incoherent(seen, n).max())) if seen.size
                  else -math.inf)
        out.append(CellStealth(pd_ideal_track_max=float(planned.pd_combined.max()),
                               pd_achieved_max=float(flown.pd_combined.max()),
                               pd_achieved_mean=float(flown.pd_combined.mean()), rel_incoherent_db_max=rel_db))
    return out


@dataclass
class CheckReport:
    """Everything ``mavstealth check`` reports (JSON via :meth:`to_dict`)."""

    scenario: str
    tolerance_m: float
    required_separation_m: float
    disturbance: str
    seed: int | None
    rate_hz: float
    completed: bool
    t_end_s: float
    wall_s: float
    steps: int
    min_separation_m: float
    min_separation_t_s: float
    min_separation_pair: tuple[int, int]
    cells: list[CellCheck]
    violations: list[Violation]
    events: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    fence: dict | None = None  # sim.core.guards.FenceGuard.summary(): breaches (None: no fence)
    battery: dict | None = None  # sim.core.guards.BatteryGuard.summary() (None: no endurance stated)

    @property
    def fence_ok(self) -> bool:
        return not (self.fence and self.fence["breaches"])

    @property
    def battery_ok(self) -> bool:
        """No low or critical battery failsafe during the flight."""
        return not (self.battery and self.battery["events"])
    # a flown log's own status (sim.core.flown): a measured violation fails even a partial flight
    status_override: int | None = None

    @property
    def formation_ok(self) -> bool:
        return not any(v.kind in ("formation", "window") for v in self.violations)

    @property
    def separation_ok(self) -> bool:
        return not any(v.kind == "separation" for v in self.violations)

    @property
    def stealth_exceeded_cells(self) -> list[int]:
        """Cells whose achieved Pd (the truth along the flown track) exceeds the planned one
        (:func:`pd_exceeds`); not part of :attr:`status`."""
        return [c.cell for c in self.cells if not (math.isnan(c.pd_achieved_max) or math.isnan(c.pd_planned))
                and pd_exceeds(c.pd_achieved_max, c.pd_planned)]

    @property
    def stealth_ok(self) -> bool:
        return not self.stealth_exceeded_cells

    @property
    def max_error_m(self) -> float:
        vals = [c.max_m for c in self.cells if c.max_error_m]
        return max(vals) if vals else float("nan")

    @property
    def status(self) -> int:
        if self.status_override is not None:
            return ExitStatus(self.status_override)
        if not self.completed:
            return ExitStatus.INCOMPLETE
        ok = self.formation_ok and self.separation_ok and self.fence_ok and self.battery_ok
        return ExitStatus.OK if ok else ExitStatus.VIOLATION

    def to_dict(self, max_violations: int = 2000) -> dict:
        def clean(x):
            if isinstance(x, float) and not math.isfinite(x):
                return None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [clean(v) for v in x]
            return x

        cells = []
        for c in self.cells:
            d = asdict(c)
            d["max_m"] = c.max_m
            d["rms_m"] = c.rms_m
            cells.append(d)
        pd_a = [c.pd_achieved_max for c in self.cells if not math.isnan(c.pd_achieved_max)]
        pd_p = [c.pd_planned for c in self.cells if not math.isnan(c.pd_planned)]
        pd_i = [c.pd_ideal_track_max for c in self.cells if not math.isnan(c.pd_ideal_track_max)]
        return clean({
            "format": "mavstealth-check",
            "version": 1,
            "scenario": self.scenario,
            "status": int(self.status),
            "passed": self.status == 0,
            "formation_ok": self.formation_ok,
            "separation_ok": self.separation_ok,
            "completed": self.completed,
            "tolerance_m": self.tolerance_m,
            "required_separation_m": self.required_separation_m,
            "disturbance": self.disturbance,
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "t_end_s": self.t_end_s,
            "wall_s": self.wall_s,
            "steps": self.steps,
            "real_time_factor": self.t_end_s / self.wall_s if self.wall_s > 0 else None,
            "max_formation_error_m": self.max_error_m,
            "min_separation_m": self.min_separation_m,
            "min_separation_t_s": self.min_separation_t_s,
            "min_separation_pair": list(self.min_separation_pair),
            "max_pd_planned": max(pd_p) if pd_p else None,
            "max_pd_ideal_track": max(pd_i) if pd_i else None,
            "max_pd_achieved": max(pd_a) if pd_a else None,
            "mean_pd_achieved": (float(np.mean([c.pd_achieved_mean for c in self.cells
                                                 if not math.isnan(c.pd_achieved_mean)]))
                                 if pd_a else None),
            "stealth_ok": self.stealth_ok,
            "stealth_exceeded_cells": self.stealth_exceeded_cells,
            "violation_count": len(self.violations),
            "violations": [v.to_dict() for v in self.violations[:max_violations]],
            "cells": cells,
            "events": self.events,
            "stats": self.stats,
            "fence_ok": self.fence_ok,
            "fence": self.fence,
            "battery_ok": self.battery_ok,
            "battery": self.battery,
        })


def _located(separations: Sequence[Violation], cells: Sequence[CellCheck]) -> list[Violation]:
    """The separation violations, each saying where its closest approach happened."""
    out = []
    for v in separations:
        where = "outside the held windows (take-off, transition, landing)"
        for c in cells:
            if c.t_open_s is not None and c.t_close_s is not None and c.t_open_s <= v.t_max_s < c.t_close_s:
                where = f"in the held window of cell {c.cell}"
                break
        out.append(dataclasses.replace(v, detail=f"{v.detail}, {where}"))
    return out


def _guards(scenario: Scenario, missions: Sequence[Mission], sim: FleetSim, rate_hz: float) -> list:
    """The fence (the missions carry one) and the battery (the scenario states its endurance), with
    the guards' default actions: the ones the missions stage's failsafe table chooses (FENCE_ACTION 4,
    BATT_FS_LOW_ACT 0, BATT_FS_CRT_ACT 1; a test pins them equal)."""
    guards: list = []
    if missions and missions[0].fence is not None:
        home_h = [h for _lat, _lon, h in sim.executor.home_geodetic]
        guards.append(FenceGuard(missions[0].fence, sim.executor.enu_to_geodetic, home_h, rate_hz=rate_hz,
                                 max_speed_m_s=sim.params.max_horizontal_speed_m_s,
                                 max_climb_m_s=sim.params.max_vertical_speed_m_s))
    v = scenario.vehicle
    if v.endurance_s is not None:
        guards.append(BatteryGuard(len(missions), v.endurance_s, v.battery_reserve_fraction))
    return guards


def run_check(plan: Plan, scenario: Scenario, missions: Sequence[Mission], *, disturbance=None,
              seed: int | None = None, rate_hz: float = 50.0, params=None, record_hz: float = 2.0,
              epoch_utc=None, max_time_s: float | None = None, progress=None,
              observe=None, actions=()) -> tuple[CheckReport, object]:
    """Fly ``missions`` (one per UAV, all started at t = 0) and check them against ``plan``.

    Parameters
    ----------
    plan, scenario : Plan, Scenario
    missions : sequence of Mission
        With ``segments`` (held segments per cell).
    disturbance : sim.core.disturbance.DisturbanceConfig, optional
        Off when None.
    seed : int, optional
        Seed of the disturbance generator (``numpy.random.default_rng(seed)``).
    rate_hz : float
        Simulation rate.
    params : sim.core.params.VehicleParams, optional
        Default: from the scenario.
    observe : callable, optional
        ``observe(formation, recorder)`` with this flight's :class:`FormationMonitor` and
        ``Recorder``, before it starts, returns more ``BlockObserver``s: they see the state at
        t = 0 and every committed block, after the monitors (e.g. a log written as the sim runs).
    actions : sequence of (t_s, callable)
        ``action(sim, formation)`` on the :class:`FleetSim` and the :class:`FormationMonitor`
        once the sim's time reaches ``t_s`` (failure
        injection, ``sim.core.injection``); an action at ``t_s <= 0`` runs before the start and
        may return the vehicles that are *not* started at t = 0.

    Returns
    -------
    report : CheckReport
    result : sim.core.runner.RunResult
        The flight itself (recorded positions, events).
    """
    params = params or VehicleParams.from_scenario(scenario)
    disturbance = disturbance or DisturbanceConfig()
    rng = np.random.default_rng(seed) if disturbance.enabled else None
    origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
    sim = FleetSim(len(missions), params, origin, rate_hz, disturbance, rng, epoch_utc)
    for i, m in enumerate(missions):
        sim.load_mission(i, m)
    formation = FormationMonitor(plan, missions, scenario.swarm.tolerance_m, sim.executor.enu_to_geodetic, origin)
    separation = SeparationMonitor(scenario.swarm.min_separation_m)
    recorder = Recorder(rate_hz, record_hz)
    if max_time_s is None:
        planned = [max(m.metadata.get("arrival_s", [0.0]) or [0.0]) for m in missions]
        max_time_s = 2.0 * max(planned) + 600.0 if max(planned) > 0 else 86400.0
    extra = list(observe(formation, recorder)) if observe is not None else []
    # the state at t = 0 is seen by the observers too
    p0 = sim.state.position_m.T[:, :, None].copy()
    for obs in (formation, separation, recorder, *extra):
        obs.on_block(0, np.zeros(1), p0, [])
    guards = _guards(scenario, missions, sim, rate_hz)
    held_back: set[int] = set()
    for t_a, act in sorted(actions, key=lambda a: a[0]):
        if t_a <= 0:
            held_back |= set(act(sim, formation) or ())
    sim.start([i for i in range(len(missions)) if i not in held_back])
    t0 = time.perf_counter()
    observers = [recorder, formation, separation, *extra]
    for t_a, act in sorted(actions, key=lambda a: a[0]):
        if t_a > 0:
            sim.run(t_a, observers, progress, guards=guards)
            act(sim, formation)
    completed = sim.run(max_time_s, observers, progress, guards=guards)
    wall = time.perf_counter() - t0
    formation.finish()
    separation.finish()
    t_rec, p_rec = recorder.t_s, recorder.positions_m
    cells = formation.cell_checks(cell_separation(formation, t_rec, p_rec),
                                  achieved_stealth(formation, scenario, t_rec, p_rec, sim.executor.enu_to_geodetic))
    events = {}
    for e in sim.executor.events:
        events[e.kind.value] = events.get(e.kind.value, 0) + 1
    violations = sorted(formation.violations + _located(separation.violations, cells),
                        key=lambda v: (v.t_start_s, v.cell, v.uav))
    report = CheckReport(
        scenario=scenario.name, tolerance_m=scenario.swarm.tolerance_m,
        required_separation_m=scenario.swarm.min_separation_m, disturbance=disturbance.describe(), seed=seed,
        rate_hz=rate_hz, completed=completed, t_end_s=sim.t_s, wall_s=wall, steps=sim.k,
        min_separation_m=separation.min_m, min_separation_t_s=separation.t_min_s,
        min_separation_pair=separation.pair, cells=cells, violations=violations, events=events,
        stats=dict(sim.stats),
        fence=next((g.summary() for g in guards if isinstance(g, FenceGuard)), None),
        battery=next((g.summary() for g in guards if isinstance(g, BatteryGuard)), None),
    )
    result = RunResult(completed=completed, t_end_s=sim.t_s, events=list(sim.executor.events), recorder=recorder,
                       stats=dict(sim.stats), wall_s=wall, steps=sim.k,
                       extra={"formation": formation, "separation": separation})
    return report, result
