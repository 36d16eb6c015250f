"""The check of a flown log: the sim's own monitors and truth, on positions a real flight reported.

``mavstealth check DIR --flown RUN.mcap`` reports a real (or SITL) flight exactly as the built-in
sim's: :func:`check_flown` turns each vehicle's reported positions into the sim's frame (ENU at
the scenario origin, pymap3d), resamples all vehicles onto one time grid (linear, at
``sample_hz``), turns the held segments' entries and exits into the sim's ``REACHED`` events, and
feeds them to :class:`~sim.core.checks.FormationMonitor` and :class:`~sim.core.checks.SeparationMonitor`;
the per-cell separation and the achieved Pd are :func:`~sim.core.checks.cell_separation` and
:func:`~sim.core.checks.achieved_stealth` (:mod:`sim.core.truth`) on the same positions. Nothing
of the check is re-implemented here.

Held windows, from what the vehicles report (:func:`held_events`), for both ways of flying a
held segment: in plain AUTO the entry and exit items are reached (MISSION_ITEM_REACHED); with
the onboard time-keeping the segment is flown in GUIDED and no item is reached, but the script
reports its own entry and exit (``MSTK``, from the ``.BIN`` or forwarded as NAMED_VALUE_FLOAT);
where neither is in the log, the entry and exit are where the vehicle's track crosses the
entry and exit waypoints (across the segment's line, within :data:`CROSSING_LATERAL_M` of it).
Each cell says which source opened its window.

Two time axes. The formation error is first measured on the log's common clock (what the
formation really flew, as far as the log's clock is shared); beside it, the same measurement
after one constant time shift per vehicle (:func:`vehicle_time_shifts`: the median along-track
lead of each vehicle over all held windows, divided by the formation's speed), which takes out a
clock offset between independent vehicle clocks (SITL instances, or the receive-time line through
each vehicle's link) and any constant schedule offset. The review labels both. The verdicts use
the common clock when the vehicles share one (their UTC, SYSTEM_TIME), else the aligned figure
(the receive-time line of a link is not a clock the formation flew by), and say which.

Verdicts (:func:`cell_verdicts`): each cell is ``pass`` or ``fail`` only where its window was
measured (``fail`` also where every vehicle flew past the cell without a common window), else
``unknown`` with the reason (not flown within the log, the log ends inside the window).

Resolution: GLOBAL_POSITION_INT carries int32 deg*1e7 (about 1.1 cm north, less east) and mm
heights, so a formation error from it has a ~1 cm floor against the 30 mm tolerance; the held
window opens when the last vehicle reached its entry item and closes at the first exit, as in
the sim. ``completed`` is False when some vehicle's log does not reach its last held segment's
exit (a partial flight): the exit status is then 3, and the cells flown are still reported.

A log of some of the vehicles (a pair on SITL) is checked among those: the formation error is
each one's against the planned offsets of their slots about their own centroid, the separation
between them, the Pd that of these vehicles alone (``stats["subset"]`` says so).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pymap3d

from mavstealth.model.flown import FlownLog
from mavstealth.model.mission_item import Mission
from mavstealth.model.plan import Plan
from mavstealth.model.scenario import Scenario

from sim.core.checks import (CheckReport, FormationMonitor, SeparationMonitor, _located, achieved_stealth,
                             cell_separation)
from sim.core.executor import EventKind, MissionEvent
from sim.core.runner import ExitStatus

#: MAVLink's NAV commands occupy ids 16-95 (common.xml MAV_CMD_NAV_LAST); DO and CONDITION items lie above.
MAV_CMD_NAV_LAST = 95

BLOCK_SAMPLES = 256


def flown_positions(flown: FlownLog, missions: Sequence[Mission], origin, sample_hz: float):
    """``(t_s (M,), p (3, N, M), events, t0_s)``: the vehicles of ``missions`` on one grid, in ENU at ``origin``.

    ``t_s`` starts at 0 at the latest first sample (``t0_s`` on the log's clock) and ends at
    the earliest last one; ``events`` are the REACHED events on the same clock.
    """
    tracks = [flown.vehicle(m.name) for m in missions]
    for v in tracks:
        if len(v.t_s) < 2:
            raise ValueError(f"{flown.source}: {v.name} has {len(v.t_s)} position samples")
    t0 = max(float(v.t_s[0]) for v in tracks)
    t1 = min(float(v.t_s[-1]) for v in tracks)
    if not t1 > t0:
        raise ValueError(f"{flown.source}: the vehicles' position samples do not overlap in time")
    t = np.arange(0.0, t1 - t0, 1.0 / sample_hz)
    p = np.empty((3, len(tracks), len(t)))
    for i, v in enumerate(tracks):
        e, n, u = pymap3d.geodetic2enu(v.lat_deg, v.lon_deg, v.alt_m, *origin)
        for k, comp in enumerate((e, n, u)):
            p[k, i] = np.interp(t, np.asarray(v.t_s) - t0, np.asarray(comp))
    events = sorted((MissionEvent(float(ts) - t0, i, int(seq), EventKind.REACHED)
                     for i, v in enumerate(tracks) for ts, seq in v.reached), key=lambda e: e.t_s)
    return t, p, events, t0


CROSSING_LATERAL_M = 10.0  # a track crossing a waypoint's line farther than this from it is not that waypoint
SHIFT_TEXT = "one constant time shift per vehicle (median along-track lead in the held windows / speed)"
TIME_SHIFT_ROUNDS = 3  # fits of the per-vehicle time shifts (the centroid moves with them)


def _reached_times(m: Mission, reports, t0_s: float) -> dict[int, float]:
    """First time each item counts as reached, from ``(t, seq)`` MISSION_ITEM_REACHED reports.

    An item counts as reached when it, or one of the non-NAV items that follow it before the next
    NAV item, is reported: ArduCopter keeps one reached index per link and sends it deferred, so a
    waypoint followed by a DO item (verified at once) is reported as the DO item (4.8 SITL reports
    19 for the waypoint 18). A report past the next NAV item says nothing about when this one was
    passed: the track crossing decides there.
    """
    first: dict[int, float] = {}
    for t, seq in sorted(reports):
        first.setdefault(int(seq), t - t0_s)
    out: dict[int, float] = {}
    nav = [k for k, it in enumerate(m.items) if int(it.command) <= MAV_CMD_NAV_LAST]
    for j, k in enumerate(nav):
        end = nav[j + 1] if j + 1 < len(nav) else len(m.items)
        times = [first[s] for s in range(k, end) if s in first]
        if times:
            out[k] = min(times)
    return out


def _waypoint_en(m: Mission, seq: int, origin) -> np.ndarray:
    it = m.items[seq]
    e, n, _u = pymap3d.geodetic2enu(it.x * 1e-7, it.y * 1e-7, origin[2], *origin)
    return np.array([float(e), float(n)])


def _crossing(t_s: np.ndarray, en: np.ndarray, a: np.ndarray, u: np.ndarray, level_m: float, k0: int):
    """First time at or after sample ``k0`` the along-line coordinate ``(en - a) . u`` rises
    through ``level_m`` within :data:`CROSSING_LATERAL_M` of the line; ``(t, k)`` or ``(None, k0)``."""
    if len(t_s) - k0 < 2:
        return None, k0
    d = en[:, k0:] - a[:, None]
    s = u @ d
    lat = np.abs(u[0] * d[1] - u[1] * d[0])
    for j in np.nonzero((s[:-1] < level_m) & (s[1:] >= level_m))[0]:
        f = (level_m - s[j]) / (s[j + 1] - s[j])
        if lat[j] + f * (lat[j + 1] - lat[j]) <= CROSSING_LATERAL_M:
            k = k0 + int(j)
            return float(t_s[k] + f * (t_s[k + 1] - t_s[k])), k + 1
    return None, k0


def held_events(missions: Sequence[Mission], tracks, t_s: np.ndarray, p: np.ndarray, t0_s: float, origin):
    """The entry and exit of every held segment per vehicle, from what the vehicles report.

    Per vehicle and segment, the first of: the time-keeping's own event (``FlownVehicle.held``),
    the item reached (``FlownVehicle.reached``), the track crossing the waypoint (positions
    ``p`` (3, N, M) on the grid ``t_s``, ENU at ``origin``).

    Returns
    -------
    events : list of MissionEvent
        ``REACHED`` at ``entry_seq`` / ``exit_seq``, on the grid's clock, in time order.
    sources : list of list of str
        ``sources[cell][k]``: how the entry and exit of cell ``cell`` were found, ``"time-keeping"``,
        ``"reached"``, ``"track"`` (one entry per distinct source).
    """
    n_cells = max((len(m.segments) for m in missions), default=0)
    sources: list[set[str]] = [set() for _ in range(n_cells)]
    events = []
    for i, (m, v) in enumerate(zip(missions, tracks)):
        tk = {(cell, ev): t - t0_s for t, cell, ev in sorted(v.held, reverse=True)}  # the first of each
        reached = _reached_times(m, v.reached, t0_s)
        en = p[:2, i, :]
        k = 0
        for seg in m.segments:
            a, b = _waypoint_en(m, seg.entry_seq, origin), _waypoint_en(m, seg.exit_seq, origin)
            length_m = float(np.hypot(*(b - a)))
            u = (b - a) / length_m if length_m > 0 else np.array([1.0, 0.0])
            for kind, seq, level in (("entry", seg.entry_seq, 0.0), ("exit", seg.exit_seq, length_m)):
                if (seg.cell, kind) in tk:
                    t, src = tk[(seg.cell, kind)], "time-keeping"
                    k = max(k, int(np.searchsorted(t_s, t)))
                elif seq in reached:
                    t, src = reached[seq], "reached"
                    k = max(k, int(np.searchsorted(t_s, t)))
                else:
                    t, k = _crossing(t_s, en, a, u, level, k)
                    src = "track"
                if t is None:
                    break
                events.append(MissionEvent(float(t), i, int(seq), EventKind.REACHED, src))
                sources[seg.cell].add(src)
            else:
                continue
            break  # a segment not flown to its end: the later ones were not flown either
    events.sort(key=lambda e: e.t_s)
    return events, [sorted(s) for s in sources]


def _held_samples(formation: FormationMonitor, t_s: np.ndarray, c: int) -> np.ndarray:
    t_open, t_close = formation.windows[c]
    if t_open is None:
        return np.zeros(0, dtype=int)
    close = math.inf if t_close is None else t_close
    return np.nonzero((t_s >= t_open) & (t_s < close))[0]


def vehicle_time_shifts(formation: FormationMonitor, missions: Sequence[Mission], t_s: np.ndarray, p: np.ndarray,
                        origin) -> np.ndarray:
    """One constant time shift per vehicle (s, mean zero) that best aligns the vehicles in the held
    windows: the median along-track lead of each vehicle's formation error divided by the
    formation's speed (on the log's clock, from the centroid's track over each window), fitted :data:`TIME_SHIFT_ROUNDS` times (each on the positions shifted so far). A
    vehicle ahead of its slot gets a positive shift; NaN-free zeros when no window was measured."""
    n = p.shape[1]
    shift = np.zeros(n)
    for _ in range(TIME_SHIFT_ROUNDS):
        q = shifted_positions(t_s, p, shift)
        leads: list[np.ndarray] = []
        for c in range(formation.n_cells):
            sel = _held_samples(formation, t_s, c)
            if sel.size < 2:
                continue
            # the formation's velocity on the log's clock (a SITL --speedup or a sim factor included)
            centroid = q[:, :, sel].mean(axis=1)
            v = (centroid[:, -1] - centroid[:, 0]) / (t_s[sel[-1]] - t_s[sel[0]])
            speed = float(np.linalg.norm(v))
            if speed <= 0:
                continue
            err = formation.errors(c, q[..., sel])  # (3, N, m)
            leads.append(np.tensordot(v / speed, err, axes=(0, 0)) / speed)  # (N, m) s
        if not leads:
            return shift
        step = np.median(np.concatenate(leads, axis=1), axis=1)
        shift += step - step.mean()
    return shift


def shifted_positions(t_s: np.ndarray, p: np.ndarray, shift_s: np.ndarray) -> np.ndarray:
    """``p`` (3, N, M) with vehicle ``i`` taken ``shift_s[i]`` earlier: ``q_i(t) = p_i(t - shift_i)``."""
    q = np.empty_like(p)
    for i, dt in enumerate(shift_s):
        for k in range(3):
            q[k, i] = np.interp(t_s - dt, t_s, p[k, i])
    return q


def pair_errors(formation: FormationMonitor, c: int, p: np.ndarray, tolerance_m: float,
                max_pairs: int = 10) -> list[dict]:
    """Per pair ``(i, j)`` of vehicles, the relative position error of ``j`` to ``i`` against the
    planned one in cell ``c`` over the positions ``p`` (3, N, m) of its window: max, mean, 95th
    percentile (m) and the share of samples within ``tolerance_m``; the ``max_pairs`` worst by
    their 95th percentile, worst first."""
    err = formation.errors(c, p)  # (3, N, m): e_i - e_j is pair (i, j)'s error
    n = err.shape[1]
    rows = []
    for i in range(n):
        d = np.sqrt(((err[:, i + 1:, :] - err[:, i:i + 1, :]) ** 2).sum(axis=0))  # (N - i - 1, m)
        for j in range(i + 1, n):
            r = d[j - i - 1]
            rows.append({"pair": [i, j], "max_m": float(r.max()), "mean_m": float(r.mean()),
                         "p95_m": float(np.percentile(r, 95)), "within": float(np.mean(r <= tolerance_m))})
    rows.sort(key=lambda r: -r["p95_m"])
    return rows[:max_pairs]


def axis_figures(formation: FormationMonitor, t_s: np.ndarray, p: np.ndarray, tolerance_m: float) -> list[dict | None]:
    """Per cell, the formation error over its window on one time axis (positions ``p``): per-UAV
    max and RMS about the centroid, the worst pair's figures and the share of UAV samples within
    the tolerance; None for a cell without a measured window."""
    out: list[dict | None] = []
    for c in range(formation.n_cells):
        sel = _held_samples(formation, t_s, c)
        if sel.size == 0:
            out.append(None)
            continue
        q = p[..., sel]
        norm = np.sqrt((formation.errors(c, q) ** 2).sum(axis=0))  # (N, m)
        pairs = pair_errors(formation, c, q, tolerance_m)
        out.append({"max_m": float(norm.max()), "rms_m": float(np.sqrt(np.mean(norm ** 2))),
                    "within": float(np.mean(norm <= tolerance_m)), "samples": int(norm.shape[1]),
                    "pairs": pairs})
    return out


def cell_verdicts(formation: FormationMonitor, figures: Sequence[dict | None], tolerance_m: float, t_end_s: float,
                  names: Sequence[str], axis: str = "common") -> list[dict]:
    """Per cell ``{"verdict": pass|fail|unknown, "reason": ..., "axis": ...}`` (after ``formation.finish()``).

    ``figures`` are :func:`axis_figures` of the time axis the verdict is taken on (``axis``
    names it). ``pass``/``fail``: the window was measured to its close, its max error against
    the tolerance (the sim's rule; the share within is given beside); ``fail`` also when an
    error above the tolerance was measured in a window the log ends in, or when every vehicle
    flew past the cell (its exit) without a common window. ``unknown``: nothing measured (some
    vehicle's entry is not in the log) or a window the log ends in, within the tolerance so far."""
    tol_mm = tolerance_m * 1e3
    out = []
    for c in range(formation.n_cells):
        _t_open, t_close = formation.windows[c]
        f = figures[c]
        if f is not None:
            max_m, within = f["max_m"], f["within"]
            what = f"max error {max_m * 1e3:.1f} mm {{}} {tol_mm:.1f} mm ({within * 100:.1f} % of samples within)"
            if t_close is not None:
                ok = max_m <= tolerance_m
                out.append({"verdict": "pass" if ok else "fail", "reason": what.format("<=" if ok else ">"), "axis": axis})
            elif max_m > tolerance_m:
                out.append({"verdict": "fail", "reason": what.format(">") + " before the log ends inside the window",
                            "axis": axis})
            else:
                out.append({"verdict": "unknown", "reason": "the log ends inside the window (" + what.format("<=")
                            + " so far)", "axis": axis})
            continue
        ent, ex = formation.entry[c], formation.exit[c]
        missing = [names[i] for i in np.nonzero(np.isnan(ent))[0]]
        if not np.isnan(ex).any() and not missing:
            v = {"verdict": "fail", "reason": "no common held window: a vehicle left before the last one entered"}
        elif not np.isnan(ex).any():
            v = {"verdict": "fail", "reason": f"no common held window: {', '.join(missing[:8])} passed the exit "
                                              "without reaching the entry"}
        elif len(missing) == len(names):
            v = {"verdict": "unknown", "reason": f"not flown within the log ({t_end_s:.0f} s)"}
        else:
            v = {"verdict": "unknown", "reason": f"{', '.join(missing[:8])} did not reach the entry within the log "
                                                 f"({t_end_s:.0f} s)"}
        out.append({**v, "axis": axis})
    return out


def overall_verdict(cells: Sequence[dict], what: str) -> dict:
    """The verdict over cells: ``fail`` if any failed, else ``unknown`` if any is unknown, else ``pass``."""
    failed = [k for k, c in enumerate(cells) if c["verdict"] == "fail"]
    unknown = [k for k, c in enumerate(cells) if c["verdict"] == "unknown"]
    measured = len(cells) - len(unknown)
    if failed:
        return {"verdict": "fail", "reason": f"{what} failed in {len(failed)} of {measured} measured cells "
                                             f"(first: cell {failed[0]}, {cells[failed[0]]['reason']})"}
    if unknown:
        return {"verdict": "unknown", "reason": f"{len(unknown)} of {len(cells)} cells not measured "
                                                f"(cell {unknown[0]}: {cells[unknown[0]]['reason']})"
                                                + (f"; the {measured} measured pass" if measured else "")}
    return {"verdict": "pass", "reason": f"all {len(cells)} cells measured and within"}


def _measure(plan, scenario, missions, flown, sample_hz, origin, enu_to_geodetic):
    """The vehicles of ``flown`` on one grid, their held windows, and the monitors fed and finished."""
    t, p, reported, t0 = flown_positions(flown, missions, origin, sample_hz)
    tracks = [flown.vehicle(m.name) for m in missions]
    events, window_sources = held_events(missions, tracks, t, p, t0, origin)
    formation = FormationMonitor(plan, missions, scenario.swarm.tolerance_m, enu_to_geodetic, origin)
    separation = SeparationMonitor(scenario.swarm.min_separation_m)
    k = 0
    pending = list(events)
    while k < len(t):
        b = min(len(t), k + BLOCK_SAMPLES)
        t_end = t[b - 1] if b < len(t) else math.inf
        block_events = [e for e in pending if e.t_s <= t_end]
        pending = pending[len(block_events):]
        for obs in (formation, separation):
            obs.on_block(k, t[k:b], p[..., k:b], block_events)
        k = b
    formation.finish()
    separation.finish()
    return t, p, reported, t0, tracks, events, window_sources, formation, separation


def check_flown(plan: Plan, scenario: Scenario, missions: Sequence[Mission], flown: FlownLog, *,
                sample_hz: float = 10.0, aligned: FlownLog | None = None) -> tuple[CheckReport, FormationMonitor, SeparationMonitor]:
    """Check a flown log against ``plan`` as :func:`~sim.core.checks.run_check` checks the sim's flight.

    Parameters
    ----------
    plan, scenario : Plan, Scenario
    missions : sequence of Mission
        ``missions[i]`` flown by the log's vehicle of the same name, with ``segments``.
    flown : FlownLog
    sample_hz : float
        Rate of the common time grid the positions are interpolated onto.
    aligned : FlownLog, optional
        The same flight with each vehicle on its own clock (``flown_from_contents(...,
        clock="vehicle")``): the aligned figure is measured on it after one fitted constant time
        shift per vehicle (:func:`vehicle_time_shifts`); without it, on ``flown`` after that shift.

    Returns
    -------
    report : CheckReport
        ``disturbance`` names the log; ``t_end_s`` is the length of the common grid (s, the log's
        clock); ``stats["vehicle_s"]``/``stats["wall_s"]`` that length in the vehicles' own time
        and in the ground station's wall time (None when the log does not tell).
    formation, separation : the monitors (for the figure).
    """
    if not sample_hz > 0:
        raise ValueError(f"sample_hz = {sample_hz}: must be > 0")
    origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)

    def enu_to_geodetic(enu_m):
        q = np.asarray(enu_m, dtype=float)
        lat, lon, h = pymap3d.enu2geodetic(q[..., 0], q[..., 1], q[..., 2], *origin)
        return np.asarray(lat), np.asarray(lon), np.asarray(h)

    names = {v.name for v in flown.vehicles}
    flown_missions = [m for m in missions if m.name in names]
    if not flown_missions:
        raise ValueError(f"{flown.source}: none of the missions' vehicles ({missions[0].name} ...) is in the log "
                         f"(has {', '.join(sorted(names))})")
    subset = len(flown_missions) < len(missions)
    missions = flown_missions
    t, p, reported, t0, tracks, events, window_sources, formation, separation = _measure(
        plan, scenario, missions, flown, sample_hz, origin, enu_to_geodetic)
    cells = formation.cell_checks(cell_separation(formation, t, p),
                                  achieved_stealth(formation, scenario, t, p, enu_to_geodetic))
    t_end_s = float(t[-1]) if len(t) else 0.0

    def span_s(per_s: float) -> float | None:
        return t_end_s * per_s if math.isfinite(per_s) else None

    reached = {(e.vehicle, e.seq) for e in events}
    completed = all((i, m.segments[-1].exit_seq) in reached for i, m in enumerate(missions) if m.segments)
    names = [m.name for m in missions]
    tol = scenario.swarm.tolerance_m
    common = axis_figures(formation, t, p, tol)
    if aligned is not None:
        a_t, a_p, _r, _t0, _tr, _ev, _src, a_formation, _sep = _measure(
            plan, scenario, missions, aligned, sample_hz, origin, enu_to_geodetic)
        shifts = vehicle_time_shifts(a_formation, missions, a_t, a_p, origin)
        aligned_figures = axis_figures(a_formation, a_t, shifted_positions(a_t, a_p, shifts), tol)
        aligned_by = f"{aligned.clock or 'each vehicle own clock'}, then {SHIFT_TEXT}"
    else:
        shifts = vehicle_time_shifts(formation, missions, t, p, origin)
        aligned_figures = axis_figures(formation, t, shifted_positions(t, p, shifts), tol)
        aligned_by = SHIFT_TEXT
    # the verdicts on the common clock when the vehicles share one (UTC), else on the aligned axis
    shared = flown.clock.startswith("the vehicles' UTC") or not flown.clock
    verdicts = (cell_verdicts(formation, common, tol, t_end_s, names, "common") if shared else
                cell_verdicts(formation, aligned_figures, tol, t_end_s, names, "aligned"))
    modes = {v.name: _mode_spans(v, t0) for v in tracks}
    per_cell = [{"cell": c, "window_source": window_sources[c], "common": common[c], "aligned": aligned_figures[c],
                 **verdicts[c]} for c in range(formation.n_cells)]
    sep_measured = separation.min_m
    if not separation.violations and not completed:
        sep_verdict = {"verdict": "unknown", "reason": f"min {sep_measured:.2f} m >= {scenario.swarm.min_separation_m:g} m "
                                                        f"over the {t_end_s:.0f} s in the log, which ends before the flight"}
    elif separation.violations:
        sep_verdict = {"verdict": "fail", "reason": f"min {sep_measured:.2f} m < {scenario.swarm.min_separation_m:g} m "
                                                     f"({len(separation.violations)} violations)"}
    else:
        sep_verdict = {"verdict": "pass", "reason": f"min {sep_measured:.2f} m >= {scenario.swarm.min_separation_m:g} m"}
    flown_stats = {
        "clock": flown.clock or "the log's clock",
        "aligned": aligned_by,
        "time_shift_s": {nm: float(dt) for nm, dt in zip(names, shifts)},
        "cells": per_cell,
        "verdict_axis": "common" if shared else "aligned",
        "tolerance": overall_verdict(verdicts, "the tolerance"),
        "separation": sep_verdict,
        "modes": modes,
        "reported_events": len(reported),
        "t0_s": float(t0),  # t = 0 of the report on the log's clock (UTC or receive time: epoch seconds)
    }
    # a cell without a measurement is unknown, not a violation: its "no common window" goes
    unknown = {c for c, v in enumerate(verdicts) if v["verdict"] == "unknown"}
    measured = [v for v in formation.violations if not (v.kind == "window" and v.cell in unknown)]
    violations = sorted(measured + _located(separation.violations, cells),
                        key=lambda v: (v.t_start_s, v.cell, v.uav))
    cell_failed = any(v["verdict"] == "fail" for v in verdicts)
    failed = cell_failed or sep_verdict["verdict"] == "fail"
    status = ExitStatus.VIOLATION if failed else (ExitStatus.OK if completed else ExitStatus.INCOMPLETE)
    report = CheckReport(
        scenario=scenario.name, tolerance_m=scenario.swarm.tolerance_m,
        required_separation_m=scenario.swarm.min_separation_m, disturbance=f"flown: {flown.source}", seed=None,
        rate_hz=sample_hz, completed=completed, t_end_s=t_end_s, wall_s=0.0,
        steps=len(t), min_separation_m=separation.min_m, min_separation_t_s=separation.t_min_s,
        min_separation_pair=separation.pair, cells=cells, violations=violations,
        events={"reached": len(events)},
        stats={"flown_source": flown.source, "samples": len(t), "vehicles": [m.name for m in missions],
               "subset": subset, "vehicle_s": span_s(flown.vehicle_s_per_s), "wall_s": span_s(flown.wall_s_per_s),
               "flown": flown_stats},
        status_override=int(status))
    return report, formation, separation


def _mode_spans(v, t0_s: float) -> list[dict]:
    """The vehicle's flight modes as spans on the grid's clock (``[{"mode", "t_start_s", "t_end_s"}]``)."""
    out = []
    for k, (t, mode) in enumerate(v.modes):
        end = v.modes[k + 1][0] if k + 1 < len(v.modes) else (float(v.t_s[-1]) if len(v.t_s) else t)
        out.append({"mode": mode, "t_start_s": float(t - t0_s), "t_end_s": float(end - t0_s)})
    return out
