"""Plans built for the mission tests: a cell path with random valid formations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.model.plan import Plan, PlannedCell
from mavstealth.model.scenario import Scenario

from paths import SHIPPED_SCENARIO  # noqa: E402

SCENARIO_PATH = str(SHIPPED_SCENARIO)


def random_formation(rng: np.random.Generator, n: int, box_m, min_sep_m: float) -> np.ndarray:
    """Random sequential addition in the box (centred on the reference), min separation kept."""
    box = np.asarray(box_m, dtype=float)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = (rng.random(3) - 0.5) * box
        if all(np.linalg.norm(p - q) >= min_sep_m for q in pts):
            pts.append(p)
    return np.array(pts)


def path_cells(moves: str, cell_km: float = 5.0, start=(0, 0)) -> list[tuple[int, int]]:
    step = {"E": (1, 0), "N": (0, 1), "D": (1, 1), "W": (-1, 0), "S": (0, -1)}
    cells = [start]
    for m in moves:
        dx, dy = step[m]
        cells.append((cells[-1][0] + dx, cells[-1][1] + dy))
    return cells


def make_plan(scenario: Scenario, moves: str = "EDNDE", seed: int = 0, formations=None) -> Plan:
    rng = np.random.default_rng(seed)
    sw = scenario.swarm
    cell_m = scenario.region.cell_size_km * 1e3
    cells = []
    for k, (ix, iy) in enumerate(path_cells(moves)):
        offsets = formations[k] if formations is not None else random_formation(rng, sw.uav_count, sw.box_m, sw.planning_separation_m)
        cells.append(PlannedCell(
            ix=ix, iy=iy, center_m=((ix + 0.5) * cell_m, (iy + 0.5) * cell_m), offsets_m=offsets,
            phase_bits=np.zeros(len(offsets), dtype=np.int8), pd_stealth=0.0, pd_stealth_expected=0.0,
            pd_baseline=0.0,
        ))
    toml = Path(scenario.source).read_text(encoding="utf-8") if scenario.source and Path(scenario.source).is_file() else ""
    return Plan(scenario_name=scenario.name, scenario_toml=toml, mode="stealth", cells=tuple(cells))
