"""Which formation the swarm flies in each cell of the path, and so where it changes (issue 11, item 5).

The planner synthesizes the cells' formations in chunks of grid rows, each chunk from its own
cold start: consecutive cells of a path may hold unrelated formations, and the change between
two of them moves UAVs by metres and sweeps coherent lobes over the radars (Pd ~1 at the
shipped path's chunk boundaries, cells 7->8, 15->16, 23->24, 31->32). Keeping a neighbour's
formation instead does not work: the nulls are a few hundredths of a degree wide, and a
formation flown in the next cell is seen with Pd 0.9-1 in every shipped cell.

The schedule therefore lets each cell of the path fly one of a few candidates:

* ``planner``: the planner's own formation;
* ``forward``: the *continuation* of the path: the cell's formation synthesized against its
  sectors, warm-started from the previous cell's forward formation (a chain that starts from the
  planner's formation at the first cell with synthesized radars, and again after every cell
  without one);
* ``backward`` (optional): the same chain run from the last such cell backwards.

Consecutive formations of a chain differ by centimetres (a short descent from the previous
one), so a change between them stays close to the nulls of both ends, where a change between
unrelated formations cannot. Every candidate is priced as the planner prices a held cell
(:func:`held_figures`: the cell's padded true-geometry sectors, a dense sector bound, the
planner's Pd model, ideal and expected RCS): a cell flown with another formation is reported
with that formation's figures. Every change between two candidates at a boundary is priced by
the caller (``change_cost``: :mod:`mavstealth.missions.build` lays it out as it is flown and
prices it with :mod:`mavstealth.missions.exposure`). A dynamic programme over the path then
picks per cell the candidate that minimizes the largest Pd over the held cells and the changes,
and among those the cumulative Pd (``1 - prod (1 - P)`` over both).

The held figures are the planner's own cell evaluation (:mod:`mavstealth.physics.cell_figures`) on
the path cells' spans; ``tests/test_formation_schedule_changes.py`` checks that those spans are the
planner's grid spans, so that the planner's formations are priced here as in the plan.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from mavstealth.model.errors import SynthesisError
from mavstealth.model.plan import Plan, PlannedCell, PlanMetrics, PlanSchedule, PdKind, RadarPd
from mavstealth.model.scenario import FormationMethod, Scenario
from mavstealth.physics import cell_figures, detection, formation, precision, scattering, threat
from mavstealth.physics.formation import FormationSpec, SynthesisRequest

#: Synthesized sectors are rounded outward to this (``SynthesisSettings.quantum_deg``).
QUANTUM_DEG = 0.05
#: L-BFGS iterations of each continuation cell (the planner's warm cells get 40).
ITERATIONS = 200
SOURCES = ("planner", "forward", "backward")
_REPRICE_ROUNDS = 12

ChangeCost = Callable[..., float]  # (k, a, a_bits, b, b_bits, balanced, held_max, fine=True) -> Pd


@dataclass(frozen=True)
class HeldFigures:
    """A formation's figures in one cell, as the planner computes them (R = scenario radars).

    ``pd_ideal`` / ``pd_expected`` (R,) per radar (0 where it does not see the cell),
    ``peak_rel_db`` / ``mean_rel_db`` (R,) the worst / mean ``|AF|^2/N`` over each radar's
    sectors (nan: not visible), ``overall_mean_rel_db`` over all sectors, and the total tolerance
    (ball radius, m) that keeps that mean within 1 dB. ``expected_peak_rel_db`` (R,): the peak
    under the total positioning error, as ``pd_expected`` is taken from (nan: not visible).
    """

    pd_ideal: np.ndarray
    pd_expected: np.ndarray
    peak_rel_db: np.ndarray
    mean_rel_db: np.ndarray
    overall_mean_rel_db: float
    required_tolerance_m: float
    expected_peak_rel_db: np.ndarray | None = None

    def pd(self, kind: PdKind) -> float:
        """Combined Pd over the radars, ideal or expected."""
        return float(detection.combine(self.pd_expected if kind is PdKind.EXPECTED else self.pd_ideal))


@dataclass(frozen=True)
class Candidate:
    source: str  # one of SOURCES
    offsets_m: np.ndarray  # (N, 3) slot order
    phase_bits: np.ndarray  # (N,)
    figures: HeldFigures | None  # None: the plan's own figures (a cell without synthesized radars)


@dataclass(frozen=True)
class Schedule:
    """The plan as flown and how it was chosen.

    ``plan``: the cells with the chosen formations and their figures, metrics recomputed;
    ``sources`` per cell (:data:`SOURCES`); ``max_pd`` / ``cumulative_pd``: the dynamic
    programme's objective in the plan's Pd kind (held cells and the changes as ``change_cost``
    priced them); ``planner_max_pd``: the held cells' largest Pd with the planner's formations.
    """

    plan: Plan
    sources: tuple[str, ...]
    max_pd: float
    cumulative_pd: float
    planner_max_pd: float
    candidates: int
    changes_priced: int
    seconds: float


def plan_kind(plan: Plan) -> PdKind:
    """The Pd kind the plan's figures are in (ideal for a plan without metrics)."""
    if plan.metrics is None:
        return PdKind.IDEAL
    return PdKind(plan.metrics.planned_with) if plan.metrics.planned_with is not PdKind.BASELINE else PdKind.IDEAL


def path_spans(plan: Plan, scenario: Scenario) -> threat.ThreatMap:
    """The threat spans (padded, true geometry) of the path's cells, as the planner's grid has them."""
    reg = scenario.region
    c = reg.cell_size_km
    x0 = np.array([cell.ix for cell in plan.cells]) * c
    y0 = np.array([cell.iy for cell in plan.cells]) * c
    return threat.scenario_spans(scenario, x0, np.minimum(x0 + c, reg.width_km), y0, np.minimum(y0 + c, reg.height_km))


def held_figures(scenario: Scenario, spans: threat.ThreatMap, c: int, offsets_m, phase_bits, *,
                 los_std_m: float | None = None) -> HeldFigures:
    """The figures of formation ``offsets_m`` / ``phase_bits`` held in path cell ``c`` (see the module docstring).

    ``los_std_m``: the positioning error's LOS std the expected figures are taken under (default
    :func:`mavstealth.physics.precision.planning_los_std_m`: the tolerance and the waypoint encoding;
    the tolerance alone for a formation already as encoded, :func:`encoded_held_pd`)."""
    sw = scenario.swarm
    n_r = spans.shape[1]
    vis = np.flatnonzero(spans.visible[c])
    nan = np.full(n_r, np.nan)
    if not vis.size:
        return HeldFigures(np.zeros(n_r), np.zeros(n_r), nan, nan.copy(), math.nan, math.inf, nan.copy())
    sectors, groups = cell_figures.cell_sectors(spans, c, vis)
    peak, mean, overall_db, _, required_m = cell_figures.sector_figures(
        FormationSpec.from_swarm(sw), offsets_m, phase_bits, sectors, groups=groups)
    peak_db, mean_db = nan.copy(), nan.copy()
    peak_db[vis], mean_db[vis] = peak, mean
    pd_i, pd_e, rel_e = cell_figures.held_pd(scenario, cell_figures.CellRows.of(spans, [c]), peak_db[None], los_std_m)
    peak_e_db = np.where(spans.visible[c], 10.0 * np.log10(np.maximum(rel_e[0], 1e-30)), np.nan)
    return HeldFigures(pd_i[0], pd_e[0], peak_db, mean_db, overall_db, required_m, peak_e_db)


def continuation(plan: Plan, scenario: Scenario, spans: threat.ThreatMap, *, backward: bool = False,
                 iterations: int = ITERATIONS) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The forward (or backward) continuation formations per path cell (see the module docstring):
    ``{cell: (offsets (N, 3), bits (N,))}`` for the cells with synthesized radars, the chain's
    first cell (the planner's formation) left out."""
    sw, fc = scenario.swarm, scenario.formation
    spec = FormationSpec.from_swarm(sw)
    request = SynthesisRequest(method=FormationMethod.LBFGS, starts=1, iterations=int(iterations),
                               objective=formation.Objective.PEAK, oversample=1.0, peak_budget=64)
    q = math.radians(QUANTUM_DEG)
    order = range(len(plan.cells) - 1, -1, -1) if backward else range(len(plan.cells))
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    prev = None
    for k in order:
        cell = plan.cells[k]
        if not cell.radars:
            prev = None
            continue
        if prev is None:
            prev = (cell.offsets_m, cell.phase_bits)
            continue
        sectors = [precision.quantized_sector(s, q) for s in cell_figures.cell_sectors(spans, k, cell.radars)[0]]
        try:
            res = formation.search_formation(spec, sectors, request, warm_start=prev[0], warm_bits=prev[1],
                                             rng=np.random.default_rng([fc.seed, k, int(backward)]))
        except SynthesisError:
            prev = None
            continue
        prev = out[k] = (res.offsets_m, res.phase_bits)
    return out


def _dp(held: list[np.ndarray], edges: list[np.ndarray], limit: float | None):
    """Bottleneck (``limit`` None) or least ``-sum log(1 - P)`` with every item <= ``limit``:
    the value and the candidate index per cell."""
    def w(p):
        return -np.log1p(-np.minimum(p, 1.0 - 1e-15))

    if limit is None:
        val = held[0].copy()
    else:
        val = np.where(held[0] <= limit, w(held[0]), np.inf)
    back = []
    for k, e in enumerate(edges):
        h = held[k + 1][None, :]
        if limit is None:
            tot = np.maximum(val[:, None], np.maximum(e, h))
        else:
            tot = val[:, None] + np.where((e <= limit) & (h <= limit), w(e) + w(h), np.inf)
        back.append(tot.argmin(axis=0))
        val = tot.min(axis=0)
    j = int(np.argmin(val))
    best = float(val[j])
    path = [j]
    for b in reversed(back):
        j = int(b[j])
        path.append(j)
    return best, path[::-1]


def schedule_formations(plan: Plan, scenario: Scenario, change_cost: ChangeCost, *,
                        iterations: int = ITERATIONS, backward: bool = False) -> Schedule:
    """Choose each path cell's formation (see the module docstring).

    Parameters
    ----------
    change_cost : callable(k, a, a_bits, b, b_bits, balanced, held_max, fine=True) -> float
        The Pd (the plan's kind) of the change from formation ``a`` in cell ``k`` to ``b`` in cell
        ``k + 1`` (offsets (N, 3) and phase bits (N,) in slot order); ``balanced``: as the
        missions fly a change seen more than ``held_max``; ``fine`` False: a quicker screening,
        sampled more coarsely (a sampled peak: no higher than the fine figure). Every change is
        first screened; the changes of a chosen schedule are then priced finely, those it keeps
        above its held cells balanced, and the choice made again, until its changes are all
        priced so (at most 12 rounds).
    iterations : int
        L-BFGS iterations of each continuation cell.
    backward : bool
        Also offer the backward continuation (off by default: on the shipped scenario and its
        copies at 62 N and 45 S the forward one is chosen, and the backward one doubles the time).
    """
    t0 = time.perf_counter()
    kind = plan_kind(plan)
    spans = path_spans(plan, scenario)
    chains = {"forward": continuation(plan, scenario, spans, iterations=iterations)}
    if backward:
        chains["backward"] = continuation(plan, scenario, spans, backward=True, iterations=iterations)
    cands: list[list[Candidate]] = []
    for k, cell in enumerate(plan.cells):
        own = Candidate("planner", cell.offsets_m, cell.phase_bits, None)
        row = [own]
        for source, chain in chains.items():
            if k in chain:
                offsets, bits = chain[k]
                row.append(Candidate(source, offsets, bits, held_figures(scenario, spans, k, offsets, bits)))
        cands.append(row)

    def held_pd(k: int, c: Candidate) -> float:
        if c.figures is None:
            cell = plan.cells[k]
            return float(cell.pd_stealth_expected if kind is PdKind.EXPECTED else cell.pd_stealth)
        return c.figures.pd(kind)

    held = [np.array([held_pd(k, c) for c in row]) for k, row in enumerate(cands)]
    edges = [np.array([[change_cost(k, a.offsets_m, a.phase_bits, b.offsets_m, b.phase_bits, False, 0.0, fine=False)
                        for b in cands[k + 1]]
                       for a in cands[k]]) for k in range(len(cands) - 1)]
    priced = sum(e.size for e in edges)
    fine: set[tuple[int, int, int]] = set()
    repriced: set[tuple[int, int, int]] = set()
    for _ in range(_REPRICE_ROUNDS):
        bottleneck, _ = _dp(held, edges, None)
        _, choice = _dp(held, edges, bottleneck * (1 + 1e-9) + 1e-15)
        held_max = max(float(held[k][j]) for k, j in enumerate(choice))
        chosen = [(k, choice[k], choice[k + 1]) for k in range(len(edges))]
        screened = [e for e in chosen if e not in fine]
        todo = [e for e in chosen if e in fine and e not in repriced and edges[e[0]][e[1], e[2]] > held_max]
        if not screened and not todo:
            break
        for k, i, j in screened:  # the chosen changes priced finely
            fine.add((k, i, j))
            a, b = cands[k][i], cands[k + 1][j]
            edges[k][i, j] = change_cost(k, a.offsets_m, a.phase_bits, b.offsets_m, b.phase_bits, False, 0.0)
        for k, i, j in todo:  # and balanced where still seen more than the held cells
            repriced.add((k, i, j))
            a, b = cands[k][i], cands[k + 1][j]
            p = change_cost(k, a.offsets_m, a.phase_bits, b.offsets_m, b.phase_bits, True, held_max)
            edges[k][i, j] = min(edges[k][i, j], p)
        priced += len(screened) + len(todo)
    bottleneck, _ = _dp(held, edges, None)
    total, choice = _dp(held, edges, bottleneck * (1 + 1e-9) + 1e-15)
    planner_max = max(float(h[0]) for h in held)
    sources = tuple(cands[k][j].source for k, j in enumerate(choice))
    cumulative = float(-np.expm1(-total))
    flown = replace(flown_plan(plan, scenario, [cands[k][j] for k, j in enumerate(choice)]),
                    schedule=PlanSchedule(sources, planner_max, float(bottleneck), cumulative))
    return Schedule(plan=flown, sources=sources, max_pd=bottleneck, cumulative_pd=cumulative, planner_max_pd=planner_max,
                    candidates=sum(len(r) for r in cands), changes_priced=priced,
                    seconds=time.perf_counter() - t0)


def _cell(cell: PlannedCell, c: Candidate, scenario: Scenario, kind: PdKind) -> PlannedCell:
    """``cell`` flown with candidate ``c``: its formation and figures (as ``planning.planner`` fills them)."""
    if c.figures is None:
        return cell
    sw = scenario.swarm
    f = c.figures
    los = float(precision.planning_los_std_m(scenario))

    def expected_db(db: float) -> float:
        return 10 * math.log10(float(cell_figures.expected_rel_los(10 ** (db / 10), sw.uav_count, los, sw.wavelength_m)))

    finite = np.isfinite(f.mean_rel_db)
    worst_mean = float(np.nanmax(f.mean_rel_db)) if finite.any() else 0.0
    worst_peak = float(np.nanmax(f.peak_rel_db)) if np.isfinite(f.peak_rel_db).any() else 0.0
    flight_tol = float(precision.flight_tolerance_m(f.required_tolerance_m, scenario))
    return replace(
        cell, offsets_m=c.offsets_m, phase_bits=c.phase_bits, fallback="",  # a formation of its own again
        pd_stealth=float(detection.combine(f.pd_ideal)), pd_stealth_expected=float(detection.combine(f.pd_expected)),
        pd_per_radar=tuple(float(x) for x in (f.pd_expected if kind is PdKind.EXPECTED else f.pd_ideal)),
        suppression_db=worst_mean, expected_suppression_db=expected_db(worst_mean),
        required_tolerance_m=f.required_tolerance_m, peak_suppression_db=worst_peak,
        expected_peak_suppression_db=expected_db(worst_peak), required_flight_tolerance_m=flight_tol,
        peak_db_per_radar=tuple(float(x) for x in f.peak_rel_db),
        expected_peak_db_per_radar=(() if f.expected_peak_rel_db is None
                                    else tuple(float(x) for x in f.expected_peak_rel_db)),
    )


def flown_plan(plan: Plan, scenario: Scenario, chosen: list[Candidate]) -> Plan:
    """``plan`` with each cell flown by its chosen candidate, the stealth metrics recomputed."""
    kind = plan_kind(plan)
    cells = tuple(_cell(cell, c, scenario, kind) for cell, c in zip(plan.cells, chosen))
    if all(c.figures is None for c in chosen):
        return plan
    m = plan.metrics
    if m is None:
        return replace(plan, cells=cells)
    pd = dict(m.pd)
    pd["ideal"] = cell_figures.path_pd_figures([c.pd_stealth for c in cells])
    pd["expected"] = cell_figures.path_pd_figures([c.pd_stealth_expected for c in cells])
    main = pd[str(m.planned_with)]
    per = np.array([c.pd_per_radar for c in cells]) if all(c.pd_per_radar for c in cells) else None
    names = list(m.pd_per_radar)
    pd_per_radar = m.pd_per_radar if per is None or per.shape[1] != len(names) else {
        name: RadarPd(float(per[:, r].max()), float(detection.combine(per[:, r]))) for r, name in enumerate(names)}
    tols = np.array([c.required_tolerance_m for c in cells])
    tightest = float(np.nanmin(tols)) if tols.size else math.inf
    metrics: PlanMetrics = replace(
        m, max_pd=main.max_pd, mean_pd=main.mean_pd, cumulative_pd=main.cumulative_pd, pd=pd,
        pd_per_radar=pd_per_radar, worst_peak_suppression_db=max(c.peak_suppression_db for c in cells),
        tightest_required_tolerance_m=tightest if math.isfinite(tightest) else None)
    return replace(plan, cells=cells, metrics=metrics)


def encoded_held_pd(plan: Plan, scenario: Scenario, formations, phase_bits) -> tuple[float, ...]:
    """Per path cell, the Pd (the plan's kind) of its held segment as the waypoints encode it (issue 21).

    The planner prices a cell's formation as planned, the waypoint encoding carried as a random
    error in the expected figure; the vehicles fly the *decoded* offsets, a fixed realization of
    it, and the largest ``|AF|^2`` of a realization over a sector exceeds the expectation's
    mean (at 3 GHz the decoded formations were seen 4.9x more than the cells' expected figure by
    ``tests/bench/bench_truth.py``). Here each cell's decoded formations (``formations[k]``: the
    entry, the middle and the exit of its held segment, (N, 3) each in UAV order, local ENU at the
    reference; ``phase_bits[k]`` (N,) in UAV order) are bounded over the cell's padded sectors as
    the planner bounds them; the expected figure takes the tolerance alone (the encoding is in
    the positions), and per radar the larger of the ideal and the expected Pd counts (the flight
    may as well hold the decoded offsets exactly). Cells no radar sees: 0.
    """
    kind = plan_kind(plan)
    spans = path_spans(plan, scenario)
    sw = scenario.swarm
    los = float(scattering.los_std_from_tolerance(sw.tolerance_m))
    items, owners = [], []
    for k, (ends, bits) in enumerate(zip(formations, phase_bits)):
        vis = np.flatnonzero(spans.visible[k])
        if vis.size:
            sectors, groups = cell_figures.cell_sectors(spans, k, vis)
            for f in ends:
                items.append((np.asarray(f, dtype=float), np.asarray(bits), sectors, groups))
                owners.append((k, vis))
    figures = cell_figures.sector_figures_many(FormationSpec.from_swarm(sw), items) if items else []
    peak = np.full((len(plan.cells), spans.shape[1]), np.nan)  # dB, the largest over each cell's formations
    for (k, vis), fig in zip(owners, figures):
        peak[k, vis] = np.fmax(peak[k, vis], fig[0])
    pd_i, pd_e, _ = cell_figures.held_pd(scenario, spans, peak, los)
    per_radar = np.where(np.isfinite(peak), pd_i if kind is PdKind.IDEAL else np.maximum(pd_i, pd_e), 0.0)
    return tuple(float(detection.combine(p)) for p in per_radar)
