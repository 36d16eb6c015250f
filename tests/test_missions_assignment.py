"""UAV -> slot assignment: bottleneck and sum-of-squares against brute force over permutations."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.missions.assignment import bottleneck_assignment, largest_move_m, min_square_assignment, move_lengths_m


def _brute(a, b):
    d = move_lengths_m(a, b)
    n = len(a)
    best_max = min(max(d[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n)))
    best_sq_within = min(
        sum(d[i, p[i]] ** 2 for i in range(n))
        for p in itertools.permutations(range(n))
        if max(d[i, p[i]] for i in range(n)) <= best_max + 1e-12
    )
    best_sq = min(sum(d[i, p[i]] ** 2 for i in range(n)) for p in itertools.permutations(range(n)))
    return best_max, best_sq_within, best_sq


@given(st.integers(2, 6), st.integers(0, 2**32 - 1))
@settings(max_examples=120, deadline=None)
def test_against_brute_force(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-15, 15, (n, 3))
    b = rng.uniform(-15, 15, (n, 3))
    best_max, best_sq_within, best_sq = _brute(a, b)
    perm = bottleneck_assignment(a, b)
    assert sorted(perm.tolist()) == list(range(n))
    assert largest_move_m(a, b, perm) <= best_max + 1e-9
    d = move_lengths_m(a, b)
    assert sum(d[i, perm[i]] ** 2 for i in range(n)) <= best_sq_within + 1e-9
    perm2 = min_square_assignment(a, b)
    assert sum(d[i, perm2[i]] ** 2 for i in range(n)) <= best_sq + 1e-9


def test_bottleneck_trades_sum_for_largest_move():
    # found by random search: the two optima differ (moves in metres)
    a = np.array([[3.0, -1, 0], [3, 4, 0], [0, 3, 0]])
    b = np.array([[0.0, 4, 0], [3, 3, 0], [-2, 1, 0]])
    bn, sq = bottleneck_assignment(a, b), min_square_assignment(a, b)
    assert bn.tolist() == [1, 0, 2] and sq.tolist() == [2, 1, 0]
    assert largest_move_m(a, b, bn) == 4.0
    assert largest_move_m(a, b, sq) == np.sqrt(29.0)
    d = move_lengths_m(a, b)
    assert (d[np.arange(3), bn] ** 2).sum() == 33.0 and round((d[np.arange(3), sq] ** 2).sum(), 9) == 31.0


def test_identity_for_identical_formations():
    rng = np.random.default_rng(3)
    a = rng.uniform(-15, 15, (31, 3))
    perm = bottleneck_assignment(a, a)
    assert (perm == np.arange(31)).all()
