"""Figures of a formation: sector samples, the peak over the sphere, sector bounds and :func:`evaluate`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavstealth.model.errors import SynthesisError
from mavstealth.physics import scattering
from mavstealth.physics.formation.spec import FormationSpec, Sector, _as_sectors, _min_sep

# Oversampling of the sector grids relative to the Nyquist step of |AF|^2 (see sector_samples):
# the optimizer's samples, and the twice denser ones on which every reported figure is measured
# (so that no figure rewards nulls placed between optimization samples).
DEFAULT_OVERSAMPLE = 1.5
EVALUATE_OVERSAMPLE = 3.0
# Ball radius keeping the expected sector mean within this many dB of the planned one.
REQUIRED_TOLERANCE_LOSS_DB = 1.0
# Local peak refinement of the sector maxima (sector_bounds): the best local maxima of the
# dense grid in each sector are polished by projected gradient ascent inside the sector box.
PEAK_REFINE_STARTS = 24
PEAK_REFINE_STEPS = 15
# Only local maxima within this factor of the sector's best sample are polished: on a grid
# ``oversample`` times the Nyquist density the narrowest lobes (cos^2-shaped) keep a sample within
# cos^2(pi / (4 oversample)) per axis of their top (1.4 dB over both axes at 2, exactly this
# factor at 1), so for oversample >= 1 a start 6 dB down does not overtake the best one (a
# heuristic bound: tests/test_formation_bound.py checks the result against a brute-force grid).
PEAK_REFINE_FLOOR = 0.25
# The sector grids follow the formation's own extent per axis, but never below this share of the
# box: the lobes of a flat (or thin) formation are long and narrow, and from too coarse a grid
# the ascent does not reach their tops within PEAK_REFINE_STEPS.
EXTENT_FLOOR = 0.5
STEP_CONVERGED_RAD = 1e-7  # the ascent stops once every step is this small (0.02 arcsec)


@dataclass(frozen=True)
class FormationResult:
    """A synthesized (or evaluated) formation and its figures.

    All ``*_rel_db`` figures are ``|AF|^2 / N`` in dB (0 dB = the incoherent swarm).
    ``sector_mean_S`` is the paper's ``S = |AF|^2 / max_sphere |AF|^2`` averaged over the
    sectors; the maximum comes from :func:`peak_search` (a lower bound of the true maximum, so
    ``S`` errs on the high side). ``expected_rel_db`` is the sector mean under a positioning
    error uniform in a ball of radius ``tolerance_m`` (line-of-sight std ``tolerance / sqrt 5``,
    docs/design.md section 3); ``required_tolerance_m`` the ball radius that keeps the expected
    sector mean within 1 dB of the planned one (``inf`` when any error is tolerable).
    ``per_sector_peak_rel_db`` / ``per_sector_mean_rel_db`` come from :func:`sector_bounds`
    (a dense grid with local peak refinement, never the optimizer's own samples).
    """

    offsets_m: np.ndarray
    phase_bits: np.ndarray
    sector_mean_rel_db: float
    sector_mean_S: float
    per_sector_mean_rel_db: tuple[float, ...]
    per_sector_peak_rel_db: tuple[float, ...]
    peak_rel_db: float
    min_separation_m: float
    expected_rel_db: float
    required_tolerance_m: float
    seconds: float
    method: str
    evaluations: int
    tolerance_m: float = 0.0
    peak_direction: tuple[float, float] = (0.0, 0.0)  # (az_rad, el_rad) of the found maximum

    def __post_init__(self):
        offsets = np.array(self.offsets_m, dtype=float)
        bits = np.array(self.phase_bits, dtype=np.int8)
        offsets.setflags(write=False)
        bits.setflags(write=False)
        object.__setattr__(self, "offsets_m", offsets)
        object.__setattr__(self, "phase_bits", bits)

    @property
    def uav_count(self) -> int:
        return self.offsets_m.shape[0]

    @property
    def sector_mean_rel(self) -> float:
        """Sector mean of ``|AF|^2 / N`` (linear)."""
        return 10.0 ** (self.sector_mean_rel_db / 10.0)

    def to_dict(self) -> dict:
        """Plain JSON-ready data (offsets in m, bits, figures)."""
        return {
            "offsets_m": self.offsets_m.tolist(),
            "phase_bits": self.phase_bits.astype(int).tolist(),
            "sector_mean_rel_db": self.sector_mean_rel_db,
            "sector_mean_S": self.sector_mean_S,
            "per_sector_mean_rel_db": list(self.per_sector_mean_rel_db),
            "per_sector_peak_rel_db": list(self.per_sector_peak_rel_db),
            "peak_rel_db": self.peak_rel_db,
            "peak_direction_deg": [math.degrees(a) for a in self.peak_direction],
            "min_separation_m": None if math.isinf(self.min_separation_m) else self.min_separation_m,
            "tolerance_m": self.tolerance_m,
            "expected_rel_db": self.expected_rel_db,
            "required_tolerance_m": None if math.isinf(self.required_tolerance_m) else self.required_tolerance_m,
            "seconds": self.seconds,
            "method": self.method,
            "evaluations": self.evaluations,
        }


def sector_samples(sectors, wavelength_m: float, box_m, oversample: float = DEFAULT_OVERSAMPLE):
    """Sample directions of the sectors with solid-angle weights.

    ``|AF|^2`` is a trigonometric polynomial of the direction whose highest "frequency" along
    azimuth is ``2k D_h cos(e)`` and along elevation ``2k (D_h |sin e| + D_z |cos e|)`` rad per
    rad, with ``D_h``, ``D_z`` the horizontal diagonal and height of the box (the largest pair
    distances). Its Nyquist step is ``pi`` over that; each sector is sampled on a midpoint grid
    ``oversample`` times finer in both angles (a zero span gives a single row or column).
    For the paper's Fig. 5 case (30 x 30 x 10 m box, 1 GHz) at ``oversample = 1.5`` that is a
    0.067 deg azimuth step (297 + 60 columns) and 4 elevation rows over 0-1 deg.

    Returns
    -------
    dirs : (M, 3) array
        Unit vectors.
    weights : (M,) array
        Solid-angle weights, normalized to sum to 1 within each sector.
    index : (M,) int array
        Which sector each sample belongs to.
    """
    sectors = _as_sectors(sectors)
    all_dirs, all_w, all_i = [], [], []
    for i, (az, el) in enumerate(_sector_axes(sectors, wavelength_m, box_m, oversample)):
        azg, elg = np.meshgrid(az, el, indexing="ij")
        dirs = scattering.directions(azg, elg).reshape(-1, 3)
        w = np.cos(elg).reshape(-1)
        w = w / w.sum()
        all_dirs.append(dirs)
        all_w.append(w)
        all_i.append(np.full(w.shape, i))
    return np.concatenate(all_dirs), np.concatenate(all_w), np.concatenate(all_i)


def _sector_axes(sectors, wavelength_m: float, box_m, oversample: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per sector, the azimuths (n_az,) and elevations (n_el,) of its midpoint grid, rad."""
    if not oversample > 0:
        raise SynthesisError(f"oversample = {oversample!r}: must be > 0")
    k2 = 4.0 * math.pi / wavelength_m
    d_h = math.hypot(box_m[0], box_m[1])
    d_z = float(box_m[2])
    out = []
    for s in sectors:
        if s.el_min_rad * s.el_max_rad >= 0:  # on one side of the horizon
            el_lo, el_hi = sorted((abs(s.el_min_rad), abs(s.el_max_rad)))
        else:  # across it
            el_lo, el_hi = 0.0, max(abs(s.el_min_rad), abs(s.el_max_rad))
        max_cos = math.cos(el_lo)
        max_sin = math.sin(el_hi)
        w_az = k2 * d_h * max_cos
        w_el = k2 * (d_h * max_sin + d_z)
        az_span = s.az_max_rad - s.az_min_rad
        el_span = s.el_max_rad - s.el_min_rad
        n_az = 1 if az_span == 0 or w_az == 0 else max(2, math.ceil(az_span * w_az * oversample / math.pi))
        n_el = 1 if el_span == 0 or w_el == 0 else max(2, math.ceil(el_span * w_el * oversample / math.pi))
        az = s.az_min_rad + (np.arange(n_az) + 0.5) * (az_span / n_az) if az_span > 0 else np.array([s.az_min_rad])
        el = s.el_min_rad + (np.arange(n_el) + 0.5) * (el_span / n_el) if el_span > 0 else np.array([s.el_min_rad])
        out.append((az, el))
    return out


def sector_directions(sectors, wavelength_m: float, box_m, oversample: float = DEFAULT_OVERSAMPLE) -> np.ndarray:
    """The (M, 3) sample directions used for the sectors (see :func:`sector_samples`)."""
    return sector_samples(sectors, wavelength_m, box_m, oversample)[0]


def _overall_weights(weights: np.ndarray, index: np.ndarray, sectors) -> np.ndarray:
    """Weights over all samples: every sector counts by its solid angle (equally if all are cuts)."""
    omega = np.array([s.solid_angle_sr for s in sectors])
    if not np.all(omega > 0):
        span = np.array([max(s.az_max_rad - s.az_min_rad, 0.0) for s in sectors])
        omega = span if np.all(span > 0) else np.ones(len(sectors))
    omega = omega / omega.sum()
    return weights * omega[index]


# ---- peak search over the sphere ------------------------------------------------------------------


def _hemisphere_grid(budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearly equal-area (az, el) grid of about ``budget`` points on the upper hemisphere."""
    n_el = max(8, int(math.sqrt(budget / math.pi)))
    el_rows = (np.arange(n_el) + 0.5) * (math.pi / 2 / n_el)
    az_list, el_list = [], []
    for e in el_rows:
        n_az = max(4, int(round(4 * n_el * math.cos(e))))
        az_list.append(np.arange(n_az) * (2 * math.pi / n_az))
        el_list.append(np.full(n_az, e))
    # the zenith and the horizon are always sampled (flat formations peak there)
    az_list += [np.array([0.0]), np.arange(4 * n_el) * (math.pi / (2 * n_el))]
    el_list += [np.array([math.pi / 2]), np.zeros(4 * n_el)]
    return np.concatenate(az_list), np.concatenate(el_list)


_TWO_PI = 2.0 * math.pi


def _cos_sin(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cos`` and ``sin`` of float64 phases at float32 speed (~20x here): reduced to
    [-pi, pi] in float64 first, so the error is ~1e-7 rad whatever the phase's size."""
    r = (phase - _TWO_PI * np.round(phase * (1.0 / _TWO_PI))).astype(np.float32)
    return np.cos(r).astype(float), np.sin(r).astype(float)


def _axes_of(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, z offsets of one formation (N, 3) as (1, N) rows, or of one per direction
    (K, N, 3) as (K, N) arrays, contiguous."""
    b = np.asarray(b, dtype=float)
    if b.ndim == 2:
        b = b[None]
    return tuple(np.ascontiguousarray(b[..., i]) for i in range(3))


def _projections(axes, az: np.ndarray, el: np.ndarray):
    """``r . b_n``, ``dr/daz . b_n``, ``dr/del . b_n`` (K, N) for K directions (``axes``: :func:`_axes_of`)."""
    ce, se, ca, sa = np.cos(el), np.sin(el), np.cos(az), np.sin(az)
    bx, by, bz = axes
    r = (ce * ca)[:, None] * bx + (ce * sa)[:, None] * by + se[:, None] * bz
    d_az = (-ce * sa)[:, None] * bx + (ce * ca)[:, None] * by
    d_el = (-se * ca)[:, None] * bx + (-se * sa)[:, None] * by + ce[:, None] * bz
    return r, d_az, d_el


def _power_grid(b: np.ndarray, signs: np.ndarray, k2: float, az: np.ndarray, el: np.ndarray) -> np.ndarray:
    """``|AF|^2`` (M,) of one formation at M directions on :func:`_cos_sin`'s phases (relative
    error ~1e-7 N / |AF|): the sector grids, in chunks that stay in cache."""
    out = np.empty(az.shape[0])
    chunk = max(1, 65536 // max(b.shape[0], 1))
    for i in range(0, az.shape[0], chunk):
        ce = np.cos(el[i:i + chunk])
        r = np.stack([ce * np.cos(az[i:i + chunk]), ce * np.sin(az[i:i + chunk]), np.sin(el[i:i + chunk])], axis=-1)
        c, s = _cos_sin(k2 * (r @ b.T))
        ar, ai = c @ signs, s @ signs
        out[i:i + chunk] = ar * ar + ai * ai
    return out


def _power_exact(axes, signs: np.ndarray, k2: float, az: np.ndarray, el: np.ndarray) -> np.ndarray:
    """``|AF|^2`` (K,) at K directions in float64 (the figure reported after an ascent)."""
    ce = np.cos(el)
    bx, by, bz = axes
    phase = k2 * ((ce * np.cos(az))[:, None] * bx + (ce * np.sin(az))[:, None] * by + np.sin(el)[:, None] * bz)
    ar, ai = (np.cos(phase) * signs).sum(axis=1), (np.sin(phase) * signs).sum(axis=1)
    return ar * ar + ai * ai


def _power_grad_angles(axes, signs: np.ndarray, k2: float, az: np.ndarray, el: np.ndarray):
    """``|AF|^2`` and its gradient in (az, el) at K directions at once: (K,), (K,), (K,), on
    :func:`_cos_sin`'s phases (an ascent's guide; :func:`_power_exact` for the figure).

    ``axes`` (:func:`_axes_of`) and ``signs`` (N,) are one formation, or ``signs`` (K, N) and
    ``axes`` one formation per direction (many formations refined together). Every row is
    computed alike either way, so a direction's figures do not depend on the others.
    """
    r, d_az, d_el = _projections(axes, az, el)
    c, s = _cos_sin(k2 * r)
    ar, ai = (c * signs).sum(axis=1), (s * signs).sum(axis=1)
    dph = 2.0 * signs * (c * ai[:, None] - s * ar[:, None])  # d|A|^2 / d phi_kn
    g_az = k2 * (dph * d_az).sum(axis=1)
    g_el = k2 * (dph * d_el).sum(axis=1)
    return ar * ar + ai * ai, g_az, g_el


def peak_search(offsets_m: np.ndarray, wavelength_m: float, phase_bits=None, *, grid_budget: int = 40000,
                refine: int = 32, steps: int = 60) -> tuple[float, float, float]:
    """Maximum of ``|AF|^2`` over the sphere: a grid, then local ascent from the best grid points.

    The grid covers the upper hemisphere (``|AF(-r)| = |AF(r)|``) with about ``grid_budget``
    nearly equal-area points, the zenith and the horizon included (flat formations peak there:
    all phases align at the zenith when every ``z_n + C_n lambda/4`` is equal modulo
    ``lambda/2``). The ``refine`` best grid points and the zenith are polished together by
    gradient ascent in (az, el) with an adaptive step per point. The result is a lower bound of
    the true maximum; it is exact whenever the best lobe holds a grid point among the best ones.

    Returns
    -------
    peak : float
        ``max |AF|^2`` found.
    az_rad, el_rad : float
        Its direction.
    """
    b = np.asarray(offsets_m, dtype=float)
    n = b.shape[0]
    signs = np.ones(n) if phase_bits is None else 1.0 - 2.0 * np.asarray(phase_bits, dtype=float)
    k2 = 4.0 * math.pi / wavelength_m
    az, el = _hemisphere_grid(grid_budget)
    kdirs = (k2 * scattering.directions(az, el)).astype(np.float32)
    b32 = b.astype(np.float32)
    s32 = signs.astype(np.float32)
    power = np.empty(az.shape[0])
    chunk = max(1, 1_000_000 // max(n, 1))
    for i in range(0, az.shape[0], chunk):
        ar, ai, _, _ = scattering.array_factor_parts(b32 @ kdirs[i:i + chunk].T, s32)
        power[i:i + chunk] = ar**2 + ai**2
    top = np.argpartition(power, -refine)[-refine:] if power.shape[0] > refine else np.arange(power.shape[0])
    a = np.concatenate([az[top], [0.0]])
    e = np.concatenate([el[top], [math.pi / 2 - 1e-6]])
    # adaptive gradient ascent, all candidates at once; the step is in radians of direction
    axes = _axes_of(b)
    p, ga, ge = _power_grad_angles(axes, signs, k2, a, e)
    step = np.full(a.shape, 0.2 / (k2 * max(float(np.abs(b).max()), 1e-9)))
    for _ in range(steps):
        ce = np.maximum(np.cos(e), 1e-3)
        ta, te = ga / ce, ge  # the gradient in the sphere's metric ds^2 = cos^2 e da^2 + de^2
        norm = np.sqrt(ta * ta + te * te) + 1e-300
        a_new = a + step * ta / norm / ce
        e_new = np.clip(e + step * te / norm, -math.pi / 2, math.pi / 2)
        p_new, ga_new, ge_new = _power_grad_angles(axes, signs, k2, a_new, e_new)
        better = p_new > p
        a = np.where(better, a_new, a)
        e = np.where(better, e_new, e)
        p = np.where(better, p_new, p)
        ga = np.where(better, ga_new, ga)
        ge = np.where(better, ge_new, ge)
        step = np.where(better, step * 1.5, step * 0.4)
    p = _power_exact(axes, signs, k2, a, e)
    best_grid = int(np.argmax(power))
    grid_best = float(_power_exact(axes, signs, k2, az[best_grid:best_grid + 1], el[best_grid:best_grid + 1])[0])
    i = int(np.argmax(p))
    if grid_best > p[i]:  # both float64 where they lie (the grid ran on float32)
        return grid_best, float(az[best_grid]), float(el[best_grid])
    return float(p[i]), float(a[i] % (2 * math.pi)), float(e[i])


# ---- sector bounds: dense grid + local peak refinement ------------------------------------------


@dataclass(frozen=True)
class SectorBounds:
    """Figures of a formation over each of K sectors, independent of any optimizer's samples.

    ``peak_rel`` (K,) is the maximum of ``|AF|^2 / N`` (linear) over each sector box, closed
    (its edges and corners included): the best local maxima of a dense midpoint grid and of its
    edges sampled alike, polished by projected gradient ascent inside the box;
    ``peak_az_rad`` / ``peak_el_rad`` (K,) where it is. It is a lower bound of the true maximum that misses it only when the best lobe holds
    none of the grid's best local maxima (tests/test_formation_bound.py: never more than 0.1 dB
    under a brute-force 0.005 deg grid). ``mean_rel`` (K,) is each sector's solid-angle weighted
    mean on the grid, ``overall_mean_rel`` their mean with every sector counted by its solid
    angle (:func:`_overall_weights`).
    """

    peak_rel: np.ndarray
    peak_az_rad: np.ndarray
    peak_el_rad: np.ndarray
    mean_rel: np.ndarray
    overall_mean_rel: float


def _grid_local_maxima(rel: np.ndarray, count: int) -> np.ndarray:
    """Flat indices of the ``count`` largest local maxima (8 neighbours, ties kept) of a 2D grid."""
    padded = np.full((rel.shape[0] + 2, rel.shape[1] + 2), -np.inf)
    padded[1:-1, 1:-1] = rel
    centre = padded[1:-1, 1:-1]
    is_max = np.ones(rel.shape, dtype=bool)
    for da in (-1, 0, 1):
        for de in (-1, 0, 1):
            if da or de:
                is_max &= centre >= padded[1 + da:padded.shape[0] - 1 + da, 1 + de:padded.shape[1] - 1 + de]
    cand = np.flatnonzero(is_max)
    if cand.size > count:
        cand = cand[np.argpartition(rel.reshape(-1)[cand], -count)[-count:]]
    return cand


def _line_local_maxima(values: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` largest local maxima (2 neighbours, ties kept) of a 1D array."""
    padded = np.concatenate([[-np.inf], values, [-np.inf]])
    cand = np.flatnonzero((values >= padded[:-2]) & (values >= padded[2:]))
    if cand.size > count:
        cand = cand[np.argpartition(values[cand], -count)[-count:]]
    return cand


def _refine_in_boxes(b, signs, k2, az, el, lo_az, hi_az, lo_el, hi_el, step, steps: int):
    """Projected adaptive gradient ascent of ``|AF|^2``, every start in its own (az, el) box.

    ``b`` / ``signs``: one formation, or one per start (:func:`_power_grad_angles`). A start
    stops once its own step is converged (``STEP_CONVERGED_RAD``), so each start's result does
    not depend on which others are refined with it. The ascent runs on :func:`_cos_sin`'s
    float32 phases; the returned power is exact (float64) at the points reached.
    """
    axes = _axes_of(b)
    p, ga, ge = _power_grad_angles(axes, signs, k2, az, el)
    for _ in range(steps):
        live = step > STEP_CONVERGED_RAD
        if not live.any():
            break
        ce = np.maximum(np.cos(el), 1e-3)
        ta, te = ga / ce, ge  # the gradient in the sphere's metric ds^2 = cos^2 e da^2 + de^2
        # no push through a bound the point sits on
        ta = np.where(((az >= hi_az) & (ta > 0)) | ((az <= lo_az) & (ta < 0)), 0.0, ta)
        te = np.where(((el >= hi_el) & (te > 0)) | ((el <= lo_el) & (te < 0)), 0.0, te)
        norm = np.sqrt(ta * ta + te * te)
        moving = live & (norm > 0)
        norm = np.where(moving, norm, 1.0)
        az_new = np.clip(az + step * ta / norm / ce, lo_az, hi_az)
        el_new = np.clip(el + step * te / norm, lo_el, hi_el)
        p_new, ga_new, ge_new = _power_grad_angles(axes, signs, k2, az_new, el_new)
        better = moving & (p_new > p)
        az = np.where(better, az_new, az)
        el = np.where(better, el_new, el)
        p = np.where(better, p_new, p)
        ga = np.where(better, ga_new, ga)
        ge = np.where(better, ge_new, ge)
        step = np.where(better, step * 1.5, np.where(live, step * 0.4, step))
    return _power_exact(axes, signs, k2, az, el), az, el


def _edges(az: np.ndarray, el: np.ndarray, s) -> list[tuple[np.ndarray, np.ndarray]]:
    """The closed box's edges at the grid's density: (az, el) arrays of each (corners included)."""
    out = []
    if s.el_max_rad > s.el_min_rad:
        ring_az = np.concatenate([[s.az_min_rad], az, [s.az_max_rad]]) if s.az_max_rad > s.az_min_rad else az
        out += [(ring_az, np.full(ring_az.shape, s.el_min_rad)), (ring_az, np.full(ring_az.shape, s.el_max_rad))]
    if s.az_max_rad > s.az_min_rad:
        out += [(np.full(el.shape, s.az_min_rad), el), (np.full(el.shape, s.az_max_rad), el)]
    return out


def sector_bounds(offsets_m, wavelength_m: float, phase_bits, sectors, box_m, *,
                  oversample: float = EVALUATE_OVERSAMPLE, refine: int = PEAK_REFINE_STARTS,
                  steps: int = PEAK_REFINE_STEPS) -> SectorBounds:
    """Peak and mean ``|AF|^2 / N`` over each sector (see :class:`SectorBounds`).

    Parameters
    ----------
    offsets_m : (N, 3) array
    wavelength_m : float
    phase_bits : (N,) array of {0, 1} or None
    sectors : Sector or sequence of Sector
    box_m : (3,) sequence
        The formation box. The grid's density (:func:`sector_samples`) follows the formation's
        own extent per axis, at least ``EXTENT_FLOOR`` of the box: ``|AF|^2``'s highest
        frequencies are set by the largest pair distances, which the extent bounds (a compact
        formation has broader lobes: a coarser grid samples it as finely in Nyquist terms).
    oversample : float
        Density of the grid relative to the Nyquist step of ``|AF|^2`` (default 3, twice the
        optimizer's default).
    refine : int
        Local maxima of the grid polished per sector (0: the grid's maximum alone).
    steps : int
        Ascent steps per start.
    """
    return sector_bounds_many([(offsets_m, phase_bits, sectors)], wavelength_m, box_m, oversample=oversample,
                              refine=refine, steps=steps)[0]


#: Starts per ascent of :func:`sector_bounds_many` (memory: ~16 arrays of starts x N floats).
ASCENT_BATCH = 8192


def sector_bounds_many(items, wavelength_m: float, box_m, *, oversample: float = EVALUATE_OVERSAMPLE,
                       refine: int = PEAK_REFINE_STARTS, steps: int = PEAK_REFINE_STEPS) -> list[SectorBounds]:
    """:func:`sector_bounds` of many ``(offsets_m, phase_bits, sectors)`` of the same N at once
    (the same figures, as each start's ascent is its own): every formation's grid, then one
    ascent of all their starts together (in batches of :data:`ASCENT_BATCH`), which spares the
    per-step overhead of many small ascents (a cost map evaluates a thousand cells)."""
    k2 = 4.0 * math.pi / wavelength_m
    grids = [_sector_grid(b, bits, sectors, wavelength_m, box_m, oversample, refine) for b, bits, sectors in items]
    if len({g.offsets.shape[0] for g in grids}) > 1:
        raise SynthesisError("sector_bounds_many: every formation must have the same number of UAVs")
    starts = [(g, t) for g in grids for t in g.starts]
    first = grids[0] if grids else None
    one_formation = all(np.array_equal(g.offsets, first.offsets) and np.array_equal(g.signs, first.signs)
                        for g in grids)
    for lo in range(0, len(starts), ASCENT_BATCH):
        batch = starts[lo:lo + ASCENT_BATCH]
        k = len(batch)
        sec = [g.sectors[i] for g, (i, _, _, _) in batch]
        lo_az, hi_az, lo_el, hi_el = (np.array([getattr(x, f) for x in sec]) for f in
                                      ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad"))
        az0, el0, step0 = (np.array([t[c] for _, t in batch]) for c in (1, 2, 3))
        if one_formation:  # a map's default formation everywhere: (1, N) rows
            b, signs = first.offsets, first.signs
        else:
            b = np.stack([g.offsets for g, _ in batch]) if k else np.empty((0, 1, 3))
            signs = np.stack([g.signs for g, _ in batch])
        p, a, e = _refine_in_boxes(b, signs, k2, az0, el0, lo_az, hi_az, lo_el, hi_el, step0, steps)
        for m, (g, (i, _, _, _)) in enumerate(batch):
            pm = p[m] / g.offsets.shape[0]
            if pm > g.peak[i]:
                g.peak[i], g.peak_az[i], g.peak_el[i] = pm, a[m], e[m]
    out = []
    for g in grids:
        # the grid ran on float32 phases: every reported peak is |AF|^2 (float64) where it is
        g.peak[:] = _power_exact(_axes_of(g.offsets), g.signs, k2, g.peak_az, g.peak_el) / g.offsets.shape[0]
        omega = _overall_weights(np.ones(len(g.sectors)), np.arange(len(g.sectors)), g.sectors)
        out.append(SectorBounds(g.peak, g.peak_az, g.peak_el, g.mean, float(omega @ g.mean)))
    return out


@dataclass
class _SectorGrid:
    """One formation's sector grids (scratch of :func:`sector_bounds_many`, whose ascent raises
    ``peak`` in place): per sector the best sample and its direction, the solid-angle mean, and
    the starts of the ascent ``(sector index, az, el, first step)``."""

    offsets: np.ndarray  # (N, 3)
    signs: np.ndarray  # (N,)
    sectors: tuple[Sector, ...]
    peak: np.ndarray
    peak_az: np.ndarray
    peak_el: np.ndarray
    mean: np.ndarray
    starts: list[tuple[int, float, float, float]]


def _sector_grid(offsets_m, phase_bits, sectors, wavelength_m: float, box_m, oversample: float,
                 refine: int) -> _SectorGrid:
    """The grids of one formation's sectors (see :func:`sector_bounds`): one pattern call for all
    of them and their edges, their means and best samples, and the ascent's starts."""
    sectors = _as_sectors(sectors)
    b = np.asarray(offsets_m, dtype=float)
    n = b.shape[0]
    signs = np.ones(n) if phase_bits is None else 1.0 - 2.0 * np.asarray(phase_bits, dtype=float)
    extent_m = np.maximum(np.ptp(b, axis=0), EXTENT_FLOOR * np.asarray(box_m, dtype=float))
    axes = _sector_axes(sectors, wavelength_m, extent_m, oversample)
    k = len(sectors)
    peak = np.empty(k)
    peak_az = np.empty(k)
    peak_el = np.empty(k)
    mean = np.empty(k)
    starts: list[tuple[int, float, float, float]] = []
    # every sector's grid and (when refined) its edges, as one list of directions: one pattern call
    layout = []  # per sector: (grid shape, step, [(az, el) of the grid, then of each edge])
    for (az, el), sec in zip(axes, sectors):
        azg, elg = np.meshgrid(az, el, indexing="ij")
        d_az = (sec.az_max_rad - sec.az_min_rad) / az.size
        d_el = (sec.el_max_rad - sec.el_min_rad) / el.size
        # the finer axis sets the first step (lobes of flat formations are long in elevation): the
        # ascent grows it by 1.5 per success
        spacings = [d for d in (d_az * math.cos(float(el.mean())), d_el) if d > 0]
        step = 0.5 * min(spacings) if spacings else 0.0
        parts = [(azg.reshape(-1), elg.reshape(-1))]
        if refine > 0 and step > 0:
            # the box's edges too: a midpoint grid stays half a step inside, where a lobe rising
            # out of the sector peaks
            parts += _edges(az, el, sec)
        layout.append((azg.shape, step, parts))
    all_az = np.concatenate([a for _, _, parts in layout for a, _ in parts])
    all_el = np.concatenate([e for _, _, parts in layout for _, e in parts])
    power = _power_grid(b, signs, 4.0 * math.pi / wavelength_m, all_az, all_el) / n
    at = 0
    for i, (shape, step, parts) in enumerate(layout):
        size = sum(a.size for a, _ in parts)
        cand_a, cand_e, cand_p = all_az[at:at + size], all_el[at:at + size], power[at:at + size]
        at += size
        m = shape[0] * shape[1]
        rel = cand_p[:m].reshape(shape)
        w = np.cos(cand_e[:m].reshape(shape))
        mean[i] = float((w * rel).sum() / w.sum())
        best = int(np.argmax(cand_p))  # the grid's and its edges' best sample
        peak[i], peak_az[i], peak_el[i] = cand_p[best], cand_a[best], cand_e[best]
        if len(parts) > 1:
            # starts: the best local maxima of the grid and of each edge
            keep = [_grid_local_maxima(rel, refine)]
            edge_at = m
            for ea, _ in parts[1:]:
                keep.append(edge_at + _line_local_maxima(cand_p[edge_at:edge_at + ea.size], refine))
                edge_at += ea.size
            idx = np.concatenate(keep)
            idx = idx[np.argsort(-cand_p[idx], kind="stable")[:refine]]
            idx = idx[cand_p[idx] >= PEAK_REFINE_FLOOR * cand_p[best]]
            starts += [(i, float(cand_a[x]), float(cand_e[x]), step) for x in idx]
    return _SectorGrid(b, signs, sectors, peak, peak_az, peak_el, mean, starts)


def _db(x: float) -> float:
    return 10.0 * math.log10(max(x, 1e-30))


def evaluate(spec: FormationSpec, offsets_m, phase_bits, sectors, *, oversample: float = EVALUATE_OVERSAMPLE,
             method: str = "evaluate", seconds: float = 0.0, evaluations: int = 0,
             peak_budget: int = 40000) -> FormationResult:
    """Figures of a given formation against the sectors (see :class:`FormationResult`).

    Parameters
    ----------
    spec : FormationSpec
    offsets_m : (N, 3) array
    phase_bits : (N,) array of {0, 1} or None
    sectors : Sector or sequence of Sector
    oversample : float
        Sampling density of the sectors (:func:`sector_samples`).
    """
    sectors = _as_sectors(sectors)
    offsets = np.asarray(offsets_m, dtype=float)
    n = spec.uav_count
    if offsets.shape != (n, 3):
        raise SynthesisError(f"offsets_m has shape {offsets.shape}: must be ({n}, 3)")
    bits = np.zeros(n, dtype=np.int8) if phase_bits is None else np.asarray(phase_bits).astype(np.int8)
    if bits.shape != (n,) or not np.isin(bits, (0, 1)).all():
        raise SynthesisError(f"phase_bits = {np.asarray(phase_bits).tolist()!r}: must be {n} values in {{0, 1}}")
    bounds = sector_bounds(offsets, spec.wavelength_m, bits, sectors, spec.box_m, oversample=oversample)
    mean_rel = bounds.overall_mean_rel
    per_mean = tuple(_db(float(x)) for x in bounds.mean_rel)
    per_peak = tuple(_db(float(x)) for x in bounds.peak_rel)
    peak, paz, pel = peak_search(offsets, spec.wavelength_m, bits, grid_budget=peak_budget)
    best = int(np.argmax(bounds.peak_rel))
    if bounds.peak_rel[best] * n > peak:  # a sector holds the highest point found
        peak, paz, pel = float(bounds.peak_rel[best] * n), float(bounds.peak_az_rad[best]), float(bounds.peak_el_rad[best])
    los = float(scattering.los_std_from_tolerance(spec.tolerance_m))
    expected = float(scattering.expected_power(mean_rel * n, n, los, spec.wavelength_m)) / n
    req_los = float(scattering.los_std_for_loss(mean_rel, spec.wavelength_m, REQUIRED_TOLERANCE_LOSS_DB))
    req_tol = float(scattering.tolerance_from_los_std(req_los))
    return FormationResult(
        offsets_m=offsets.copy(),
        phase_bits=bits.copy(),
        sector_mean_rel_db=_db(mean_rel),
        sector_mean_S=mean_rel * n / peak,
        per_sector_mean_rel_db=per_mean,
        per_sector_peak_rel_db=per_peak,
        peak_rel_db=_db(peak / n),
        min_separation_m=_min_sep(offsets),
        expected_rel_db=_db(expected),
        required_tolerance_m=req_tol,
        seconds=seconds,
        method=method,
        evaluations=evaluations,
        tolerance_m=spec.tolerance_m,
        peak_direction=(paz, pel),
    )
