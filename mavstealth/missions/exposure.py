"""What the radars see while the swarm changes formation (issue 11, item 5).

Between two held segments the swarm flies the change legs that :mod:`missions.build` lays out
(straight on, one or more synchronized moves, a settle leg in the new formation). On a move
UAV ``i``'s offset is ``a_i + s (b_i - a_i)`` with the same ``s`` for all, the reference flies
straight at cruise; the array factor toward a radar sweeps through coherent lobes as the
relative phases ``2k (b_i - a_i) . r`` wind by hundreds of radians.

Evaluated here along the moving positions, in the planner-side true geometry
(:func:`mavstealth.physics.geometry.look_plan`: WGS84, the scenario's refraction, the radar
horizon; every radar above it, whatever the planner's threat range): every leg is sampled so that no UAV's relative two-way
phase toward any radar moves by more than :data:`PHASE_STEP_RAD` between samples (and the
direction by as much through the reference's own motion), ``|AF|^2`` toward each radar's
direction at every sample. Per radar, the largest SNR over the change gives its Pd (Pd is
monotonic in SNR); the radars combine as ``1 - prod (1 - P_r)``, as for a held segment. The
expected figure puts the positioning tolerance's floor on every sample
(:func:`mavstealth.physics.scattering.expected_power`), never below the ideal power (a lobe
above ``N`` is lowered by the expectation, not by a fleet that holds its waypoints).

A change is counted once, like a held cell: the plan's cumulative Pd with the changes is
``1 - prod_cells (1 - P_cell) prod_changes (1 - P_change)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mavstealth.missions.separation import SEPARATION_SLACK_M, pair_approaches
from mavstealth.missions.trajectory import transition_time_s
from mavstealth.model.plan import ChangePd, Plan, PlanChanges
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection, geometry, scattering

class _Rows(NamedTuple):
    """The fields of a :class:`~mavstealth.physics.geometry.Look` a change's pricing reads, for some rows."""

    az_rad: np.ndarray
    el_rad: np.ndarray
    range_m: np.ndarray
    visible: np.ndarray


PHASE_STEP_RAD = 0.1  # largest relative two-way phase step of a UAV between samples
MAX_STEPS_PER_UAV = 2  # a balanced change that needs more steps than this times N gives up
PARK_LAYERS = 3  # parking layers above and below a balanced change's formations, min separation + margin apart
_CHUNK = 2048  # samples per array-factor batch


@dataclass(frozen=True)
class ChangeExposure:
    """One formation change (or the forming / landing phase) as the radars see it.

    ``from_cell`` / ``to_cell`` are plan cell indices (-1: the pad grid). Pd figures are the
    radars' largest Pd over the change, combined over radars; ``pd_per_radar`` the ideal one
    per scenario radar (0: below the horizon or beyond the threat range all along).
    ``peak_rel_db`` is the largest ``|AF|^2 / N`` toward a visible radar, ``worst_radar`` the
    radar of the largest Pd (-1: none visible), ``worst_t_s`` when, from the change's start.
    """

    label: str
    from_cell: int
    to_cell: int
    duration_s: float
    pd_ideal: float
    pd_expected: float
    pd_per_radar: tuple[float, ...]
    peak_rel_db: float
    worst_radar: int
    worst_t_s: float
    samples: int

    @property
    def is_cell_change(self) -> bool:
        """A change between two plan cells (not the forming over the pads or the landing)."""
        return self.from_cell >= 0 and self.to_cell >= 0


@dataclass(frozen=True)
class Leg:
    """One synchronized leg of the reference and the offsets, plan plane (see :func:`change_exposure`).

    ``ref_*``: reference at the leg's start and end, east/north in the plan plane and height
    above the origin (m); ``offsets_*`` (N, 3) local ENU at the reference; ``phase_bits`` (N,)
    or (2, N) (the bits before and after a change: the larger power counts).
    """

    ref_start_m: np.ndarray
    ref_end_m: np.ndarray
    offsets_start_m: np.ndarray
    offsets_end_m: np.ndarray
    duration_s: float
    phase_bits: np.ndarray


def _leg_samples(leg: Leg, k2: float, min_range_m: float, phase_step_rad: float = PHASE_STEP_RAD) -> int:
    rel = (leg.offsets_end_m - leg.offsets_start_m)
    rel = rel - rel.mean(axis=0)
    move = float(np.linalg.norm(rel, axis=1).max())
    extent = float(np.linalg.norm(leg.offsets_start_m - leg.offsets_start_m.mean(axis=0), axis=1).max())
    turn = float(np.linalg.norm(leg.ref_end_m - leg.ref_start_m)) / max(min_range_m, 1.0)
    return max(2, math.ceil(k2 * (move + 2.0 * extent * turn) / phase_step_rad) + 1)


def change_exposure(legs: list[Leg], scenario: Scenario, *, label: str = "change", from_cell: int = -1,
                    to_cell: int = -1, phase_step_rad: float = PHASE_STEP_RAD) -> ChangeExposure:
    """Pd of the radars along consecutive legs (see the module docstring).

    Parameters
    ----------
    legs : list of Leg
        The change's legs in flight order.
    scenario : Scenario
        Radars, swarm (wavelength, UAV RCS, tolerance), detection model, propagation, origin,
        the planner's threat range.
    phase_step_rad : float
        Sampling: the largest relative phase step of a UAV (coarser for a quick comparison).
    """
    sw, det, o = scenario.swarm, scenario.detection, scenario.origin
    prop = scenario.propagation
    radars = scenario.radars
    rxyz = np.array([r.position_m for r in radars], dtype=float)
    lam = sw.wavelength_m
    k2 = 4.0 * np.pi / lam
    los_std = float(scattering.los_std_from_tolerance(sw.tolerance_m))
    n_r = len(radars)
    snr_ideal = np.zeros(n_r)
    snr_expected = np.zeros(n_r)
    t_best = np.zeros(n_r)
    peak_rel = 0.0
    t0 = 0.0
    total = 0
    constant = np.array([detection.radar_constant(r, lam) for r in radars])

    def look_at(points):  # (P, 3) plan-plane points -> look toward every radar, (P, R)
        return geometry.look_plan(points[:, None, 0], points[:, None, 1], points[:, None, 2], rxyz[:, 0], rxyz[:, 1],
                                  rxyz[:, 2], origin_lat_deg=o.lat_deg, origin_lon_deg=o.lon_deg, origin_h_m=o.alt_m,
                                  model=prop.model, k_factor=prop.k_factor)

    # every leg's ends in one call, then every leg's samples in one call (a quarter of the generation
    # time of a 40-cell path; the same figures to the geometry's bisection tolerance, which counts its
    # steps over the whole array)
    ends_range = look_at(np.array([p for leg in legs for p in (leg.ref_start_m, leg.ref_end_m)], dtype=float)
                         .reshape(-1, 3)).range_m.reshape(len(legs), -1) if legs else np.zeros((0, 1))
    counts = [_leg_samples(leg, k2, float(r.min()), phase_step_rad) for leg, r in zip(legs, ends_range)]
    fractions = [np.linspace(0.0, 1.0, n) for n in counts]
    points = [leg.ref_start_m + f[:, None] * (leg.ref_end_m - leg.ref_start_m) for leg, f in zip(legs, fractions)]
    look_all = look_at(np.concatenate(points)) if legs else None
    edges = np.cumsum([0] + counts)
    for leg, n_s, s, a, b in zip(legs, counts, fractions, edges[:-1], edges[1:]):
        total += n_s
        look = _Rows(*(getattr(look_all, f)[a:b] for f in _Rows._fields))  # (S, R)
        # every radar above the horizon: a lobe is up to N times the incoherent swarm, so a radar past the
        # planner's threat range (chosen for the incoherent swarm) may well see a change (issue 21)
        seen = look.visible
        cols = np.flatnonzero(seen.any(axis=0))
        if cols.size:
            bits = np.atleast_2d(np.asarray(leg.phase_bits, dtype=float))  # (B, N)
            dirs = scattering.directions(look.az_rad[:, cols], look.el_rad[:, cols])  # (S, Rv, 3)
            d_off = leg.offsets_end_m - leg.offsets_start_m
            power = np.zeros((n_s, cols.size))
            for i in range(0, n_s, _CHUNK):
                sl = slice(i, i + _CHUNK)
                off = leg.offsets_start_m[None] + s[sl, None, None] * d_off[None]  # (C, N, 3)
                af = scattering.array_factor_sets(off, dirs[sl], lam, bits)  # (B, C, Rv)
                power[sl] = (af.real**2 + af.imag**2).max(axis=0)
            power = np.where(seen[:, cols], power, 0.0)
            peak_rel = max(peak_rel, float(power.max()) / sw.uav_count)
            # the expected power under the tolerance, never below the ideal one: above N (a lobe) the
            # expectation is lower than the power flown exactly, which the decoded waypoints may well
            # be (issue 21: the truth of such a change exceeded its expected figure)
            expected = np.where(seen[:, cols], np.maximum(
                power, scattering.expected_power(power, sw.uav_count, los_std, lam)), 0.0)
            with np.errstate(divide="ignore"):
                r4 = np.where(seen[:, cols], look.range_m[:, cols], np.inf) ** 4
            snr_i = constant[cols] * sw.uav_rcs_m2 * power / r4
            snr_e = constant[cols] * sw.uav_rcs_m2 * expected / r4
            best = snr_i.argmax(axis=0)
            better = snr_i[best, np.arange(cols.size)] > snr_ideal[cols]
            t_best[cols[better]] = t0 + s[best[better]] * leg.duration_s
            snr_ideal[cols] = np.maximum(snr_ideal[cols], snr_i.max(axis=0))
            snr_expected[cols] = np.maximum(snr_expected[cols], snr_e.max(axis=0))
        t0 += leg.duration_s

    def pd_of(snr):
        return np.array([float(detection.pd_model(snr[r], radars[r].pfa, radars[r].pulses, det.model,
                                                  det.albersheim_low_snr)) if snr[r] > 0 else 0.0
                         for r in range(n_r)])

    pd_i, pd_e = pd_of(snr_ideal), pd_of(snr_expected)
    worst = int(np.argmax(pd_i)) if snr_ideal.max() > 0 else -1
    return ChangeExposure(
        label=label, from_cell=from_cell, to_cell=to_cell, duration_s=t0,
        pd_ideal=float(detection.combine(pd_i)) + 0.0 if n_r else 0.0,  # + 0.0: no -0.0 for nothing seen
        pd_expected=float(detection.combine(pd_e)) + 0.0 if n_r else 0.0,
        pd_per_radar=tuple(float(p) for p in pd_i),
        peak_rel_db=10.0 * math.log10(peak_rel) if peak_rel > 0 else -math.inf,
        worst_radar=worst, worst_t_s=float(t_best[worst]) if worst >= 0 else 0.0, samples=total,
    )


def cumulative_pd(cell_pd, change_pd) -> float:
    """``1 - prod (1 - P)`` over the held cells and the changes (each counted once)."""
    return float(detection.combine(np.concatenate([np.ravel(cell_pd), np.ravel(change_pd)])))


def balanced_configurations(current_m: np.ndarray, next_m: np.ndarray, dirs: np.ndarray, wavelength_m: float,
                            min_separation_m: float, margin_m: float = 0.0, steps: int = 8, *, park: bool = False):
    """A change in synchronized moves of a few UAVs each, ordered so that the array factor
    toward the radars stays small: the *balanced* intermediate formations.

    Moving UAV ``i`` from ``a_i`` to ``b_i`` adds ``v_i = e^{j 2k b_i.r} - e^{j 2k a_i.r}``
    (``|v_i| <= 2``) to the array factor toward direction ``r``; the moves sum to
    ``AF(b) - AF(a)``, small between two nulled formations. Each step takes, greedily, the UAV
    whose move keeps the largest partial sum over the directions smallest (a Steinitz
    ordering), until the step holds ``ceil(N / steps)`` UAVs; a UAV whose move would pass
    closer than ``min_separation_m + margin_m`` to another (moving or not), at any point of the
    step including its end, waits. During a step
    ``|AF|`` stays within the partial sums plus the sweep of the few UAVs moving, instead of the
    coherent lobes that all UAVs moving at once sweep over the radars.

    When every waiting UAV is blocked (a UAV in the way, or a cycle of UAVs each flying to
    another's place), ``park`` lifts one of them (the one in the way of most of the others'
    moves) straight up or down, or slanted by up to the required distance, to the nearest clear
    of :data:`PARK_LAYERS` parking layers ``min_separation_m + margin_m`` apart above (below)
    every slot of both formations; from there it flies to its slot straight, or first to a
    point over it or beside it. A UAV may then finish only if every slot still to fill, and
    every UAV still at its start, keeps the vertical way to a parking layer it had (else slots
    get walled in by finished neighbours at the minimum distance). Vertical offsets are not
    invisible: ``2k h sin(e)`` is 0.19 rad per metre at 0.26 deg elevation and 1 GHz; the
    detour's legs enter the same partial sums. The search gives up (None) after
    :data:`MAX_STEPS_PER_UAV` ``* N`` steps. Without ``park`` (or when no lift is clear), the
    blocked rest move together if that keeps the separation.

    Parameters
    ----------
    current_m, next_m : (N, 3) arrays
        The offsets before and after (row = UAV, already assigned).
    dirs : (R, 3) array
        Unit directions toward the radars that matter.
    park : bool
        Resolve blocked moves through the parking layers (above).

    Returns
    -------
    tuple of (N, 3) arrays or None
        The configurations, first ``current_m`` and last ``next_m`` (one synchronized leg between
        consecutive ones); None when no order keeps the separation.
    """
    a = np.asarray(current_m, dtype=float)
    b = np.asarray(next_m, dtype=float)
    n = len(a)
    k2 = 4.0 * np.pi / wavelength_m
    d = np.atleast_2d(np.asarray(dirs, dtype=float))
    need = min_separation_m + margin_m
    group_size = max(1, math.ceil(n / max(int(steps), 1)))
    top, bottom = max(a[:, 2].max(), b[:, 2].max()), min(a[:, 2].min(), b[:, 2].min())
    z_layers = tuple(z for m in range(1, PARK_LAYERS + 1) for z in (top + m * need, bottom - m * need))
    left = [i for i in range(n) if np.any(b[i] != a[i])]
    parked: dict[int, int] = {}  # UAV -> 1: in a parking layer, 2: over (near) its slot in a layer

    def phase(p):
        return np.exp(1j * k2 * (np.asarray(p) @ d.T))

    phase_b = phase(b)

    def clear(i, p, x, y):
        """Whether UAV i flying x[i] -> p keeps the separation against this step's moves (x -> y)."""
        y_end = y.copy()
        y_end[i] = p
        start = np.stack([x[i][None].repeat(n, 0), x], axis=1)
        end = np.stack([y_end[i][None].repeat(n, 0), y_end], axis=1)
        dist = pair_approaches(start, end)[0][:, 0]
        # the flight margin everywhere, the ends of the step included: a step's end is a mixed
        # configuration (some UAVs at b, some at a) that no synthesis separated, and the vehicles
        # lag their references through it (the bare minimum there was flown 2.95 m apart in the sim)
        ok = dist >= need - SEPARATION_SLACK_M
        ok[i] = True
        return bool(ok.all())

    def targets(i):  # where UAV i may fly next: its slot, or from a parking layer over it
        if parked.get(i) != 1:
            return [b[i]]
        return [b[i]] + [np.array([b[i, 0] + need * dx, b[i, 1] + need * dy, z]) for z in z_layers
                         for dx, dy in _PARK_SHIFTS[:9]] + list(b[i] + _APPROACHES * need)

    def open_columns(points, done):
        """(M, 2): whether the vertical path from each point up to (down to) the outermost
        parking layer keeps the required distance from every UAV in ``done`` (K, 3)."""
        if not len(done):
            return np.ones((len(points), 2), dtype=bool)
        h2 = ((points[:, None, :2] - done[None, :, :2]) ** 2).sum(axis=-1)  # (M, K)
        dz = done[None, :, 2] - points[:, None, 2]
        up = h2 + np.where(dz < 0, dz, 0.0) ** 2  # squared distance to the column above
        down = h2 + np.where(dz > 0, dz, 0.0) ** 2
        lim = (need - SEPARATION_SLACK_M) ** 2
        return np.stack([(up >= lim).all(axis=1), (down >= lim).all(axis=1)], axis=1)

    def keeps_columns(j, y, group):
        """Whether UAV j finishing leaves every slot still to fill, and every UAV still at its
        start, the vertical way to a parking layer that it has now (finished UAVs stay put)."""
        rest = [i for i in left if i != j and i not in group]
        if not rest:
            return True
        done_now = np.array([y[i] for i in range(n) if i not in left or (i in group and np.all(y[i] == b[i]))]
                            ).reshape(-1, 3)
        points = np.concatenate([b[rest], x[[i for i in rest if i not in parked]]])
        before = open_columns(points, done_now).any(axis=1)
        after = open_columns(points, np.concatenate([done_now, b[j][None]])).any(axis=1)
        return bool(np.all(after | ~before))

    configs = [a]
    x = a.copy()
    while left:
        if len(configs) > MAX_STEPS_PER_UAV * n:
            return None
        group: list[int] = []
        y = x.copy()
        ey = phase(y)  # (N, R)
        trial = ey.sum(axis=0)
        while len(group) < min(group_size, len(left)):
            moves = [(i, p, q == 0) for i in left if i not in group for q, p in enumerate(targets(i))]
            rows = np.array([m[0] for m in moves])
            ends = np.where(np.array([m[2] for m in moves])[:, None], phase_b[rows],
                            phase(np.array([m[1] for m in moves])))
            key = np.abs(trial[None] + ends - ey[rows]).max(axis=1)
            for q in np.argsort(key, kind="stable"):
                i, p, final = moves[q]
                if park and final and not keeps_columns(i, y, group):
                    continue
                if clear(i, p, x, y):
                    group.append(i)
                    trial = trial + ends[q] - ey[i]
                    ey[i] = ends[q]
                    y[i] = p
                    if final:
                        parked.pop(i, None)
                    else:
                        parked[i] = 2
                    break
            else:
                break
        if not group and park:
            lift = _park_one(x, b, left, parked, z_layers, need, lambda i, p: clear(i, p, x, x))
            if lift is not None:
                i, p = lift
                parked[i] = 1
                group, y = [i], x.copy()
                y[i] = p
        if not group:  # every waiting UAV is blocked: the rest move together, if that keeps the separation
            if parked:
                return None
            dist, s_, iu, ju = pair_approaches(x, b)
            interior = (s_ > 1e-9) & (s_ < 1 - 1e-9)
            if np.any(dist < np.where(interior, need, min_separation_m - SEPARATION_SLACK_M)):
                return None
            y, group = b.copy(), list(left)
        left = [i for i in left if np.any(y[i] != b[i])]
        configs.append(y)
        x = y
    if len(configs) == 1:  # nothing moves: one leg of zero length
        configs.append(b)
    configs[-1] = b
    return tuple(configs)


def _park_one(x: np.ndarray, b: np.ndarray, left: list, parked: dict, z_layers, need_m: float, clear):
    """The blocked UAV to lift to a parking layer (or, when none can, a parked one to move on in
    its layer) and where: the one in the way of most of the others' moves to their slots, whose
    lift is clear (``clear(i, p)``); None if none is."""
    if not left:
        return None
    starts, seg = x[left], b[left] - x[left]
    length2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)

    def blocks(j):  # how many moves to the slots pass within need_m of UAV j where it is
        s = np.clip(np.einsum("ij,ij->i", x[j] - starts, seg) / length2, 0.0, 1.0)
        gap = np.linalg.norm(starts + s[:, None] * seg - x[j], axis=1)
        return int(np.sum(gap < need_m)) - 1  # less its own move

    for j in sorted(left, key=lambda j: (j in parked, -blocks(j))):
        for z in sorted(z_layers, key=lambda z: abs(z - x[j, 2])):
            for dx, dy in _PARK_SHIFTS:
                p = np.array([x[j, 0] + need_m * dx, x[j, 1] + need_m * dy, z])
                if np.any(p != x[j]) and clear(j, p):
                    return j, p
    return None


def lifted_configurations(current_m: np.ndarray, next_m: np.ndarray, dirs: np.ndarray, wavelength_m: float,
                          min_separation_m: float, margin_m: float = 0.0, steps: int = 8, *, up: bool = True):
    """A balanced change (:func:`balanced_configurations` with parking) to the next formation
    raised (``up``) or lowered by the height of both formations plus ``min_separation_m +
    margin_m``, so that the UAVs still to leave and those arrived never meet, then one leg of
    all UAVs down (up) together: a rigid translation, which leaves ``|AF|`` unchanged.

    Returns the configurations, first ``current_m``, last ``next_m``, or None.
    """
    a = np.asarray(current_m, dtype=float)
    b = np.asarray(next_m, dtype=float)
    height = max(a[:, 2].max(), b[:, 2].max()) - min(a[:, 2].min(), b[:, 2].min())
    lift = (1.0 if up else -1.0) * (height + min_separation_m + margin_m)
    path = balanced_configurations(a, b + np.array([0.0, 0.0, lift]), dirs, wavelength_m, min_separation_m,
                                   margin_m, steps, park=True)
    return None if path is None else path + (b,)


# where a parked UAV may turn into its slot from any side: 26 directions, 1 and 2 required distances off
_APPROACHES = np.array([r * (np.array(u) - 1.0) / np.linalg.norm(np.array(u) - 1.0) for r in (1.0, 2.0)
                        for u in np.ndindex(3, 3, 3) if u != (1, 1, 1)])

# where a lift may end, in units of the required distance about the point straight above (below)
_PARK_SHIFTS = ((0.0, 0.0),) + tuple((r * math.cos(t), r * math.sin(t)) for r in (0.5, 1.0)
                                     for t in np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False))


@dataclass(frozen=True)
class PeakEstimate:
    """A change's Pd estimated from one point (``pd``, ideal) and the directions (R', 3) of the radars seen there."""

    pd: float
    dirs: np.ndarray


def estimate_peak(configurations, point_m, scenario: Scenario, phase_step_rad: float = 0.3) -> PeakEstimate:
    """The Pd of a change flown in place at the plan-plane point ``point_m`` (east, north; the
    swarm altitude), toward the radars seen from there: what a change placed near that point
    risks, before the missions lay it out.

    ``configurations`` are the change's successive (N, 3) offsets (one synchronized leg between
    consecutive ones).
    """
    sw, o, prop = scenario.swarm, scenario.origin, scenario.propagation
    rxyz = np.array([r.position_m for r in scenario.radars], dtype=float)
    look = geometry.look_plan(float(point_m[0]), float(point_m[1]), sw.altitude_m, rxyz[:, 0], rxyz[:, 1], rxyz[:, 2],
                              origin_lat_deg=o.lat_deg, origin_lon_deg=o.lon_deg, origin_h_m=o.alt_m,
                              model=prop.model, k_factor=prop.k_factor)
    seen = np.flatnonzero(look.visible & (look.range_m <= scenario.planner.threat_range_km * 1e3))
    dirs = scattering.directions(look.az_rad[seen], look.el_rad[seen]).reshape(-1, 3)
    if not seen.size:
        return PeakEstimate(0.0, dirs)
    here = np.array([float(point_m[0]), float(point_m[1]), sw.altitude_m])
    zero_bits = np.zeros(len(configurations[0]))
    legs = [Leg(here, here, a, b, 1.0, zero_bits) for a, b in zip(configurations[:-1], configurations[1:])]
    return PeakEstimate(change_exposure(legs, scenario, phase_step_rad=phase_step_rad).pd_ideal, dirs)


def estimate_track(configurations, boundary_m, heading, scenario: Scenario, phase_step_rad: float = 0.3) -> float:
    """The ideal Pd of a change flown at cruise along ``heading`` (plan plane, unit (2,)),
    centred on ``boundary_m``, its legs timed as the missions time them
    (:func:`~mavstealth.missions.trajectory.transition_time_s`): unlike :func:`estimate_peak`
    it sees the radars' directions move while a long change is flown."""
    sw = scenario.swarm
    times = [transition_time_s(b - a, sw.cruise_speed_m_s, scenario.vehicle)
             for a, b in zip(configurations[:-1], configurations[1:])]
    head = np.asarray(heading, dtype=float)
    ref = np.asarray(boundary_m, dtype=float)[:2] - 0.5 * sw.cruise_speed_m_s * sum(times) * head
    legs = []
    for a, b, t in zip(configurations[:-1], configurations[1:], times):
        nxt = ref + sw.cruise_speed_m_s * t * head
        legs.append(Leg(np.array([*ref, sw.altitude_m]), np.array([*nxt, sw.altitude_m]), a, b, t, np.zeros(len(a))))
        ref = nxt
    return change_exposure(legs, scenario, phase_step_rad=phase_step_rad).pd_ideal


def plan_changes(plan: Plan, scenario: Scenario, changes, path: str, held_encoded=()) -> PlanChanges:
    """The plan.json record of the missions' changes (:class:`~mavstealth.model.plan.PlanChanges`).

    ``held_encoded`` (per cell, optional): the held segments' Pd as the waypoints encode them
    (:func:`mavstealth.missions.schedule.encoded_held_pd`); the held figures are the larger of
    those and the cells' own."""
    expected = plan.metrics is not None and plan.metrics.planned_with == "expected"
    radar_names = [r.name for r in scenario.radars]
    records = tuple(ChangePd(c.from_cell, c.to_cell, c.duration_s, c.pd_ideal, c.pd_expected,
                             radar_names[c.worst_radar] if 0 <= c.worst_radar < len(radar_names) else "")
                    for c in changes)
    held = np.array([c.pd_stealth_expected if expected else c.pd_stealth for c in plan.cells])
    if plan.mode == "baseline":
        held = np.array([c.pd_baseline for c in plan.cells])
    elif len(held_encoded) == len(held):
        held = np.maximum(held, np.asarray(held_encoded, dtype=float))
    pd = np.array([c.pd_expected if expected else c.pd_ideal for c in changes])
    between = [p for p, c in zip(pd, changes) if c.is_cell_change]
    return PlanChanges(path=path, changes=records, max_pd=float(max(between, default=0.0)),
                       held_max_pd=float(held.max()), cumulative_pd=cumulative_pd(held, pd),
                       held_pd=tuple(float(x) for x in held))

