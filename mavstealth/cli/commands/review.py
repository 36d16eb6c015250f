"""``mavstealth review RUN.mcap``: what was planned and flown, from the run log alone."""

from __future__ import annotations

import argparse
import json
import sys

from rich.console import Console

from mavstealth.cli.commands import COMMANDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review",
        help=COMMANDS["review"],
        description="Read RUN.mcap (written by `mavstealth run`) and print the scenario, the path "
        "metrics in both modes, the formation suppression per cell, the tolerance and separation "
        "verdicts, the upload results per vehicle and the anomalies. A truncated or damaged file "
        "gets an error line and a review of whatever could be read (exit status 2).",
    )
    p.add_argument("run_log", metavar="RUN.mcap", help="the run log")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--json", action="store_true", help="print the review as JSON instead of tables")
    p.add_argument("--cell", type=int, metavar="K",
                   help="cell (index along the path) whose pattern --plot draws (default: the most threatened)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mavstealth.runlog.review import build_review, read_run_log, render_review

    contents = read_run_log(args.run_log)
    review = build_review(contents)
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
