"""``mavstealth plan SCENARIO --out DIR``: plan the stealth and the baseline trajectory.

Writes ``DIR/plan.json`` (the stealth plan: cell path, one formation per cell, per-cell Pd in
both modes, metrics, ant colony gap), ``DIR/plan-baseline.json`` (the baseline plan, same
format) and ``DIR/map.png`` (Fig. 4-like), then prints a summary table, the stealth cells
(ideal and expected Pd, the tolerance the ideal nulls need), the error budget, the missions and
the detection range the formations, as flown, take from each radar.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import add_max_items_argument, finite_float
from mavstealth.cli.mission_report import print_mission_report
from mavstealth.cli.options import add_planning_arguments, cellmap_cache_from_args
from mavstealth.cli.process_pool import process_map
from mavstealth.model.plan import PdKind
from mavstealth.planning.study import PAPER_TABLE1



def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help=COMMANDS["plan"],
        description="Rasterize the scenario's region, synthesize one formation per grid cell against the "
        "radars that see it, and plan the stealth and the baseline (incoherent swarm) trajectories with "
        "the ant colony of the paper's Fig. 2 on eq. (15); Dijkstra gives the exact optimum and the "
        "colony's gap. Writes DIR/plan.json, DIR/plan-baseline.json and DIR/map.png.",
    )
    add_planning_arguments(p)
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created; plan.json is replaced)")
    p.add_argument("--no-png", action="store_true", help="do not draw DIR/map.png")
    add_max_items_argument(p)
    p.add_argument("--allow-precision-m", type=finite_float(0.0), metavar="M",
                   help="missions: accept int32 deg*1e7 encoding errors up to M metres (lowers the tolerance "
                   "explicitly, as `mavstealth missions --allow-precision-m`)")
    p.set_defaults(func=run)


def plan_with_progress(scenario, args, console: Console, label: str = ""):
    """Run the planner with rich progress bars; returns the PlanOutcome."""
    from mavstealth.planning.planner import plan_scenario

    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console, transient=False,
    ) as progress, process_map(args.workers) as parallel_map:
        tasks: dict[str, int] = {}

        def on_progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = progress.add_task(f"{label}{stage}", total=total)
            progress.update(tasks[stage], completed=done, total=total)

        return plan_scenario(
            scenario, cache=cellmap_cache_from_args(args), parallel_map=parallel_map, seed=args.seed,
            progress=on_progress,
        )


def write_outputs(out: Path, outcome, figure: bool = True) -> dict[str, Path]:
    """plan.json, plan-baseline.json and map.png in ``out``."""
    from mavstealth.io.plan_file import BASELINE_PLAN_FILE_NAME, PLAN_FILE_NAME, write_plan

    out.mkdir(parents=True, exist_ok=True)
    files = {
        "plan": write_plan(out / PLAN_FILE_NAME, outcome.stealth),
        "baseline plan": write_plan(out / BASELINE_PLAN_FILE_NAME, outcome.baseline),
    }
    if figure:
        from mavstealth.cli.plots.map_plot import draw_map

        files["map"] = draw_map(outcome, out / "map.png", title=f"{outcome.scenario.name}: planned trajectories")
    return files


def summary_table(outcome) -> Table:
    """Stealth vs baseline, with the paper's Table 1 beside them."""
    s, b = outcome.stealth.metrics, outcome.baseline.metrics
    t = Table(title=f"{outcome.scenario.name}: stealth vs baseline (paper Table 1 beside)")
    for col, just in (("", "left"), ("stealth", "right"), ("baseline", "right"),
                      ("paper stealth", "right"), ("paper non-stealth", "right")):
        t.add_column(col, justify=just)
    ps, pb = PAPER_TABLE1["stealth"], PAPER_TABLE1["baseline"]
    t.add_row("length (km)", f"{s.length_km:.1f}", f"{b.length_km:.1f}", f"{ps['length_km']}", f"{pb['length_km']}")
    t.add_row(f"max Pd, planner's formations, held cells ({s.planned_with} / baseline)", f"{s.max_pd:.4f}",
              f"{b.max_pd:.4f}",
              f"{ps['max_pd']}", f"{pb['max_pd']}")
    t.add_row("mean Pd", f"{s.mean_pd:.4f}", f"{b.mean_pd:.4f}", f"{ps['mean_pd']}", f"{pb['mean_pd']}")
    t.add_row("cumulative 1-prod(1-P)", f"{s.cumulative_pd:.4f}", f"{b.cumulative_pd:.4f}", "", "")
    other = PdKind.EXPECTED if s.planned_with is PdKind.IDEAL else PdKind.IDEAL
    t.add_row(f"stealth max / mean Pd ({other})", f"{s.pd[other].max_pd:.4f} / {s.pd[other].mean_pd:.4f}",
              "", "", "")
    t.add_row("incoherent swarm on this path: max Pd", f"{s.pd[PdKind.BASELINE].max_pd:.4f}",
              f"{b.pd[PdKind.BASELINE].max_pd:.4f}", "", "")
    t.add_row("cells", str(s.cells), str(b.cells), "", "")
    t.add_row("eq. (15) cost: colony / Dijkstra", f"{s.cost:.4f} / {s.optimum_cost:.4f}",
              f"{b.cost:.4f} / {b.optimum_cost:.4f}", "", "")
    t.add_row("colony gap vs optimum", f"{100 * s.aco_gap:.3f} %", f"{100 * b.aco_gap:.3f} %", "", "")
    t.add_row("path flown (planner.path)", _flown(s), _flown(b), "colony", "colony")
    t.add_row("worst peak |AF|^2/N on path (dB)", f"{s.worst_peak_suppression_db:+.1f}", "", "", "")
    return t


def _flown(m) -> str:
    """Whose path a plan flies, and the other path's length and max Pd when they differ."""
    if m.flown_path == "optimum":
        return f"optimum (colony's {m.colony_length_km:.1f} km, max Pd {m.colony_max_pd:.4f})"
    return "colony (= optimum)" if m.aco_gap <= 1e-12 else "colony (planner.path)"


def _mm(x: float) -> str:
    return "-" if x != x else ("any" if x == float("inf") else f"{1e3 * x:.1f}")


def cell_table(outcome) -> Table:
    """Per cell of the stealth path: ideal and expected Pd and worst |AF|^2/N, the tolerance the ideal nulls need."""
    plan = outcome.stealth
    t = Table(title=f"{outcome.scenario.name}: stealth cells, ideal vs expected under the error budget")
    for col in ("cell", "ix,iy", "Pd ideal", "Pd exp.", "peak dB ideal", "peak dB exp.", "nulls need mm",
                "flight mm", "margin az/el deg"):
        t.add_column(col, justify="right")
    for k, c in enumerate(plan.cells):
        t.add_row(str(k), f"{c.ix},{c.iy}", _pd(c.pd_stealth), _pd(c.pd_stealth_expected),
                  f"{c.peak_suppression_db:+.1f}", f"{c.expected_peak_suppression_db:+.1f}",
                  _mm(c.required_tolerance_m), _mm(c.required_flight_tolerance_m), _margins(c))
    t.caption = ("peak: worst |AF|^2/N over the cell's radar spans (bound); nulls need: the total positioning "
                 "error (ball radius) the ideal nulls stand within 1 dB; flight: what it leaves once the "
                 "waypoint encoding is carried; margin: how far the cell's threat sectors are padded for the "
                 "refraction range, radar position and mast height uncertainty and heading error (largest over "
                 "its radars)")
    return t


def _pd(pd: float) -> str:
    """A Pd clipped at 0, without the sign of a -0.0 (the Pd of a cell no radar sees)."""
    return f"{max(pd, 0.0) + 0.0:.4f}"


def _margins(c) -> str:
    if c.margin_az_deg != c.margin_az_deg:
        return "-"
    return f"{c.margin_az_deg:.3f}/{c.margin_el_deg:.3f}"


def margin_text(outcome) -> str:
    """One line: what the threat sectors are padded for, and the padding along the stealth path."""
    s = outcome.scenario
    p = s.propagation
    cells = outcome.stealth.cells
    az = [c.margin_az_deg for c in cells if c.margin_az_deg == c.margin_az_deg]
    el = [c.margin_el_deg for c in cells if c.margin_el_deg == c.margin_el_deg]
    pos = sorted({r.position_uncertainty_m for r in s.radars})
    alt = sorted({r.alt_uncertainty_m for r in s.radars})
    text = (f"robust sectors: k in [{p.k_factor_min:g}, {p.k_factor_max:g}], radar position "
            f"{'/'.join(f'{v:g}' for v in pos)} m, mast {'/'.join(f'{v:g}' for v in alt)} m, heading "
            f"{s.swarm.heading_error_deg:g} deg{', ground reflection' if p.ground_reflection else ''}")
    if p.model.value == "flat_paper":
        return text + ": not applied (flat_paper is the paper's plane, unpadded)"
    if az:
        text += (f"; padding on the stealth path: azimuth {min(az):.3f}-{max(az):.3f} deg, "
                 f"elevation {min(el):.3f}-{max(el):.3f} deg")
    return text


def error_budget_text(outcome) -> str:
    """One line: what the expected figures are taken under, and how many cells' ideal nulls need less."""
    m = outcome.stealth.metrics
    b = m.error_budget
    tol = outcome.scenario.swarm.tolerance_m
    short = [k for k, c in enumerate(outcome.stealth.cells) if c.required_flight_tolerance_m < tol]
    text = (f"error budget (planned with {m.planned_with}): tolerance {1e3 * b.tolerance_m:.1f} mm "
            f"(LOS std {1e3 * b.tolerance_los_std_m:.1f} mm) + waypoint encoding (LOS std "
            f"{1e3 * b.encoding_los_std_m:.1f} mm) = LOS std {1e3 * b.total_los_std_m:.1f} mm; ")
    if short:
        worst = min(outcome.stealth.cells[k].required_flight_tolerance_m for k in short)
        text += (f"the ideal nulls of {len(short)} of {len(outcome.stealth.cells)} cells need a flight tolerance "
                 f"under {1e3 * tol:.1f} mm (tightest {1e3 * worst:.1f} mm): their expected Pd is what holds")
    else:
        text += "every cell's ideal nulls hold within the tolerance"
    return text


def print_summary(console: Console, outcome, files: dict[str, Path]) -> None:
    console.print(summary_table(outcome))
    console.print(cell_table(outcome))
    from mavstealth.model.figures import fallback_text

    if text := fallback_text(outcome.stealth):
        console.print(text, markup=False, highlight=False)
    console.print(margin_text(outcome))
    console.print(error_budget_text(outcome))
    cm = outcome.cell_map
    counts = ", ".join(f"{k} {v}" for k, v in cm.counts().items() if v)
    sec = outcome.seconds
    console.print(
        f"formation map: {counts}; {'from cache' if cm.from_cache else 'synthesized'} in {sec['formations']:.1f} s "
        f"(synthesis CPU {sec['synthesis_cpu']:.1f} s); search {sec['search']:.1f} s; total {sec['total']:.1f} s"
    )
    for name, path in files.items():
        console.print(f"wrote {name}: {path}")


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.scenario_file import read_scenario

    console = Console()
    from mavstealth.io.atomic import check_output_dir

    scenario = read_scenario(args.scenario)
    out = check_output_dir(args.out)  # before any work
    outcome = plan_with_progress(scenario, args, console)
    files = write_outputs(out, outcome, figure=not args.no_png)
    print_summary(console, outcome, files)
    from mavstealth.io.mission_files import write_missions_for_plan  # per-UAV missions (docs/missions.md)

    from mavstealth.cli.options import max_items_option

    report = write_missions_for_plan(out, outcome.stealth, scenario, allow_precision_m=args.allow_precision_m,
                                     **max_items_option(args))
    print_mission_report(report, out, console)
    from mavstealth.cli.range_table import range_table

    console.print(range_table(report.plan if report.plan is not None else outcome.stealth, scenario))
    from mavstealth.model.figures import figures_text

    console.print(figures_text(report.plan if report.plan is not None else outcome.stealth))
    from mavstealth.cli.mission_report import flight_error_text

    console.print(flight_error_text(report.plan if report.plan is not None else outcome.stealth, scenario))
    return 0

