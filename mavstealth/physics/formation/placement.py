"""Initial formations (random, compact lattice) and the hard repairs: separation and zenith alignment."""

from __future__ import annotations

import math

import numpy as np

from mavstealth.model.errors import SynthesisError
from mavstealth.physics.formation.spec import FormationSpec, _check_capacity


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
