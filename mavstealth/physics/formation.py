"""Formation synthesis: UAV offsets (and phase bits) that null the swarm RCS toward threat sectors.

The paper's section 4.1 (eq. 13-14) sets the wanted pattern to zero inside each threat sector
and fits the swarm's pattern to it by moving the UAVs. Here the objective is the mean of
``|AF|^2 / N`` (relative to incoherent) over sample directions of the sectors, weighted by solid
angle; minimizing it is the paper's eq. (14) with ``Sd = 0`` up to the normalization of ``S``.

Two methods (:class:`~mavstealth.model.scenario.FormationMethod`):

* ``LBFGS`` (default): multistart projected L-BFGS (:func:`lbfgs_box`) on the logarithm of the
  sector mean, with the analytic gradient of ``|AF|^2`` (vectorized over UAVs x directions), the
  box as simple bounds, and the minimum 3D separation as a smooth penalty tightened by
  continuation, then checked hard and repaired. Starts are compact lattices
  (:func:`compact_formation`): small formations have few lobes to null in a sector. With
  ``phase_bits`` the bits are improved by greedy single-bit flips; ``zenith`` aligns the main
  lobe to the zenith (:func:`align_zenith`); ``warm_start`` runs a short descent from a
  neighbouring cell's formation.
* ``GA``: the paper's genetic algorithm (real-coded, tournament selection, blend crossover,
  Gaussian mutation, elitism; bits as binary genes), kept as the baseline.

The minimum separation is a hard constraint: a result always satisfies it, or
:class:`~mavstealth.model.errors.SynthesisError` is raised. Offsets stay in the box centred on the
swarm reference point. Everything here is numpy/scipy and plain data (picklable for a process
pool); ``progress`` callbacks are the only way out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mavstealth.physics import scattering
from mavstealth.model.errors import SynthesisError
from mavstealth.model.scenario import FormationMethod

__all__ = [
    "Sector",
    "FormationSpec",
    "FormationResult",
    "Objective",
    "synthesize",
    "evaluate",
    "sector_directions",
    "sector_samples",
    "peak_search",
    "random_formation",
    "compact_formation",
    "repair_separation",
    "align_zenith",
    "lbfgs_box",
]

# Oversampling of the sector grids relative to the Nyquist step of |AF|^2 (see sector_samples):
# the optimizer's samples, and the twice denser ones on which every reported figure is measured
# (so that no figure rewards nulls placed between optimization samples).
DEFAULT_OVERSAMPLE = 1.5
EVALUATE_OVERSAMPLE = 3.0
# Ball radius keeping the expected sector mean within this many dB of the planned one.
REQUIRED_TOLERANCE_LOSS_DB = 1.0

ProgressFn = Callable[[int, int], None]


class Objective:
    """Names of the objectives :func:`synthesize` accepts (plain strings, picklable)."""

    MEAN = "mean"  # solid-angle mean of |AF|^2/N over all sectors (the paper's eq. 14, Sd = 0)
    PEAK = "peak"  # smooth maximum (p-norm, p = 8) of |AF|^2/N over the sector samples

    ALL = (MEAN, PEAK)


@dataclass(frozen=True)
class Sector:
    """A threat sector: the directions in which a radar is seen from the swarm.

    Azimuth in the ENU frame from +x (east) counter-clockwise; ``az_max_rad`` may exceed
    ``2 pi`` (or ``az_min_rad`` be negative) to wrap through east. Elevation above the horizon;
    its sign does not matter since ``|AF(-r)| = |AF(r)|``. A zero span means a single cut.
    """

    az_min_rad: float
    az_max_rad: float
    el_min_rad: float
    el_max_rad: float

    def __post_init__(self):
        for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise SynthesisError(f"Sector.{name} = {value!r}: must be a number (radians)")
            if not math.isfinite(value):
                raise SynthesisError(f"Sector.{name} = {value!r}: must be finite")
            object.__setattr__(self, name, float(value))
        if self.az_max_rad < self.az_min_rad:
            raise SynthesisError(
                f"Sector.az_max_rad = {self.az_max_rad!r}: must be >= az_min_rad = {self.az_min_rad!r} "
                "(add 2 pi to wrap through east)"
            )
        if self.az_max_rad - self.az_min_rad > 2 * math.pi + 1e-12:
            raise SynthesisError(
                f"Sector azimuth span {self.az_max_rad - self.az_min_rad!r} rad: must be at most 2 pi"
            )
        if self.el_max_rad < self.el_min_rad:
            raise SynthesisError(
                f"Sector.el_max_rad = {self.el_max_rad!r}: must be >= el_min_rad = {self.el_min_rad!r}"
            )
        for name in ("el_min_rad", "el_max_rad"):
            if abs(getattr(self, name)) > math.pi / 2 + 1e-12:
                raise SynthesisError(f"Sector.{name} = {getattr(self, name)!r}: must lie in [-pi/2, pi/2]")

    @classmethod
    def from_deg(cls, az_min_deg: float, az_max_deg: float, el_min_deg: float = 0.0,
                 el_max_deg: float = 0.0) -> "Sector":
        return cls(math.radians(az_min_deg), math.radians(az_max_deg),
                   math.radians(el_min_deg), math.radians(el_max_deg))

    @property
    def solid_angle_sr(self) -> float:
        """Solid angle of the sector (0 for a cut of zero span)."""
        return (self.az_max_rad - self.az_min_rad) * abs(math.sin(self.el_max_rad) - math.sin(self.el_min_rad))


@dataclass(frozen=True)
class FormationSpec:
    """What a formation must satisfy.

    ``box_m`` is the extent (east, north, up) of the box centred on the swarm reference point;
    ``tolerance_m`` the radius of the ball each UAV stays in (the paper's lambda/10).
    """

    uav_count: int
    wavelength_m: float
    box_m: tuple[float, float, float]
    min_separation_m: float
    phase_bits: bool = False
    tolerance_m: float = 0.0

    def __post_init__(self):
        if isinstance(self.uav_count, bool) or not isinstance(self.uav_count, (int, np.integer)) or self.uav_count < 1:
            raise SynthesisError(f"FormationSpec.uav_count = {self.uav_count!r}: must be an integer >= 1")
        object.__setattr__(self, "uav_count", int(self.uav_count))
        for name in ("wavelength_m", "min_separation_m", "tolerance_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise SynthesisError(f"FormationSpec.{name} = {value!r}: must be a number")
            object.__setattr__(self, name, float(value))
        if not (math.isfinite(self.wavelength_m) and self.wavelength_m > 0):
            raise SynthesisError(f"FormationSpec.wavelength_m = {self.wavelength_m!r}: must be > 0")
        try:
            box = tuple(float(b) for b in self.box_m)
        except (TypeError, ValueError):
            box = ()
        if len(box) != 3 or not all(math.isfinite(b) and b >= 0 for b in box):
            raise SynthesisError(f"FormationSpec.box_m = {self.box_m!r}: must be three extents >= 0 (m)")
        object.__setattr__(self, "box_m", box)
        if not (math.isfinite(self.min_separation_m) and self.min_separation_m >= 0):
            raise SynthesisError(f"FormationSpec.min_separation_m = {self.min_separation_m!r}: must be >= 0")
        if not (math.isfinite(self.tolerance_m) and self.tolerance_m >= 0):
            raise SynthesisError(f"FormationSpec.tolerance_m = {self.tolerance_m!r}: must be >= 0")
        object.__setattr__(self, "phase_bits", bool(self.phase_bits))

    @classmethod
    def from_swarm(cls, swarm) -> "FormationSpec":
        """The spec of a scenario's :class:`~mavstealth.model.scenario.Swarm`.

        Formations are synthesized at the planning separation (``min_separation_m`` plus the
        swarm's ``separation_margin_m``), so that flying them within the tolerance keeps every
        pair above ``min_separation_m``.
        """
        return cls(
            uav_count=swarm.uav_count,
            wavelength_m=swarm.wavelength_m,
            box_m=tuple(swarm.box_m),
            min_separation_m=swarm.planning_separation_m,
            phase_bits=swarm.phase_bits,
            tolerance_m=swarm.tolerance_m,
        )

    @property
    def half_box_m(self) -> np.ndarray:
        return 0.5 * np.asarray(self.box_m, dtype=float)


@dataclass(frozen=True)
class FormationResult:
    """A synthesized (or evaluated) formation and its figures.

    All ``*_rel_db`` figures are ``|AF|^2 / N`` in dB (0 dB = the incoherent swarm).
    ``sector_mean_S`` is the paper's ``S = |AF|^2 / max_sphere |AF|^2`` averaged over the
    sectors; the maximum comes from :func:`peak_search` (a lower bound of the true maximum, so
    ``S`` errs on the high side). ``expected_rel_db`` is the sector mean under a positioning
    error uniform in a ball of radius ``tolerance_m`` (line-of-sight std ``tolerance / sqrt 5``,
    DESIGN.md section 2); ``required_tolerance_m`` the ball radius that keeps the expected
    sector mean within 1 dB of the planned one (``inf`` when any error is tolerable).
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


# ---- sector sampling ------------------------------------------------------------------------------


def _as_sectors(sectors) -> tuple[Sector, ...]:
    if isinstance(sectors, Sector):
        sectors = (sectors,)
    sectors = tuple(sectors)
    if not sectors:
        raise SynthesisError("sectors = (): at least one threat sector is needed")
    for i, s in enumerate(sectors):
        if not isinstance(s, Sector):
            raise SynthesisError(f"sectors[{i}] = {s!r}: must be a Sector")
    return sectors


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
    if not oversample > 0:
        raise SynthesisError(f"oversample = {oversample!r}: must be > 0")
    k2 = 4.0 * math.pi / wavelength_m
    d_h = math.hypot(box_m[0], box_m[1])
    d_z = float(box_m[2])
    all_dirs, all_w, all_i = [], [], []
    for i, s in enumerate(sectors):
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
        azg, elg = np.meshgrid(az, el, indexing="ij")
        dirs = scattering.directions(azg, elg).reshape(-1, 3)
        w = np.cos(elg).reshape(-1)
        w = w / w.sum()
        all_dirs.append(dirs)
        all_w.append(w)
        all_i.append(np.full(w.shape, i))
    return np.concatenate(all_dirs), np.concatenate(all_w), np.concatenate(all_i)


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


# ---- objective and its gradient -------------------------------------------------------------------


class _Problem:
    """Sector objective ``log(sum_m w_m |AF_m|^2 / N)`` (or a p-norm) with its analytic gradient.

    ``AF_m = sum_n s_n exp(j phi_nm)``, ``phi_nm = 2k b_n . r_m`` (eq. 1-3, two-way),
    ``s_n = (-1)^C_n`` (eq. 5). With ``A_m = Ar + j Ai``:
    ``d|A_m|^2 / d phi_nm = 2 s_n (Ai_m cos phi_nm - Ar_m sin phi_nm)`` and
    ``d phi_nm / d b_n = 2k r_m``.
    """

    def __init__(self, spec: FormationSpec, dirs: np.ndarray, weights: np.ndarray, objective: str,
                 p_norm: float = 8.0):
        self.spec = spec
        self.n = spec.uav_count
        self.kdirs = (4.0 * math.pi / spec.wavelength_m) * dirs  # (M, 3)
        self.kdirs_t = np.ascontiguousarray(self.kdirs.T)
        # The trigonometry runs in float32 (numpy's SIMD float32 sin/cos are ~8x faster): phases
        # of up to ~1e3 rad keep an absolute error ~1e-4 rad, far below any null that matters.
        self.kdirs32 = self.kdirs.astype(np.float32)
        self.kdirs_t32 = np.ascontiguousarray(self.kdirs32.T)
        self.w = weights
        self.w32 = weights.astype(np.float32)
        self.objective = objective
        self.p = p_norm
        self.evaluations = 0
        self.d_min = spec.min_separation_m
        iu = np.triu_indices(self.n, 1)
        self.iu = iu

    def power(self, offsets: np.ndarray, signs: np.ndarray) -> np.ndarray:
        c, s = self._trig(offsets)
        s32 = signs.astype(np.float32)
        ar = (s32 @ c).astype(float)
        ai = (s32 @ s).astype(float)
        return ar * ar + ai * ai

    def value(self, offsets: np.ndarray, signs: np.ndarray) -> float:
        """Objective value without penalty (log of the weighted mean or p-norm of |AF|^2/N)."""
        p = self.power(offsets, signs) / self.n
        self.evaluations += 1
        if self.objective == Objective.MEAN:
            return math.log(max(float(self.w @ p), 1e-300))
        return math.log(max(float(self.w @ p**self.p), 1e-300)) / self.p

    def _trig(self, offsets: np.ndarray):
        phase = offsets.astype(np.float32) @ self.kdirs_t32  # (N, M), eq. (3) two-way
        return np.cos(phase), np.sin(phase)

    def value_grad(self, offsets: np.ndarray, signs: np.ndarray):
        c, s = self._trig(offsets)
        s32 = signs.astype(np.float32)
        ar = (s32 @ c).astype(float)
        ai = (s32 @ s).astype(float)
        p = (ar * ar + ai * ai) / self.n
        self.evaluations += 1
        if self.objective == Objective.MEAN:
            mean = max(float(self.w @ p), 1e-300)
            f = math.log(mean)
            g_m = self.w / (mean * self.n)  # d f / d |A_m|^2
        else:
            pp = p ** (self.p - 1.0)
            tot = max(float(self.w @ (pp * p)), 1e-300)
            f = math.log(tot) / self.p
            g_m = self.w * pp / (tot * self.n)
        gi = (g_m * ai).astype(np.float32)
        gr = (g_m * ar).astype(np.float32)
        dphi = c * gi - s * gr  # (N, M): d f / d phi_nm / (2 s_n)
        grad = (2.0 * signs)[:, None] * (dphi @ self.kdirs32).astype(float)  # (N, 3)
        return f, grad

    def penalty(self, offsets: np.ndarray, target_m: float):
        """Smooth separation penalty ``sum (1 - d^2/t^2)_+^2`` over pairs, and its gradient."""
        if target_m <= 0 or self.n < 2:
            return 0.0, np.zeros_like(offsets)
        sq = np.einsum("nc,nc->n", offsets, offsets)
        d2 = sq[:, None] + sq[None, :] - 2.0 * np.einsum("nc,mc->nm", offsets, offsets)
        viol = np.maximum(0.0, 1.0 - d2 / target_m**2)
        np.fill_diagonal(viol, 0.0)
        if not viol.any():
            return 0.0, np.zeros_like(offsets)
        pen = 0.5 * float(np.einsum("nm,nm->", viol, viol))  # each pair counted twice
        coef = (-4.0 / target_m**2) * viol  # d pen / d b_n = sum_m coef_nm (b_n - b_m)
        grad = coef.sum(axis=1)[:, None] * offsets - np.einsum("nm,mc->nc", coef, offsets)
        return pen, grad


def _min_sep(offsets: np.ndarray) -> float:
    if offsets.shape[0] < 2:
        return math.inf
    return float(scattering.min_separation_m(offsets))


def _bounds(spec: FormationSpec):
    h = spec.half_box_m
    return [(-h[c], h[c]) for _ in range(spec.uav_count) for c in range(3)]


def _check_capacity(spec: FormationSpec) -> None:
    if spec.uav_count < 2 or spec.min_separation_m == 0:
        return
    d = spec.min_separation_m
    vol = math.prod(b + d for b in spec.box_m)
    capacity = 0.7405 * vol / (math.pi / 6 * d**3)  # sphere packing bound (Kepler density)
    if capacity < spec.uav_count:
        raise SynthesisError(
            f"box_m = {list(spec.box_m)} cannot hold {spec.uav_count} UAVs {d:g} m apart "
            f"(at most ~{int(capacity)} by the sphere-packing bound)"
        )


# ---- initial formations and separation repair -----------------------------------------------------


def random_formation(spec: FormationSpec, rng: np.random.Generator, scale: float = 1.0,
                     margin: float = 1.02, z_scale: float | None = None) -> np.ndarray:
    """Random offsets (N, 3) inside ``scale`` times the box, pairwise at least ``margin * d_min`` apart.

    ``z_scale`` (default ``scale``) scales the vertical extent separately. Random sequential
    addition; the sub-box grows by 10 % whenever it runs out of room, up to the full box.
    Raises :class:`SynthesisError` if even the full box cannot take the swarm.
    """
    _check_capacity(spec)
    n = spec.uav_count
    d = spec.min_separation_m * margin
    half_full = spec.half_box_m
    scale = min(max(scale, 1e-3), 1.0)
    z_scale = scale if z_scale is None else min(max(z_scale, 1e-3), 1.0)
    z_scale = max(scale, z_scale)
    if d > 0:
        # random sequential addition jams near a packing fraction of 0.38: start where 0.25 fits
        need = n * (math.pi / 6.0 * d**3) / 0.25
        while scale < 1.0 and math.prod(2 * h * f + d for h, f in zip(half_full, (scale, scale, z_scale))) < need:
            scale = min(1.0, scale * 1.05)
            z_scale = max(scale, z_scale)
    for _attempt in range(60):
        half = half_full * np.array([scale, scale, z_scale])
        pts = np.empty((n, 3))
        count = 0
        batches = 0
        while count < n and batches < 40 * n:
            cand = rng.uniform(-half, half, size=(64, 3))
            batches += 1
            if count and d > 0:
                d2 = ((cand[:, None, :] - pts[None, :count, :]) ** 2).sum(axis=-1)
                ok = np.nonzero(d2.min(axis=1) >= d * d)[0]
                if ok.size == 0:
                    continue
                cand = cand[ok[:1]]
            pts[count] = cand[0]
            count += 1
        if count == n:
            return pts
        if scale >= 1.0 and z_scale >= 1.0:
            break
        scale = min(1.0, scale * 1.1)
        z_scale = min(1.0, max(scale, z_scale * 1.1))
    # a dense box: fall back to a jittered lattice filling the whole box
    pts = _lattice_formation(spec, rng)
    if pts is None:
        raise SynthesisError(
            f"cannot place {n} UAVs {spec.min_separation_m:g} m apart in box_m = {list(spec.box_m)}"
        )
    return pts


def compact_formation(spec: FormationSpec, rng: np.random.Generator, spacing: float = 1.1) -> np.ndarray:
    """A compact start: the N sites of a randomly rotated and shifted face-centred cubic lattice
    (nearest neighbours ``spacing * d_min`` apart) closest to the box centre, inside the box.

    Compact formations null sectors best (fewer pattern lobes fall into a sector) and the
    densest packing is the most compact one. A flat box gets the lattice rotated about the
    vertical only (its z = 0 plane is a square grid); where no lattice fits,
    :func:`random_formation` is used.
    """
    n = spec.uav_count
    d = spec.min_separation_m * spacing
    h = spec.half_box_m
    if d == 0 or n == 1:
        return random_formation(spec, rng, 0.2)
    a = d * math.sqrt(2.0)  # FCC cube edge for nearest neighbours d apart
    reach = int(math.ceil((n ** (1 / 3) + 2) / math.sqrt(2))) + 1
    r = np.arange(-reach, reach + 1)
    cube = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3) * a
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * a
    sites = (cube[:, None, :] + basis[None]).reshape(-1, 3)
    for full_rotation in (True, False):
        if full_rotation:
            q = rng.normal(size=4)
            w, x, y, z = q / np.linalg.norm(q)
            rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            shift = rng.uniform(-a / 2, a / 2, size=3)
        else:
            t = rng.uniform(0, 2 * math.pi)
            rot = np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])
            shift = np.array([*rng.uniform(-a / 2, a / 2, size=2), 0.0])
        pts = sites @ rot.T + shift
        pts = pts[np.all(np.abs(pts) <= h + 1e-12, axis=1)]
        if pts.shape[0] >= n:
            order = np.argsort((pts * pts).sum(axis=1) + 1e-9 * rng.random(pts.shape[0]))
            return pts[order[:n]].copy()
    return random_formation(spec, rng, 0.2, z_scale=1.0)


def _lattice_formation(spec: FormationSpec, rng: np.random.Generator) -> np.ndarray | None:
    """Points of a cubic lattice of spacing d_min inside the box, a random subset of N (or None)."""
    d = spec.min_separation_m
    h = spec.half_box_m
    axes = [np.arange(-h[c], h[c] + 1e-9, d) if d > 0 and h[c] >= d / 2 else np.array([0.0]) for c in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if grid.shape[0] < spec.uav_count:
        return None
    pick = rng.choice(grid.shape[0], spec.uav_count, replace=False)
    return grid[pick].copy()


def repair_separation(offsets_m: np.ndarray, spec: FormationSpec, margin: float = 1e-6,
                      max_sweeps: int = 2000, frozen_z: bool = False) -> np.ndarray:
    """Move UAVs apart until every pair is at least ``d_min (1 + margin)`` apart, staying in the box.

    Each sweep pushes every violating pair symmetrically apart along its axis (a projection),
    then clips to the box; with ``frozen_z`` only horizontally (the heights stay put). Every 50
    sweeps without success the offending UAVs get a random kick (a collinear jam cannot be
    solved along its own line). Returns a new array; raises :class:`SynthesisError` if it fails.
    """
    b = np.array(offsets_m, dtype=float)
    n = b.shape[0]
    d = spec.min_separation_m * (1.0 + margin)
    h = spec.half_box_m
    b = np.clip(b, -h, h)
    if n < 2 or d == 0:
        return b
    free = (np.asarray(spec.box_m) > 0).astype(float)
    if frozen_z:
        free[2] = 0.0
    rng = np.random.default_rng(12345)
    for _sweep in range(max_sweeps):
        diff = b[:, None, :] - b[None, :, :]
        dist = np.sqrt((diff * diff).sum(axis=-1))
        np.fill_diagonal(dist, np.inf)
        bad = dist < d
        if not bad.any():
            return b
        i, j = np.nonzero(np.triu(bad, 1))
        if _sweep % 50 == 49:  # stuck (e.g. a collinear jam): shake the offenders off their line
            for a in np.unique(np.concatenate([i, j])):
                b[a] = np.clip(b[a] + 0.2 * spec.min_separation_m * rng.normal(size=3) * free, -h, h)
        for a, c in zip(i, j):
            v = b[a] - b[c]
            fixed2 = float(((1.0 - free) * v) @ v)  # squared distance along frozen axes
            need = math.sqrt(max(d * d * (1.0 + 1e-9) ** 2 - fixed2, 0.0))
            vf = v * free
            dd = math.sqrt(float(vf @ vf))
            if dd < 1e-12:
                vf = rng.normal(size=3) * free
                dd = math.sqrt(float(vf @ vf))
                if dd == 0:
                    break
                vf = vf / dd * 1e-9
                dd = 1e-9
            push = (need - dd) / 2.0 * (vf / dd)
            b[a] = np.clip(b[a] + push, -h, h)
            b[c] = np.clip(b[c] - push, -h, h)
    raise SynthesisError(
        f"could not restore the minimum separation {spec.min_separation_m:g} m inside box_m = {list(spec.box_m)}"
    )


def align_zenith(offsets_m: np.ndarray, phase_bits, wavelength_m: float, box_m) -> np.ndarray:
    """Snap the heights so that every phase aligns at the zenith, where ``|AF|^2 = N^2``.

    At the zenith the two-way phase of UAV n is ``2k z_n + pi C_n`` (eq. 3, 5); it is equal for
    all n when ``z_n + C_n lambda/4`` is equal modulo ``lambda/2``. Each height moves by at most
    ``lambda/4`` (towards the inside of the box when the nearest lattice level lies outside).
    The swarm's strongest lobe then points straight up, away from every ground radar, and the
    paper's ``S = |AF|^2 / max |AF|^2`` has the exact maximum ``N^2`` (as in the paper's flat 2D
    formations). A box thinner than ``lambda/2`` has no room for that: the offsets come back
    unchanged. Returns new offsets (N, 3).
    """
    b = np.array(offsets_m, dtype=float)
    if box_m[2] < wavelength_m / 2.0:
        return b
    n = b.shape[0]
    bits = np.zeros(n) if phase_bits is None else np.asarray(phase_bits, dtype=float)
    half = wavelength_m / 2.0
    shift = bits * (wavelength_m / 4.0)
    u = b[:, 2] + shift
    ang = 2.0 * math.pi * u / half
    ref = math.atan2(float(np.sin(ang).sum()), float(np.cos(ang).sum())) * half / (2.0 * math.pi)
    m = np.round((u - ref) / half)
    z = ref + m * half - shift
    top = box_m[2] / 2.0
    z = np.where(z > top + 1e-12, z - half, z)
    z = np.where(z < -top - 1e-12, z + half, z)
    b[:, 2] = np.clip(z, -top, top)
    return b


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


def _power_grad_angles(b: np.ndarray, signs: np.ndarray, k2: float, az: np.ndarray, el: np.ndarray):
    """``|AF|^2`` and its gradient in (az, el) at K directions at once: (K,), (K,), (K,)."""
    ce, se, ca, sa = np.cos(el), np.sin(el), np.cos(az), np.sin(az)
    r = np.stack([ce * ca, ce * sa, se], axis=-1)
    dr_da = np.stack([-ce * sa, ce * ca, np.zeros_like(az)], axis=-1)
    dr_de = np.stack([-se * ca, -se * sa, ce], axis=-1)
    ph = k2 * (r @ b.T)  # (K, N)
    c, s = np.cos(ph), np.sin(ph)
    ar, ai = c @ signs, s @ signs
    dph = 2.0 * signs * (c * ai[:, None] - s * ar[:, None])  # d|A|^2 / d phi_kn
    g_az = (dph * (k2 * (dr_da @ b.T))).sum(axis=1)
    g_el = (dph * (k2 * (dr_de @ b.T))).sum(axis=1)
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
        ph = b32 @ kdirs[i:i + chunk].T
        ar = s32 @ np.cos(ph)
        ai = s32 @ np.sin(ph)
        power[i:i + chunk] = ar.astype(float) ** 2 + ai.astype(float) ** 2
    top = np.argpartition(power, -refine)[-refine:] if power.shape[0] > refine else np.arange(power.shape[0])
    a = np.concatenate([az[top], [0.0]])
    e = np.concatenate([el[top], [math.pi / 2 - 1e-6]])
    # adaptive gradient ascent, all candidates at once; the step is in radians of direction
    p, ga, ge = _power_grad_angles(b, signs, k2, a, e)
    step = np.full(a.shape, 0.2 / (k2 * max(float(np.abs(b).max()), 1e-9)))
    for _ in range(steps):
        ce = np.maximum(np.cos(e), 1e-3)
        ta, te = ga / ce, ge  # the gradient in the sphere's metric ds^2 = cos^2 e da^2 + de^2
        norm = np.sqrt(ta * ta + te * te) + 1e-300
        a_new = a + step * ta / norm / ce
        e_new = np.clip(e + step * te / norm, -math.pi / 2, math.pi / 2)
        p_new, ga_new, ge_new = _power_grad_angles(b, signs, k2, a_new, e_new)
        better = p_new > p
        a = np.where(better, a_new, a)
        e = np.where(better, e_new, e)
        p = np.where(better, p_new, p)
        ga = np.where(better, ga_new, ga)
        ge = np.where(better, ge_new, ge)
        step = np.where(better, step * 1.5, step * 0.4)
    best_grid = int(np.argmax(power))
    i = int(np.argmax(p))
    if power[best_grid] > p[i]:
        return float(power[best_grid]), float(az[best_grid]), float(el[best_grid])
    return float(p[i]), float(a[i] % (2 * math.pi)), float(e[i])


# ---- evaluation -----------------------------------------------------------------------------------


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
    dirs, w, idx = sector_samples(sectors, spec.wavelength_m, spec.box_m, oversample)
    rel = scattering.relative_to_incoherent(
        scattering.power_pattern(offsets, dirs, spec.wavelength_m, bits), n)
    wall = _overall_weights(w, idx, sectors)
    mean_rel = float(wall @ rel)
    per_mean = tuple(_db(float(w[idx == i] @ rel[idx == i])) for i in range(len(sectors)))
    per_peak = tuple(_db(float(rel[idx == i].max())) for i in range(len(sectors)))
    peak, paz, pel = peak_search(offsets, spec.wavelength_m, bits, grid_budget=peak_budget)
    peak = max(peak, float(rel.max() * n))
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


# ---- L-BFGS ---------------------------------------------------------------------------------------

# Continuation of the separation penalty: (weight, L-BFGS iteration share) per stage.
_PENALTY_STAGES = ((3.0, 0.55), (30.0, 0.25), (1000.0, 0.20))
_SEP_TARGET_MARGIN = 1.003  # the penalty aims a little beyond d_min, so the hard check rarely repairs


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
    phase = offsets @ prob.kdirs_t
    e = np.exp(1j * phase)  # (N, M)
    a = signs @ e
    cur = prob.value(offsets, signs)
    for _ in range(max_flips):
        cand = a[None, :] - 2.0 * signs[:, None] * e  # (N, M)
        pw = (cand.real**2 + cand.imag**2) / prob.n
        prob.evaluations += 1
        if prob.objective == Objective.MEAN:
            vals = np.log(np.maximum(pw @ prob.w, 1e-300))
        else:
            vals = np.log(np.maximum((pw**prob.p) @ prob.w, 1e-300)) / prob.p
        best = int(np.argmin(vals))
        if vals[best] >= cur - 1e-12:
            break
        a = cand[best]
        signs[best] = -signs[best]
        cur = float(vals[best])
    return signs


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


def synthesize(spec: FormationSpec, sectors, *, method: FormationMethod = FormationMethod.LBFGS, starts: int = 8,
               iterations: int = 200, generations: int = 300, population: int = 60,
               rng: np.random.Generator, warm_start: np.ndarray | None = None,
               warm_bits: np.ndarray | None = None, objective: str = Objective.MEAN,
               oversample: float = DEFAULT_OVERSAMPLE, zenith: bool = False, polish_iterations: int | None = None,
               progress: ProgressFn | None = None, peak_budget: int = 40000) -> FormationResult:
    """Find offsets (and phase bits) that minimize the swarm's RCS over the threat sectors.

    Parameters
    ----------
    spec : FormationSpec
    sectors : Sector or sequence of Sector
    method : FormationMethod
        ``LBFGS`` (multistart gradient descent, default) or ``GA`` (the paper's).
    starts : int
        L-BFGS: number of starts (a warm start counts as one).
    iterations : int
        L-BFGS: iteration budget per start (shared by the penalty continuation stages).
    generations, population : int
        GA only.
    rng : numpy.random.Generator
        Source of all randomness.
    warm_start : (N, 3) array, optional
        Offsets to start from (e.g. the neighbouring cell's formation); the result is never worse
        than this start (after repair of its separation, if needed).
    warm_bits : (N,) array, optional
        Phase bits of the warm start.
    objective : {"mean", "peak"}
        Sector mean of ``|AF|^2/N``, or its smooth maximum (p-norm, p = 8).
    oversample : float
        Sector sampling density of the final polish and of the reported figures
        (:func:`sector_samples`); the starts sample for their own extent, which is cheaper.
    zenith : bool
        Snap the heights so that the main lobe points to the zenith (:func:`align_zenith`),
        unless a sector reaches above 75 deg elevation or the box is thinner than lambda/2.
        This makes the maximum of the pattern exactly ``N^2`` and so halves the paper's ``S``,
        but the lattice costs about 0.5 dB of sector suppression on the Fig. 5 case (off by
        default: the planner's detection cost depends on ``|AF|^2/N``, not on ``S``).
    polish_iterations : int, optional
        Iterations of the final polish of the best start at full sampling (default
        ``iterations``).
    progress : callable(done, total), optional
        Called after each start (L-BFGS) or generation (GA).

    Returns
    -------
    FormationResult
        Figures from :func:`evaluate` on sector samples twice as dense as the optimizer's.
    """
    t0 = time.perf_counter()
    sectors = _as_sectors(sectors)
    method = FormationMethod(method)
    if objective not in Objective.ALL:
        raise SynthesisError(f"objective = {objective!r}: must be one of {', '.join(Objective.ALL)}")
    for name, value, lo in (("starts", starts, 1), ("iterations", iterations, 1), ("generations", generations, 1),
                            ("population", population, 4)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
            raise SynthesisError(f"{name} = {value!r}: must be an integer >= {lo}")
    if not isinstance(rng, np.random.Generator):
        raise SynthesisError(f"rng = {rng!r}: must be a numpy.random.Generator")
    _check_capacity(spec)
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
    zenith = bool(zenith) and _zenith_allowed(spec, sectors)
    polish = iterations if polish_iterations is None else int(polish_iterations)

    def problem(box) -> _Problem:
        dirs, w, idx = sector_samples(sectors, spec.wavelength_m, box, oversample)
        return _Problem(spec, dirs, _overall_weights(w, idx, sectors), objective)

    final = problem(spec.box_m)
    # candidates are ranked on the reporting samples, so "never worse than the warm start" holds
    # for the figures returned
    dirs_r, w_r, idx_r = sector_samples(sectors, spec.wavelength_m, spec.box_m, 2.0 * oversample)
    report = _Problem(spec, dirs_r, _overall_weights(w_r, idx_r, sectors), objective)
    evaluations = 0
    if method is FormationMethod.GA:
        b, signs = _ga(final, spec, rng, generations, population, warm_start, progress)
        if zenith:
            b = align_zenith(b, (signs < 0), spec.wavelength_m, spec.box_m)
            if _min_sep(b) < spec.min_separation_m:
                b = repair_separation(b, spec, frozen_z=True)
    else:
        candidates = []  # (value on the reporting samples, offsets, signs)
        done = 0
        fresh = starts
        if warm_start is not None:
            start = warm_start
            if _min_sep(start) < spec.min_separation_m or np.any(np.abs(start) > spec.half_box_m + 1e-9):
                start = repair_separation(start, spec)
            candidates.append((report.value(start, signs_warm), start, signs_warm))
            fresh -= 1
            b, sg, _ = _lbfgs_run(final, spec, start, signs_warm, iterations, _PENALTY_STAGES[1:], zenith)
            candidates.append((report.value(b, sg), b, sg))
            done += 1
            if progress:
                progress(done, starts)
        for i_start in range(fresh):
            x0 = compact_formation(spec, rng)
            signs0 = np.ones(n)
            if spec.phase_bits and i_start % 2 == 1:  # every other start from random bits
                signs0 = np.where(rng.random(n) < 0.5, -1.0, 1.0)
            prob = problem(_sampling_box(spec, x0))
            b, sg, _ = _lbfgs_run(prob, spec, x0, signs0, iterations, zenith=zenith)
            evaluations += prob.evaluations
            candidates.append((report.value(b, sg), b, sg))
            done += 1
            if progress:
                progress(done, starts)
        value, b, signs = min(candidates, key=lambda c: c[0])
        if warm_start is None or starts > 1:
            # polish the best start on the full sampling (its own sampling may have been coarse)
            if zenith:
                pb = _descend(final, b, signs, _bounds_fixed_z(spec, b[:, 2]), polish, _PENALTY_STAGES[-2:])
            else:
                pb = _descend(final, b, signs, _bounds(spec), polish, _PENALTY_STAGES[-2:])
            if _min_sep(pb) < spec.min_separation_m:
                pb = repair_separation(pb, spec, frozen_z=zenith)
            pv = report.value(pb, signs)
            if pv < value:
                value, b = pv, pb
    if _min_sep(b) < spec.min_separation_m:
        raise SynthesisError("internal: synthesized formation violates the minimum separation")
    bits = (signs < 0).astype(np.int8)
    return evaluate(spec, b, bits, sectors, oversample=2.0 * oversample, method=method.value,
                    seconds=time.perf_counter() - t0, evaluations=evaluations + final.evaluations + report.evaluations,
                    peak_budget=peak_budget)


# ---- the paper's genetic algorithm ----------------------------------------------------------------


def _ga(prob: _Problem, spec: FormationSpec, rng: np.random.Generator, generations: int, population: int,
        warm_start: np.ndarray | None, progress: ProgressFn | None):
    """Real-coded GA on offsets (+ binary genes for the bits): the paper's baseline (section 4.1).

    Fitness = objective + separation penalty (weight 30); tournament selection of size 3,
    blend crossover (BLX-0.3) of positions, uniform crossover of bits, Gaussian mutation of
    2 % of the genes with a step shrinking from 10 % to 1 % of the box, two elites kept.
    The best individual is repaired to the hard separation at the end.
    """
    n = prob.n
    h = spec.half_box_m
    lo, hi = -h, h
    span = np.maximum(2 * h, 1e-12)
    target = prob.d_min * _SEP_TARGET_MARGIN
    pop = np.stack([random_formation(spec, rng, s) for s in np.geomspace(0.35, 1.0, population)])
    if warm_start is not None:
        pop[0] = np.clip(warm_start, lo, hi)
    bits = np.zeros((population, n), dtype=bool)
    if spec.phase_bits:
        bits[1:] = rng.random((population - 1, n)) < 0.5

    def fitness(p, bt):
        signs = (1.0 - 2.0 * bt).astype(np.float32)
        phase = p.astype(np.float32) @ prob.kdirs_t32  # (P, N, M), float32 as in _Problem
        ar = np.einsum("pn,pnm->pm", signs, np.cos(phase)).astype(float)
        ai = np.einsum("pn,pnm->pm", signs, np.sin(phase)).astype(float)
        pw = (ar * ar + ai * ai) / n
        prob.evaluations += p.shape[0]
        if prob.objective == Objective.MEAN:
            f = np.log(np.maximum(pw @ prob.w, 1e-300))
        else:
            f = np.log(np.maximum((pw**prob.p) @ prob.w, 1e-300)) / prob.p
        if target > 0:
            diff = p[:, :, None, :] - p[:, None, :, :]
            d2 = (diff * diff).sum(axis=-1)
            viol = np.maximum(0.0, 1.0 - d2 / target**2)
            viol[:, np.arange(n), np.arange(n)] = 0.0
            f = f + 30.0 * 0.5 * (viol * viol).sum(axis=(1, 2))
        return f

    fit = fitness(pop, bits)
    elites = 2
    for g in range(generations):
        sigma = span * (0.10 * (0.1 ** (g / max(generations - 1, 1))))
        order = np.argsort(fit)
        new = np.empty_like(pop)
        new_bits = np.empty_like(bits)
        new[:elites] = pop[order[:elites]]
        new_bits[:elites] = bits[order[:elites]]
        m = population - elites
        t1 = rng.integers(0, population, size=(m, 3))
        t2 = rng.integers(0, population, size=(m, 3))
        p1 = t1[np.arange(m), np.argmin(fit[t1], axis=1)]
        p2 = t2[np.arange(m), np.argmin(fit[t2], axis=1)]
        alpha = rng.uniform(-0.3, 1.3, size=(m, n, 1))
        child = pop[p1] + alpha * (pop[p2] - pop[p1])
        mask = rng.random((m, n, 3)) < 0.02
        child = child + mask * rng.normal(size=(m, n, 3)) * sigma
        new[elites:] = np.clip(child, lo, hi)
        if spec.phase_bits:
            pick = rng.random((m, n)) < 0.5
            cb = np.where(pick, bits[p1], bits[p2])
            cb ^= rng.random((m, n)) < 0.02
            new_bits[elites:] = cb
        else:
            new_bits[elites:] = False
        pop, bits = new, new_bits
        fit = fitness(pop, bits)
        if progress:
            progress(g + 1, generations)
    best = int(np.argmin(fit))
    b = pop[best]
    if _min_sep(b) < spec.min_separation_m:
        b = repair_separation(b, spec)
    return b, 1.0 - 2.0 * bits[best].astype(float)
