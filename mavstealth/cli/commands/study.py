"""``mavstealth study SCENARIO [--random-layouts 40 --seed S] [--out DIR]``: the paper's Tables 1 and 2.

Table 1: stealth vs baseline on the scenario's own radar layout, beside the paper's figures.
Table 2 (with ``--random-layouts N``): means over N random six-radar layouts, same start and
goal, beside the paper's. Writes ``DIR/study.json`` and ``DIR/map.png`` (Fig. 4-like, the
scenario's own layout); DIR defaults to ``study-<scenario name>``.
"""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from mavstealth.cli.options import add_planning_arguments, cellmap_cache_from_args
from mavstealth.cli.process_pool import process_map
from mavstealth.cli.commands import COMMANDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "study",
        help=COMMANDS["study"],
        description="Plan stealth and baseline on the scenario's layout (Table 1) and, with "
        "--random-layouts N, on N random layouts of the same radars (Table 2), printing the paper's "
        "figures beside ours. Writes DIR/study.json and DIR/map.png.",
    )
    add_planning_arguments(p, seed_help="seed of the random layouts (default 0); the ant colony keeps the "
                                        "scenario's planner.seed")
    p.add_argument("--random-layouts", type=int, default=0, metavar="N", help="random layouts for Table 2 (paper: 40)")
    p.add_argument("--out", metavar="DIR", help="output directory (default study-<scenario name>)")
    p.add_argument("--no-png", action="store_true", help="do not draw DIR/map.png")
    p.set_defaults(func=run)


def _pd(x: float) -> str:
    from mavstealth.planning.study import fmt_pd

    return fmt_pd(x)


def table1(study) -> Table:
    from mavstealth.planning.study import PAPER_TABLE1

    t = Table(title="Table 1: trajectory planning results (scenario layout)")
    for col in ("", "length (km)", "max Pd", "mean Pd", "cumulative Pd", "cells", "ACO gap"):
        t.add_column(col, justify="left" if not col else "right")
    for mode, label in (("stealth", "cooperative stealth"), ("baseline", "non-stealth")):
        m = getattr(study.table1, mode)
        t.add_row(label, f"{m['length_km']:.1f}", _pd(m["max_pd"]), _pd(m["mean_pd"]), _pd(m["cumulative_pd"]),
                  str(m["cells"]), f"{100 * m['aco_gap']:.2f} %")
        p = PAPER_TABLE1[mode]
        t.add_row(f"  paper {label}", f"{p['length_km']}", f"{p['max_pd']}", f"{p['mean_pd']}", "", "", "",
                  style="dim")
    return t


def table2(study) -> Table:
    from mavstealth.planning.study import PAPER_TABLE2

    means, medians = study.table2_means(), study.table2_medians()
    t = Table(title=f"Table 2: statistics over {len(study.layouts)} random layouts (seed {study.seed})")
    for col in ("", "mean length (km)", "mean max Pd", "median max Pd", "mean Pd", "mean ACO gap"):
        t.add_column(col, justify="left" if not col else "right")
    for mode, label in (("stealth", "cooperative stealth"), ("baseline", "non-stealth")):
        m, md = means[mode], medians[mode]
        t.add_row(label, f"{m['length_km']:.1f}", _pd(m["max_pd"]), _pd(md["max_pd"]), _pd(m["mean_pd"]),
                  f"{100 * m['aco_gap']:.2f} %")
        p = PAPER_TABLE2[mode]
        t.add_row(f"  paper {label}", f"{p['length_km']}", f"{p['max_pd']}", "", "", "", style="dim")
    return t


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.atomic import atomic_write_text, check_output_dir, safe_file_name
    from mavstealth.model.errors import ScenarioError
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.planning.study import run_study

    if args.random_layouts < 0:
        raise ScenarioError("--random-layouts", args.random_layouts, "must be >= 0")
    console = Console()
    scenario = read_scenario(args.scenario)
    out = check_output_dir(args.out or f"study-{safe_file_name(scenario.name, 'scenario')}")  # before any work
    layout_seed = args.seed if args.seed is not None else 0
    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TimeRemainingColumn(), console=console,
    ) as progress, process_map(args.workers) as parallel_map:
        tasks: dict[str, int] = {}

        def on_progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = progress.add_task(stage, total=total)
            progress.update(tasks[stage], completed=done, total=total)

        study = run_study(
            scenario, random_count=args.random_layouts, seed=layout_seed, cache=cellmap_cache_from_args(args),
            parallel_map=parallel_map, progress=on_progress,
        )
    console.print(table1(study))
    if study.layouts:
        console.print(table2(study))
        d = study.direction_counts()
        console.print(
            f"stealth shorter in {d['shorter']}/{d['layouts']} layouts (not longer in {d['not_longer']}), "
            f"lower max Pd in {d['lower_max_pd']}/{d['layouts']}"
        )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "study.json", json.dumps(study.to_dict(), indent=1, allow_nan=False) + "\n")
    console.print(f"wrote {out / 'study.json'}")
    if not args.no_png:
        from mavstealth.cli.plots.map_plot import draw_map

        path = draw_map(study.outcome, out / "map.png", title=f"{scenario.name}: stealth vs baseline (Fig. 4)")
        console.print(f"wrote {path}")
    console.print(f"study time {study.seconds:.1f} s")
    return 0
