"""Benchmark: missions for all 31 UAVs of the shipped scenario (python tests/bench/bench_missions.py).

First the planner's own stealth plan of the shipped scenario (``mavstealth.planning.planner``, with its
formation cache: the first run synthesizes for ~30 s); then synthetic paths on the shipped scenario's 40 x 40 grid of 5 km cells from the start cell (0, 0) to the
goal cell (39, 39): the straight diagonal (40 cells) and a detour with straight and diagonal
moves and turns (62 cells), each cell with a random valid formation of 31 slots in the 30 x 30
x 10 m box at the 3 m minimum separation (random sequential addition: as tight as synthesized
formations, so many transitions need resolving). Prints generation time (median of 3 runs;
``schedule s``: the part spent choosing the formations, :mod:`mavstealth.missions.schedule`),
file writing time, leg timing spread, minimum separation and the encoding round-trip error.

The synthetic paths' random formations null nothing (their cells carry Pd 0 and no radars): they
are built with linear changes (``change_path = "linear"``). Balanced, every one of their
changes is seen more than their held cells (Pd 0) and gets balanced, with the item budget
rebuilding them with fewer steps: the benchmark had not finished after 10 minutes. The planner's
plan is built with the defaults (schedule, balanced changes).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from mavstealth.io.mission_files import read_mission_dir, report_summary, write_mission_dir  # noqa: E402
from mavstealth.missions.build import build_missions  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from missions_support import SCENARIO_PATH, make_plan  # noqa: E402

RUNS = 3
PATHS = {
    "diagonal": "D" * 39,
    "detour": "E" * 12 + "D" * 10 + "N" * 10 + "D" * 10 + "E" * 7 + "D" * 7 + "N" * 5,
}


def main() -> int:
    scenario = read_scenario(SCENARIO_PATH)
    console = Console(width=200)
    table = Table(title=f"missions for {scenario.swarm.uav_count} UAVs, {scenario.name}")
    for col in ("path", "autopilot", "cells", "legs", "items/UAV", "generate s", "schedule s", "write s", "read s",
                "spread ms", "sep plan m", "sep dec m", "err abs mm",
                "err rel mm", "bound mm", "transitions"):
        table.add_column(col, justify="right")
    ok = True
    plans = {}
    try:
        from mavstealth.cli.process_pool import process_map
        from mavstealth.io.cellmap_cache import DiskCellMapCache
        from mavstealth.planning.planner import plan_scenario

        with process_map() as parallel_map:
            plans["planner"] = plan_scenario(scenario, cache=DiskCellMapCache(), parallel_map=parallel_map).stealth
    except Exception as exc:  # the benchmark still measures the synthetic paths
        console.print(f"planner plan unavailable ({exc!r}): synthetic paths only")
    plans.update({name: make_plan(scenario, moves, seed=1) for name, moves in PATHS.items()})
    for name, plan in plans.items():
        for autopilot in ("ardupilot", "px4"):
            times = []
            kw = {} if name == "planner" else {"change_path": "linear"}
            for _ in range(RUNS):
                t0 = time.perf_counter()
                report = build_missions(plan, scenario, autopilot=autopilot, **kw)
                times.append(time.perf_counter() - t0)
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                write_mission_dir(d, report.missions, summary=report_summary(report))
                t_write = time.perf_counter() - t0
                t0 = time.perf_counter()
                back = read_mission_dir(d)
                t_read = time.perf_counter() - t0
                assert back == report.missions
            res: dict[str, int] = {}
            for t in report.transitions:
                res[t.resolution.value] = res.get(t.resolution.value, 0) + 1
            gen = statistics.median(times)
            ok &= gen <= 1.0 and report.max_leg_spread_s <= 0.010
            table.add_row(
                name, autopilot, str(len(plan.cells)), str(len(report.leg_times_s)), str(report.item_counts[0]),
                f"{gen:.3f}", f"{report.schedule.seconds:.3f}" if report.schedule else "-", f"{t_write:.3f}", f"{t_read:.3f}", f"{1e3 * report.max_leg_spread_s:.4f}",
                f"{report.min_separation_planned_m:.4f}", f"{report.min_separation_decoded_m:.4f}",
                f"{1e3 * report.encoding_error_abs_m:.2f}", f"{1e3 * report.encoding_error_rel_m:.2f}",
                f"{1e3 * report.encoding_bound_m:.2f}", ", ".join(f"{v} {k}" for k, v in sorted(res.items())),
            )
    console.print(table)
    console.print("targets: generation <= 1 s, leg timing spread <= 10 ms: " + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
