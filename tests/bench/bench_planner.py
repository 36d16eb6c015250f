"""Planner benchmark (run by hand: ``python tests/bench/bench_planner.py [--layouts 40] [--skip-scaling]``).

Prints, for the shipped scenario: the whole plan (both modes, every formation synthesis) cold
and warm, Table 1 (the planner's plan, and the stealth plan as its missions fly it: the formation
schedule of :mod:`mavstealth.missions.schedule`, with its formation changes) and the detection range
the formations as flown take from each radar (:mod:`mavstealth.planning.range_report`), the ant colony's gap to Dijkstra over 10 seeds, the planning time against
the grid size (20x20, 40x40, 80x80 cells), and with ``--layouts N`` the N-layout study time.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.cli.process_pool import process_map  # noqa: E402
from mavstealth.cli.range_table import range_table  # noqa: E402
from mavstealth.missions.build import build_missions  # noqa: E402
from mavstealth.io.cellmap_cache import DiskCellMapCache  # noqa: E402
from mavstealth.planning import colony  # noqa: E402
from mavstealth.planning.planner import cost_graph, plan_scenario, search  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from mavstealth.planning.study import run_study  # noqa: E402

SHIPPED = ROOT / "missions" / "paper-six-radars.toml"


def timed_plan(scenario, cache_dir, **kw):
    t0 = time.perf_counter()
    with process_map() as parallel_map:
        out = plan_scenario(scenario, cache=DiskCellMapCache(cache_dir), parallel_map=parallel_map, **kw)
    return out, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", type=int, default=0, help="also time an N-layout study (paper: 40)")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--only-study", action="store_true", help="only the --layouts study")
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    console = Console(width=170)
    scenario = read_scenario(SHIPPED)
    console.print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.1f}")

    if args.only_study:
        return study_bench(console, scenario, args.layouts)
    with tempfile.TemporaryDirectory() as cache:
        cold, t_cold = timed_plan(scenario, cache)
        warm, t_warm = timed_plan(scenario, cache)
    t = Table(title="whole plan of the shipped scenario (both modes, every synthesis)")
    for c in ("run", "wall s", "formation map s", "synthesis CPU s", "search s", "cells synthesized"):
        t.add_column(c, justify="right")
    for name, o, wall in (("cold cache", cold, t_cold), ("warm cache", warm, t_warm)):
        counts = o.cell_map.counts()
        t.add_row(name, f"{wall:.1f}", f"{o.seconds['formations']:.1f}", f"{o.seconds['synthesis_cpu']:.1f}",
                  f"{o.seconds['search']:.1f}", str(counts["synthesized"] + counts["reused"] + counts["default_better"]))
    console.print(t)

    t = Table(title="Table 1 (shipped layout) vs the paper")
    for c in ("mode", "length km", "max Pd", "mean Pd", "cumulative Pd", "max Pd (other stealth RCS)", "paper length", "paper max Pd", "paper mean Pd"):
        t.add_column(c, justify="right")
    paper = {"stealth": (262.4, 0.012, 0.0008), "baseline": (303.8, 0.23, 0.0711)}
    for plan in (cold.stealth, cold.baseline):
        m = plan.metrics
        other = "expected" if m["planned_with"] == "ideal" else "ideal"
        t.add_row(plan.mode, f"{m['length_km']:.1f}", f"{m['max_pd']:.4f}", f"{m['mean_pd']:.4f}",
                  f"{m['cumulative_pd']:.4f}", f"{m['pd'][other]['max_pd']:.4f}" if plan.mode == "stealth" else "",
                  *(str(x) for x in paper[plan.mode]))
    # The missions fly the formation schedule (missions.schedule): the plan as flown, its changes priced.
    t_build = time.perf_counter()
    report = build_missions(cold.stealth, scenario)
    t_build = time.perf_counter() - t_build
    m = report.plan.metrics if report.plan is not None else cold.stealth.metrics
    kind = getattr(m["planned_with"], "value", m["planned_with"])
    changes = [getattr(c, f"pd_{kind}") for c in report.cell_changes]
    other = "expected" if kind == "ideal" else "ideal"
    t.add_row("stealth as flown", f"{m['length_km']:.1f}", f"{m['max_pd']:.4f}", f"{m['mean_pd']:.4f}",
              f"{m['cumulative_pd']:.4f}", f"{m['pd'][other]['max_pd']:.4f}", "", "", "")
    console.print(t)
    console.print(f"stealth as flown (formation schedule, missions built in {t_build:.1f} s): held max Pd "
                  f"{m['max_pd']:.4f} ({kind}); {len(changes)} changes, largest {max(changes, default=0.0):.4f}, "
                  f"{sum(p > m['max_pd'] for p in changes)} above the held max")
    # What stealth honestly remains: the detection range the formations, as flown, take from each radar.
    console.print(range_table(report.plan if report.plan is not None else cold.stealth, scenario))
    s_len = cold.stealth.metrics["length_km"]
    console.print(f"stealth length vs straight line 282.8 km: {100 * (s_len / 282.8 - 1):+.2f} %; "
                  f"vs this scenario's start-goal line {cold.stealth.metrics['straight_line_km']:.1f} km: "
                  f"{100 * (s_len / cold.stealth.metrics['straight_line_km'] - 1):+.2f} %")

    t = Table(title=f"ant colony vs Dijkstra, {args.seeds} seeds (shipped scenario)")
    for c in ("mode", "median gap %", "max gap %", "seeds at optimum", "median colony s"):
        t.add_column(c, justify="right")
    params = colony.ColonyParams.from_planner(scenario.planner)
    for mode, which in (("stealth", cold.stealth.metrics["planned_with"]), ("baseline", "baseline")):
        graph = cost_graph(scenario, cold.grid, cold.cell_map.combined(which))
        runs = [search(graph, params, seed) for seed in range(args.seeds)]
        gaps = np.array([r.gap for r in runs]) * 100
        t.add_row(mode, f"{np.median(gaps):.3f}", f"{gaps.max():.3f}", f"{int((gaps < 1e-9).sum())}/{args.seeds}",
                  f"{np.median([r.aco_seconds for r in runs]):.2f}")
    console.print(t)

    if not args.skip_scaling:
        t = Table(title="planning time against the grid (shipped layout, cold cache)")
        for c in ("grid", "cell km", "cells", "synthesized", "formation map s", "search s", "total s",
                  "stealth km", "stealth max Pd", "baseline km", "baseline max Pd"):
            t.add_column(c, justify="right")
        for cell in (10.0, 5.0, 2.5):
            sc = replace(scenario, region=replace(scenario.region, cell_size_km=cell),
                         start=replace(scenario.start, x_km=cell / 2, y_km=cell / 2),
                         goal=replace(scenario.goal, x_km=200 - cell / 2, y_km=200 - cell / 2))
            with tempfile.TemporaryDirectory() as cache:
                o, wall = timed_plan(sc, cache)
            counts = o.cell_map.counts()
            n = counts["synthesized"] + counts["reused"] + counts["default_better"]
            t.add_row(f"{o.grid.nx}x{o.grid.ny}", f"{cell:g}", str(o.grid.size), str(n),
                      f"{o.seconds['formations']:.1f}", f"{o.seconds['search']:.1f}", f"{wall:.1f}",
                      f"{o.stealth.metrics['length_km']:.1f}", f"{o.stealth.metrics['max_pd']:.4f}",
                      f"{o.baseline.metrics['length_km']:.1f}", f"{o.baseline.metrics['max_pd']:.4f}")
        console.print(t)

    if args.layouts:
        study_bench(console, scenario, args.layouts)
    return 0


def study_bench(console, scenario, layouts: int) -> int:
    if layouts:
        with tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            with process_map() as parallel_map:
                study = run_study(scenario, random_count=layouts, seed=1, cache=DiskCellMapCache(cache),
                                  parallel_map=parallel_map)
            wall = time.perf_counter() - t0
        means = study.table2_means()
        d = study.direction_counts()
        t = Table(title=f"Table 2: {layouts} random layouts (seed 1), study time {wall:.0f} s")
        for c in ("mode", "mean length km", "mean max Pd", "median max Pd", "mean gap %", "paper length", "paper max Pd"):
            t.add_column(c, justify="right")
        med = study.table2_medians()
        for mode, p in (("stealth", (266.7, 0.017)), ("baseline", (347.2, 0.21))):
            m = means[mode]
            t.add_row(mode, f"{m['length_km']:.1f}", f"{m['max_pd']:.4f}", f"{med[mode]['max_pd']:.4f}",
                      f"{100 * m['aco_gap']:.3f}", str(p[0]), str(p[1]))
        console.print(t)
        console.print(f"stealth shorter in {d['shorter']}/{d['layouts']}, not longer in {d['not_longer']}, "
                      f"lower max Pd in {d['lower_max_pd']}/{d['layouts']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
