"""Multistart projected L-BFGS on the sector objective, and :func:`synthesize` (L-BFGS or the GA)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from mavstealth.model.errors import SynthesisError
from mavstealth.model.scenario import FormationMethod
from mavstealth.physics import scattering
from mavstealth.physics.formation.evaluation import DEFAULT_OVERSAMPLE, FormationResult, _overall_weights, evaluate, sector_samples
from mavstealth.physics.formation.ga import _ga
from mavstealth.physics.formation.objective import _SEP_TARGET_MARGIN, Objective, _Problem
from mavstealth.physics.formation.placement import align_zenith, compact_formation, repair_separation
from mavstealth.physics.formation.spec import FormationSpec, ProgressFn, _as_sectors, _check_capacity, _min_sep

# Continuation of the separation penalty: (weight, L-BFGS iteration share) per stage.
_PENALTY_STAGES = ((3.0, 0.55), (30.0, 0.25), (1000.0, 0.20))


def _descend(prob: _Problem, x0: np.ndarray, signs: np.ndarray, bounds, iterations: int,
             stages=None) -> np.ndarray:
    """Position descent with penalty continuation; returns offsets (N, 3).

    Stage by stage (weight, share of the iterations), the smooth separation penalty weighs more.
    """
    stages = _PENALTY_STAGES if stages is None else stages
    n = prob.n
    target = prob.d_min * _SEP_TARGET_MARGIN
    x = x0.reshape(-1).copy()
    total_share = sum(share for _, share in stages)
    for weight, share in stages:
        maxiter = max(2, int(round(iterations * share / total_share)))

        def fun(xv, weight=weight):
            b = xv.reshape(n, 3)
            f, g = prob.value_grad(b, signs)
            if target > 0:
                pen, pg = prob.penalty(b, target)
                f += weight * pen
                g = g + weight * pg
            return f, g.reshape(-1)

        lo = np.array([bd[0] for bd in bounds])
        hi = np.array([bd[1] for bd in bounds])
        x = lbfgs_box(fun, x, lo, hi, maxiter)
    return x.reshape(n, 3)


def lbfgs_box(fun, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, maxiter: int, memory: int = 8,
              ftol: float = 1e-10) -> np.ndarray:
    """Projected L-BFGS for simple bounds ``lo <= x <= hi``; returns the best point found.

    ``fun(x) -> (f, grad)``. The two-loop recursion acts on the free variables (those not held
    at a bound by their gradient); steps are projected onto the box with Armijo backtracking.
    Written here, not taken from scipy, because scipy's L-BFGS-B calls a multithreaded BLAS on
    vectors of ~100 entries, which on a loaded machine costs milliseconds per iteration.
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    f, g = fun(x)
    s_hist: list[np.ndarray] = []
    y_hist: list[np.ndarray] = []
    rho: list[float] = []
    fixed = hi <= lo
    stall = 0
    for _it in range(maxiter):
        free = ~(fixed | ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))
        gf = np.where(free, g, 0.0)
        if not np.any(gf):
            break
        q = gf.copy()
        alphas = []
        for si, yi, ri in zip(reversed(s_hist), reversed(y_hist), reversed(rho)):
            a = ri * float(si @ q)
            alphas.append(a)
            q -= a * yi
        if s_hist:
            gamma = float(s_hist[-1] @ y_hist[-1]) / float(y_hist[-1] @ y_hist[-1])
        else:
            gamma = 1e-3 / max(float(np.abs(gf).max()), 1e-300)  # first step moves ~1 mm
        q *= gamma
        for si, yi, ri, a in zip(s_hist, y_hist, rho, reversed(alphas)):
            b = ri * float(yi @ q)
            q += (a - b) * si
        d = np.where(free, -q, 0.0)
        slope = float(gf @ d)
        if slope >= 0:  # not a descent direction: reset to steepest descent
            s_hist.clear(), y_hist.clear(), rho.clear()
            d = -gf * (1e-3 / max(float(np.abs(gf).max()), 1e-300))
            slope = float(gf @ d)
        t = 1.0
        for _ls in range(30):
            x_new = np.clip(x + t * d, lo, hi)
            f_new, g_new = fun(x_new)
            if f_new <= f + 1e-4 * float(g @ (x_new - x)):
                break
            t *= 0.25
        else:
            break
        s_vec = x_new - x
        y_vec = g_new - g
        sy = float(s_vec @ y_vec)
        if sy > 1e-12 * math.sqrt(float(s_vec @ s_vec) * float(y_vec @ y_vec)) and sy > 0:
            s_hist.append(s_vec)
            y_hist.append(y_vec)
            rho.append(1.0 / sy)
            if len(s_hist) > memory:
                s_hist.pop(0), y_hist.pop(0), rho.pop(0)
        stall = stall + 1 if f - f_new <= ftol * max(1.0, abs(f)) else 0
        x, f, g = x_new, f_new, g_new
        if stall >= 5:
            break
    return x


def _flip_bits(prob: _Problem, offsets: np.ndarray, signs: np.ndarray, max_flips: int = 200) -> np.ndarray:
    """Greedy single-bit flips: flip the bit that lowers the objective most, until none does.

    Flipping UAV n changes ``A_m`` to ``A_m - 2 s_n E_nm``; all N candidates are scored at once.
    """
    signs = signs.copy()
    ar, ai, c, s = scattering.array_factor_parts(offsets @ prob.kdirs_t, signs)  # float64, (M,), (N, M)
    cur = prob.value(offsets, signs)
    for _ in range(max_flips):
        cand_r = ar[None, :] - 2.0 * signs[:, None] * c  # (N, M)
        cand_i = ai[None, :] - 2.0 * signs[:, None] * s
        pw = (cand_r**2 + cand_i**2) / prob.n
        prob.evaluations += 1
        if prob.objective == Objective.MEAN:
            vals = np.log(np.maximum(pw @ prob.w, 1e-300))
        else:
            vals = np.log(np.maximum((pw**prob.p) @ prob.w, 1e-300)) / prob.p
        best = int(np.argmin(vals))
        if vals[best] >= cur - 1e-12:
            break
        ar, ai = cand_r[best], cand_i[best]
        signs[best] = -signs[best]
        cur = float(vals[best])
    return signs


def _bounds(spec: FormationSpec):
    h = spec.half_box_m
    return [(-h[c], h[c]) for _ in range(spec.uav_count) for c in range(3)]


def _bounds_fixed_z(spec: FormationSpec, z: np.ndarray):
    h = spec.half_box_m
    out = []
    for zn in z:
        out += [(-h[0], h[0]), (-h[1], h[1]), (float(zn), float(zn))]
    return out


def _lbfgs_run(prob: _Problem, spec: FormationSpec, x0: np.ndarray, signs0: np.ndarray, iterations: int,
               stages=None, zenith: bool = False):
    """One start: position descent over the penalty stages, with the phase bits improved by
    flips after the first stage and, with ``zenith``, the heights snapped to the zenith lattice
    there too (the later stages then move the UAVs horizontally only); then the hard separation
    check (and repair)."""
    stages = _PENALTY_STAGES if stages is None else stages
    total = sum(share for _, share in stages)
    first = max(2, int(round(iterations * stages[0][1] / total)))
    bounds = _bounds(spec)
    b = _descend(prob, x0, signs0, bounds, first, stages[:1])
    signs = signs0
    if spec.phase_bits:
        for _round in range(3):
            new = _flip_bits(prob, b, signs)
            if np.array_equal(new, signs):
                break
            signs = new
            b = _descend(prob, b, signs, bounds, max(10, first // 3), stages[:1])
    rest = stages[1:] or stages[-1:]
    if zenith:
        b = align_zenith(b, (signs < 0).astype(float), spec.wavelength_m, spec.box_m)
        bounds = _bounds_fixed_z(spec, b[:, 2])
    b = _descend(prob, b, signs, bounds, max(2, iterations - first), rest)
    if _min_sep(b) < spec.min_separation_m:
        b = repair_separation(b, spec, frozen_z=zenith)
    return b, signs, prob.value(b, signs)


# Sectors reaching above this elevation switch the zenith alignment off (it would aim at them).
ZENITH_FREE_EL_RAD = math.radians(75.0)


def _zenith_allowed(spec: FormationSpec, sectors) -> bool:
    return spec.box_m[2] >= spec.wavelength_m / 2.0 and all(
        max(abs(s.el_min_rad), abs(s.el_max_rad)) <= ZENITH_FREE_EL_RAD for s in sectors)


def _sampling_box(spec: FormationSpec, offsets: np.ndarray) -> tuple[float, float, float]:
    """The box whose sampling density suits a formation of these offsets (1.5 x its extent + d_min)."""
    ext = 1.5 * np.ptp(offsets, axis=0) + spec.min_separation_m
    return tuple(float(v) for v in np.minimum(np.asarray(spec.box_m), ext))


@dataclass(frozen=True)
class SynthesisRequest:
    """How :func:`synthesize` searches: the method and its budgets (plain, picklable data).

    Attributes
    ----------
    method : FormationMethod
        ``LBFGS`` (multistart gradient descent, default) or ``GA`` (the paper's).
    starts : int
        L-BFGS: number of starts (a warm start counts as one).
    iterations : int
        L-BFGS: iteration budget per start (shared by the penalty continuation stages).
    generations, population : int
        GA only.
    objective : {"mean", "peak"}
        Sector mean of ``|AF|^2/N``, or its smooth maximum (p-norm, p = 8).
    oversample : float
        Sector sampling density of the final polish and of the reported figures
        (:func:`~mavstealth.physics.formation.evaluation.sector_samples`); the starts sample for
        their own extent, which is cheaper.
    zenith : bool
        Snap the heights so that the main lobe points to the zenith
        (:func:`~mavstealth.physics.formation.placement.align_zenith`), unless a sector reaches
        above 75 deg elevation or the box is thinner than lambda/2. This makes the maximum of the
        pattern exactly ``N^2`` and so halves the paper's ``S``, but the lattice costs about
        0.5 dB of sector suppression on the Fig. 5 case (off by default: the planner's detection
        cost depends on ``|AF|^2/N``, not on ``S``).
    polish_iterations : int, optional
        Iterations of the final polish of the best start at full sampling (default
        ``iterations``).
    peak_budget : int
        Grid points of the peak search over the sphere (:func:`~mavstealth.physics.formation.evaluation.peak_search`).
    """

    method: FormationMethod = FormationMethod.LBFGS
    starts: int = 8
    iterations: int = 200
    generations: int = 300
    population: int = 60
    objective: str = Objective.MEAN
    oversample: float = DEFAULT_OVERSAMPLE
    zenith: bool = False
    polish_iterations: int | None = None
    peak_budget: int = 40000

    def __post_init__(self):
        object.__setattr__(self, "method", FormationMethod(self.method))
        if self.objective not in Objective.ALL:
            raise SynthesisError(f"objective = {self.objective!r}: must be one of {', '.join(Objective.ALL)}")
        for name, lo in (("starts", 1), ("iterations", 1), ("generations", 1), ("population", 4)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
                raise SynthesisError(f"{name} = {value!r}: must be an integer >= {lo}")

    @property
    def polish(self) -> int:
        """Iterations of the final polish."""
        return self.iterations if self.polish_iterations is None else int(self.polish_iterations)


@dataclass(frozen=True)
class FoundFormation:
    """What :func:`search_formation` found: offsets (N, 3), phase bits (N,) int8, the search's
    wall seconds and objective evaluations (no figures: :func:`evaluate` measures them)."""

    offsets_m: np.ndarray
    phase_bits: np.ndarray
    seconds: float
    evaluations: int


def synthesize(spec: FormationSpec, sectors, request: SynthesisRequest | None = None, *,
               rng: np.random.Generator, warm_start: np.ndarray | None = None,
               warm_bits: np.ndarray | None = None, progress: ProgressFn | None = None,
               **options) -> FormationResult:
    """Find offsets (and phase bits) that minimize the swarm's RCS over the threat sectors, and
    measure them (:func:`search_formation`, then :func:`evaluate`).

    Parameters
    ----------
    spec : FormationSpec
    sectors : Sector or sequence of Sector
    request : SynthesisRequest, optional
        Method and budgets (default ``SynthesisRequest()``).
    rng : numpy.random.Generator
        Source of all randomness.
    warm_start : (N, 3) array, optional
        Offsets to start from (e.g. the neighbouring cell's formation); the result is never worse
        than this start (after repair of its separation, if needed).
    warm_bits : (N,) array, optional
        Phase bits of the warm start.
    progress : callable(done, total), optional
        Called after each start (L-BFGS) or generation (GA).
    **options
        Fields of :class:`SynthesisRequest` that replace those of ``request`` (``method``,
        ``starts``, ``iterations``, ...).

    Returns
    -------
    FormationResult
        Figures from :func:`evaluate` on sector samples twice as dense as the optimizer's.
    """
    req = request if request is not None else SynthesisRequest()
    if options:
        req = replace(req, **options)
    found = search_formation(spec, sectors, req, rng=rng, warm_start=warm_start, warm_bits=warm_bits,
                             progress=progress)
    return evaluate(spec, found.offsets_m, found.phase_bits, _as_sectors(sectors), oversample=2.0 * req.oversample,
                    method=req.method.value, seconds=found.seconds, evaluations=found.evaluations,
                    peak_budget=req.peak_budget)


def search_formation(spec: FormationSpec, sectors, request: SynthesisRequest | None = None, *,
                     rng: np.random.Generator, warm_start: np.ndarray | None = None,
                     warm_bits: np.ndarray | None = None, progress: ProgressFn | None = None,
                     **options) -> FoundFormation:
    """The search of :func:`synthesize` without its figures (same arguments, same formation for
    the same ``rng``): for callers that measure the formation on sectors of their own (the cost
    map evaluates every cell on its exact sectors), which saves the whole-sphere peak search
    and the sector bounds :func:`evaluate` would spend."""
    t0 = time.perf_counter()
    sectors = _as_sectors(sectors)
    req = request if request is not None else SynthesisRequest()
    if options:
        req = replace(req, **options)
    if not isinstance(rng, np.random.Generator):
        raise SynthesisError(f"rng = {rng!r}: must be a numpy.random.Generator")
    _check_capacity(spec)
    warm_start, signs_warm = _warm_start(spec, warm_start, warm_bits)
    zenith = bool(req.zenith) and _zenith_allowed(spec, sectors)

    final = _problem(spec, sectors, spec.box_m, req.oversample, req.objective)
    # candidates are ranked on the reporting samples, so "never worse than the warm start" holds
    # for the figures returned
    report = _problem(spec, sectors, spec.box_m, 2.0 * req.oversample, req.objective)
    evaluations = 0
    if req.method is FormationMethod.GA:
        b, signs = _ga(final, spec, rng, req.generations, req.population, warm_start, progress)
        if zenith:
            b = align_zenith(b, (signs < 0), spec.wavelength_m, spec.box_m)
            if _min_sep(b) < spec.min_separation_m:
                b = repair_separation(b, spec, frozen_z=True)
    else:
        b, signs, evaluations = _multistart(spec, sectors, req, final, report, rng, warm_start, signs_warm,
                                            zenith, progress)
    if _min_sep(b) < spec.min_separation_m:
        raise SynthesisError("internal: synthesized formation violates the minimum separation")
    bits = (signs < 0).astype(np.int8)
    return FoundFormation(b, bits, time.perf_counter() - t0, evaluations + final.evaluations + report.evaluations)


def _warm_start(spec: FormationSpec, warm_start, warm_bits) -> tuple[np.ndarray | None, np.ndarray]:
    """The checked warm start (a copy) and its signs ``(-1)^C_n`` (all +1 without phase bits)."""
    n = spec.uav_count
    if warm_start is not None:
        warm_start = np.array(warm_start, dtype=float)
        if warm_start.shape != (n, 3) or not np.isfinite(warm_start).all():
            raise SynthesisError(f"warm_start has shape {warm_start.shape}: must be ({n}, 3) finite offsets")
    signs_warm = np.ones(n)
    if warm_bits is not None:
        wb = np.asarray(warm_bits)
        if wb.shape != (n,) or not np.isin(wb, (0, 1)).all():
            raise SynthesisError(f"warm_bits must be {n} values in {{0, 1}}")
        if spec.phase_bits:
            signs_warm = 1.0 - 2.0 * wb.astype(float)
    return warm_start, signs_warm


def _problem(spec: FormationSpec, sectors, box, oversample: float, objective: str) -> _Problem:
    """The objective on the sectors sampled for ``box`` at ``oversample``."""
    dirs, w, idx = sector_samples(sectors, spec.wavelength_m, box, oversample)
    return _Problem(spec, dirs, _overall_weights(w, idx, sectors), objective)


def _multistart(spec: FormationSpec, sectors, req: SynthesisRequest, final: _Problem, report: _Problem,
                rng: np.random.Generator, warm_start, signs_warm, zenith: bool, progress):
    """L-BFGS from the warm start (if any) and fresh compact starts; the best one (ranked on the
    ``report`` samples) polished on the ``final`` samples. Returns offsets, signs, evaluations."""
    n = spec.uav_count
    candidates = []  # (value on the reporting samples, offsets, signs)
    evaluations = 0
    done = 0
    fresh = req.starts
    if warm_start is not None:
        start = warm_start
        if _min_sep(start) < spec.min_separation_m or np.any(np.abs(start) > spec.half_box_m + 1e-9):
            start = repair_separation(start, spec)
        candidates.append((report.value(start, signs_warm), start, signs_warm))
        fresh -= 1
        b, sg, _ = _lbfgs_run(final, spec, start, signs_warm, req.iterations, _PENALTY_STAGES[1:], zenith)
        candidates.append((report.value(b, sg), b, sg))
        done += 1
        if progress:
            progress(done, req.starts)
    for i_start in range(fresh):
        x0 = compact_formation(spec, rng)
        signs0 = np.ones(n)
        if spec.phase_bits and i_start % 2 == 1:  # every other start from random bits
            signs0 = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        prob = _problem(spec, sectors, _sampling_box(spec, x0), req.oversample, req.objective)
        b, sg, _ = _lbfgs_run(prob, spec, x0, signs0, req.iterations, zenith=zenith)
        evaluations += prob.evaluations
        candidates.append((report.value(b, sg), b, sg))
        done += 1
        if progress:
            progress(done, req.starts)
    value, b, signs = min(candidates, key=lambda c: c[0])
    if warm_start is None or req.starts > 1:
        # polish the best start on the full sampling (its own sampling may have been coarse)
        bounds = _bounds_fixed_z(spec, b[:, 2]) if zenith else _bounds(spec)
        pb = _descend(final, b, signs, bounds, req.polish, _PENALTY_STAGES[-2:])
        if _min_sep(pb) < spec.min_separation_m:
            pb = repair_separation(pb, spec, frozen_z=zenith)
        pv = report.value(pb, signs)
        if pv < value:
            value, b = pv, pb
    return b, signs, evaluations
