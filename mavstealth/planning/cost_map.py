"""Detection cost of every grid cell: the formation map (stealth) and the incoherent swarm (baseline).

Stealth (paper section 4.1-4.2): each cell gets its own formation, synthesized against the
sectors (:mod:`mavstealth.physics.threat`) of the radars that matter there. Its RCS toward a radar is
taken in the WORST direction of that radar's span, at the cell's closest range, and turned
into Pd with eq. (6) and the scenario's Pd model; radars combine as ``1 - prod(1 - P_r)``. The
worst direction is a bound over the span from a dense evaluation with local peak refinement
(:func:`mavstealth.physics.formation.sector_bounds`, ``settings.evaluate_oversample``), never
the optimizer's own samples: a synthesized formation puts its nulls on those. The sectors are
the threat spans padded for what is not known exactly (:mod:`mavstealth.physics.threat`,
"Robust sectors"); with ground reflection a radar has one sector per elevation band (direct,
mixed, image: :func:`mavstealth.physics.cell_figures.radar_sectors`), all synthesized against, and its figure is the worst band's.
``plan_rcs = "expected"`` (the default) uses the expected RCS under the total positioning
error instead, ``E|AF|^2 = q |AF_0|^2 + N (1 - q)``, ``q = exp(-(2k s)^2)``, with the LOS std
``s`` of the tolerance ball (``tolerance / sqrt(5)``, docs/design.md section 3) and of the
waypoint encoding (:func:`mavstealth.physics.precision.planning_los_std_m`) together; both figures
are always computed.

Baseline (the paper's "non-stealth"): every UAV a constant RCS, the swarm incoherent,
``sigma = N sigma_e``, seen at the cell's closest range.

Formations that hurt (issue 21): where no formation the map has for a cell (synthesized or
default) is seen less than the incoherent swarm there (its planned Pd above the incoherent
swarm's by more than :data:`FALLBACK_MIN_PD_EXCESS`; wide threat sectors close to a radar, where
a formation's worst direction over the sector is +4..+8 dB over ``N sigma_e``), the cell falls
back to the incoherent swarm's cost: costed as the baseline is (``N sigma_e``, status
:attr:`CellStatus.INCOHERENT_BETTER`), so the search never prices a cell above a plain swarm.
It keeps the map's formation and its figures (``peak_rel_db``; no fixed layout flies the
incoherent figure, the mean of ``|AF|^2`` over geometry); ``fallback_pd`` / ``fallback_peak_db``
keep the formation's own Pd and peaks (the plan says where and why; the missions price the
cell's held segment as flown). The lazy pruning searches the map with the fallback applied, so
it stays exact.

Work avoided, in this order:

* blocked cells (radar sites) and cells no radar sees (beyond ``planner.threat_range_km``)
  are not synthesized;
* a radar is *relevant* in a cell when even a swarm ``relevance_margin_db`` brighter than the
  incoherent one would reach ``pd_negligible`` there; cells without a relevant radar, and cells
  so close to a radar that even ``best_suppression_db`` leaves Pd at 1, keep the map's default
  formation (formation cannot change their Pd). Every cell is still *evaluated* against every
  radar that sees it, so its reported Pd is the formation's true one;
* cells whose relevant sectors, rounded outward to ``quantum_deg``, repeat an earlier cell's are
  not resynthesized (the formation is reused and evaluated on the exact sectors);
* synthesis runs in chunks of ``rows_per_chunk`` grid rows, visited as a serpentine, through
  the caller's ``parallel_map`` (a process pool, see :mod:`mavstealth.cli.process_pool`); inside a chunk each cell starts from the previous cell's
  formation, its neighbour (warm start, one short descent), and only the chunk's first
  synthesized cell gets a multistart;
* with :class:`Pruning`, only cells that can lie on an optimal path are synthesized at all
  (an exact lazy shortest-path bound, see :func:`build_cell_map`); the others keep the default
  formation, evaluated;
* the whole map is kept in the caller's :class:`CellMapCache` (on disk:
  :mod:`mavstealth.io.cellmap_cache`) under a key of everything that determines it
  (:class:`MapInputs`); a warm run only recomputes the Pd.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Iterable, Mapping, Protocol, Sequence

import numpy as np

from mavstealth.physics import cell_figures, detection, formation, precision
from mavstealth.physics.formation import FormationSpec, Sector, SynthesisRequest
from mavstealth.planning.grid import Grid
from mavstealth.model.plan import PdKind
from mavstealth.model.scenario import FormationConfig, PlanRcs, Scenario
from mavstealth.physics.threat import ThreatMap


class CellStatus(enum.IntEnum):
    """Why a cell holds the formation it holds."""

    BLOCKED = 0  # a radar site: never entered
    UNSEEN = 1  # no radar within the threat range
    NEGLIGIBLE = 2  # no radar can reach pd_negligible: default formation
    SATURATED = 3  # Pd stays ~1 whatever the formation: default formation
    SYNTHESIZED = 4  # formation synthesized for this cell
    REUSED = 5  # same quantized sectors as an earlier cell: its formation
    PRUNED = 6  # cannot lie on an optimal path whatever its formation: default formation
    DEFAULT_BETTER = 7  # synthesized, but the default formation has the lower Pd there
    INCOHERENT_BETTER = 8  # every formation is seen more than the incoherent swarm: costed as it
    #                       (pruned cells that fall back keep PRUNED; CellMap.fallback_pd marks them all)


#: A cell falls back to the incoherent swarm when its formation's planned Pd exceeds the
#: incoherent swarm's by more than this (absolute; below it both are negligible).
FALLBACK_MIN_PD_EXCESS = 1e-4


@dataclass(frozen=True)
class SynthesisSettings:
    """How the formation map is built (defaults tuned for the 60 s budget of the shipped scenario).

    ``cold_starts`` / ``cold_iterations`` (None: ``scenario.formation.starts`` / ``.iterations``)
    apply to the first synthesized cell of a row; ``warm_iterations`` to the warm-started rest.
    ``oversample`` is the optimizer's sampling; every figure of a cell is measured on the
    sectors at ``evaluate_oversample`` with ``peak_refine`` local maxima per sector polished
    (:func:`mavstealth.physics.formation.sector_bounds`).
    """

    objective: str = formation.Objective.PEAK
    cold_starts: int | None = 1
    cold_iterations: int | None = 100
    warm_iterations: int = 40
    oversample: float = 1.0
    quantum_deg: float = 0.05
    pd_negligible: float = 1e-3
    relevance_margin_db: float = 8.0
    rows_per_chunk: int = 8
    lazy_rounds: int = 60  # pruning: rounds of the lazy search before the corridor bound takes over
    lazy_dilate: bool = True  # pruning: also synthesize the unknown path cells' neighbours each round
    best_suppression_db: float = -30.0
    peak_budget: int = 64
    evaluate_oversample: float = cell_figures.CELL_OVERSAMPLE  # refined: within 0.01 dB of 3x on the shipped map
    peak_refine: int = formation.PEAK_REFINE_STARTS


@dataclass(frozen=True)
class CellMap:
    """Formation and detection figures of every cell (node order; R = number of radars).

    ``peak_rel_db`` / ``mean_rel_db`` (C, R): the cell formation's worst / mean ``|AF|^2/N``
    over each radar's span, dB (nan where the radar does not see the cell). ``pd_*`` (C, R)
    per radar, 0 where it does not see the cell; blocked cells have Pd 1.
    """

    offsets_m: np.ndarray  # (C, N, 3)
    phase_bits: np.ndarray  # (C, N) int8
    status: np.ndarray  # (C,) CellStatus values
    visible: np.ndarray  # (C, R) bool
    synthesized_radars: np.ndarray  # (C, R) bool: the sectors synthesized against
    peak_rel_db: np.ndarray
    mean_rel_db: np.ndarray
    sector_mean_rel_db: np.ndarray  # (C,) mean over all visible sectors
    expected_sector_mean_rel_db: np.ndarray  # (C,) the same under the tolerance
    required_tolerance_m: np.ndarray  # (C,) ball radius keeping it within 1 dB
    pd_ideal: np.ndarray
    pd_expected: np.ndarray
    pd_baseline: np.ndarray
    fallback_peak_db: np.ndarray  # (C, R) the formation's peak_rel_db where costed as the incoherent swarm, else nan
    fallback_pd: np.ndarray  # (C,) the formation's own combined planned Pd there, else nan
    seconds: float  # wall time spent building the map (synthesis + evaluation)
    synthesis_seconds: float  # seconds inside formation.search_formation() summed over cells
    from_cache: bool
    cache_key: str  # the cache's key of the map ("" without a cache)

    def combined(self, which: PdKind | str) -> np.ndarray:
        """Combined Pd (C,) of a :class:`PdKind` (or its value)."""
        pd = {PdKind.IDEAL: self.pd_ideal, PdKind.EXPECTED: self.pd_expected,
              PdKind.BASELINE: self.pd_baseline}[PdKind(which)]
        return detection.combine(pd, axis=1)

    def counts(self) -> dict[str, int]:
        return {s.name.lower(): int((self.status == s).sum()) for s in CellStatus}


# ---- sectors ------------------------------------------------------------------------------------


def sector_of(threat: ThreatMap, c: int, r: int) -> Sector:
    """The formation sector of radar ``r`` as seen from cell ``c`` (exact span)."""
    return Sector(
        float(threat.az_min_rad[c, r]),
        float(threat.az_max_rad[c, r]),
        float(threat.el_min_rad[c, r]),
        float(threat.el_max_rad[c, r]),
    )


def _sector_key(sectors: list[Sector], quantum_rad: float) -> tuple:
    return tuple(sorted(
        (round(s.az_min_rad / quantum_rad), round(s.az_max_rad / quantum_rad),
         round(s.el_min_rad / quantum_rad), round(s.el_max_rad / quantum_rad)) for s in sectors
    ))


# ---- per radar Pd ---------------------------------------------------------------------------------


def baseline_pd(scenario: Scenario, threat: ThreatMap) -> np.ndarray:
    """Baseline Pd (C, R): incoherent swarm ``N sigma_e`` at each cell's closest range."""
    sw = scenario.swarm
    rcs = np.full(threat.shape, sw.uav_count * sw.uav_rcs_m2)
    return cell_figures.pd_per_radar(scenario, threat.range_min_m, rcs, threat.visible)


def default_formation(spec: FormationSpec, seed: int) -> np.ndarray:
    """The formation of cells where formation cannot change Pd: compact random, seeded."""
    return formation.random_formation(spec, np.random.default_rng([seed, 7]), scale=0.5)


# ---- the worker -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _CellJob:
    cell: int
    synth_sectors: tuple[Sector, ...]  # quantized; empty: keep the default formation
    eval_sectors: tuple[Sector, ...]  # exact, every visible radar (empty: nothing to evaluate)
    groups: tuple[int, ...] = ()  # eval sectors per visible radar (empty: one each)


@dataclass(frozen=True)
class _RowJob:
    row: int  # chunk index (rows_per_chunk grid rows, visited as a serpentine)
    cells: tuple[_CellJob, ...]
    spec: FormationSpec
    request: SynthesisRequest  # a chunk's first (cold) cell
    warm_request: SynthesisRequest  # the cells warm-started from the previous one
    seed: int
    evaluation: "_Evaluation"
    default_offsets: np.ndarray = field(repr=False)
    warm: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # start of the first cell


@dataclass(frozen=True)
class _CellOut:
    cell: int
    offsets_m: np.ndarray
    phase_bits: np.ndarray
    synthesized: bool
    peak_rel_db: tuple[float, ...]
    mean_rel_db: tuple[float, ...]
    sector_mean_rel_db: float
    expected_rel_db: float
    required_tolerance_m: float
    synthesis_seconds: float


@dataclass(frozen=True)
class _Evaluation:
    """How a cell's figures are measured: grid density, refined maxima, the planning LOS std."""

    oversample: float
    refine: int
    los_std_m: float


def _evaluate_many(job: _RowJob, found) -> list[_CellOut]:
    """The :class:`_CellOut` of every ``(cell, offsets, bits, synthesized, seconds)`` in ``found``:
    one batched evaluation of the cells that have sectors."""
    ev = job.evaluation
    measured = [f for f in found if f[0].eval_sectors]
    figures = iter(cell_figures.sector_figures_many(job.spec, [(o, b, c.eval_sectors, c.groups) for c, o, b, _, _ in measured],
                                       ev.oversample, refine=ev.refine, los_std_m=ev.los_std_m))
    out = []
    for cell, offsets, bits, synthesized, seconds in found:
        if not cell.eval_sectors:
            out.append(_CellOut(cell.cell, offsets, bits, synthesized, (), (), math.nan, math.nan, math.inf, seconds))
            continue
        peak, mean, overall, expected, req = next(figures)
        out.append(_CellOut(cell.cell, np.asarray(offsets), np.asarray(bits, dtype=np.int8), synthesized, peak, mean,
                            overall, expected, req, seconds))
    return out


def _evaluate(job: _RowJob, cell: _CellJob, offsets, bits, synthesized, seconds) -> _CellOut:
    return _evaluate_many(job, [(cell, offsets, bits, synthesized, seconds)])[0]


def _run_row(job: _RowJob) -> list[_CellOut]:
    """Synthesize a chunk of cells in order, each warm-starting from the last one; then evaluate
    them all at once."""
    rng = np.random.default_rng([job.seed, job.row])
    found = []
    prev: tuple[np.ndarray, np.ndarray] | None = job.warm
    default_bits = np.zeros(job.spec.uav_count, dtype=np.int8)
    for cell in job.cells:
        if not cell.synth_sectors:
            found.append((cell, job.default_offsets, default_bits, False, 0.0))
            continue
        warm = prev is not None
        res = formation.search_formation(
            job.spec, cell.synth_sectors, job.warm_request if warm else job.request, rng=rng,
            warm_start=prev[0] if warm else None, warm_bits=prev[1] if warm else None,
        )
        prev = (res.offsets_m, res.phase_bits)
        found.append((cell, res.offsets_m, res.phase_bits, True, res.seconds))
    return _evaluate_many(job, found)


# ---- the map -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pruning:
    """Synthesize only where a formation can change the optimal path (exact, see :func:`build_cell_map`).

    ``which`` is the stealth Pd the planner costs cells with (``PdKind.IDEAL`` or ``EXPECTED``);
    ``alpha``, ``beta``, ``length_unit_km`` the eq. (15) weights.
    """

    which: PdKind
    alpha: float
    beta: float
    length_unit_km: float


@dataclass(frozen=True, eq=False)
class MapInputs:
    """Everything that decides a formation map: what a :class:`CellMapCache` keys it by.

    ``eval_sectors`` / ``synth_sectors``: per cell, the exact sectors it is evaluated on and
    the quantized ones it is synthesized against; ``reuse``: cell -> the cell whose formation
    it reuses.
    """

    spec: FormationSpec
    formation: FormationConfig
    settings: SynthesisSettings
    pruning: Pruning | None
    eval_sectors: Mapping[int, tuple[Sector, ...]]
    synth_sectors: Mapping[int, tuple[Sector, ...]]
    reuse: Mapping[int, int]


#: The arrays of a map a cache stores: ``offsets`` (C, N, 3), ``bits`` (C, N), ``peak_db`` and
#: ``mean_db`` (C, R), the rest (C,).
CACHED_ARRAYS = ("offsets", "bits", "peak_db", "mean_db", "sector_mean", "expected_mean", "required_tolerance",
                 "synthesis_seconds", "status")


class CellMapCache(Protocol):
    """A store of built formation maps (:class:`mavstealth.io.cellmap_cache.DiskCellMapCache`)."""

    def key(self, inputs: MapInputs) -> str:
        """The key of the map ``inputs`` decide."""
        ...

    def get(self, key: str) -> Mapping[str, np.ndarray] | None:
        """The :data:`CACHED_ARRAYS` stored under ``key``, or None (a miss, or unreadable)."""
        ...

    def put(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        """Store a map's :data:`CACHED_ARRAYS` (failures are the cache's to swallow)."""
        ...


ParallelMap = Callable[[Callable, Sequence], Iterable]
"""``parallel_map(fn, jobs)`` yields ``fn(job)`` for every job, in any order (as they finish);
``fn`` and the jobs are picklable. The caller creates it (:func:`mavstealth.cli.process_pool.process_map`)."""


def build_cell_map(
    scenario: Scenario,
    grid: Grid,
    threat: ThreatMap,
    settings: SynthesisSettings = SynthesisSettings(),
    *,
    pruning: Pruning | None = None,
    cache: CellMapCache | None = None,
    parallel_map: ParallelMap | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> CellMap:
    """Formation and Pd of every cell (see the module docstring for what is skipped).

    Every cell a radar sees is first evaluated with the map's default formation. Without
    ``pruning`` every relevant cell is then synthesized. With ``pruning`` (exact, a lazy
    shortest-path search): every candidate cell not yet synthesized is given Pd 0 (no formation
    does better), the optimum of that optimistic map is found, its unknown cells and their
    candidate neighbours are synthesized, and so on until the optimum crosses known cells only;
    it is then the optimum of the fully synthesized map. After ``settings.lazy_rounds`` rounds
    the corridor bound finishes instead (cells with ``f_LB(c) <= C_UB``, see :func:`_corridor`).
    Cells left out keep the default formation, evaluated: their reported Pd is true. Every cell
    flies whichever of its synthesized and the default formation has the lower planned Pd.

    Parameters
    ----------
    pruning : Pruning, optional
        Enables the lazy pruning above.
    cache : CellMapCache, optional
        Where built maps are kept (None: no cache).
    parallel_map : ParallelMap, optional
        Runs the chunks of cells, e.g. over a process pool (None: one after the other, here).
    progress : callable(done, total), optional
        Called as chunks finish (the total grows with every lazy pruning round).
    """
    t0 = time.perf_counter()
    spec = FormationSpec.from_swarm(scenario.swarm)
    blocked = grid.blocked.reshape(-1)
    base = baseline_pd(scenario, threat)
    relevant, saturated = _relevance(scenario, threat, settings, blocked)
    status = _initial_status(threat, saturated, blocked)
    eval_sectors, eval_groups, synth_sectors, reuse = _map_sectors(threat, status, relevant,
                                                                   math.radians(settings.quantum_deg))
    inputs = MapInputs(spec, scenario.formation, settings, pruning, eval_sectors, synth_sectors, reuse)
    cached, cache_key, from_cache = _cached_or_built(
        inputs, scenario, grid, threat, status, blocked, eval_groups, cache=cache, parallel_map=parallel_map,
        progress=progress)
    return _cell_map(scenario, threat, cached, relevant, base, blocked, t0=t0, from_cache=from_cache,
                     cache_key=cache_key)


def _relevance(scenario: Scenario, threat: ThreatMap, settings: SynthesisSettings,
               blocked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which radars matter where (cheap, vectorized): relevance (C, R) and saturation (C,) tests."""
    sw = scenario.swarm
    sigma = sw.uav_count * sw.uav_rcs_m2
    bright = np.full(threat.shape, sigma * 10 ** (settings.relevance_margin_db / 10))
    relevant = cell_figures.pd_per_radar(scenario, threat.range_min_m, bright, threat.visible) >= settings.pd_negligible
    dim = np.full(threat.shape, sigma * 10 ** (settings.best_suppression_db / 10))
    saturated = (cell_figures.pd_per_radar(scenario, threat.range_min_m, dim, threat.visible) >= 1.0 - 1e-9).any(axis=1)
    relevant &= ~blocked[:, None] & ~saturated[:, None]
    return relevant, saturated


def _initial_status(threat: ThreatMap, saturated: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """Every cell's :class:`CellStatus` before any synthesis (C,) int8."""
    status = np.full(threat.shape[0], int(CellStatus.NEGLIGIBLE), dtype=np.int8)
    status[~threat.visible.any(axis=1)] = CellStatus.UNSEEN
    status[saturated] = CellStatus.SATURATED
    status[blocked] = CellStatus.BLOCKED
    return status


def _map_sectors(threat: ThreatMap, status: np.ndarray, relevant: np.ndarray, quantum: float):
    """Per cell: the sectors it is evaluated on, their grouping per visible radar, and the quantized
    sectors it is synthesized against, or the cell whose identical sectors it reuses.

    Returns ``(eval_sectors, eval_groups, synth_sectors, reuse)``; ``quantum`` in radians.
    """
    eval_sectors: dict[int, tuple[Sector, ...]] = {}
    eval_groups: dict[int, tuple[int, ...]] = {}  # sectors per visible radar (ground reflection: several)
    synth_sectors: dict[int, tuple[Sector, ...]] = {}
    owner: dict[tuple, int] = {}
    reuse: dict[int, int] = {}
    for c in range(threat.shape[0]):
        if status[c] in (CellStatus.BLOCKED, CellStatus.SATURATED):
            continue  # a saturated cell is detected whatever it flies: not worth sampling
        vis = np.flatnonzero(threat.visible[c])
        eval_sectors[c], eval_groups[c] = cell_figures.cell_sectors(threat, c, vis)
        rel = np.flatnonzero(relevant[c])
        if rel.size:
            synth = tuple(precision.quantized_sector(x, quantum) for x in cell_figures.cell_sectors(threat, c, rel)[0])
            key = _sector_key(list(synth), quantum)
            if key in owner:
                reuse[c] = owner[key]
            else:
                owner[key] = c
                synth_sectors[c] = synth
    return eval_sectors, eval_groups, synth_sectors, reuse


def _cached_or_built(inputs: MapInputs, scenario: Scenario, grid: Grid, threat: ThreatMap, status: np.ndarray,
                     blocked: np.ndarray, eval_groups, *, cache: CellMapCache | None,
                     parallel_map: ParallelMap | None, progress) -> tuple[Mapping[str, np.ndarray], str, bool]:
    """The map's arrays from ``cache``, or built (and then stored): ``(arrays, cache_key, from_cache)``."""
    n_cells, n_radars = threat.shape
    spec, fc, settings = inputs.spec, inputs.formation, inputs.settings
    cache_key = ""
    cached = None
    if cache is not None:
        cache_key = cache.key(inputs)
        cached = _fitting(cache.get(cache_key), n_cells, n_radars, scenario.swarm.uav_count)
    from_cache = cached is not None
    if cached is None:
        default = default_formation(spec, fc.seed)
        runner = _Runner(scenario, spec, fc, settings, default, grid.nx, progress)
        runner.parallel_map = parallel_map
        runner.groups = eval_groups
        cached = _build_arrays(runner, scenario, grid, threat, inputs.pruning, settings, inputs.eval_sectors,
                               inputs.synth_sectors, inputs.reuse, status, spec, default, blocked)
        if cache is not None:
            cache.put(cache_key, {k: v for k, v in cached.items() if k in CACHED_ARRAYS})
    return cached, cache_key, from_cache


def _cell_map(scenario: Scenario, threat: ThreatMap, cached: Mapping[str, np.ndarray], relevant: np.ndarray,
              base: np.ndarray, blocked: np.ndarray, *, t0: float, from_cache: bool, cache_key: str) -> CellMap:
    """The :class:`CellMap` of the built (or cached) arrays; ``base`` is changed (blocked cells: Pd 1)."""
    status = cached["status"].astype(np.int8)
    offsets, bits, peak_db, mean_db, sector_mean, expected_mean, req_tol, synth_s = (
        cached[k] for k in ("offsets", "bits", "peak_db", "mean_db", "sector_mean", "expected_mean",
                            "required_tolerance", "synthesis_seconds")
    )
    pd_i, pd_e, _ = cell_figures.held_pd(scenario, threat, peak_db)
    for pd in (pd_i, pd_e, base):
        pd[blocked] = 1.0
    # formations that hurt: the incoherent swarm where every formation is seen more (module docstring)
    which = PdKind.EXPECTED if scenario.detection.plan_rcs is PlanRcs.EXPECTED else PdKind.IDEAL
    formation_pd = detection.combine(pd_e if which is PdKind.EXPECTED else pd_i, axis=1)
    fall = hurts(formation_pd, detection.combine(base, axis=1)) & ~blocked
    fallback_peak_db = np.full_like(peak_db, np.nan)
    fallback_pd = np.full(len(status), np.nan)
    if fall.any():
        fallback_peak_db[fall] = peak_db[fall]
        fallback_pd[fall] = formation_pd[fall]
        # the cell keeps the map's formation (no fixed layout flies the incoherent figure, the mean of
        # |AF|^2 over geometry: the default one was seen 0.51 as encoded at 3 GHz where the formation
        # was 0.005) and is costed as the incoherent swarm; the missions price it as flown
        pd_i[fall] = pd_e[fall] = base[fall]
        # (a pruned cell keeps its status: it was never synthesized, and lies on no optimal path)
        status[fall & (status != CellStatus.PRUNED)] = CellStatus.INCOHERENT_BETTER
    synthesized_radars = relevant & np.isin(status, (CellStatus.SYNTHESIZED, CellStatus.REUSED))[:, None]
    return CellMap(
        offsets_m=offsets, phase_bits=bits, status=status, visible=threat.visible,
        synthesized_radars=synthesized_radars, peak_rel_db=peak_db, mean_rel_db=mean_db,
        sector_mean_rel_db=sector_mean, expected_sector_mean_rel_db=expected_mean,
        required_tolerance_m=req_tol, pd_ideal=pd_i, pd_expected=pd_e, pd_baseline=base,
        fallback_peak_db=fallback_peak_db, fallback_pd=fallback_pd,
        seconds=time.perf_counter() - t0, synthesis_seconds=float(np.nansum(synth_s)),
        from_cache=from_cache, cache_key=cache_key,
    )


def _build_arrays(runner, scenario, grid, threat, pruning, settings, eval_sectors, synth_sectors, reuse, status,
                  spec, default, blocked) -> dict[str, np.ndarray]:
    """Evaluate the default formation everywhere, synthesize (all candidates, or lazily), merge."""
    n_cells, n_radars = threat.shape
    # 1. the default formation everywhere a radar looks
    default_out = runner.run({c: _CellJob(c, (), ev) for c, ev in eval_sectors.items()})
    arrays = _assemble(default_out, threat.visible, n_cells, n_radars, spec, default)
    default_pd = _planned_pd(scenario, threat, arrays["peak_db"], pruning.which if pruning else PdKind.IDEAL)
    incoherent_pd = detection.combine(baseline_pd(scenario, threat), axis=1)
    incoherent_pd[blocked] = 1.0
    synthesized: dict[int, _CellOut] = {}

    def synthesize(cells) -> None:
        cells = {reuse.get(c, c) for c in cells}  # a reused cell needs its owner
        todo = {c: _CellJob(c, synth_sectors[c], eval_sectors[c]) for c in sorted(cells)
                if c in synth_sectors and c not in synthesized}
        synthesized.update(runner.run(todo))
        for c, o in reuse.items():  # same quantized sectors: the owner's formation, own sectors
            if o in synthesized and c not in synthesized:
                src = synthesized[o]
                synthesized[c] = runner.evaluate(_CellJob(c, (), eval_sectors[c]), src.offsets_m, src.phase_bits)

    candidates = set(synth_sectors) | set(reuse)
    if pruning is None:
        synthesize(sorted(candidates))
    else:
        # Lazy shortest path: give every candidate not yet synthesized Pd 0 (no formation
        # does better), find the optimum, synthesize its unknown cells (and their candidate
        # neighbours), repeat. When the optimum crosses known cells only, it is the optimum
        # of the fully synthesized map.
        from mavstealth.planning.grid import GraphCost
        from mavstealth.planning.dijkstra import shortest_path

        unknown_mask = np.zeros(n_cells, dtype=bool)
        unknown_mask[list(candidates)] = True
        nbr, _ = grid.neighbours()
        for _ in range(settings.lazy_rounds):
            current = _merge(arrays, synthesized, threat, scenario, pruning.which, default_pd, incoherent_pd)
            unknown_mask[list(synthesized)] = False
            lb = np.where(unknown_mask, 0.0, current["pd_planned"])
            lb[blocked] = 1.0
            path = shortest_path(GraphCost.build(grid, lb, pruning.alpha, pruning.beta,
                                                 pruning.length_unit_km)).path
            open_cells = path[unknown_mask[path]]
            if open_cells.size == 0:
                break
            batch = set(open_cells.tolist())
            if settings.lazy_dilate:
                around = nbr[open_cells]
                batch |= set(around[around >= 0].tolist())
            synthesize(candidates & batch)
        else:
            # Out of rounds: the corridor bound finishes the job (still exact).
            current = _merge(arrays, synthesized, threat, scenario, pruning.which, default_pd, incoherent_pd)
            unknown_mask[list(synthesized)] = False
            lb = np.where(unknown_mask, 0.0, current["pd_planned"])
            lb[blocked] = 1.0
            synthesize(candidates & _corridor(grid, pruning, current["pd_planned"], lb))
    arrays = _merge(arrays, synthesized, threat, scenario, pruning.which if pruning else PdKind.IDEAL, default_pd)
    for c in synthesized:
        status[c] = CellStatus.REUSED if c in reuse else CellStatus.SYNTHESIZED
        if arrays["chose_default"][c]:
            status[c] = CellStatus.DEFAULT_BETTER
    for c in candidates - set(synthesized):
        status[c] = CellStatus.PRUNED
    arrays["status"] = status
    return arrays


def _planned_pd(scenario, threat, peak_db, which: PdKind, cells=None) -> np.ndarray:
    """Combined planned Pd of the cells (all, or the subset ``cells`` that ``peak_db`` rows hold)."""
    if cells is not None:
        threat = cell_figures.CellRows.of(threat, cells)
    pd_i, pd_e, _ = cell_figures.held_pd(scenario, threat, peak_db)
    return detection.combine(pd_i if which == PdKind.IDEAL else pd_e, axis=1)


def _merge(default_arrays, synthesized: dict[int, "_CellOut"], threat, scenario, which, default_pd,
           incoherent_pd: np.ndarray | None = None):
    """The default map with each synthesized cell's formation where it has the lower planned Pd;
    ``pd_planned`` is the lower of that and ``incoherent_pd`` (the fallback, see the module
    docstring) when given."""
    out = {k: v.copy() for k, v in default_arrays.items()}
    n_cells = threat.shape[0]
    out["chose_default"] = np.zeros(n_cells, dtype=bool)
    if synthesized:
        cand = {k: v.copy() for k, v in default_arrays.items()}
        _write(cand, synthesized, threat.visible)
        cells = np.array(sorted(synthesized))
        cand_pd = _planned_pd(scenario, threat, cand["peak_db"][cells], which, cells)
        take = cand_pd <= default_pd[cells]
        chosen = cells[take]
        for k in _FIGURE_KEYS:
            out[k][chosen] = cand[k][chosen]
        out["synthesis_seconds"][cells] = cand["synthesis_seconds"][cells]
        out["chose_default"][cells[~take]] = True
    out["pd_planned"] = _planned_pd(scenario, threat, out["peak_db"], which)
    if incoherent_pd is not None:
        out["pd_planned"] = np.where(hurts(out["pd_planned"], incoherent_pd), incoherent_pd, out["pd_planned"])
    return out


def hurts(formation_pd: np.ndarray, incoherent_pd: np.ndarray) -> np.ndarray:
    """Where a formation's combined Pd exceeds the incoherent swarm's by more than
    :data:`FALLBACK_MIN_PD_EXCESS` (the cells that fall back to the incoherent swarm)."""
    return np.asarray(formation_pd) > np.asarray(incoherent_pd) + FALLBACK_MIN_PD_EXCESS


def _corridor(grid: Grid, pruning: Pruning, pd_now: np.ndarray, pd_lower: np.ndarray) -> set[int]:
    """Cells with ``f_LB(c) <= C_UB`` (see :func:`build_cell_map`)."""
    from mavstealth.planning.grid import GraphCost
    from mavstealth.planning.dijkstra import distances, shortest_path

    upper = shortest_path(GraphCost.build(grid, pd_now, pruning.alpha, pruning.beta, pruning.length_unit_km)).cost
    lower = GraphCost.build(grid, pd_lower, pruning.alpha, pruning.beta, pruning.length_unit_km)
    f_lb = distances(lower, from_start=True) + distances(lower, from_start=False)
    return set(int(c) for c in np.flatnonzero(f_lb <= upper * (1 + 1e-9) + 1e-12))


class _Runner:
    """Runs cell jobs in chunks of rows (serpentine) over a process pool."""

    def __init__(self, scenario, spec, fc, settings: SynthesisSettings, default, nx: int, progress):
        self.settings = settings
        self.nx = nx
        self.progress = progress
        self.done = 0
        self.total = 0
        self.known: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.parallel_map: ParallelMap | None = None  # set by build_cell_map
        self.groups: dict[int, tuple[int, ...]] = {}  # eval sectors per radar of each cell (build_cell_map)
        request = SynthesisRequest(
            method=fc.method, starts=settings.cold_starts or fc.starts,
            iterations=settings.cold_iterations or fc.iterations, generations=fc.generations,
            population=fc.population, objective=settings.objective, oversample=settings.oversample,
            peak_budget=settings.peak_budget,
        )
        self.common = dict(
            spec=spec, request=request, warm_request=replace(request, starts=1, iterations=settings.warm_iterations),
            seed=fc.seed, default_offsets=default,
            evaluation=_Evaluation(settings.evaluate_oversample, settings.peak_refine,
                                   float(precision.planning_los_std_m(scenario))),
        )

    def run(self, jobs: dict[int, "_CellJob"]) -> dict[int, "_CellOut"]:
        if not jobs:
            return {}
        chunks: dict[int, list] = {}
        # Evaluation alone needs no warm-start chain: small chunks balance the cores better.
        rows = self.settings.rows_per_chunk if any(j.synth_sectors for j in jobs.values()) else 2
        for c, job in jobs.items():
            job = replace(job, groups=self.groups.get(c, job.groups))
            chunks.setdefault((c // self.nx) // rows, []).append((_serpentine(c, self.nx), job))
        row_jobs = [_RowJob(row=k, cells=tuple(j for _, j in sorted(v, key=lambda x: x[0])), **self.common)
                    for k, v in sorted(chunks.items())]
        self.total += len(jobs)

        def tick(n):
            self.done += n
            if self.progress:
                self.progress(self.done, self.total)

        row_jobs = [replace(j, warm=self._nearest_known(j.cells[0].cell)) for j in row_jobs]
        outs = _run_jobs(row_jobs, self.parallel_map, tick)
        for o in outs:
            if o.synthesized:
                self.known[o.cell] = (o.offsets_m, o.phase_bits)
        return {o.cell: o for o in outs}

    def _nearest_known(self, cell: int, reach: int = 3):
        """Formation of the closest synthesized cell within ``reach`` cells (a warm start), or None."""
        if not self.known:
            return None
        x, y = cell % self.nx, cell // self.nx
        best = None
        for c, formation_ in self.known.items():
            d = max(abs(c % self.nx - x), abs(c // self.nx - y))
            if d <= reach and (best is None or d < best[0]):
                best = (d, formation_)
        return best[1] if best else None

    def evaluate(self, job: "_CellJob", offsets, bits) -> "_CellOut":
        job = replace(job, groups=self.groups.get(job.cell, job.groups))
        row = _RowJob(row=0, cells=(job,), **self.common)
        return _evaluate(row, job, offsets, bits, False, 0.0)


def _serpentine(c: int, nx: int) -> int:
    """Visiting order inside a chunk of rows: left to right, then right to left, ..."""
    row, col = divmod(c, nx)
    return row * nx + (col if row % 2 == 0 else nx - 1 - col)


def _run_jobs(jobs, parallel_map: ParallelMap | None, tick) -> list[_CellOut]:
    outs: list[_CellOut] = []
    # Chunks with the most synthesis first keeps both cores busy to the end.
    order = sorted(jobs, key=lambda j: -sum(1 + 20 * bool(c.synth_sectors) for c in j.cells))
    results = map(_run_row, order) if parallel_map is None or len(jobs) <= 1 else parallel_map(_run_row, order)
    for res in results:
        outs.extend(res)
        tick(len(res))
    return outs


_FIGURE_KEYS = ("offsets", "bits", "peak_db", "mean_db", "sector_mean", "expected_mean", "required_tolerance")


def _assemble(by_cell: dict[int, _CellOut], visible, n_cells, n_radars, spec, default) -> dict[str, np.ndarray]:
    n = spec.uav_count
    arrays = dict(
        offsets=np.broadcast_to(default, (n_cells, n, 3)).copy(),
        bits=np.zeros((n_cells, n), dtype=np.int8),
        peak_db=np.full((n_cells, n_radars), np.nan),
        mean_db=np.full((n_cells, n_radars), np.nan),
        sector_mean=np.full(n_cells, np.nan),
        expected_mean=np.full(n_cells, np.nan),
        required_tolerance=np.full(n_cells, np.inf),
        synthesis_seconds=np.zeros(n_cells),
    )
    _write(arrays, by_cell, visible)
    return arrays


def _write(arrays: dict[str, np.ndarray], by_cell: dict[int, _CellOut], visible) -> None:
    for c, o in by_cell.items():
        arrays["offsets"][c] = o.offsets_m
        arrays["bits"][c] = o.phase_bits
        vis = np.flatnonzero(visible[c])
        if len(o.peak_rel_db):
            arrays["peak_db"][c, vis] = o.peak_rel_db
            arrays["mean_db"][c, vis] = o.mean_rel_db
        arrays["sector_mean"][c] = o.sector_mean_rel_db
        arrays["expected_mean"][c] = o.expected_rel_db
        arrays["required_tolerance"][c] = o.required_tolerance_m
        arrays["synthesis_seconds"][c] = o.synthesis_seconds


# ---- cache ---------------------------------------------------------------------------------------


def _fitting(arrays: Mapping[str, np.ndarray] | None, n_cells: int, n_radars: int,
             n_uav: int) -> dict[str, np.ndarray] | None:
    """The cached arrays when every one is there in this map's shapes, else None (a miss)."""
    if arrays is None or any(k not in arrays for k in CACHED_ARRAYS):
        return None
    out = {k: arrays[k] for k in CACHED_ARRAYS}
    if out["offsets"].shape != (n_cells, n_uav, 3) or out["peak_db"].shape != (n_cells, n_radars):
        return None
    return out
