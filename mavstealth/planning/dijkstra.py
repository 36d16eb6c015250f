"""Exact reference: Dijkstra on the same graph and the same eq. (15) cost as the ant colony.

The cost is additive over cells and non-negative, so Dijkstra returns the optimum the ant
colony can at best equal (``scipy.sparse.csgraph.dijkstra``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mavstealth.model.errors import PlanningError
from mavstealth.planning.grid import GraphCost


@dataclass(frozen=True)
class ShortestPath:
    """``path``: node ids start -> goal; ``cost``: eq. (15) including the start cell."""

    path: np.ndarray
    cost: float


def shortest_path(graph: GraphCost) -> ShortestPath:
    """The exact optimum of eq. (15) from the start cell to the goal cell."""
    g = graph.grid
    edge = graph.edge_cost()
    rows, ks = np.nonzero(np.isfinite(edge))
    # Every step has a positive length term, so no edge weight is 0 (csgraph's "no edge").
    matrix = csr_matrix((edge[rows, ks], (rows, graph.nbr[rows, ks])), shape=(g.size, g.size))
    dist, pred = dijkstra(matrix, directed=True, indices=g.start_node, return_predecessors=True)
    goal = g.goal_node
    if not np.isfinite(dist[goal]):
        raise PlanningError(
            f"goal cell {g.goal} cannot be reached from start cell {g.start}: blocked cells (radar sites) cut it off"
        )
    path = [goal]
    while path[-1] != g.start_node:
        path.append(int(pred[path[-1]]))
    path = np.array(path[::-1], dtype=np.int64)
    return ShortestPath(path=path, cost=float(dist[goal] + graph.node_cost[g.start_node]))


def distances(graph: GraphCost, from_start: bool = True) -> np.ndarray:
    """Optimal eq. (15) costs (size,) from the start cell to every cell, or from every cell to the goal.

    ``from_start``: the cost of reaching ``c`` including both end cells' own terms.
    Otherwise: the cost from ``c`` (its own term excluded) to the goal. Their sum is the cheapest
    start -> c -> goal cost. Unreachable cells get ``inf``.
    """
    g = graph.grid
    edge = graph.edge_cost()
    rows, ks = np.nonzero(np.isfinite(edge))
    matrix = csr_matrix((edge[rows, ks], (rows, graph.nbr[rows, ks])), shape=(g.size, g.size))
    if from_start:
        return dijkstra(matrix, directed=True, indices=g.start_node) + graph.node_cost[g.start_node]
    return dijkstra(matrix.T.tocsr(), directed=True, indices=g.goal_node)
