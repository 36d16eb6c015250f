"""``mavstealth missions PLAN_DIR``: regenerate the per-UAV MAVLink missions of a plan."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.mission_report import print_mission_report
from mavstealth.cli.options import add_max_items_argument, finite_float, int_in, max_items_option
from mavstealth.model.errors import MissionFileError
from mavstealth.model.mission_item import Autopilot


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "missions",
        help=COMMANDS["missions"],
        description="Read PLAN_DIR/plan.json (written by `mavstealth plan`) and write "
        "PLAN_DIR/missions/uav-01.plan, .waypoints, .json ... (QGroundControl plan, QGC WPL 110, "
        "JSON with slots, per-leg times and held segments), atomically. Prints the item counts, "
        "the leg timing spread, the minimum separation over the flight and the precision budget.",
    )
    p.add_argument("plan_dir", metavar="PLAN_DIR", help="directory holding plan.json")
    p.add_argument("--autopilot", choices=[a.value for a in Autopilot], default=Autopilot.ARDUPILOT.value,
                   help="mission flavour: ardupilot (item 0 is home) or px4 (default ardupilot)")
    p.add_argument("--sysid-base", type=int_in(1, 255), default=1, help="MAVLink system id of UAV 1 (default 1)")
    p.add_argument("--allow-precision-m", type=finite_float(0.0), metavar="M",
                   help="accept int32 deg*1e7 encoding errors up to M metres (lowers the tolerance explicitly)")
    p.add_argument("--final", choices=["land", "rtl"], default="land", help="end of every mission (default land)")
    add_max_items_argument(p)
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


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.mission_files import write_missions_for_plan
    from mavstealth.io.scenario_file import parse_scenario_toml

    plan_dir = Path(args.plan_dir)
    plan = _read_plan(plan_dir)
    if not plan.scenario_toml:
        raise MissionFileError(f"{plan_dir / 'plan.json'}: scenario_toml is empty: the plan does not carry its scenario")
    scenario = parse_scenario_toml(plan.scenario_toml, source=f"{plan_dir / 'plan.json'}:scenario_toml")
    from mavstealth.io.plan_file import check_plan_cells

    check_plan_cells(plan, scenario, plan_dir / "plan.json")
    # plan.json holds the formations that fly (chosen by the schedule when `plan` / `run` wrote it,
    # plan.schedule): they are flown as they are and the file is never rewritten (issue 21)
    report = write_missions_for_plan(
        plan_dir, plan, scenario, autopilot=args.autopilot, sysid_base=args.sysid_base,
        allow_precision_m=args.allow_precision_m, final=args.final, write_plan_file=False,
        formation_schedule=False, **max_items_option(args),
    )
    print_mission_report(report, plan_dir)
    from mavstealth.model.figures import figures_text

    print(figures_text(report.plan))
    if plan.schedule is None and str(plan.mode) == "stealth":
        print("formations: as plan.json holds them (it records no schedule; `mavstealth plan` and `run` choose "
              "them along the path and record it)")
    print(record_agreement(plan, report))
    return 0


def record_agreement(plan, report) -> str:
    """One line: whether the rebuilt missions' changes are those plan.json records."""
    rebuilt = report.plan.changes if report.plan is not None else None
    if rebuilt is None:
        return "formation changes: none priced"
    if plan.changes is None:
        return ("formation changes: plan.json records none (written before they were priced, or by the planner "
                "alone): the figures above are these missions'")
    if rebuilt.to_dict() == plan.changes.to_dict():
        return "formation changes: exactly as plan.json records them (the missions `plan` / `run` built)"
    return (f"formation changes: flight max Pd {rebuilt.flight_max_pd:.4g} here, {plan.changes.flight_max_pd:.4g} "
            "in plan.json (built with other mission options, or by another version): plan.json is left as it is")
