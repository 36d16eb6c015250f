"""Minimum pairwise separation of point sets: the one kernel for formations and flown positions.

A formation's closest slot pair, the closest pair of a swarm at every time step, a fine
sampling of synchronized moves: all are :func:`closest_pairs` over a batch of point sets; the
closest pair of a long time series (the sim's separation monitor) is :func:`min_pair_distance`.
(The exact closest approach *during* straight moves is ``mavstealth.missions.separation``.)
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

# Pair distances computed at once (memory ~ 4 x 8 bytes each); larger batches go in chunks.
CHUNK_PAIRS = 2_000_000
#: Steps of a time series pruned together by :func:`min_pair_distance`.
CHUNK_STEPS = 64


def closest_pairs(points_m: npt.ArrayLike, chunk_pairs: int = CHUNK_PAIRS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smallest distance between two points of each set, and which two.

    Parameters
    ----------
    points_m : (..., N, 3) array
        Point sets (e.g. UAV positions per time step), metres.
    chunk_pairs : int
        Pair distances evaluated per chunk of the batch.

    Returns
    -------
    distance_m : (...) float array
        ``inf`` where ``N < 2``.
    i, j : (...) int arrays
        The pair (``i < j``; the first in ``numpy.triu_indices`` order on ties), -1 where ``N < 2``.
    """
    p = np.asarray(points_m, dtype=float)
    batch, n = p.shape[:-2], p.shape[-2]
    if n < 2:
        return np.full(batch, np.inf)[()], np.full(batch, -1)[()], np.full(batch, -1)[()]
    flat = p.reshape((-1,) + p.shape[-2:])
    iu, ju = np.triu_indices(n, 1)
    dist = np.empty(flat.shape[0])
    pair = np.empty(flat.shape[0], dtype=np.int64)
    step = max(1, chunk_pairs // len(iu))
    for a in range(0, flat.shape[0], step):
        diff = flat[a:a + step, iu] - flat[a:a + step, ju]
        d = np.sqrt((diff * diff).sum(axis=-1))  # (chunk, pairs)
        k = np.argmin(d, axis=1)
        dist[a:a + step] = d[np.arange(d.shape[0]), k]
        pair[a:a + step] = k
    return dist.reshape(batch)[()], iu[pair].reshape(batch)[()], ju[pair].reshape(batch)[()]


def min_separation_m(points_m: npt.ArrayLike) -> np.ndarray:
    """Smallest distance between two points of each set, (..., N, 3) -> (...) (``inf`` if N < 2)."""
    return closest_pairs(points_m)[0]


def cross_distances_m(a_m: npt.ArrayLike, b_m: npt.ArrayLike) -> np.ndarray:
    """Distance of every point of ``a`` to every point of ``b``: (..., A, 3), (..., B, 3) -> (..., A, B).

    The two-set form of :func:`closest_pairs` (e.g. one perturbed UAV against the planned others).
    """
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    # component by component (one (..., A, B) array per axis, not (..., A, B, 3)), summed in the
    # order numpy's einsum "...k,...k->..." takes over three: (x + z) + y
    dx, dy, dz = (a[..., :, None, k] - b[..., None, :, k] for k in range(3))
    return np.sqrt((dx * dx + dz * dz) + dy * dy)


def min_pair_distance(p: np.ndarray, chunk_steps: int = CHUNK_STEPS) -> tuple[float, int, int, int]:
    """Exact smallest distance between two of N points over m steps, with pruning.

    The time-series form of :func:`closest_pairs` (a swarm's flown positions): pairs are pruned per
    chunk of ``chunk_steps`` steps with a lower bound (distance at the chunk start minus the
    largest relative moves), so the minimum is exact without computing all pairs at every step.

    Parameters
    ----------
    p : (3, N, m) array
        Positions, metres (axis, point, step).
    chunk_steps : int

    Returns
    -------
    distance_m, i, j, step
    """
    _, n, m = p.shape
    if n < 2 or m == 0:
        return math.inf, -1, -1, -1
    iu, ju = np.triu_indices(n, 1)
    best = (math.inf, -1, -1, -1)
    for a in range(0, m, chunk_steps):
        b = min(m, a + chunk_steps)
        q = p[..., a:b]
        c = q.mean(axis=1, keepdims=True)
        rel = q - c
        drift = np.sqrt(((rel - rel[..., :1]) ** 2).sum(axis=0)).max(axis=1)  # (N,)
        d0v = q[:, iu, 0] - q[:, ju, 0]
        d0 = np.sqrt((d0v * d0v).sum(axis=0))
        lower = d0 - drift[iu] - drift[ju]
        upper = min(float(d0.min()), best[0])
        cand = np.nonzero(lower <= upper)[0]
        if cand.size == 0:
            continue
        dv = q[:, iu[cand], :] - q[:, ju[cand], :]
        dist = np.sqrt((dv * dv).sum(axis=0))  # (pairs, steps)
        flat = int(np.argmin(dist))
        pi, s = divmod(flat, dist.shape[1])
        if dist[pi, s] < best[0]:
            best = (float(dist[pi, s]), int(iu[cand[pi]]), int(ju[cand[pi]]), a + s)
    return best
