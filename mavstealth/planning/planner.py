"""Orchestration: scenario -> grid -> threat spans -> cell costs -> ant colony (+ Dijkstra) -> plans.

:func:`plan_scenario` plans the swarm twice on the same grid, the same eq. (15) and the same
ant colony settings: *stealth* (one synthesized formation per cell, cell Pd from its worst-case
RCS toward each radar) and *baseline* (the incoherent swarm, the paper's "non-stealth"). Each
run also solves the problem exactly with Dijkstra and reports the colony's optimality gap.
The plan flies the cheaper of the two paths (the optimum whenever the colony misses it), or
the colony's with ``planner.path = "colony"`` (the paper's planner, for reproduction); each plan
says which (``metrics.flown_path``) and reports both paths' cost, length and max Pd.

Everything a user can get wrong is checked by :func:`validate` before any synthesis starts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from mavstealth.planning import colony, cost_map, dijkstra
from mavstealth.physics import cell_figures, detection, precision, scattering
from mavstealth.planning.cost_map import CellMap, CellMapCache, CellStatus, ParallelMap, SynthesisSettings
from mavstealth.model.errors import PlanningError, ScenarioError
from mavstealth.physics.formation import FormationSpec
from mavstealth.planning.grid import GraphCost, Grid, cell_of_point, cells_along, grid_from_scenario
from mavstealth.model.plan import (CostWeights, ErrorBudget, GridShape, PathSource, PdKind, Plan,
                                   PlanMetrics, PlanMode, PlannedCell, RadarPd)
from mavstealth.model.scenario import PathChoice, PlanRcs, Scenario
from mavstealth.physics.threat import ThreatMap, threat_map

STEALTH = PlanMode.STEALTH
BASELINE = PlanMode.BASELINE

# The paper's figures (Table 1 and Table 2; straight line from (0, 0) to (200, 200) km).
PAPER_STRAIGHT_LINE_KM = 282.8

ProgressFn = Callable[[str, int, int], None]  # (stage, done, total)


#: The colony's path counts as the optimum's equal within this relative eq. (15) cost: the two
#: searches sum the same cell terms in different orders (a few ulps of the ~10-100 cost).
SAME_COST_REL = 1e-12


@dataclass(frozen=True)
class Search:
    """The colony's path, the exact optimum, the gap between their eq. (15) costs and which flies."""

    path: np.ndarray
    cost: float
    optimum_path: np.ndarray
    optimum_cost: float
    history: np.ndarray
    aco_seconds: float
    dijkstra_seconds: float
    flown: PathSource = PathSource.COLONY

    @property
    def gap(self) -> float:
        """``(C_aco - C_opt) / C_opt`` (>= 0)."""
        return self.cost / self.optimum_cost - 1.0

    @property
    def flown_path(self) -> np.ndarray:
        """The node ids of the path the plan flies."""
        return self.optimum_path if self.flown is PathSource.OPTIMUM else self.path

    def choose(self, choice: PathChoice) -> "Search":
        """``BEST``: the optimum's path when the colony's costs more (by more than
        :data:`SAME_COST_REL`), else the colony's; ``COLONY``: always the colony's."""
        missed = self.cost > self.optimum_cost * (1.0 + SAME_COST_REL)
        flown = PathSource.OPTIMUM if choice is PathChoice.BEST and missed else PathSource.COLONY
        return replace(self, flown=flown)


@dataclass(frozen=True)
class PlanOutcome:
    """Both plans and what they were made from."""

    scenario: Scenario
    stealth: Plan
    baseline: Plan
    grid: Grid
    threat: ThreatMap
    cell_map: CellMap
    searches: dict[str, Search]
    seconds: dict[str, float] = field(default_factory=dict)


# ---- bad input -----------------------------------------------------------------------------------


def validate(scenario: Scenario) -> Grid:
    """Check everything that would make planning fail, before any long work; return the grid.

    Raises :class:`~mavstealth.model.errors.ScenarioError` naming the field (weights, cell size,
    start/goal outside the region, a radar in the start or goal cell) or
    :class:`~mavstealth.model.errors.PlanningError` when the goal cell cannot be reached.
    """
    src = scenario.source
    reg = scenario.region
    p = scenario.planner
    for name, value in (("planner.alpha", p.alpha), ("planner.beta", p.beta)):
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(name, value, "must be > 0 (eq. 15 weights)", src)
    if abs(p.alpha + p.beta - 1.0) > 1e-9:
        raise ScenarioError("planner.beta", p.beta, f"alpha + beta must equal 1 (eq. 15); alpha = {p.alpha:g}", src)
    if scenario.length_unit_km <= 0:
        raise ScenarioError("planner.length_unit_km", scenario.length_unit_km, "must be > 0", src)
    if not reg.cell_size_km > 0:
        raise ScenarioError("region.cell_size_km", reg.cell_size_km, "must be > 0", src)
    if reg.cell_size_km > min(reg.width_km, reg.height_km):
        raise ScenarioError(
            "region.cell_size_km", reg.cell_size_km,
            f"must not exceed the region ({reg.width_km:g} km x {reg.height_km:g} km)", src,
        )
    for name, pt in (("start", scenario.start), ("goal", scenario.goal)):
        if not 0 <= pt.x_km <= reg.width_km:
            raise ScenarioError(f"{name}.x_km", pt.x_km, f"must lie in the region [0, {reg.width_km:g}] km", src)
        if not 0 <= pt.y_km <= reg.height_km:
            raise ScenarioError(f"{name}.y_km", pt.y_km, f"must lie in the region [0, {reg.height_km:g}] km", src)
    grid = grid_from_scenario(scenario)
    if grid.start == grid.goal:
        raise ScenarioError("goal", (scenario.goal.x_km, scenario.goal.y_km), "must lie in another grid cell than start", src)
    nx, ny = cells_along(reg.width_km, reg.cell_size_km), cells_along(reg.height_km, reg.cell_size_km)
    for i, radar in enumerate(scenario.radars):
        cell = cell_of_point(radar.x_km, radar.y_km, reg.cell_size_km, nx, ny)
        inside = 0 <= radar.x_km <= reg.width_km and 0 <= radar.y_km <= reg.height_km
        for name, where in (("start", grid.start), ("goal", grid.goal)):
            if inside and cell == where:
                raise ScenarioError(
                    f"radars[{i}]", (radar.x_km, radar.y_km),
                    f"must not lie inside the {name} cell {where} (radar sites are never entered)", src,
                )
    if not grid.reachable()[grid.goal_node]:
        raise PlanningError(
            f"{src + ': ' if src else ''}goal = ({scenario.goal.x_km:g}, {scenario.goal.y_km:g}) km cannot be "
            f"reached from start: the cells of radar sites (blocked) cut it off; move a radar or the goal"
        )
    return grid


# ---- planning ------------------------------------------------------------------------------------


def plan_scenario(
    scenario: Scenario,
    *,
    settings: SynthesisSettings = SynthesisSettings(),
    cache: CellMapCache | None = None,
    parallel_map: ParallelMap | None = None,
    seed: int | None = None,
    colony_params: colony.ColonyParams | None = None,
    progress: ProgressFn | None = None,
    full_map: bool = False,
) -> PlanOutcome:
    """Plan the stealth and the baseline trajectory of a scenario.

    Parameters
    ----------
    settings : SynthesisSettings
        How the formation map is built (:mod:`mavstealth.planning.cost_map`).
    cache : CellMapCache, optional
        Where formation maps are kept (e.g. :class:`mavstealth.io.cellmap_cache.DiskCellMapCache`);
        None: no cache.
    parallel_map : ParallelMap, optional
        Runs the map's chunks of cells (e.g. :func:`mavstealth.cli.process_pool.process_map`);
        None: one after the other.
    seed : int, optional
        Ant colony seed (default ``scenario.planner.seed``).
    colony_params : ColonyParams, optional
        Ant colony settings (default from ``scenario.planner``).
    progress : callable(stage, done, total), optional
        Stages ``"formations"``, ``"colony stealth"``, ``"colony baseline"``.
    full_map : bool
        Synthesize every cell where a radar matters; by default only the cells that can lie on
        an optimal path are (exact corridor pruning, :func:`mavstealth.planning.cost_map.build_cell_map`).
    """
    t0 = time.perf_counter()
    grid = validate(scenario)
    threat = threat_map(grid, scenario)
    t_threat = time.perf_counter()
    planned_with = PdKind.EXPECTED if scenario.detection.plan_rcs is PlanRcs.EXPECTED else PdKind.IDEAL
    pruning = None if full_map else cost_map.Pruning(
        planned_with, scenario.planner.alpha, scenario.planner.beta, scenario.length_unit_km)
    cmap = cost_map.build_cell_map(
        scenario, grid, threat, settings, pruning=pruning, cache=cache, parallel_map=parallel_map,
        progress=(lambda d, n: progress("formations", d, n)) if progress else None,
    )
    t_map = time.perf_counter()
    params = colony_params or colony.ColonyParams.from_planner(scenario.planner)
    seed = scenario.planner.seed if seed is None else seed
    searches = {}
    for mode, which in ((STEALTH, planned_with), (BASELINE, PdKind.BASELINE)):
        graph = cost_graph(scenario, grid, cmap.combined(which))
        searches[mode] = search(graph, params, seed,
                                (lambda i, c, m=mode: progress(f"colony {m}", i + 1, params.iterations))
                                if progress else None).choose(scenario.planner.path)
    t_search = time.perf_counter()
    spec = FormationSpec.from_swarm(scenario.swarm)
    default = cost_map.default_formation(spec, scenario.formation.seed)
    seconds = {
        "threat": t_threat - t0,
        "formations": t_map - t_threat,
        "search": t_search - t_map,
        "synthesis_cpu": cmap.synthesis_seconds,
    }
    stealth = build_plan(scenario, grid, threat, cmap, searches[STEALTH], STEALTH, planned_with, default)
    baseline = build_plan(scenario, grid, threat, cmap, searches[BASELINE], BASELINE, PdKind.BASELINE, default)
    seconds["total"] = time.perf_counter() - t0
    stealth, baseline = _cross_reference(stealth, baseline, seconds)
    return PlanOutcome(scenario=scenario, stealth=stealth, baseline=baseline, grid=grid, threat=threat, cell_map=cmap,
                       searches=searches, seconds=seconds)


def cost_graph(scenario: Scenario, grid: Grid, pd_cell: np.ndarray) -> GraphCost:
    """Eq. (15) on the grid with the scenario's weights and length unit."""
    p = scenario.planner
    return GraphCost.build(grid, pd_cell, p.alpha, p.beta, scenario.length_unit_km)


def search(graph: GraphCost, params: colony.ColonyParams, seed: int, progress=None) -> Search:
    """Ant colony (the plan's path) and Dijkstra (the optimum) on the same graph."""
    t0 = time.perf_counter()
    exact = dijkstra.shortest_path(graph)
    t1 = time.perf_counter()
    res = colony.run(graph, params, np.random.default_rng(seed), progress)
    return Search(path=res.path, cost=res.cost, optimum_path=exact.path, optimum_cost=exact.cost,
                  history=res.history, aco_seconds=res.seconds, dijkstra_seconds=t1 - t0)


# ---- metrics and plans ------------------------------------------------------------------------------


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class _PathFigures:
    """Per-cell figures of one mode along a path (first axis: the path's cells)."""

    offsets_m: np.ndarray
    phase_bits: np.ndarray
    peak_rel_db: np.ndarray
    mean_rel_db: np.ndarray
    pd_ideal: np.ndarray
    pd_expected: np.ndarray
    required_tolerance_m: np.ndarray
    synthesized_radars: np.ndarray


def build_plan(scenario, grid, threat, cmap: CellMap, found: Search, mode: PlanMode, planned_with: PdKind,
               default_offsets: np.ndarray) -> Plan:
    """The :class:`Plan` of one mode along the path it flies (``found.flown_path``), with its metrics."""
    path = found.flown_path
    if mode == STEALTH:
        fig = _stealth_path_figures(cmap, path)
    else:
        fig = _baseline_path_figures(scenario, threat, cmap, path, default_offsets)
    pd_b = cmap.pd_baseline[path]
    planned = {"ideal": fig.pd_ideal, "expected": fig.pd_expected, "baseline": pd_b}[planned_with]
    los = float(precision.planning_los_std_m(scenario))
    cells = _planned_cells(scenario, grid, threat, path, fig, pd_b, planned, los,
                           cmap if mode == STEALTH else None, planned_with)
    metrics = _plan_metrics(scenario, grid, cmap, found, mode, planned_with, fig, pd_b, planned, cells, los)
    return Plan(
        scenario_name=scenario.name,
        scenario_toml=scenario.source_text,
        mode=mode,
        cells=tuple(cells),
        metrics=metrics,
        convergence=tuple(float(x) for x in found.history),
    )


def _stealth_path_figures(cmap: CellMap, path) -> _PathFigures:
    """The synthesized formations' figures, read from the cell map."""
    return _PathFigures(
        offsets_m=cmap.offsets_m[path],
        phase_bits=cmap.phase_bits[path],
        peak_rel_db=cmap.peak_rel_db[path],
        mean_rel_db=cmap.mean_rel_db[path],
        pd_ideal=cmap.pd_ideal[path],
        pd_expected=cmap.pd_expected[path],
        required_tolerance_m=cmap.required_tolerance_m[path],
        synthesized_radars=cmap.synthesized_radars[path],
    )


def _baseline_path_figures(scenario, threat, cmap: CellMap, path, default_offsets: np.ndarray) -> _PathFigures:
    """The figures of the baseline swarm's one fixed, unsynthesized formation along the path.

    Its coherent figures are reported next to the incoherent model it was planned with.
    """
    sw = scenario.swarm
    spec = FormationSpec.from_swarm(sw)
    offsets = np.broadcast_to(default_offsets, (len(path),) + default_offsets.shape)
    bits = np.zeros((len(path), sw.uav_count), dtype=np.int8)
    peak_db, mean_db, req = _fixed_formation_figures(scenario, spec, default_offsets, threat, path, cmap)
    rel = np.where(threat.visible[path], 10 ** (np.nan_to_num(peak_db, nan=0.0) / 10), 0.0)
    sigma = sw.uav_count * sw.uav_rcs_m2
    rng_m = threat.range_min_m[path]
    vis = threat.visible[path]
    pd_i = cell_figures.pd_per_radar(scenario, rng_m, sigma * rel, vis)
    el = np.maximum(np.abs(np.nan_to_num(threat.el_min_rad[path])), np.abs(np.nan_to_num(threat.el_max_rad[path])))
    rel_e = cell_figures.expected_rel_los(rel, sw.uav_count, precision.planning_los_std_m(scenario, el), sw.wavelength_m)
    pd_e = cell_figures.pd_per_radar(scenario, rng_m, sigma * rel_e, vis)
    return _PathFigures(
        offsets_m=offsets, phase_bits=bits, peak_rel_db=peak_db, mean_rel_db=mean_db,
        pd_ideal=pd_i, pd_expected=pd_e, required_tolerance_m=req, synthesized_radars=np.zeros_like(vis),
    )


def _planned_cells(scenario, grid, threat, path, fig: _PathFigures, pd_b: np.ndarray, planned: np.ndarray,
                   los: float, cmap: CellMap | None = None, planned_with: PdKind = PdKind.EXPECTED
                   ) -> list[PlannedCell]:
    """One :class:`PlannedCell` per cell of the path; ``los`` is the planning LOS std (m); ``cmap``
    (the stealth plan's) says which cells fall back to the incoherent swarm, and why."""
    centers = grid.centers_km()
    sw = scenario.swarm
    flight_tol = precision.flight_tolerance_m(fig.required_tolerance_m, scenario)
    margin_az_deg, margin_el_deg = threat.margins_deg()
    peak_i, peak_e = radar_peak_db(scenario, threat, path, fig.peak_rel_db)
    cells = []
    for j, node in enumerate(path):
        ix, iy = grid.cell(int(node))
        vis = threat.visible[node]
        mean_db, peak_db = fig.mean_rel_db[j], fig.peak_rel_db[j]
        worst_mean = float(np.nanmax(mean_db)) if vis.any() and np.isfinite(mean_db).any() else 0.0
        worst_peak = float(np.nanmax(peak_db)) if vis.any() and np.isfinite(peak_db).any() else 0.0
        expected_mean = 10 * math.log10(float(cell_figures.expected_rel_los(
            10 ** (worst_mean / 10), sw.uav_count, los, sw.wavelength_m)))
        expected_peak = 10 * math.log10(float(cell_figures.expected_rel_los(
            10 ** (worst_peak / 10), sw.uav_count, los, sw.wavelength_m)))
        cells.append(PlannedCell(
            ix=int(ix), iy=int(iy),
            center_m=(float(centers[node, 0] * 1e3), float(centers[node, 1] * 1e3)),
            offsets_m=fig.offsets_m[j], phase_bits=fig.phase_bits[j],
            pd_stealth=float(detection.combine(fig.pd_ideal[j])),
            pd_stealth_expected=float(detection.combine(fig.pd_expected[j])),
            pd_baseline=float(detection.combine(pd_b[j])),
            pd_per_radar=tuple(float(x) for x in planned[j]),
            suppression_db=worst_mean,
            expected_suppression_db=expected_mean,
            required_tolerance_m=float(fig.required_tolerance_m[j]),
            radars=tuple(int(r) for r in np.flatnonzero(fig.synthesized_radars[j])),
            peak_suppression_db=worst_peak,
            expected_peak_suppression_db=expected_peak,
            required_flight_tolerance_m=float(flight_tol[j]),
            margin_az_deg=float(margin_az_deg[node]),
            margin_el_deg=float(margin_el_deg[node]),
            peak_db_per_radar=tuple(float(x) for x in peak_i[j]),
            expected_peak_db_per_radar=tuple(float(x) for x in peak_e[j]),
            fallback=fallback_reason(scenario, cmap, int(node), str(planned_with)) if cmap is not None else "",
        ))
    return cells


def fallback_reason(scenario, cmap: CellMap, node: int, planned_kind: str) -> str:
    """Why cell ``node`` is costed as the incoherent swarm ("" when as its formation): the radar
    toward which the formation's worst |AF|^2/N is highest, by how much, and both Pd."""
    if not np.isfinite(cmap.fallback_pd[node]):
        return ""
    peak = cmap.fallback_peak_db[node]
    r = int(np.nanargmax(np.where(np.isfinite(peak), peak, -np.inf)))
    return (f"the formation is seen {peak[r]:+.1f} dB over the incoherent swarm toward "
            f"{scenario.radars[r].name} (Pd {cmap.fallback_pd[node]:.3g} {planned_kind} against "
            f"{float(detection.combine(cmap.pd_baseline[node])):.3g} incoherent): costed as the incoherent swarm")


def radar_peak_db(scenario, threat, path, peak_rel_db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per path cell and radar (P, R), the worst ``|AF|^2/N`` (dB) the cell's Pd is taken from, ideal
    and expected under the total positioning error (LOS std at the radar's elevation, as
    :func:`mavstealth.physics.cell_figures.held_pd`'s callers take it); nan where the radar does not
    see the cell. A visible radar without a figure (a saturated cell) counts as the incoherent swarm
    (0 dB), as in the cost."""
    vis = threat.visible[path]
    ideal = np.where(vis, np.nan_to_num(peak_rel_db, nan=0.0), np.nan)
    el = np.maximum(np.abs(np.nan_to_num(threat.el_min_rad[path])), np.abs(np.nan_to_num(threat.el_max_rad[path])))
    sw = scenario.swarm
    rel_e = cell_figures.expected_rel_los(10 ** (np.nan_to_num(ideal, nan=0.0) / 10), sw.uav_count,
                                      precision.planning_los_std_m(scenario, el), sw.wavelength_m)
    expected = np.where(vis, 10 * np.log10(np.maximum(rel_e, 1e-30)), np.nan)
    return ideal, expected


def _plan_metrics(scenario, grid, cmap: CellMap, found: Search, mode: PlanMode, planned_with: PdKind,
                  fig: _PathFigures, pd_b: np.ndarray, planned: np.ndarray, cells: list[PlannedCell],
                  los: float) -> PlanMetrics:
    """The path's :class:`PlanMetrics`; ``los`` is the planning LOS std (m)."""
    path = found.flown_path
    sw = scenario.swarm
    names = [r.name for r in scenario.radars]
    cell_pd = {k: detection.combine(v, axis=1)
               for k, v in (("ideal", fig.pd_ideal), ("expected", fig.pd_expected), ("baseline", pd_b))}
    figures = cell_figures.path_pd_figures(cell_pd[planned_with])
    start = np.array([scenario.start.x_km, scenario.start.y_km])
    goal = np.array([scenario.goal.x_km, scenario.goal.y_km])
    statuses = cmap.status[path]
    return PlanMetrics(
        mode=mode,
        planned_with=planned_with,
        length_km=grid.path_length_km(path),
        straight_line_km=float(np.hypot(*(goal - start))),
        cells=int(len(path)),
        max_pd=figures.max_pd,
        mean_pd=figures.mean_pd,
        cumulative_pd=figures.cumulative_pd,
        pd={k: cell_figures.path_pd_figures(v) for k, v in cell_pd.items()},
        pd_per_radar={
            names[r]: RadarPd(float(planned[:, r].max()), float(detection.combine(planned[:, r])))
            for r in range(len(names))
        },
        cost=found.cost,
        optimum_cost=found.optimum_cost,
        aco_gap=found.gap,
        optimum_length_km=grid.path_length_km(found.optimum_path),
        optimum_max_pd=float(cmap.combined(planned_with)[found.optimum_path].max()),
        flown_path=found.flown,
        colony_length_km=grid.path_length_km(found.path),
        colony_max_pd=float(cmap.combined(planned_with)[found.path].max()),
        aco_seconds=found.aco_seconds,
        dijkstra_seconds=found.dijkstra_seconds,
        weights=CostWeights(scenario.planner.alpha, scenario.planner.beta, scenario.length_unit_km),
        grid=GridShape(grid.nx, grid.ny, grid.cell_size_km),
        cell_status_on_path={s.name.lower(): int((statuses == s).sum()) for s in CellStatus},
        worst_peak_suppression_db=max(c.peak_suppression_db for c in cells),
        tightest_required_tolerance_m=(_finite(float(np.nanmin(fig.required_tolerance_m)))
                                       if mode == STEALTH else None),
        tolerance_m=sw.tolerance_m,
        error_budget=ErrorBudget(
            tolerance_m=sw.tolerance_m,
            tolerance_los_std_m=float(scattering.los_std_from_tolerance(sw.tolerance_m)),
            encoding_los_std_m=float(precision.encoding_los_std_m(scenario.origin.lat_deg)),
            total_los_std_m=los,
        ),
    )


def _fixed_formation_figures(scenario, spec, offsets, threat: ThreatMap, path, cmap: CellMap):
    r = threat.shape[1]
    peak = np.full((len(path), r), np.nan)
    mean = np.full((len(path), r), np.nan)
    req = np.full(len(path), np.inf)
    bits = np.zeros(spec.uav_count, dtype=np.int8)
    for j, node in enumerate(path):
        vis = np.flatnonzero(threat.visible[node])
        if not vis.size or cmap.status[node] == CellStatus.SATURATED:
            continue
        sectors, groups = cell_figures.cell_sectors(threat, int(node), vis)
        p, m, _, _, tol = cell_figures.sector_figures(spec, offsets, bits, sectors, SynthesisSettings().evaluate_oversample,
                                                  los_std_m=float(precision.planning_los_std_m(scenario)), groups=groups)
        peak[j, vis] = p
        mean[j, vis] = m
        req[j] = tol
    return peak, mean, req


def _cross_reference(stealth: Plan, baseline: Plan, seconds: dict[str, float]) -> tuple[Plan, Plan]:
    """Each plan's metrics carry a short summary of the other mode and the timings."""
    out = []
    for plan, other in ((stealth, baseline), (baseline, stealth)):
        metrics = replace(plan.metrics, other=other.metrics.summary(), seconds=dict(seconds))
        out.append(replace(plan, metrics=metrics))
    return out[0], out[1]
