"""A plan directory as ``mavstealth check`` and ``review`` read it: the plan, its scenario and its missions."""

from __future__ import annotations

from pathlib import Path

from mavstealth.io.mission_files import read_mission_dir
from mavstealth.io.plan_file import check_plan_cells, read_plan
from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.model.errors import MissionFileError
from mavstealth.model.mission_item import Mission
from mavstealth.model.plan import Plan
from mavstealth.model.scenario import Scenario


def read_plan_dir(directory: str | Path) -> tuple[Plan, Scenario, tuple[Mission, ...]]:
    """``(plan, scenario, missions)`` of a plan directory: ``plan.json`` (with the scenario it
    carries) and ``missions/``, checked against each other (one mission per UAV, one held segment
    per cell; missions sorted by UAV).

    Raises
    ------
    MissionFileError, PlanFileError, ScenarioError
        Naming the file and the fault.
    """
    directory = Path(directory)
    path = directory / "plan.json"
    plan = read_plan(path)
    if not plan.scenario_toml:
        raise MissionFileError(f"{path}: scenario_toml is empty: the plan does not carry its scenario")
    scenario = parse_scenario_toml(plan.scenario_toml, source=f"{path}:scenario_toml")
    check_plan_cells(plan, scenario, path)
    missions = read_mission_dir(directory / "missions")
    missions = tuple(sorted(missions, key=lambda m: m.uav))
    if len(missions) != plan.uav_count:
        raise MissionFileError(f"{directory / 'missions'}: {len(missions)} missions for a plan of {plan.uav_count} UAVs")
    for m in missions:
        if len(m.segments) != len(plan.cells):
            raise MissionFileError(f"{directory / 'missions'}: {m.name} has {len(m.segments)} held segments, "
                                   f"the plan {len(plan.cells)} cells")
    return plan, scenario, missions
