"""A generated long plan for the item-budget tests: more items than ArduCopter SITL stores.

The shipped scenario with a few UAVs in a small box and 1 km cells, flown straight east through
``cells`` cells; every third cell keeps the previous cell's formation (a change in which no UAV
moves). Built with one item per leg pair, its missions need more than 650 items per UAV; built
within the budget (``merge_speeds``) they fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.io.scenario_file import parse_scenario_toml
from missions_support import SCENARIO_PATH, make_plan, random_formation

CELLS = 84
UAVS = 3


def long_scenario(uavs: int = UAVS):
    text = Path(SCENARIO_PATH).read_text(encoding="utf-8")
    for old, new in (("uav_count = 31", f"uav_count = {uavs}"), ("box_m = [30.0, 30.0, 10.0]", "box_m = [12.0, 12.0, 4.0]"),
                     ("cell_size_km = 5.0", "cell_size_km = 1.0")):
        assert old in text, old
        text = text.replace(old, new)
    return parse_scenario_toml(text, source="long-missions.toml")


def long_plan(scenario, cells: int = CELLS, seed: int = 1):
    rng = np.random.default_rng(seed)
    sw = scenario.swarm
    forms: list[np.ndarray] = []
    for k in range(cells):
        forms.append(forms[-1] if k % 3 == 2 else random_formation(rng, sw.uav_count, sw.box_m, sw.planning_separation_m))
    return make_plan(scenario, "E" * (cells - 1), formations=forms)
