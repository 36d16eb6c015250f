"""Ant colony vs the exact optimum: brute force on tiny grids, Dijkstra on larger ones."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.planning.colony import ColonyParams, run
from mavstealth.model.errors import PlanningError
from mavstealth.planning.grid import GraphCost, Grid
from mavstealth.planning.dijkstra import shortest_path

SQ2 = math.sqrt(2.0)


def grid(nx, ny, blocked=None, start=(0, 0), goal=None):
    goal = goal or (nx - 1, ny - 1)
    blocked = np.zeros((ny, nx), bool) if blocked is None else blocked
    return Grid(nx * 5.0, ny * 5.0, 5.0, start, goal, blocked)


def brute_force(cost: GraphCost) -> float:
    """Minimum eq. (15) cost over every simple path (depth-first enumeration)."""
    g = cost.grid
    edge = cost.edge_cost()
    best = math.inf
    stack = [(g.start_node, float(cost.node_cost[g.start_node]), 1 << g.start_node)]
    while stack:
        u, c, seen = stack.pop()
        if c >= best:
            continue
        if u == g.goal_node:
            best = c
            continue
        for k, v in enumerate(cost.nbr[u]):
            if v >= 0 and not seen >> int(v) & 1:
                stack.append((int(v), c + edge[u, k], seen | 1 << int(v)))
    return best


def threat_pd(g, radars, r50_km=12.0):
    c = g.centers_km()
    pd = np.zeros(g.size)
    for x, y in radars:
        d = np.hypot(c[:, 0] - x, c[:, 1] - y)
        pd = 1 - (1 - pd) * (1 - 1 / (1 + np.exp((d - r50_km) / 2.0)))
    return pd


def test_open_grid_optimum_is_the_diagonal():
    g = grid(6, 6)
    cost = GraphCost.build(g, np.zeros(g.size), 0.5, 0.5, 5.0)
    res = run(cost, ColonyParams(ants=10, iterations=10), np.random.default_rng(0))
    assert res.cost == pytest.approx(0.5 * 5 * SQ2, rel=1e-12)
    assert [g.cell(n) for n in res.path] == [(i, i) for i in range(6)]


def test_a_wall_forces_the_known_detour():
    # 5 x 3 grid, start (0, 1), goal (4, 1); column 2 is a wall of Pd = 1 except its top cell.
    g = grid(5, 3, start=(0, 1), goal=(4, 1))
    pd = np.zeros(g.size)
    pd[[g.node(2, 0), g.node(2, 1)]] = 1.0
    alpha, beta = 0.9, 0.1
    cost = GraphCost.build(g, pd, alpha, beta, 5.0)
    # optimum: (0,1) -> (1,2) -> (2,2) -> (3,2) -> (4,1): two diagonals, two straight steps
    expected = beta * (2 * SQ2 + 2)
    assert shortest_path(cost).cost == pytest.approx(expected, rel=1e-12)
    res = run(cost, ColonyParams(ants=20, iterations=30), np.random.default_rng(1))
    assert res.cost == pytest.approx(expected, rel=1e-12)
    assert g.cell(res.path[2]) == (2, 2)


@settings(max_examples=25, deadline=None)
@given(nx=st.integers(2, 4), ny=st.integers(2, 4), seed=st.integers(0, 2**31), alpha=st.floats(0.1, 0.9))
def test_dijkstra_equals_brute_force_and_bounds_the_colony(nx, ny, seed, alpha):
    rng = np.random.default_rng(seed)
    g = grid(nx, ny)
    cost = GraphCost.build(g, rng.random(g.size) ** 3, alpha, 1 - alpha, 5.0)
    exact = brute_force(cost)
    ref = shortest_path(cost)
    assert ref.cost == pytest.approx(exact, rel=1e-12)
    res = run(cost, ColonyParams(ants=15, iterations=20), np.random.default_rng(seed))
    assert res.cost >= exact - 1e-12
    assert res.cost == pytest.approx(cost.path_cost(res.path), rel=1e-12)
    assert res.cost <= exact * 1.05  # tiny grids: the colony finds (nearly) the optimum
    assert np.all(np.diff(res.history) <= 0)


@pytest.mark.slow
def test_colony_within_one_percent_of_dijkstra_median_of_ten_seeds():
    g = grid(24, 24)
    pd = threat_pd(g, [(30, 45), (60, 70), (85, 40), (40, 95), (95, 95)])
    cost = GraphCost.build(g, pd, 0.5, 0.5, 5.0)
    ref = shortest_path(cost)
    gaps = [run(cost, ColonyParams(ants=30, iterations=60), np.random.default_rng(s)).cost / ref.cost - 1
            for s in range(10)]
    assert min(gaps) >= -1e-12
    assert np.median(gaps) <= 0.01, gaps


def test_same_seed_same_path():
    g = grid(10, 10)
    cost = GraphCost.build(g, threat_pd(g, [(25, 25)]), 0.5, 0.5, 5.0)
    a = run(cost, ColonyParams(ants=10, iterations=15), np.random.default_rng(7))
    b = run(cost, ColonyParams(ants=10, iterations=15), np.random.default_rng(7))
    assert a.path.tolist() == b.path.tolist() and a.history.tolist() == b.history.tolist()


def test_unreachable_goal_is_a_planning_error():
    blocked = np.zeros((4, 4), bool)
    blocked[:, 2] = True
    g = grid(4, 4, blocked=blocked)
    cost = GraphCost.build(g, np.zeros(g.size), 0.5, 0.5, 5.0)
    with pytest.raises(PlanningError, match="cannot be reached"):
        shortest_path(cost)
    with pytest.raises(PlanningError, match="no ant reached the goal"):
        run(cost, ColonyParams(ants=5, iterations=3), np.random.default_rng(0))


@pytest.mark.parametrize("kw, message", [
    (dict(ants=0), "ants = 0"), (dict(iterations=0), "iterations = 0"),
    (dict(evaporation=1.0), "evaporation = 1.0"), (dict(heuristic_weight=-1), "must be >= 0"),
])
def test_bad_colony_parameters(kw, message):
    with pytest.raises(ValueError, match=message):
        ColonyParams(**kw)
