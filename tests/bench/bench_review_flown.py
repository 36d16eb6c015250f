"""The flown review of a recorded time-keeping flight: what it reports, and how long it takes.

    python tests/bench/bench_review_flown.py [--log RUN.mcap --plan DIR] [--repeat 5]

Default: the recorded SITL fixture (tests/data/sitl_timekeeping_3uav.mcap, its plan
tests/data/sitl_timekeeping_plan.tar.xz). Prints per cell the window's source, the formation
error on the common clock and per-vehicle aligned (max, share within the tolerance, worst pair
p95), the min separation and the verdict, then the medians of reading the log and of the check
(both axes) over ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.io.plan_dir import read_plan_dir  # noqa: E402
from mavstealth.runlog.flown import flown_from_contents  # noqa: E402
from mavstealth.runlog.review import read_run_log  # noqa: E402
from sim.core.flown import check_flown  # noqa: E402

DATA = ROOT / "tests" / "data"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(DATA / "sitl_timekeeping_3uav.mcap"))
    ap.add_argument("--plan", default=None, help="plan directory (default: the fixture's, unpacked)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        plan_dir = args.plan
        if plan_dir is None:
            with tarfile.open(DATA / "sitl_timekeeping_plan.tar.xz") as tar:
                tar.extractall(tmp, filter="data")
            plan_dir = tmp
        plan, scenario, missions = read_plan_dir(plan_dir)
        read_s, check_s = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            contents = read_run_log(args.log)
            t1 = time.perf_counter()
            report, _, _ = check_flown(plan, scenario, missions, flown_from_contents(contents, args.log),
                                       aligned=flown_from_contents(contents, args.log, clock="vehicle"))
            t2 = time.perf_counter()
            read_s.append(t1 - t0)
            check_s.append(t2 - t1)
    fl = report.stats["flown"]
    print(f"common: {fl['clock']}\naligned: {fl['aligned']}\nverdicts on: {fl['verdict_axis']}")
    print("shifts: " + ", ".join(f"{k} {v * 1e3:+.1f} ms" for k, v in fl["time_shift_s"].items()))
    print("cell  window        common max  within  aligned max  within  worst pair p95  min sep  verdict")
    for c, cell in zip(fl["cells"], report.cells):
        if c["common"] is None and c["verdict"] == "unknown" and not c["window_source"]:
            continue
        co, al = c["common"] or {}, c["aligned"] or {}
        pair = (al.get("pairs") or [{}])[0]
        print(f"{c['cell']:4d}  {'+'.join(c['window_source']) or '-':12s}  {co.get('max_m', float('nan')) * 1e3:8.1f} mm"
              f"  {co.get('within', float('nan')) * 100:5.1f} %  {al.get('max_m', float('nan')) * 1e3:9.1f} mm"
              f"  {al.get('within', float('nan')) * 100:5.1f} %  {pair.get('p95_m', float('nan')) * 1e3:11.1f} mm"
              f"  {cell.min_separation_m:7.2f}  {c['verdict']}: {c['reason']}")
    print(f"tolerance: {fl['tolerance']['verdict']} ({fl['tolerance']['reason']})")
    print(f"separation: {fl['separation']['verdict']} ({fl['separation']['reason']})")
    print(f"read the log: median {statistics.median(read_s):.3f} s; check, both axes: median "
          f"{statistics.median(check_s):.3f} s ({args.repeat} runs, {Path(args.log).stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
