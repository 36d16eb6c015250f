"""``mavstealth missions PLAN_DIR``: regenerate the per-UAV MAVLink missions of a plan."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mavstealth.model.errors import MissionFileError
from mavstealth.model.mission_item import Autopilot

ORDER = 30


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "missions",
        help="write one synchronized MAVLink mission per UAV from PLAN_DIR/plan.json",
        description="Read PLAN_DIR/plan.json (written by `mavstealth plan`) and write "
        "PLAN_DIR/missions/uav-01.plan, .waypoints, .json ... (QGroundControl plan, QGC WPL 110, "
        "JSON with slots, per-leg times and held segments), atomically. Prints the item counts, "
        "the leg timing spread, the minimum separation over the flight and the precision budget.",
    )
    p.add_argument("plan_dir", metavar="PLAN_DIR", help="directory holding plan.json")
    p.add_argument("--autopilot", choices=[a.value for a in Autopilot], default=Autopilot.ARDUPILOT.value,
                   help="mission flavour: ardupilot (item 0 is home) or px4 (default ardupilot)")
    p.add_argument("--sysid-base", type=int, default=1, help="MAVLink system id of UAV 1 (default 1)")
    p.add_argument("--allow-precision-m", type=float, metavar="M",
                   help="accept int32 deg*1e7 encoding errors up to M metres (lowers the tolerance explicitly)")
    p.add_argument("--final", choices=["land", "rtl"], default="land", help="end of every mission (default land)")
    p.set_defaults(func=run)


def _read_plan(plan_dir: Path):
    path = plan_dir / "plan.json"
    try:
        from mavstealth.io.plan_file import read_plan
    except ImportError:  # the planner's reader not installed: the plan.json format itself
        from mavstealth.model.plan import plan_from_dict

        try:
            return plan_from_dict(json.loads(path.read_text(encoding="utf-8")))
        except OSError as exc:
            raise MissionFileError(f"{path}: cannot read: {exc.strerror}") from exc
        except ValueError as exc:
            raise MissionFileError(f"{path}: {exc}") from exc
    return read_plan(path)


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
    if longest is not None:
        console.print(
            f"transitions: {len(report.transitions)} ({', '.join(f'{v} {k}' for k, v in sorted(res.items()))}); "
            f"longest {longest.length_m:.0f} m ({longest.duration_s:.1f} s) at {longest.label}"
        )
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
        f"<= tolerance {1e3 * report.tolerance_m:.1f} mm ({report.tolerance_source})"
    )
    if out_dir is not None:
        console.print(f"wrote {out_dir / 'missions'} ({3 * len(ms)} files + index.json) in {report.generation_s:.2f} s")


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.mission_files import write_missions_for_plan
    from mavstealth.io.scenario_file import parse_scenario_toml

    plan_dir = Path(args.plan_dir)
    plan = _read_plan(plan_dir)
    if not plan.scenario_toml:
        raise MissionFileError(f"{plan_dir / 'plan.json'}: scenario_toml is empty: the plan does not carry its scenario")
    scenario = parse_scenario_toml(plan.scenario_toml, source=f"{plan_dir / 'plan.json'}:scenario_toml")
    report = write_missions_for_plan(
        plan_dir, plan, scenario, autopilot=args.autopilot, sysid_base=args.sysid_base,
        allow_precision_m=args.allow_precision_m, final=args.final,
    )
    print_mission_report(report, plan_dir)
    return 0
