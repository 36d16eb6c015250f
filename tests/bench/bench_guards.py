"""Benchmark: what the built-in sim's autopilot guards (fence, battery) cost `mavstealth check`.

``python tests/bench/bench_guards.py PLAN_DIR SCENARIO [--repeat 3]``: PLAN_DIR from
``mavstealth run SCENARIO --out PLAN_DIR`` (plan.json and missions/). Runs ``run_check`` on its
missions three ways (median of ``--repeat`` runs each, wall seconds of the flight): without
guards (the missions' fence removed, the scenario's endurance removed), with the fence guard
alone, and with both (the fence and, when the scenario states none, a 10 h endurance so that the
battery guard runs without acting). Prints the figures and the fence and battery summaries.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavstealth.io.mission_files import read_mission_dir  # noqa: E402
from mavstealth.io.plan_file import read_plan  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from sim.core.checks import run_check  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan_dir")
    ap.add_argument("scenario")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scenario = read_scenario(args.scenario)
    plan = read_plan(Path(args.plan_dir) / "plan.json")
    missions = read_mission_dir(args.plan_dir)
    bare_v = dataclasses.replace(scenario.vehicle, endurance_min=None, battery_capacity_mah=None,
                                 battery_voltage_v=None, hover_power_w=None)
    long_v = dataclasses.replace(bare_v, endurance_min=600.0)
    cases = {
        "no guards": (dataclasses.replace(scenario, vehicle=bare_v), [dataclasses.replace(m, fence=None) for m in missions]),
        "fence": (dataclasses.replace(scenario, vehicle=bare_v), missions),
        "fence + battery": (dataclasses.replace(scenario, vehicle=scenario.vehicle if scenario.vehicle.endurance_s else long_v),
                            missions),
    }
    results = {}
    for name, (sc, ms) in cases.items():
        walls = []
        for _ in range(args.repeat):
            report, _result = run_check(plan, sc, ms)
            walls.append(report.wall_s)
        results[name] = (statistics.median(walls), report)
        print(f"{name:16s} wall {statistics.median(walls):7.2f} s (runs {', '.join(f'{w:.2f}' for w in walls)}), "
              f"flight {report.t_end_s:.0f} s, status {int(report.status)}, min separation {report.min_separation_m:.3f} m")
    base = results["no guards"][0]
    for name in ("fence", "fence + battery"):
        print(f"{name}: {results[name][0] / base:.2f}x the check without guards")
    rep = results["fence + battery"][1]
    if rep.fence:
        f = rep.fence
        print(f"fence: {f['vertices']} vertices, ceiling {f['alt_max_m']:g} m, highest flown {f['highest_m']:.1f} m, "
              f"{len(f['breaches'])} breaches")
    if rep.battery:
        b = rep.battery
        print(f"battery: {b['endurance_s'] / 60:.0f} min, lowest left {100 * b['min_remaining_fraction']:.0f} %, "
              f"{len(b['events'])} failsafe events")
    return 0


if __name__ == "__main__":
    sys.exit(main())
