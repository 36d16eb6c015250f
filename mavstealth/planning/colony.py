"""Ant colony path search on the grid (the paper's Fig. 2), minimizing eq. (15).

The loop of Fig. 2: initialize pheromone; every iteration each ant walks from the start cell,
choosing among the 8-connected moves with probability ``tau^a eta^b`` (pheromone ``tau``,
heuristic ``eta``), never re-entering a cell it has visited; the paths that reach the goal are
costed with eq. (15); pheromone evaporates by ``rho`` and the best paths deposit ``1/cost``;
after the last iteration the best path found is returned.

Details the paper leaves open, chosen here:

* pheromone lives on moves (cell, direction), bounded as in the MAX-MIN ant system
  (``tau_max = 1 / (rho C_best)``, ``tau_min = tau_max / (2 L_best)``, L the best path's moves),
  which keeps the colony from freezing on an early path;
* both the iteration's best ant and the best path so far deposit;
* the heuristic is the inverse reduced cost of a move, ``1 / (w(u, v) + h(v) - h(u) + c)``, with
  ``h`` the admissible length-only cost-to-go (octile distance) and ``c`` the cost of the cheapest
  step: it prefers cheap cells and moves toward the goal, and uses no information beyond the
  cost of the move itself and the goal's position;
* after ``restart_after`` iterations without improvement the pheromone is reset to
  ``tau_max`` (the MAX-MIN restart), the best path so far being kept;
* ants move in lockstep (vectorized with numpy); an ant that is boxed in by its own path, or
  exceeds ``max_steps`` moves, dies;
* the iteration's best path is improved by a local search before it deposits (ACO with local
  search, as in Dorigo and Stuetzle's MMAS): a cell between two path cells is replaced by a
  cheaper common neighbour, or dropped when its two neighbours are one move apart, until no
  such change lowers eq. (15). It only looks at three consecutive cells at a time.

The exact optimum of the same problem is :func:`mavstealth.planning.dijkstra.shortest_path`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mavstealth.model.errors import PlanningError
from mavstealth.planning.grid import MOVES, GraphCost

HEURISTIC_OFFSET = 1.0  # c in the heuristic, in units of the cheapest step


@dataclass(frozen=True)
class ColonyParams:
    """Ant colony settings (``scenario.planner`` holds the same names)."""

    ants: int = 40
    iterations: int = 150
    evaporation: float = 0.1
    pheromone_weight: float = 1.0
    heuristic_weight: float = 3.0
    max_steps: int | None = None  # default: 3 (nx + ny)
    restart_after: int | None = 25  # MMAS restart: pheromone back to tau_max after this many idle iterations

    def __post_init__(self):
        if self.ants < 1:
            raise ValueError(f"ants = {self.ants}: must be >= 1")
        if self.iterations < 1:
            raise ValueError(f"iterations = {self.iterations}: must be >= 1")
        if not 0.0 < self.evaporation < 1.0:
            raise ValueError(f"evaporation = {self.evaporation}: must be in (0, 1)")
        if self.pheromone_weight < 0 or self.heuristic_weight < 0:
            raise ValueError("pheromone_weight and heuristic_weight must be >= 0")

    @classmethod
    def from_planner(cls, planner) -> "ColonyParams":
        return cls(
            ants=planner.ants,
            iterations=planner.iterations,
            evaporation=planner.evaporation,
            pheromone_weight=planner.pheromone_weight,
            heuristic_weight=planner.heuristic_weight,
        )


@dataclass(frozen=True)
class ColonyResult:
    """Best path (node ids start -> goal), its eq. (15) cost, and the convergence history.

    ``history[i]`` is the best cost found up to iteration ``i`` (inf before any ant arrived);
    ``arrived[i]`` the fraction of ants that reached the goal in iteration ``i``.
    """

    path: np.ndarray
    cost: float
    history: np.ndarray
    arrived: np.ndarray
    seconds: float


def run(
    graph: GraphCost,
    params: ColonyParams,
    rng: np.random.Generator,
    progress: Callable[[int, float], None] | None = None,
) -> ColonyResult:
    """Run the colony; ``progress(iteration, best_cost)`` is called after every iteration."""
    t0 = time.perf_counter()
    g = graph.grid
    nbr = graph.nbr
    edge = graph.edge_cost()
    valid = nbr >= 0
    start, goal = g.start_node, g.goal_node
    max_steps = params.max_steps or 3 * (g.nx + g.ny)

    h = graph.lower_bound_to_goal()
    finite = np.isfinite(edge)
    cheapest = float(np.nanmin(np.where(finite, np.nan_to_num(graph.step_cost, nan=np.inf), np.inf)))
    reduced = np.where(finite, edge + h[np.clip(nbr, 0, None)] - h[:, None], np.inf)
    eta = np.where(finite, 1.0 / (np.maximum(reduced, 0.0) + HEURISTIC_OFFSET * cheapest), 0.0)
    eta_b = eta ** params.heuristic_weight

    rho = params.evaporation
    tau_max = 1.0 / (rho * max(float(h[start] + graph.node_cost[start]), 1e-12))
    tau_min = tau_max / (2.0 * max(g.nx, g.ny))
    tau = np.full(nbr.shape, tau_max)

    best_path: np.ndarray | None = None
    best_cost = np.inf
    history = np.empty(params.iterations)
    arrived = np.empty(params.iterations)
    ants = params.ants
    rows = np.arange(ants)

    idle = 0
    for it in range(params.iterations):
        if params.restart_after and idle >= params.restart_after:
            tau[:] = tau_max  # stagnation: forget the trails, keep the best path (MMAS restart)
            idle = 0
        weight = np.where(valid, tau ** params.pheromone_weight * eta_b, 0.0)
        pos = np.full(ants, start, dtype=np.int64)
        cost = np.full(ants, float(graph.node_cost[start]))
        moving = np.ones(ants, dtype=bool)
        reached = np.zeros(ants, dtype=bool)
        visited = np.zeros((ants, g.size), dtype=bool)
        visited[:, start] = True
        paths = np.full((ants, max_steps + 1), -1, dtype=np.int64)
        moves = np.full((ants, max_steps), -1, dtype=np.int64)
        paths[:, 0] = start
        for step in range(max_steps):
            a = rows[moving]
            if a.size == 0:
                break
            u = pos[a]
            cand = nbr[u]
            free = (cand >= 0) & ~visited[a[:, None], np.clip(cand, 0, None)]
            w = weight[u] * free
            total = w.sum(axis=1)
            stuck = total <= 0.0
            if stuck.any():
                moving[a[stuck]] = False
                a, u, cand, w, total = a[~stuck], u[~stuck], cand[~stuck], w[~stuck], total[~stuck]
                if a.size == 0:
                    break
            r = rng.random(a.size) * total
            k = np.minimum((np.cumsum(w, axis=1) <= r[:, None]).sum(axis=1), 7)
            v = cand[np.arange(a.size), k]
            cost[a] += edge[u, k]
            pos[a] = v
            visited[a, v] = True
            paths[a, step + 1] = v
            moves[a, step] = k
            at_goal = v == goal
            reached[a[at_goal]] = True
            moving[a[at_goal]] = False
        arrived[it] = reached.mean()

        if reached.any():
            costs = np.where(reached, cost, np.inf)
            i_best = int(np.argmin(costs))
            it_cost = float(costs[i_best])
            n_moves = int((moves[i_best] >= 0).sum())
            it_nodes, it_moves_cost = improve_locally(paths[i_best][: n_moves + 1], edge, nbr, g.nx)
            it_cost = float(graph.node_cost[start]) + it_moves_cost
            it_moves = moves_of(it_nodes, g.nx)
            idle = 0 if it_cost < best_cost - 1e-12 else idle + 1
            if it_cost < best_cost:
                best_cost = it_cost
                best_path = it_nodes.copy()
                best_moves = it_moves.copy()
            tau *= 1.0 - rho
            for nodes, ks, c in ((it_nodes, it_moves, it_cost), (best_path, best_moves, best_cost)):
                tau[nodes[:-1], ks] += 1.0 / c
            tau_max = 1.0 / (rho * best_cost)
            tau_min = tau_max / (2.0 * max(len(best_moves), 1))
            np.clip(tau, tau_min, tau_max, out=tau)
        else:
            idle += 1
            tau *= 1.0 - rho
            np.clip(tau, tau_min, tau_max, out=tau)
        history[it] = best_cost
        if progress is not None:
            progress(it, best_cost)

    if best_path is None:
        raise PlanningError(
            f"no ant reached the goal cell {g.goal} in {params.iterations} iterations of {ants} ants "
            f"(max_steps {max_steps})"
        )
    return ColonyResult(
        path=best_path,
        cost=float(best_cost),
        history=history,
        arrived=arrived,
        seconds=time.perf_counter() - t0,
    )


# Move index k of MOVES for (dx + 1, dy + 1).
_MOVE_INDEX = np.full((3, 3), -1, dtype=np.int64)
for _k, (_dx, _dy) in enumerate(MOVES):
    _MOVE_INDEX[_dx + 1, _dy + 1] = _k


def moves_of(nodes: np.ndarray, nx: int) -> np.ndarray:
    """Move indices (len - 1,) of a node path."""
    x, y = nodes % nx, nodes // nx
    return _MOVE_INDEX[np.diff(x) + 1, np.diff(y) + 1]


def improve_locally(nodes: np.ndarray, edge: np.ndarray, nbr: np.ndarray, nx: int) -> tuple[np.ndarray, float]:
    """Three-cell local search on a node path (start and goal kept).

    ``edge`` (size, 8) holds the move costs (inf for no move), ``nbr`` the targets, ``nx`` the
    grid width. Returns the improved path and the sum of its move costs (eq. 15 without the
    start cell's own term, which no change touches).
    """
    path = [int(n) for n in nodes]
    nx_ = nx
    lookup = {}

    def cost(a: int, b: int) -> float:
        key = (a, b)
        if key not in lookup:
            dx, dy = b % nx_ - a % nx_, b // nx_ - a // nx_
            k = _MOVE_INDEX[dx + 1, dy + 1] if abs(dx) <= 1 and abs(dy) <= 1 else -1
            lookup[key] = float(edge[a, k]) if k >= 0 and nbr[a, k] == b else np.inf
        return lookup[key]

    improved = True
    while improved:
        improved = False
        on_path = set(path)
        i = 0
        while i + 2 < len(path):
            a, m, b = path[i], path[i + 1], path[i + 2]
            current = cost(a, m) + cost(m, b)
            direct = cost(a, b)
            if direct < current - 1e-12:
                del path[i + 1]
                on_path.discard(m)
                improved = True
                continue
            best_m, best = m, current
            for c in nbr[a]:
                c = int(c)
                if c < 0 or c in on_path:
                    continue
                alt = cost(a, c) + cost(c, b)
                if alt < best - 1e-12:
                    best_m, best = c, alt
            if best_m != m:
                path[i + 1] = best_m
                on_path.discard(m)
                on_path.add(best_m)
                improved = True
            i += 1
    arr = np.array(path, dtype=np.int64)
    total = float(sum(cost(u, v) for u, v in zip(path[:-1], path[1:])))
    return arr, total
