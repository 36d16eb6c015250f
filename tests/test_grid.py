"""Grid rasterization, 8-connected moves, step lengths and eq. (15) on the graph."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.planning.grid import MOVES, GraphCost, Grid, cells_along, grid_from_scenario
from mavstealth.planning.dijkstra import shortest_path
from mavstealth.io.scenario_file import read_scenario
from paths import SHIPPED_SCENARIO

SQ2 = math.sqrt(2.0)


def open_grid(nx, ny, cell=5.0, start=(0, 0), goal=None):
    goal = goal or (nx - 1, ny - 1)
    return Grid(nx * cell, ny * cell, cell, start, goal, np.zeros((ny, nx), bool))


@pytest.mark.parametrize(
    "extent, cell, count",
    [(200.0, 5.0, 40), (10.0, 3.0, 4), (9.0, 3.0, 3), (9.0000000001, 3.0, 3), (2.0, 5.0, 1), (10.0, 2.5, 4)],
)
def test_cells_along(extent, cell, count):
    assert cells_along(extent, cell) == count


def test_partial_last_cell_is_clipped():
    g = Grid(10.0, 7.0, 3.0, (0, 0), (3, 2), np.zeros((3, 4), bool))
    x0, x1, y0, y1 = g.extents_km()
    assert (g.nx, g.ny) == (4, 3)
    assert x1[g.node(3, 0)] == 10.0 and x0[g.node(3, 0)] == 9.0
    assert y1[g.node(0, 2)] == 7.0
    np.testing.assert_allclose(g.centers_km()[g.node(3, 2)], [9.5, 6.5])


def test_moves_and_step_lengths():
    g = open_grid(4, 3)
    nbr, step = g.neighbours()
    # corner (0, 0): east, north, north-east only
    assert sorted(nbr[g.node(0, 0)][nbr[g.node(0, 0)] >= 0]) == sorted([g.node(1, 0), g.node(0, 1), g.node(1, 1)])
    interior = g.node(1, 1)
    assert (nbr[interior] >= 0).all()
    for k, (dx, dy) in enumerate(MOVES):
        assert nbr[interior, k] == g.node(1 + dx, 1 + dy)
        assert step[interior, k] == pytest.approx(5.0 * math.hypot(dx, dy), rel=1e-12)
    assert np.isnan(step[nbr < 0]).all()


def test_blocked_cells_are_never_entered_nor_left():
    blocked = np.zeros((3, 3), bool)
    blocked[1, 1] = True
    g = Grid(15, 15, 5, (0, 0), (2, 2), blocked)
    nbr, _ = g.neighbours()
    assert not (nbr == g.node(1, 1)).any()
    assert (nbr[g.node(1, 1)] == -1).all()


def test_reachable_respects_a_wall():
    blocked = np.zeros((5, 5), bool)
    blocked[2, :] = True  # a full row of radar sites
    g = Grid(25, 25, 5, (0, 0), (4, 4), blocked)
    seen = g.reachable().reshape(5, 5)
    assert seen[:2].all() and not seen[2:].any()


def test_grid_from_scenario_blocks_radar_cells():
    s = read_scenario(SHIPPED_SCENARIO)
    g = grid_from_scenario(s)
    assert (g.nx, g.ny, g.start, g.goal) == (40, 40, (0, 0), (39, 39))
    assert g.blocked.sum() == len(s.radars)
    for r in s.radars:
        assert g.blocked[int(r.y_km // 5), int(r.x_km // 5)]


def test_path_cost_eq15_by_hand():
    g = open_grid(3, 3)
    pd = np.zeros(9)
    pd[g.node(1, 1)] = 0.4
    pd[g.node(0, 0)] = 0.1
    cost = GraphCost.build(g, pd, alpha=0.3, beta=0.7, length_unit_km=5.0)
    diagonal = [g.node(0, 0), g.node(1, 1), g.node(2, 2)]
    assert cost.path_cost(diagonal) == pytest.approx(0.3 * 0.5 + 0.7 * 2 * SQ2)
    around = [g.node(0, 0), g.node(1, 0), g.node(2, 1), g.node(2, 2)]
    assert cost.path_cost(around) == pytest.approx(0.3 * 0.1 + 0.7 * (1 + SQ2 + 1))
    with pytest.raises(ValueError, match="not one 8-connected move"):
        cost.path_cost([g.node(0, 0), g.node(2, 2)])
    assert g.path_length_km(np.array(around)) == pytest.approx(5 * (2 + SQ2))


@settings(max_examples=40, deadline=None)
@given(
    nx=st.integers(2, 9), ny=st.integers(2, 9), seed=st.integers(0, 2**31), alpha=st.floats(0.05, 0.95),
)
def test_lower_bound_is_admissible(nx, ny, seed, alpha):
    g = open_grid(nx, ny)
    pd = np.random.default_rng(seed).random(g.size)
    cost = GraphCost.build(g, pd, alpha, 1 - alpha, 5.0)
    best = shortest_path(cost)
    assert cost.lower_bound_to_goal()[g.start_node] <= best.cost + 1e-12
    assert cost.path_cost(best.path) == pytest.approx(best.cost, rel=1e-12)
