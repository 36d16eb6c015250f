"""The check of a flown log: the sim's own monitors and truth, on positions a real flight reported.

``mavstealth check DIR --flown RUN.mcap`` reports a real (or SITL) flight exactly as the built-in
sim's: :func:`check_flown` turns each vehicle's reported positions into the sim's frame (ENU at
the scenario origin, pymap3d), resamples all vehicles onto one time grid (linear, at
``sample_hz``), turns the MISSION_ITEM_REACHED times into the sim's ``REACHED`` events, and feeds
them to :class:`~sim.core.checks.FormationMonitor` and :class:`~sim.core.checks.SeparationMonitor`;
the per-cell separation and the achieved Pd are :func:`~sim.core.checks.cell_separation` and
:func:`~sim.core.checks.achieved_stealth` (:mod:`sim.core.truth`) on the same positions. Nothing
of the check is re-implemented here.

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


def check_flown(plan: Plan, scenario: Scenario, missions: Sequence[Mission], flown: FlownLog, *,
                sample_hz: float = 10.0) -> tuple[CheckReport, FormationMonitor, SeparationMonitor]:
    """Check a flown log against ``plan`` as :func:`~sim.core.checks.run_check` checks the sim's flight.

    Parameters
    ----------
    plan, scenario : Plan, Scenario
    missions : sequence of Mission
        ``missions[i]`` flown by the log's vehicle of the same name, with ``segments``.
    flown : FlownLog
    sample_hz : float
        Rate of the common time grid the positions are interpolated onto.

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
    t, p, events, _t0 = flown_positions(flown, missions, origin, sample_hz)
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
    cells = formation.cell_checks(cell_separation(formation, t, p),
                                  achieved_stealth(formation, scenario, t, p, enu_to_geodetic))
    t_end_s = float(t[-1]) if len(t) else 0.0

    def span_s(per_s: float) -> float | None:
        return t_end_s * per_s if math.isfinite(per_s) else None

    reached = {(e.vehicle, e.seq) for e in events}
    completed = all((i, m.segments[-1].exit_seq) in reached for i, m in enumerate(missions) if m.segments)
    violations = sorted(formation.violations + _located(separation.violations, cells),
                        key=lambda v: (v.t_start_s, v.cell, v.uav))
    report = CheckReport(
        scenario=scenario.name, tolerance_m=scenario.swarm.tolerance_m,
        required_separation_m=scenario.swarm.min_separation_m, disturbance=f"flown: {flown.source}", seed=None,
        rate_hz=sample_hz, completed=completed, t_end_s=t_end_s, wall_s=0.0,
        steps=len(t), min_separation_m=separation.min_m, min_separation_t_s=separation.t_min_s,
        min_separation_pair=separation.pair, cells=cells, violations=violations,
        events={"reached": len(events)},
        stats={"flown_source": flown.source, "samples": len(t), "vehicles": [m.name for m in missions],
               "subset": subset, "vehicle_s": span_s(flown.vehicle_s_per_s), "wall_s": span_s(flown.wall_s_per_s)})
    return report, formation, separation
