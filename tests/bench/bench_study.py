"""Study benchmark (issue 14; run by hand, long):

    python tests/bench/bench_study.py [--overhead 6] [--trade] [--layouts 40] [--out DIR]

Side by side in one run, each through the command line (``mavstealth study``, cold: ``--no-cache``),
the load average printed beside every figure:

* ``--overhead N``: the per-task cost of the Dask path against a direct call: N tasks (the
  shipped scenario on a 10 km grid), each evaluated here (single-threaded BLAS, as on a
  worker) and then submitted to a warmed-up one-worker LocalCluster, in turn; the median of
  (Dask submit-to-result / direct - 1);
* ``--trade``: the trade study, 4 bands x 4 tolerances x 10 random layouts (160 plans), plotted
  (``DIR/trade``), with the tolerance at which each band's stealth advantage disappears;
* ``--layouts N``: the N-layout Table 2 study on 2 local workers, then on 1 (``DIR/table2-w2``,
  ``DIR/table2-w1``): wall times, their ratio and the two tables (equal but for seconds and worker).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

# The direct calls of --overhead run in this process: give it a Dask worker's single-threaded
# BLAS (the nanny sets OMP/MKL/OPENBLAS_NUM_THREADS=1), else the comparison is of thread counts.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.cli.main import main as cli  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402

SHIPPED = ROOT / "missions" / "paper-six-radars.toml"
TRADE = ["--sweep", "swarm.freq_hz=1.5e8,4.5e8,1e9,3e9", "--sweep", "swarm.tolerance_m=0.005,0.03,0.1,0.5",
         "--random-layouts", "10", "--no-scenario-layout"]


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S', time.gmtime())} UTC, {load()}] {text}", flush=True)


def timed_cli(args: list[str]) -> tuple[int, float]:
    t0 = time.perf_counter()
    code = cli([str(a) for a in args])
    return code, time.perf_counter() - t0


def overhead(n: int) -> None:
    """Each task directly here, then submitted to a warmed-up one-worker LocalCluster, in turn
    (so that the load of the shared machine drifts alike over both)."""
    from mavstealth.cluster.engine import study_client
    from mavstealth.cluster.worker import run_task
    from mavstealth.planning.cost_map import SynthesisSettings
    from mavstealth.planning.study import evaluate_task, study_tasks

    base = read_scenario(SHIPPED)
    coarse = replace(base, region=replace(base.region, cell_size_km=10.0),
                     start=replace(base.start, x_km=5.0, y_km=5.0), goal=replace(base.goal, x_km=195.0, y_km=195.0))
    settings = SynthesisSettings()
    tasks = study_tasks(coarse, random_count=n, seed=3, scenario_layout=False, settings=settings)
    say(f"overhead: {n} tasks (shipped scenario, 10 km grid), each a direct call here, then on a 1-worker "
        f"LocalCluster (submit to result)")
    direct, via, inside = [], [], []
    with study_client(workers=1) as client:
        t1 = time.perf_counter()
        client.submit(run_task, tasks[0], settings, None, False, key="warm-up", pure=False).result()
        say(f"worker warmed up (imports, one task) in {time.perf_counter() - t1:.1f} s")
        for i, t in enumerate(tasks):
            t1 = time.perf_counter()
            evaluate_task(t, settings=settings)
            direct.append(time.perf_counter() - t1)
            t1 = time.perf_counter()
            r = client.submit(run_task, t, settings, None, False, key=f"o-{t.task_id}", pure=False).result()
            via.append(time.perf_counter() - t1)
            inside.append(r.seconds)
            say(f"task {i + 1}: direct {direct[-1]:.2f} s, Dask {via[-1]:.2f} s (on the worker {r.seconds:.2f} s)")
    ratio = [v / d - 1 for v, d in zip(via, direct)]
    transport = [v - w for v, w in zip(via, inside)]
    say(f"per-task overhead of the Dask path: median {100 * statistics.median(ratio):+.2f} % of the direct call "
        f"(per task {', '.join(f'{100 * x:+.1f}' for x in ratio)} %; target < 5 %); submit-to-result minus the "
        f"worker's own time: median {1e3 * statistics.median(transport):.0f} ms per task; median task "
        f"{statistics.median(direct):.2f} s direct")


def trade(out: Path) -> None:
    d = out / "trade"
    args = ["study", SHIPPED, *TRADE, "--no-cache", "--out", d]
    say("trade study: mavstealth " + " ".join(str(a) for a in args))
    code, wall = timed_cli(args)
    say(f"trade study: exit {code}, {wall:.0f} s = {wall / 60:.1f} min wall for 160 plans (target <= 25 min)")
    print(trade_markdown(d), flush=True)


def trade_markdown(d: Path) -> str:
    """The trade study's table (markdown): per band and tolerance, over the layouts."""
    from mavstealth.cluster.results import read_table
    from mavstealth.planning.study import advantage_by_band, point_summary

    rows = read_table(d)
    summary = {(s["freq_hz"], s["tolerance_m"], s["mode"]): s for s in point_summary(rows)}
    lines = ["| band | tolerance | stealth max Pd, median [IQR] | baseline max Pd | advantage | "
             "detection range (stealth / incoherent) | stealth km | baseline km |", "|---|---|---|---|---|---|---|---|"]
    bands = advantage_by_band(rows)
    for band in bands:
        f = band["freq_hz"]
        for t, adv in zip(band["tolerances_m"], band["advantage"]):
            st, bl = summary[(f, t, "stealth")], summary[(f, t, "baseline")]
            lines.append(f"| {f / 1e6:g} MHz | {1e3 * t:g} mm | {st['max_pd_median']:.3f} [{st['max_pd_q1']:.3f}, "
                         f"{st['max_pd_q3']:.3f}] | {bl['max_pd_median']:.3f} | {adv:+.3f} | "
                         f"{st['range_ratio_median']:.2f} | {st['mean_length_km']:.1f} | {bl['mean_length_km']:.1f} |")
    lines.append("")
    for band in bands:
        gone = band["disappears_at_m"]
        lines.append(f"* {band['freq_hz'] / 1e6:g} MHz: advantage "
                     + (f"gone from {1e3 * gone:g} mm on" if gone is not None
                        else f"still there at {1e3 * band['tolerances_m'][-1]:g} mm"))
    return "\n".join(lines)


def table2(out: Path, layouts: int) -> None:
    from mavstealth.cluster.results import read_table

    walls = {}
    for workers in (2, 1):
        d = out / f"table2-w{workers}"
        args = ["study", SHIPPED, "--random-layouts", layouts, "--no-cache", "--no-png", "--workers", workers,
                "--out", d]
        say(f"Table 2 on {workers} worker(s): mavstealth " + " ".join(str(a) for a in args))
        code, walls[workers] = timed_cli(args)
        say(f"Table 2 on {workers} worker(s): exit {code}, {walls[workers]:.0f} s = {walls[workers] / 60:.2f} min"
            + (" (target <= 4 min)" if workers == 2 else ""))
    say(f"1 worker / 2 workers: {walls[1] / walls[2]:.2f}x (target >= 1.8x)")
    a, b = read_table(out / "table2-w2"), read_table(out / "table2-w1")

    def figures(row):  # NaN (figures that do not apply) compared as equal
        return {k: ("nan" if v != v else v) for k, v in row.items() if k not in ("seconds", "worker")}

    same = len(a) == len(b) and all(figures(x) == figures(y) for x, y in zip(a, b))
    say(f"tables on 1 and 2 workers {'equal' if same else 'DIFFER'} ({len(a)} rows)")
    secs = sorted({r["task"]: r["seconds"] for r in a}.values())
    say(f"task seconds on 2 workers: median {statistics.median(secs):.1f}, min {secs[0]:.1f}, max {secs[-1]:.1f}, "
        f"sum {sum(secs):.0f}")


def run() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--overhead", type=int, default=0, metavar="N")
    ap.add_argument("--trade", action="store_true")
    ap.add_argument("--layouts", type=int, default=0, metavar="N")
    ap.add_argument("--out", default="bench-study", metavar="DIR")
    args = ap.parse_args()
    out = Path(args.out)
    say(f"cores: {os.cpu_count()}")
    if args.overhead:
        overhead(args.overhead)
    if args.trade:
        trade(out)
    if args.layouts:
        table2(out, args.layouts)
    return 0


if __name__ == "__main__":
    sys.exit(run())
