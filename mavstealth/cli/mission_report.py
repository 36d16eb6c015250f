"""The per-UAV mission report printed by ``plan`` and ``missions`` after writing the missions."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.table import Table


def change_summary(report, plan) -> str:
    """The formation changes in one line, in the plan's Pd kind: count, largest Pd, how many exceed
    the held cells' largest Pd, and the flight's largest Pd (held cells and changes together)."""
    between = [c for c in report.changes if c.is_cell_change]
    metrics = plan.metrics
    expected = metrics is not None and str(metrics.planned_with) == "expected"
    kind = "expected" if expected else "ideal"
    held = max((c.pd_stealth_expected if expected else c.pd_stealth) for c in plan.cells)
    encoded = ""
    if plan.changes is not None:  # the held segments as the waypoints encode them (missions.schedule)
        held, encoded = max(held, plan.changes.held_max_pd), " as encoded"
    pd = [c.pd_expected if expected else c.pd_ideal for c in between]
    worst = max(pd, default=0.0)
    text = (f"{len(between)} between cells, max Pd {worst:.3g} {kind} ({max(c.pd_ideal for c in between):.3g} ideal), "
            f"{sum(p > held for p in pd)} above the held segments' max Pd{encoded} {held:.3g}; flight max Pd "
            f"{max(worst, held):.3g} (held and changes)")
    schedule = plan.schedule  # recorded by the schedule (also in a plan read back from plan.json)
    if schedule is not None:
        text += (f"; formations: {schedule.planner_cells} of {len(schedule.sources)} cells the planner's, the rest "
                 f"its continuation along the path")
    return text


def print_mission_report(report, out_dir: Path | None = None, console: Console | None = None) -> None:
    """Print the per-UAV item counts, timing spread, separation and precision budget."""
    console = console or Console()
    ms = report.missions
    table = Table(title=f"{len(ms)} missions ({ms[0].autopilot.value})")
    for col in ("UAV", "sysid", "items", "legs", "slot changes"):
        table.add_column(col, justify="right")
    for m in ms:
        changes = sum(1 for a, b in zip(m.slots, m.slots[1:]) if a != b)
        table.add_row(m.name, str(m.sysid), str(len(m.items)), str(len(m.leg_times_s)), str(changes))
    console.print(table)
    res: dict[str, int] = {}
    for t in report.transitions:
        res[t.resolution.value] = res.get(t.resolution.value, 0) + 1
    longest = max(report.transitions, key=lambda t: t.length_m) if report.transitions else None
    console.print(
        f"flight {report.duration_s / 60:.1f} min after the synchronized start, {len(report.leg_times_s)} legs; "
        f"leg timing spread across UAVs: max {1e3 * report.max_leg_spread_s:.3f} ms"
    )
    merge_m = getattr(report, "speed_merge_m", None)
    if merge_m is not None:
        console.print(
            f"item budget: {report.speed_items_left_out} DO_CHANGE_SPEED items left out over the fleet (a leg flown at "
            f"the speed in force where that moves its arrival by <= {1e3 * merge_m:g} mm; worst "
            f"{1e3 * report.speed_merge_worst_m:.2f} mm, counted in the precision budget); most items per UAV "
            f"{max(report.item_counts)}"
        )
    endurance = getattr(report, "endurance", None)
    if endurance is not None:
        console.print(("" if endurance.ok is not False else "[red]") + endurance.text())
    if longest is not None:
        console.print(
            f"transitions: {len(report.transitions)} ({', '.join(f'{v} {k}' for k, v in sorted(res.items()))}); "
            f"longest {longest.length_m:.0f} m ({longest.duration_s:.1f} s) at {longest.label}"
        )
    between = [c for c in report.changes if c.is_cell_change]
    if between:
        worst = max(between, key=lambda c: c.pd_ideal)
        ends = [c for c in report.changes if not c.is_cell_change]
        console.print(
            f"formation changes ({report.change_path}"
            f"{f', {report.change_steps} steps' if report.change_steps else ''}): {len(between)} between cells, "
            f"{sum(c.duration_s for c in between):.0f} s; max Pd {worst.pd_ideal:.4g} ideal / "
            f"{max(c.pd_expected for c in between):.4g} expected ({worst.label}), "
            f"{sum(c.pd_ideal > 0.5 for c in between)} above 0.5; forming and landing max Pd "
            f"{max((c.pd_ideal for c in ends), default=0.0):.4g}"
        )
        if getattr(report, "plan", None) is not None:
            console.print(f"formation changes in the plan's Pd: {change_summary(report, report.plan)}")
    console.print(
        f"min separation over the flight: {report.min_separation_planned_m:.3f} m planned, "
        f"{report.min_separation_decoded_m:.3f} m after int32 encoding ({report.closest_text}; "
        f"pads {report.pad_spacing_m:g} m apart)"
    )
    slack_m = report.formation_min_separation_m - report.required_separation_m
    console.print(
        f"held formations: closest slot pair {report.formation_min_separation_m:.4f} m, {1e3 * slack_m:.1f} mm above "
        f"the minimum separation; flight errors within the tolerance ({1e3 * report.tolerance_m:.0f} mm per UAV) "
        f"can close up to {2e3 * report.tolerance_m:.0f} mm of it"
    )
    console.print(
        f"precision budget: worst round-trip error {1e3 * report.encoding_error_rel_m:.1f} mm relative to the "
        f"formation ({1e3 * report.encoding_error_abs_m:.1f} mm absolute, bound {1e3 * report.encoding_bound_m:.1f} mm) "
        f"+ expected tracking {1e3 * report.tracking_error_m:.1f} mm "
        + (f"+ merged speed commands {1e3 * report.speed_merge_m:g} mm " if getattr(report, "speed_merge_m", None) else "")
        + f"<= tolerance {1e3 * report.tolerance_m:.1f} mm ({report.tolerance_source})"
    )
    margins, abort = getattr(report, "margins", None), getattr(report, "abort", None)
    if margins is not None:
        console.print(f"skew/lag margins before a pair falls under {margins.min_separation_m:g} m (worst): "
                      f"{margins.worst_text()}")
    if abort is not None:
        blocked = sum(int(w.blocked.sum()) for w in abort.windows)
        console.print(
            f"abort plan: {abort.uav_count} layers {abort.layers_m[0]:.1f}-{abort.layers_m[-1]:.1f} m above home, "
            f"{abort.layer_spacing_m:g} m apart, above the formation's top {abort.band_top_m:.1f} m; single escapes: "
            f"{blocked} of {abort.uav_count * len(abort.windows)} (UAV, window) without a free exit"
            + (" (their escape is the swarm abort)" if blocked else ""))
    if out_dir is not None:
        console.print(f"wrote {out_dir / 'missions'} ({3 * len(ms)} files + index.json{' + abort.json' if abort is not None else ''}) in {report.generation_s:.2f} s")


def flight_error_text(plan, scenario) -> str:
    """The Pd under the measured flight error (:mod:`mavstealth.physics.flight_error`), one line."""
    import numpy as np

    from mavstealth.physics.flight_error import path_pd_under_error

    return path_pd_under_error(scenario, plan.cells, rng=np.random.default_rng(0)).text()
