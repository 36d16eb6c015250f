"""``mavstealth study SCENARIO [--random-layouts N --seed S] [--sweep PATH=V1,V2 ...] [--out DIR]``.

Table 1: stealth vs baseline on the scenario's own radar layout, beside the paper's figures.
Table 2 (with ``--random-layouts N``): means over N random six-radar layouts, same start and
goal, beside the paper's. ``--sweep`` repeats every layout at every point of a parameter sweep
(:mod:`mavstealth.planning.sweep`). One task per (point, layout), run on Dask
(:mod:`mavstealth.cluster`): a loopback ``LocalCluster`` by default, ``--scheduler
tcp://HOST:PORT`` for an existing cluster. DIR (default ``study-<scenario name>``) receives
``tasks/`` (one result file per task: rerun the same command to resume), ``study.parquet``,
``study.csv``, ``manifest.json``, ``study.json`` (the first point's Tables 1 and 2), the plots
and ``map.png`` (Fig. 4-like, the scenario's own layout). ``--report`` prints DIR's summary.
"""

from __future__ import annotations

import argparse
import json
import math

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import add_planning_arguments, cellmap_cache_from_args
from mavstealth.cli.process_pool import process_map

POWER_CHOICES = ("same-range", "fixed")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "study",
        help=COMMANDS["study"],
        description="Plan stealth and baseline on the scenario's layout (Table 1) and, with "
        "--random-layouts N, on N random layouts of the same radars (Table 2), printing the paper's "
        "figures beside ours; with --sweep, at every point of a parameter sweep. One Dask task per "
        "(point, layout): a local cluster by default, --scheduler for an existing one. Writes "
        "DIR/study.parquet, study.csv, manifest.json, study.json, tasks/ (rerun to resume) and plots.",
    )
    add_planning_arguments(p, seed_help="seed of the random layouts (default 0); the ant colony keeps the "
                                        "scenario's planner.seed")
    p.add_argument("--random-layouts", type=int, default=0, metavar="N", help="random layouts for Table 2 (paper: 40)")
    p.add_argument("--sweep", action="append", default=[], metavar="PATH=V1,V2,...",
                   help="sweep a scalar scenario field (repeatable: the points are every combination), e.g. "
                        "swarm.freq_hz=1.5e8,1e9 swarm.tolerance_m=0.005,0.03 (metres) radars.pulses=1,4 "
                        "swarm.box_m[2]=5,10 detection.model=marcum,swerling1")
    p.add_argument("--power", choices=POWER_CHOICES, default="same-range",
                   help="radar powers across swept bands: same-range (default: P ~ f^2, the incoherent swarm's "
                        "detection range stays the scenario's) or fixed (as written)")
    p.add_argument("--no-scenario-layout", action="store_true",
                   help="only the random layouts (no Table 1 task at each point)")
    p.add_argument("--changes", action="store_true",
                   help="also price the stealth plans' formation changes (builds the missions per task: "
                        "slow); default: the held segments' figures (column pd_source)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler (dask scheduler / dask worker); default a local cluster "
                        "on 127.0.0.1 with --workers processes")
    p.add_argument("--threads", action="store_true", help=argparse.SUPPRESS)  # local workers as threads (tests)
    p.add_argument("--retry-failed", action="store_true", help="rerun the tasks DIR records as failed")
    p.add_argument("--report", action="store_true", help="print the summary of DIR's table and exit (no planning)")
    p.add_argument("--out", metavar="DIR", help="output directory (default study-<scenario name>)")
    p.add_argument("--no-png", action="store_true", help="draw no PNG (map.png, study-*.png)")
    p.set_defaults(func=run)
    # the shared --cache / --workers help, as a study means them
    for action in p._actions:
        if action.dest == "cache":
            action.help = ("formation map cache of every worker, as the worker sees the path; {worker} in it is "
                           "replaced by the worker's name (default ~/.cache/mavstealth/cellmaps)")
        elif action.dest == "workers":
            action.help = "local Dask worker processes, one task each at a time (default: every core)"


def _pd(x: float) -> str:
    from mavstealth.planning.study import fmt_pd

    return "" if x != x else fmt_pd(x)


def table1(study) -> Table:
    from mavstealth.planning.study import PAPER_TABLE1

    t = Table(title="Table 1: trajectory planning results (scenario layout)")
    for col in ("", "flies", "length (km)", "max Pd", "mean Pd", "cumulative Pd", "cells", "colony cost",
                "optimum cost", "ACO gap"):
        t.add_column(col, justify="left" if col in ("", "flies") else "right")
    for mode, label in (("stealth", "cooperative stealth"), ("baseline", "non-stealth")):
        m = getattr(study.table1, mode)
        t.add_row(label, m["flown_path"], f"{m['length_km']:.1f}", _pd(m["max_pd"]), _pd(m["mean_pd"]),
                  _pd(m["cumulative_pd"]), str(m["cells"]), f"{m['cost']:.4f}", f"{m['optimum_cost']:.4f}",
                  f"{100 * m['aco_gap']:.2f} %")
        p = PAPER_TABLE1[mode]
        t.add_row(f"  paper {label}", "colony", f"{p['length_km']}", f"{p['max_pd']}", f"{p['mean_pd']}", "", "", "",
                  "", "", style="dim")
    t.caption = ("flies: whose path the figures are (the cheaper eq. (15) cost of the colony's and the exact "
                 "optimum's by default; planner.path = \"colony\": the colony's, as the paper)")
    return t


def table2(study) -> Table:
    from mavstealth.planning.study import PAPER_TABLE2

    means, medians = study.table2_means(), study.table2_medians()
    t = Table(title=f"Table 2: statistics over {len(study.layouts)} random layouts (seed {study.seed})")
    flown = study.optimum_flown_counts()
    n = len(study.layouts)
    for col in ("", "mean length (km)", "mean max Pd", "median max Pd", "mean Pd", "mean colony cost",
                "mean optimum cost", "mean ACO gap", "optimum flown"):
        t.add_column(col, justify="left" if not col else "right")
    for mode, label in (("stealth", "cooperative stealth"), ("baseline", "non-stealth")):
        m, md = means[mode], medians[mode]
        t.add_row(label, f"{m['length_km']:.1f}", _pd(m["max_pd"]), _pd(md["max_pd"]), _pd(m["mean_pd"]),
                  f"{m['cost']:.4f}", f"{m['optimum_cost']:.4f}", f"{100 * m['aco_gap']:.2f} %",
                  f"{flown[mode]}/{n}")
        p = PAPER_TABLE2[mode]
        t.add_row(f"  paper {label}", f"{p['length_km']}", f"{p['max_pd']}", "", "", "", "", "", "", style="dim")
    t.caption = ("length and Pd: of the path each layout's plan flies; optimum flown: layouts where the colony "
                 "missed the exact optimum and the plan flies the optimum (planner.path = \"best\")")
    return t


def sweep_table(rows) -> Table:
    """Per point: stealth and baseline max Pd over the layouts (median and interquartile range)."""
    from mavstealth.planning.study import point_summary

    summary = point_summary(rows)
    t = Table(title="Study: max Pd over the layouts per point (median \\[q1, q3]); range: detection range of "
                    "the stealth path's worst expected RCS / the incoherent swarm's (median); flight error: the "
                    "stealth path max Pd under SITL's flight error, median / p95 of its Monte Carlo (median over "
                    "layouts)")
    t.add_column("point", overflow="fold", min_width=18)
    for col in ("layouts", "stealth max Pd", "baseline max Pd", "stealth km", "baseline km", "range",
                "ACO gap s/b", "optimum flown s/b", "stealth max Pd, flight error"):
        t.add_column(col, justify="right")
    by_point: dict[int, dict[str, dict]] = {}
    for s in summary:
        by_point.setdefault(s["point"], {})[s["mode"]] = s
    for point, modes in sorted(by_point.items()):
        st, bl = modes.get("stealth"), modes.get("baseline")
        if st is None or bl is None:
            continue
        t.add_row(escape(_short(st["point_label"])), str(st["layouts"]),
                  f"{_pd(st['max_pd_median'])} \\[{_pd(st['max_pd_q1'])}, {_pd(st['max_pd_q3'])}]",
                  f"{_pd(bl['max_pd_median'])} \\[{_pd(bl['max_pd_q1'])}, {_pd(bl['max_pd_q3'])}]",
                  f"{st['mean_length_km']:.1f}", f"{bl['mean_length_km']:.1f}",
                  "" if st["range_ratio_median"] != st["range_ratio_median"] else f"{st['range_ratio_median']:.2f}",
                  f"{100 * st['aco_gap_median']:.2f}/{100 * bl['aco_gap_median']:.2f} %",
                  f"{st['optimum_flown']}/{bl['optimum_flown']}",
                  f"{_pd(st['flight_error_max_median'])} / {_pd(st['flight_error_max_p95'])}")
    return t


def _short(label: str) -> str:
    """``swarm.freq_hz=1e+09, swarm.tolerance_m=0.005`` -> ``freq_hz=1e+09 tolerance_m=0.005``."""
    out = []
    for part in label.split(", "):
        path, sep, value = part.partition("=")
        out.append(path.rsplit(".", 1)[-1] + sep + value)
    return " ".join(out)


def headline_lines(rows) -> list[str]:
    """Per band: at which tolerance the stealth advantage disappears (when several tolerances ran)."""
    from mavstealth.planning.study import ADVANTAGE_MARGIN_PD, advantage_by_band

    out = []
    for band in advantage_by_band(rows):
        if len(band["tolerances_m"]) < 2:
            continue
        adv = ", ".join(f"{1e3 * t:g} mm: {a:+.3f}" for t, a in zip(band["tolerances_m"], band["advantage"]))
        gone = band["disappears_at_m"]
        where = (f"gone from {1e3 * gone:g} mm on" if gone is not None
                 else f"still there at {1e3 * band['tolerances_m'][-1]:g} mm")
        out.append(f"{band['freq_hz'] / 1e6:g} MHz: stealth advantage (median baseline - stealth max Pd) {where} "
                   f"({adv}; margin {ADVANTAGE_MARGIN_PD:g})")
    return out


def _print_summary(console: Console, study, rows) -> None:
    if study is not None and study.table1 is not None:
        console.print(table1(study))
    if study is not None and study.layouts:
        console.print(table2(study))
        d = study.direction_counts()
        console.print(
            f"stealth shorter in {d['shorter']}/{d['layouts']} layouts (not longer in {d['not_longer']}), "
            f"lower max Pd in {d['lower_max_pd']}/{d['layouts']}"
        )
    points = {r["point"] for r in rows}
    if len(points) > 1:
        console.print(sweep_table(rows))
        for line in headline_lines(rows):
            console.print(line)
    if rows and all(r["pd_source"] == "held" for r in rows):
        console.print("[dim]figures of the held segments only (formation changes not priced: --changes)[/dim]")


def _progress_bar(console: Console):
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[done]} done, {task.fields[failed]} failed, {task.fields[running]} running"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=console,
    )


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.atomic import atomic_write_text, check_output_dir, safe_file_name
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.model.errors import ScenarioError
    from mavstealth.planning import study as study_mod
    from mavstealth.planning.sweep import PowerPolicy, parse_sweep

    if args.random_layouts < 0:
        raise ScenarioError("--random-layouts", args.random_layouts, "must be >= 0")
    sweep = parse_sweep(args.sweep)
    if args.scheduler is not None:
        from mavstealth.cluster.engine import check_scheduler_address

        check_scheduler_address(args.scheduler)
    console = Console()
    scenario = read_scenario(args.scenario)
    out = check_output_dir(args.out or f"study-{safe_file_name(scenario.name, 'scenario')}")  # before any work
    if args.report:
        from mavstealth.cluster.results import read_table

        rows = read_table(out)
        _print_summary(console, None, rows)
        return 0
    cache = cellmap_cache_from_args(args)  # checks --cache
    layout_seed = args.seed if args.seed is not None else 0
    power = PowerPolicy(args.power)
    engine = {"scheduler": args.scheduler or "local", "workers": None if args.scheduler else args.workers,
              "processes": not args.threads}

    from mavstealth.cluster.engine import study_client
    from mavstealth.cluster.results import TaskStore, manifest, write_table
    from mavstealth.cluster.runner import dask_runner, local_runner

    single_plan = args.scheduler is None and args.random_layouts == 0 and len(sweep.points()) == 1
    kept = {}  # the scenario layout's plans, for map.png

    def keep(task, outcome) -> None:
        if task.point_index == 0 and task.layout == 0:
            kept["outcome"] = outcome

    with _progress_bar(console) as progress:
        bar = progress.add_task("tasks", total=None, done=0, failed=0, running=0)

        def on_progress(p) -> None:
            progress.update(bar, completed=p.done + p.failed, total=p.total, done=p.done, failed=p.failed,
                            running=p.running)

        if single_plan:  # one plan: here, its formation map on every core (as before Dask)
            engine = {"scheduler": "this process", "workers": args.workers, "processes": True}
            runner = local_runner(TaskStore(out), parallel_map_factory=lambda: process_map(args.workers),
                                  cache=cache, retry_failed=args.retry_failed, progress=on_progress,
                                  on_outcome=keep)
        else:
            runner = dask_runner(
                lambda: study_client(args.scheduler, args.workers, processes=not args.threads), TaskStore(out),
                cache_dir=None if cache is None or args.cache is None else str(args.cache),
                use_cache=cache is not None, retry_failed=args.retry_failed, progress=on_progress,
            )
        study = study_mod.run_study(
            scenario, random_count=args.random_layouts, seed=layout_seed, sweep=sweep, power=power,
            scenario_layout=not args.no_scenario_layout, price_changes=args.changes, run_tasks=runner,
        )
    rows = study.rows()
    _print_summary(console, study, rows)
    for f in study.failures():
        console.print(f"[red]task {f.task_id} failed[/red]: {escape(f.error)}")
    out.mkdir(parents=True, exist_ok=True)
    for path in write_table(rows, out):
        console.print(f"wrote {path}")
    doc = manifest(study, scenario_path=str(args.scenario), engine=engine, random_layouts=args.random_layouts,
                   scenario_layout=not args.no_scenario_layout)
    atomic_write_text(out / "manifest.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "study.json", json.dumps(_finite(study.to_dict()), indent=1, allow_nan=False) + "\n")
    console.print(f"wrote {out / 'manifest.json'}, {out / 'study.json'}")
    if not args.no_png:
        _draw(console, study, rows, scenario, cache, args, out, kept.get("outcome"))
    console.print(f"study time {study.seconds:.1f} s ({len(study.tasks)} tasks, {len(study.failures())} failed)")
    return 1 if study.failures() else 0


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _draw(console: Console, study, rows, scenario, cache, args, out, outcome=None) -> None:
    from mavstealth.cli.plots import study_plots

    for path in study_plots.draw_study(rows, study.to_dict(), out):
        console.print(f"wrote {path}")
    if study.table1 is not None and not study.sweep.axes:
        from mavstealth.cli.plots.map_plot import draw_map
        from mavstealth.planning.planner import plan_scenario

        if outcome is None:  # planned on a worker: again here (the worker's cache makes it a warm start)
            with process_map(args.workers) as parallel_map:
                outcome = plan_scenario(scenario, cache=cache, parallel_map=parallel_map)
        path = draw_map(outcome, out / "map.png", title=f"{scenario.name}: stealth vs baseline (Fig. 4)")
        console.print(f"wrote {path}")
