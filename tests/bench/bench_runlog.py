"""Benchmark of the run log: logging overhead of a full `mavstealth run`, MCAP size, review time.

Run by hand (not collected by pytest)::

    python tests/bench/bench_runlog.py [SCENARIO] [--upload-sim]

One process runs the same job three times on the shipped scenario: a warm-up without the log
(fills the planner's disk cache), then with the run log (the time spent inside every logging
call is measured in the run: "log share"), then without it; the last two, both with a warm
cache, are compared. Then it times `review` (read + build) and `review --plot` on the file
written, and prints a table.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.runlog.review import build_review, read_run_log  # noqa: E402
from mavstealth.cli.plots.review_plots import write_plots  # noqa: E402
from mavstealth.cli.run_job import RunJob, RunOptions  # noqa: E402
from mavstealth.runlog.writer import RunLog  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "missions" / "paper-six-radars.toml"))
    ap.add_argument("--upload-sim", action="store_true", help="also upload to fresh sim vehicles (ports 22900+)")
    args = ap.parse_args()
    scenario = read_scenario(args.scenario)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        upload = "sim" if args.upload_sim else None
        opts_log = RunOptions(out_dir=tmp / "with-log", upload=upload, sim_base_port=22900)
        opts_nolog = RunOptions(out_dir=tmp / "without-log", upload=upload, sim_base_port=22950)
        opts_warm = RunOptions(out_dir=tmp / "warm-up", upload=None, sim_base_port=22950)
        for o in (opts_log, opts_nolog, opts_warm):
            o.out_dir.mkdir(parents=True)
        RunJob(scenario, opts_warm, None).execute()

        t0 = time.perf_counter()
        with RunLog(opts_log.out_dir / "run.mcap") as log:
            log.write_run_metadata(command="bench", argv=sys.argv, scenario=scenario, scenario_path=args.scenario)
            with_log = RunJob(scenario, opts_log, log).execute()
        total_log = time.perf_counter() - t0
        mcap = opts_log.out_dir / "run.mcap"
        size = mcap.stat().st_size
        messages = log.message_count

        t0 = time.perf_counter()
        without = RunJob(scenario, opts_nolog, None).execute()
        total_nolog = time.perf_counter() - t0

        t0 = time.perf_counter()
        contents = read_run_log(mcap)
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_review(contents)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        written, _ = write_plots(contents, tmp / "plots")
        t_plots = time.perf_counter() - t0

    tl, tn = with_log.times, without.times
    stages = ("plan_s", "missions_s", "sim_s", "upload_s")
    rows.append(("whole run, with log", f"{total_log:.2f} s", f"log calls {tl.log_s:.2f} s = "
                 f"{100 * tl.log_s / total_log:.1f} % of the run"))
    rows.append(("whole run, without log", f"{total_nolog:.2f} s", "planner cache warm in both runs"))
    for s in stages:
        rows.append((f"  {s[:-2]} stage", f"{getattr(tl, s):.2f} s / {getattr(tn, s):.2f} s", "with / without log"))
    post_plan_log = sum(getattr(tl, s) for s in stages[1:])
    post_plan_nolog = sum(getattr(tn, s) for s in stages[1:])
    rows.append(("missions+sim+upload", f"{post_plan_log:.2f} s / {post_plan_nolog:.2f} s",
                 f"overhead {100 * (post_plan_log - post_plan_nolog) / max(post_plan_nolog, 1e-9):+.1f} %"))
    rows.append(("MCAP size", f"{size / 1e6:.2f} MB", f"{messages} messages, zstd chunks"))
    rows.append(("review: read", f"{t_read:.2f} s", f"{contents.message_count} messages, {contents.reader} reader"))
    rows.append(("review: build", f"{t_build:.3f} s", ""))
    rows.append(("review --plot", f"{t_plots:.2f} s", f"{len(written)} PNGs"))

    width = max(len(r[0]) for r in rows)
    print(f"bench_runlog: {scenario.name} ({scenario.swarm.uav_count} UAVs), "
          f"{'with' if args.upload_sim else 'no'} upload")
    print(f"{'what':<{width}}  {'time/size':<22} note")
    for what, value, note in rows:
        print(f"{what:<{width}}  {value:<22} {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
