"""Benchmark: the main job's missions stage on the shipped plan, this tree against another
(python tests/bench/bench_main_job.py [--runs N] [--job DIR] [--compare SRC] [--whole]).

The shipped scenario is planned once (``mavstealth run missions/paper-six-radars.toml --out DIR
--no-sim``, or ``--job DIR`` reuses one), then timed in one process, ``--runs`` times (default 3,
the median quoted): the missions (``missions.build.build_missions`` from the plan as flown), the
skew/lag margins of every window (``missions.margins``) and the abort plan (``missions.escape``).

``--compare SRC``: the same timings with the ``mavstealth`` and ``sim`` packages of the source
tree SRC (e.g. ``git archive main mavstealth sim | tar -x -C /tmp/base``), in a subprocess with
``PYTHONPATH=SRC``, alternating with this tree's run by run, printed side by side with the ratio
of the medians; the two trees' margins and abort plans must be identical, element for element
(exit status 1 otherwise). ``--whole``: also the whole ``mavstealth run`` (sim check included)
of both trees, alternating, wall seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "missions" / "paper-six-radars.toml"
STAGES = ("missions", "margins", "abort")


def _time_stages(job: Path, dump: Path | None) -> dict:
    """One run of the stages in this process (whatever ``mavstealth`` imports as): seconds per stage."""
    import numpy as np

    from mavstealth.io.plan_file import read_plan
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.missions.build import build_missions
    from mavstealth.missions.escape import plan_abort
    from mavstealth.missions.margins import mission_margins
    from mavstealth.missions.planned_track import planned_track

    scenario = read_scenario(SHIPPED)
    plan = read_plan(job / "plan.json")
    t0 = time.perf_counter()
    report = build_missions(plan, scenario)
    t1 = time.perf_counter()
    o = scenario.origin
    track = planned_track(report.missions, (o.lat_deg, o.lon_deg, o.alt_m))
    margins = mission_margins(track, scenario.swarm.min_separation_m)
    t2 = time.perf_counter()
    n = track.uav_count
    abort = plan_abort(track, scenario, list(range(1, n + 1)), np.zeros((n, 2)),
                       [margins.uav_bound_s(i) for i in range(n)])
    t3 = time.perf_counter()
    if dump is not None:
        figures = {"margins": [(w.lag_m, w.lag_s, w.skew_s, w.limited_by, w.speed_m_s, w.lag_limit_m)
                               for w in margins.windows],
                   "abort": [(w.lateral_m, w.clearance_m, w.blocked) for w in abort.windows]}
        dump.write_bytes(pickle.dumps(figures))
    return {"missions": t1 - t0, "margins": t2 - t1, "abort": t3 - t2}


def _child(src: Path, job: Path, dump: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    code = (f"import sys, json; sys.path.insert(0, {str(ROOT / 'tests' / 'bench')!r}); import bench_main_job as b; "
            f"from pathlib import Path; print(json.dumps(b._time_stages(Path({str(job)!r}), Path({str(dump)!r}))))")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tempfile.gettempdir(), check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.splitlines()[-1])


def _same(a: Path, b: Path) -> bool:
    import numpy as np

    x, y = pickle.loads(a.read_bytes()), pickle.loads(b.read_bytes())
    return all(np.array_equal(np.asarray(p), np.asarray(q))
               for key in x for wx, wy in zip(x[key], y[key], strict=True) for p, q in zip(wx, wy, strict=True))


def _whole(src: Path | None, out: Path) -> float:
    env = {**os.environ} if src is None else {**os.environ, "PYTHONPATH": str(src)}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mavstealth.cli.main", "run", str(SHIPPED), "--out", str(out), "--no-progress"],
                   env=env, cwd=tempfile.gettempdir(), check=True, capture_output=True)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--job", type=Path, help="a planned shipped job (mavstealth run ... --no-sim)")
    ap.add_argument("--compare", type=Path, help="another source tree (holding mavstealth/ and sim/)")
    ap.add_argument("--whole", action="store_true", help="also the whole mavstealth run, both trees")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error(f"--runs {args.runs}: must be >= 1")
    if args.compare is not None and not (args.compare / "mavstealth").is_dir():
        ap.error(f"--compare {args.compare}: no mavstealth/ package there")
    tmp = Path(tempfile.mkdtemp(prefix="bench-main-job-"))
    job = args.job
    if job is None:
        job = tmp / "job"
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mavstealth.cli.main", "run", str(SHIPPED), "--out", str(job), "--no-sim",
                        "--no-progress"], check=True, capture_output=True)
        print(f"planned the shipped job ({time.perf_counter() - t:.1f} s): {job}")
    here, there = [], []
    for k in range(args.runs):
        here.append(_child(ROOT, job, tmp / "here.pkl"))
        if args.compare is not None:
            there.append(_child(args.compare.resolve(), job, tmp / "there.pkl"))
    print(f"missions stage of the shipped plan, median of {args.runs} run(s) (s); load {os.getloadavg()[0]:.1f}")
    print(f"{'stage':10s} {'this tree':>10s}" + (f" {'compare':>10s} {'ratio':>7s}" if there else ""))
    for stage in STAGES:
        a = statistics.median(r[stage] for r in here)
        line = f"{stage:10s} {a:10.3f}"
        if there:
            b = statistics.median(r[stage] for r in there)
            line += f" {b:10.3f} {b / a:6.2f}x"
        print(line)
    status = 0
    if there:
        same = _same(tmp / "here.pkl", tmp / "there.pkl")
        print(f"margins and abort plan identical, element for element: {same}")
        status = 0 if same else 1
    if args.whole:
        a, b = [], []
        for k in range(args.runs):
            a.append(_whole(None, tmp / f"whole-here-{k}"))
            if args.compare is not None:
                b.append(_whole(args.compare.resolve(), tmp / f"whole-there-{k}"))
        print(f"whole mavstealth run (wall s, median of {args.runs}): this tree {statistics.median(a):.1f}"
              + (f", compare {statistics.median(b):.1f} ({statistics.median(b) / statistics.median(a):.2f}x)" if b else ""))
    return status


if __name__ == "__main__":
    raise SystemExit(main())
