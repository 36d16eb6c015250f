"""``mavstealth review RUN.mcap``: what was planned and flown, from the run log alone."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import finite_float, int_at_least


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review",
        help=COMMANDS["review"],
        description="Read RUN.mcap (written by `mavstealth run`) and print the scenario, the path "
        "metrics in both modes, the formation suppression per cell, the tolerance and separation "
        "verdicts, the upload results per vehicle and the anomalies. A log that recorded the vehicles' "
        "telemetry (`run --upload ... --record S`, `upload --start --log RUN.mcap --record S`) is also checked "
        "as a flown log against its plan (formation error against the tolerance, separation, achieved Pd, as "
        "`check --flown`): the plan of --plan DIR, or of the log's own directory. A truncated or damaged file "
        "gets an error line and a review of whatever could be read (exit status 2). Every verdict is pass, FAIL or "
        "unknown (no measurement behind it: e.g. cells a partial flight did not reach); a flown log's verdicts come "
        "per cell with their reason. Exit status: 0 the review was printed (whatever its verdicts: `check DIR "
        "--flown RUN.mcap` exits by them), 2 a damaged or truncated file or bad input.",
    )
    p.add_argument("run_log", metavar="RUN.mcap", help="the run log")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--json", action="store_true", help="print the review as JSON instead of tables")
    p.add_argument("--plan", metavar="DIR",
                   help="plan directory (plan.json and missions/) to check the log's recorded telemetry against "
                   "(default: the log's directory, when it holds plan.json)")
    p.add_argument("--flown-hz", type=finite_float(0.0, 1000.0, low_open=True), default=10.0, metavar="HZ",
                   help="the common time grid the recorded positions are resampled onto (default 10 Hz)")
    p.add_argument("--cell", type=int_at_least(0), metavar="K",
                   help="cell (index along the path) whose pattern --plot draws (default: the most threatened)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mavstealth.runlog.review import build_review, read_run_log, render_review

    if args.cell is not None and not args.plot:
        print(f"mavstealth review: error: --cell {args.cell}: only with --plot (it picks the cell whose "
              "pattern the plots draw)", file=sys.stderr)
        return 2
    contents = read_run_log(args.run_log)
    flown, note = _flown_check(args, contents)
    review = build_review(contents, flown=flown)
    if note:
        review["anomalies"].append(note)
    plots: list[str] = []
    skipped: dict[str, str] = {}
    if args.plot:
        from mavstealth.cli.plots.review_plots import write_plots

        try:
            written, skipped = write_plots(contents, args.plot, cell=args.cell)
        except LookupError as exc:
            print(f"mavstealth review: error: --cell {args.cell}: {exc}", file=sys.stderr)
            return 2
        plots = [str(p) for p in written]
        review["plots"] = {"written": plots, "skipped": skipped}
    damaged = not contents.complete and any(
        "ends in the middle" in p or "damaged" in p or "indexed read failed" in p for p in contents.problems)
    if args.json:
        from mavstealth.runlog.messages import jsonable

        print(json.dumps(jsonable(review), indent=2, allow_nan=False))
    else:
        console = Console()
        render_review(review, console)
        for p in plots:
            console.print(f"wrote {p}")
        for name, why in skipped.items():
            console.print(f"[dim]skipped {name}: {why}[/dim]")
    if damaged:
        print(f"mavstealth review: error: {args.run_log} is truncated or damaged; the review above covers "
              f"the {contents.message_count} messages that could be read ({'; '.join(contents.problems)})",
              file=sys.stderr)
        return 2
    return 0


def _flown_check(args: argparse.Namespace, contents):
    """``((CheckReport, plan dir) or None, note or None)``: the check of the log's recorded
    telemetry (:func:`sim.core.flown.check_flown`, as ``check --flown``) against the plan of
    ``--plan`` or of the log's directory. Without ``--plan`` a log that cannot be checked gets a
    note; with it, that is an error."""
    from mavstealth.model.errors import MissionFileError
    from mavstealth.runlog.flown import flown_from_contents, has_recorded_positions

    explicit = args.plan is not None
    if not has_recorded_positions(contents):
        if explicit:
            raise MissionFileError(f"--plan {args.plan}: {args.run_log} recorded no vehicle positions "
                                   "(GLOBAL_POSITION_INT received): nothing flown to check")
        return None, None
    plan_dir = Path(args.plan) if explicit else Path(args.run_log).parent
    if not explicit and not (plan_dir / "plan.json").is_file():
        return None, (f"the log recorded vehicle positions but {plan_dir} holds no plan.json: `mavstealth review "
                      f"{args.run_log} --plan DIR` checks them against DIR's plan")
    from mavstealth.io.plan_dir import read_plan_dir
    from sim.core.flown import check_flown

    plan, scenario, missions = read_plan_dir(plan_dir)
    try:
        report, _, _ = check_flown(plan, scenario, missions, flown_from_contents(contents, args.run_log),
                                   sample_hz=args.flown_hz,
                                   aligned=flown_from_contents(contents, args.run_log, clock="vehicle"))
    except (KeyError, ValueError) as exc:
        why = exc.args[0] if exc.args else exc
        if explicit:
            raise MissionFileError(f"--plan {plan_dir}: {why}") from None
        return None, f"flown: the recorded positions were not checked against {plan_dir}: {why}"
    return (report, str(plan_dir)), None
