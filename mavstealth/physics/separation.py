"""Minimum pairwise separation of point sets: the one kernel for formations and flown positions.

A formation's closest slot pair, the closest pair of a swarm at every time step, a fine
sampling of synchronized moves: all are :func:`closest_pairs` over a batch of point sets.
(The exact closest approach *during* straight moves is ``mavstealth.missions.separation``.)
"""

from __future__ import annotations

import numpy as np

# Pair distances computed at once (memory ~ 4 x 8 bytes each); larger batches go in chunks.
CHUNK_PAIRS = 2_000_000


def closest_pairs(points_m, chunk_pairs: int = CHUNK_PAIRS):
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


def min_separation_m(points_m):
    """Smallest distance between two points of each set, (..., N, 3) -> (...) (``inf`` if N < 2)."""
    return closest_pairs(points_m)[0]


def cross_distances_m(a_m, b_m):
    """Distance of every point of ``a`` to every point of ``b``: (..., A, 3), (..., B, 3) -> (..., A, B).

    The two-set form of :func:`closest_pairs` (e.g. one perturbed UAV against the planned others).
    """
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    # component by component (one (..., A, B) array per axis, not (..., A, B, 3)), summed in the
    # order numpy's einsum "...k,...k->..." takes over three: (x + z) + y
    dx, dy, dz = (a[..., :, None, k] - b[..., None, :, k] for k in range(3))
    return np.sqrt((dx * dx + dz * dz) + dy * dy)
