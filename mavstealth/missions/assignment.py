"""UAV -> formation-slot assignment between consecutive formations.

UAVs are interchangeable between slots (the phase bit belongs to the slot and is switched on
the UAV), so at every formation change the UAVs may take any permutation of the new slots.

* :func:`bottleneck_assignment`: minimizes the largest move (which sets the transition
  length), then, among the assignments with that largest move, the sum of squared moves.
  Feasibility of a threshold is a perfect-matching test on the bipartite graph of moves
  below it (a zero-cost ``linear_sum_assignment`` on the forbidden moves), searched by
  bisection on the distinct move lengths between a lower bound (every UAV and every slot
  needs some move) and the largest move of the sum-of-squares assignment.
* :func:`min_square_assignment`: minimizes the sum of squared moves. With synchronized
  straight-line motion this is the assignment of CAPT (Turpin, Michael, Kumar, IJRR 2014),
  which is collision-free whenever start and goal positions are at least 2*sqrt(2) radii
  apart; it is the first fallback when the bottleneck assignment violates separation.

Everything here is pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def move_lengths_m(from_m: np.ndarray, to_m: np.ndarray) -> np.ndarray:
    """Distance matrix ``D[i, j] = |to[j] - from[i]|``, shape (N, N), metres."""
    a = np.asarray(from_m, dtype=float)
    b = np.asarray(to_m, dtype=float)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"from_m {a.shape} and to_m {b.shape} must both be (N, 3)")
    return np.linalg.norm(b[None, :, :] - a[:, None, :], axis=-1)


def _perfect_matching_exists(mask: np.ndarray) -> bool:
    """Whether the bipartite graph ``mask`` (allowed UAV -> slot moves) has a perfect matching."""
    rows, cols = linear_sum_assignment(~mask)  # zero cost iff every UAV gets an allowed slot
    return not bool((~mask)[rows, cols].any())


def bottleneck_assignment(from_m: np.ndarray, to_m: np.ndarray) -> np.ndarray:
    """Slot of each UAV that minimizes the largest move, then the sum of squared moves.

    Parameters
    ----------
    from_m : ndarray, shape (N, 3)
        Current positions of the UAVs (offsets from the swarm reference), metres.
    to_m : ndarray, shape (N, 3)
        Slots of the next formation, metres.

    Returns
    -------
    ndarray of int, shape (N,)
        ``perm[i]`` is the row of ``to_m`` that UAV ``i`` flies to.
    """
    d = move_lengths_m(from_m, to_m)
    rows, cols = linear_sum_assignment(d**2)
    upper = d[rows, cols].max()  # feasible
    lower = max(d.min(axis=1).max(), d.min(axis=0).max())  # nothing below is feasible
    levels = np.unique(d[(d >= lower) & (d <= upper)])
    lo, hi = 0, len(levels) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if _perfect_matching_exists(d <= levels[mid]):
            hi = mid
        else:
            lo = mid + 1
    threshold = levels[lo]
    big = 1.0 + float((d**2).sum())  # larger than any feasible sum of squares
    cost = np.where(d <= threshold, d**2, big)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(len(rows), dtype=int)
    perm[rows] = cols
    return perm


def min_square_assignment(from_m: np.ndarray, to_m: np.ndarray) -> np.ndarray:
    """Slot of each UAV minimizing the sum of squared moves (CAPT), shape (N,)."""
    d = move_lengths_m(from_m, to_m)
    rows, cols = linear_sum_assignment(d**2)
    perm = np.empty(len(rows), dtype=int)
    perm[rows] = cols
    return perm


def largest_move_m(from_m: np.ndarray, to_m: np.ndarray, perm: np.ndarray) -> float:
    """Largest move of an assignment, metres."""
    a = np.asarray(from_m, dtype=float)
    b = np.asarray(to_m, dtype=float)[np.asarray(perm)]
    return float(np.linalg.norm(b - a, axis=1).max()) if len(a) else 0.0
