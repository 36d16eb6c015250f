"""Rasterization of the region into square cells, 8-connected moves and eq. (15) on the graph.

The paper (section 4) rasterizes the region; each cell is one trajectory segment flown with one
formation. Cell ``(ix, iy)`` covers ``[ix c, (ix+1) c] x [iy c, (iy+1) c]`` km (the last column
and row are clipped to the region when its size is not a multiple of ``c``). A cell is also a
graph node with id ``iy * nx + ix``; maps over the cells are arrays of shape ``(ny, nx)``.

Cells holding a radar site are blocked: the swarm never flies over a radar (its Pd is 1 there
anyway), which also gives "unreachable goal" a meaning.

Eq. (15), ``f = alpha sum P_i + beta sum d_i``, is made dimensionless by counting lengths in
``length_unit_km`` (default: the cell size, so a straight step costs ``beta`` and a diagonal one
``sqrt(2) beta``): entering cell ``v`` from ``u`` costs ``alpha P_v + beta d_uv / unit``, and a
path also pays ``alpha P_start`` for its first cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The eight moves (dx, dy): straight ones first, then the diagonals.
MOVES = np.array([(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)], dtype=np.int64)


@dataclass(frozen=True)
class Grid:
    """A rasterized rectangular region.

    Parameters
    ----------
    width_km, height_km : float
        Region extent along x (east) and y (north).
    cell_size_km : float
        Side of a square cell.
    start, goal : tuple of int
        ``(ix, iy)`` of the start and goal cells.
    blocked : (ny, nx) bool array
        Cells the swarm may not enter (radar sites).
    """

    width_km: float
    height_km: float
    cell_size_km: float
    start: tuple[int, int]
    goal: tuple[int, int]
    blocked: np.ndarray

    def __post_init__(self):
        blocked = np.array(self.blocked, dtype=bool)
        if blocked.shape != (self.ny, self.nx):
            raise ValueError(f"blocked has shape {blocked.shape}: must be ({self.ny}, {self.nx})")
        blocked.setflags(write=False)
        object.__setattr__(self, "blocked", blocked)

    # ---- size and geometry ------------------------------------------------------------------

    @property
    def nx(self) -> int:
        return cells_along(self.width_km, self.cell_size_km)

    @property
    def ny(self) -> int:
        return cells_along(self.height_km, self.cell_size_km)

    @property
    def size(self) -> int:
        return self.nx * self.ny

    @property
    def start_node(self) -> int:
        return self.node(*self.start)

    @property
    def goal_node(self) -> int:
        return self.node(*self.goal)

    def node(self, ix: int, iy: int) -> int:
        return iy * self.nx + ix

    def cell(self, node: int) -> tuple[int, int]:
        return node % self.nx, node // self.nx

    def cell_of_point(self, x_km: float, y_km: float) -> tuple[int, int]:
        """The cell holding a point (points on the far edge belong to the last cell)."""
        return cell_of_point(x_km, y_km, self.cell_size_km, self.nx, self.ny)

    def extents_km(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``x0, x1, y0, y1`` (size,) of every cell, km, in node order."""
        c = self.cell_size_km
        ix = np.arange(self.size) % self.nx
        iy = np.arange(self.size) // self.nx
        x0 = ix * c
        y0 = iy * c
        return x0, np.minimum(x0 + c, self.width_km), y0, np.minimum(y0 + c, self.height_km)

    def centers_km(self) -> np.ndarray:
        """Cell centers (size, 2), km, in node order (the middle of the clipped extent)."""
        x0, x1, y0, y1 = self.extents_km()
        return np.stack([(x0 + x1) / 2.0, (y0 + y1) / 2.0], axis=-1)

    # ---- moves ---------------------------------------------------------------------------------

    def neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        """The 8-connected moves of every node.

        Returns
        -------
        nbr : (size, 8) int array
            Node reached by each move of :data:`MOVES`, ``-1`` where the move leaves the region
            or enters a blocked cell.
        step_km : (size, 8) float array
            Distance between the two cell centers, km (``nan`` where ``nbr`` is ``-1``).
        """
        nodes = np.arange(self.size)
        ix = nodes % self.nx
        iy = nodes // self.nx
        tx = ix[:, None] + MOVES[None, :, 0]
        ty = iy[:, None] + MOVES[None, :, 1]
        inside = (tx >= 0) & (tx < self.nx) & (ty >= 0) & (ty < self.ny)
        nbr = np.where(inside, ty * self.nx + tx, -1)
        flat_blocked = self.blocked.reshape(-1)
        nbr = np.where(inside & ~flat_blocked[np.clip(nbr, 0, None)], nbr, -1)
        nbr[flat_blocked] = -1  # nothing leaves a blocked cell either
        centers = self.centers_km()
        d = centers[np.clip(nbr, 0, None)] - centers[:, None, :]
        step_km = np.where(nbr >= 0, np.hypot(d[..., 0], d[..., 1]), np.nan)
        return nbr, step_km

    def reachable(self) -> np.ndarray:
        """Bool (size,) of the nodes reachable from the start cell (breadth-first, cheap)."""
        nbr, _ = self.neighbours()
        seen = np.zeros(self.size, dtype=bool)
        seen[self.start_node] = True
        frontier = np.array([self.start_node])
        while frontier.size:
            nxt = nbr[frontier].reshape(-1)
            nxt = np.unique(nxt[nxt >= 0])
            nxt = nxt[~seen[nxt]]
            seen[nxt] = True
            frontier = nxt
        return seen

    def path_length_km(self, path: np.ndarray) -> float:
        """Length (km) of a node path through the cell centers."""
        c = self.centers_km()[np.asarray(path)]
        return float(np.hypot(*np.diff(c, axis=0).T).sum()) if len(c) > 1 else 0.0


def cells_along(extent_km: float, cell_size_km: float) -> int:
    """Number of cells covering ``extent_km`` (a partial last cell counts)."""
    return max(1, math.ceil(extent_km / cell_size_km - 1e-9))


def cell_of_point(x_km: float, y_km: float, cell_size_km: float, nx: int, ny: int) -> tuple[int, int]:
    return (min(max(int(x_km // cell_size_km), 0), nx - 1), min(max(int(y_km // cell_size_km), 0), ny - 1))


def grid_from_scenario(scenario) -> Grid:
    """The scenario's grid, with the cells of radar sites blocked."""
    reg = scenario.region
    c = reg.cell_size_km
    nx, ny = cells_along(reg.width_km, c), cells_along(reg.height_km, c)
    blocked = np.zeros((ny, nx), dtype=bool)
    for radar in scenario.radars:
        if 0 <= radar.x_km <= reg.width_km and 0 <= radar.y_km <= reg.height_km:
            ix, iy = cell_of_point(radar.x_km, radar.y_km, c, nx, ny)
            blocked[iy, ix] = True
    return Grid(
        width_km=reg.width_km,
        height_km=reg.height_km,
        cell_size_km=c,
        start=cell_of_point(scenario.start.x_km, scenario.start.y_km, c, nx, ny),
        goal=cell_of_point(scenario.goal.x_km, scenario.goal.y_km, c, nx, ny),
        blocked=blocked,
    )


@dataclass(frozen=True)
class GraphCost:
    """Eq. (15) on the grid graph, dimensionless.

    ``node_cost[v] = alpha P_v`` is paid on entering cell ``v`` (and for the start cell),
    ``step_cost[u, k] = beta step_km[u, k] / length_unit_km`` for move ``k`` out of ``u``.
    """

    grid: Grid
    nbr: np.ndarray  # (size, 8)
    node_cost: np.ndarray  # (size,)
    step_cost: np.ndarray  # (size, 8), nan where nbr == -1

    @classmethod
    def build(cls, grid: Grid, pd_cell, alpha: float, beta: float, length_unit_km: float) -> "GraphCost":
        """From the per-cell Pd map ``pd_cell`` ((ny, nx) or (size,)) and the weights."""
        pd = np.asarray(pd_cell, dtype=float).reshape(-1)
        if pd.shape != (grid.size,):
            raise ValueError(f"pd_cell has {pd.size} values: the grid has {grid.size} cells")
        nbr, step_km = grid.neighbours()
        return cls(grid=grid, nbr=nbr, node_cost=alpha * pd, step_cost=beta * step_km / length_unit_km)

    def edge_cost(self) -> np.ndarray:
        """(size, 8) cost of each move, ``inf`` where there is no move."""
        target = self.node_cost[np.clip(self.nbr, 0, None)]
        return np.where(self.nbr >= 0, target + np.nan_to_num(self.step_cost, nan=0.0), np.inf)

    def path_cost(self, path) -> float:
        """Eq. (15) of a node path (start cell included); raises ``ValueError`` on a non-move."""
        path = np.asarray(path, dtype=np.int64)
        total = float(self.node_cost[path[0]])
        for u, v in zip(path[:-1], path[1:]):
            k = np.flatnonzero(self.nbr[u] == v)
            if k.size == 0:
                raise ValueError(f"nodes {int(u)} -> {int(v)} are not one 8-connected move")
            total += float(self.node_cost[v] + self.step_cost[u, k[0]])
        return total

    def lower_bound_to_goal(self) -> np.ndarray:
        """Admissible cost-to-go (size,): beta times the octile distance to the goal, in units.

        Every step costs at least its length term and every Pd is >= 0, so this never exceeds
        the true cost; it is the ant colony's (and A*'s) goal heuristic.
        """
        g = self.grid
        nodes = np.arange(g.size)
        dx = np.abs(nodes % g.nx - g.goal[0])
        dy = np.abs(nodes // g.nx - g.goal[1])
        finite = self.step_cost[np.isfinite(self.step_cost)]
        straight = float(finite.min()) if finite.size else 0.0
        octile = np.maximum(dx, dy) + (math.sqrt(2.0) - 1.0) * np.minimum(dx, dy)
        # Partial last cells make some steps shorter than a cell; scale by the shortest step.
        return straight * octile
