"""Benchmark: the Monte Carlo of the Pd under the flight error against the sim flying that error,
python tests/bench/bench_flight_error.py [--run PLAN_DIR] [--seeds 3].

Issue 21 part 6: "check it against the sim flying with the same error model". The Monte Carlo
(:mod:`mavstealth.physics.flight_error`: every UAV's error a Gauss-Markov process per axis,
pairwise relative p95 ``--p95-mm``, correlation ``--corr-s``, plus the waypoint encoding; every
radar scans every ``--scan-s``, the cell's worst direction of the ideal formation per scan) gives
the distribution of the path max Pd and of the cumulative Pd over the scans. The sim
(:func:`sim.core.checks.run_check`) then flies the plan's missions with the same process as its
positioning-sensor error (``sim.core.disturbance.SensorConfig``: std per axis ``sigma``, vertical
too, correlation ``--corr-s``; no wind): the vehicles follow what the sensor tells them, so their
true positions carry it, with the sim's own tracking error on top and the decoded waypoints.
From the flight, each held window's formation error (``FormationMonitor.errors``: cell-local
ENU, about the centroid) is sampled every ``--scan-s``, added to the plan's offsets and taken
toward the same worst directions at the same ranges as the Monte Carlo: one realization per
seed of the same statistic, printed against the Monte Carlo's 2.5-97.5 % band. The flight's
own pairwise relative error p95 is printed too (it carries the tracking error, which the model
does not: the Monte Carlo is also run at the flight's measured p95).

Default: plan the shipped scenario (``mavstealth run SCENARIO --out DIR --no-sim``).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.cli.commands.check import _read_inputs  # noqa: E402
from mavstealth.physics import detection, flight_error as fe  # noqa: E402
from sim.core.checks import run_check  # noqa: E402
from sim.core.disturbance import DisturbanceConfig, SensorConfig  # noqa: E402

SCENARIO = ROOT / "missions" / "paper-six-radars.toml"


def flown_statistic(plan, scenario, report, result, scan_s: float) -> tuple[float, float, float]:
    """(path max Pd, cumulative Pd over the scans, pairwise relative error p95 m) of one flight."""
    monitor = result.extra["formation"]
    t_s, p = result.recorder.t_s, result.recorder.positions_m
    spans = fe.cell_spans(scenario, plan.cells)
    sw = scenario.swarm
    n, lam = sw.uav_count, sw.wavelength_m
    k2 = 4.0 * math.pi / lam
    path_max, log_miss, pair = 0.0, 0.0, []
    det = scenario.detection
    for c, cc in enumerate(report.cells):
        if cc.t_open_s is None or cc.t_close_s is None:
            continue
        scans = np.arange(cc.t_open_s, cc.t_close_s, scan_s)
        sel = np.unique(np.searchsorted(t_s, scans).clip(0, len(t_s) - 1))
        if sel.size == 0:
            continue
        err = monitor.errors(c, p[..., sel])  # (3, N, m): cell-local ENU about the centroid
        e = np.transpose(err, (2, 1, 0))  # (m, N, 3)
        i, j = np.triu_indices(n, 1)
        pair.append(np.linalg.norm(e[:, i] - e[:, j], axis=-1).ravel())
        slots = monitor.slots[c]
        off = plan.cells[c].offsets_m[slots]  # UAV order
        signs = 1.0 - 2.0 * plan.cells[c].phase_bits[slots]
        worst = fe.worst_directions(plan.cells[c].offsets_m[None], plan.cells[c].phase_bits[None],
                                    _row(spans, c), lam)[0]
        pd_scan = np.zeros(len(sel))
        for r in np.flatnonzero(spans.visible[c]):
            d = worst[r]
            af = (np.exp(1j * k2 * ((off[None] + e) @ d)) * signs).sum(axis=-1)
            rel = np.abs(af) ** 2 / n
            pd_r = detection.pd_radar(scenario.radars[r], lam, float(spans.range_min_m[c, r]),
                                      n * sw.uav_rcs_m2 * rel, det.model, det.albersheim_low_snr)
            pd_scan = 1.0 - (1.0 - pd_scan) * (1.0 - pd_r)
        path_max = max(path_max, float(pd_scan.max()))
        log_miss += float(np.log1p(-np.clip(pd_scan, 0.0, 1.0 - 1e-16)).sum())
    return path_max, float(-math.expm1(log_miss)), float(np.percentile(np.concatenate(pair), 95))


def _row(spans, c):
    from dataclasses import fields, replace

    return replace(spans, **{f.name: np.asarray(getattr(spans, f.name))[c:c + 1] for f in fields(spans)})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="run directory with plan.json and missions/ (default: plan SCENARIO)")
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--p95-mm", type=float, default=20.0)
    ap.add_argument("--corr-s", type=float, default=2.0)
    ap.add_argument("--scan-s", type=float, default=fe.DEFAULT_SCAN_S)
    ap.add_argument("--draws", type=int, default=400)
    ap.add_argument("--seeds", type=int, default=3, help="sim flights (one error realization each)")
    args = ap.parse_args()
    run_dir = args.run
    if run_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix="bench_flight_error_")) / "run"
        cmd = [sys.executable, "-m", "mavstealth", "run", str(args.scenario), "--out", str(run_dir), "--no-sim",
               "--no-progress"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode not in (0, 1):
            raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    plan, scenario, missions = _read_inputs(run_dir)
    model = fe.FlightErrorModel(pair_p95_m=args.p95_mm * 1e-3, correlation_s=args.corr_s)
    t0 = time.perf_counter()
    mc = fe.path_pd_under_error(scenario, plan.cells, model, rng=np.random.default_rng(0), draws=args.draws,
                                scan_s=args.scan_s)
    print(f"{scenario.name}: {mc.text()}  [{time.perf_counter() - t0:.1f} s]")
    sigma = model.axis_std_m
    disturbance = DisturbanceConfig(sensor=SensorConfig(std_m=sigma, vertical_std_m=sigma, time_s=args.corr_s))
    flights = []
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        report, result = run_check(plan, scenario, missions, disturbance=disturbance, seed=seed)
        flights.append(flown_statistic(plan, scenario, report, result, args.scan_s))
        print(f"sim flight seed {seed} ({time.perf_counter() - t0:.0f} s): path max {flights[-1][0]:.4g}, "
              f"cumulative {flights[-1][1]:.4g}, pairwise relative error p95 {1e3 * flights[-1][2]:.1f} mm")
    measured = float(np.median([f[2] for f in flights]))
    at_measured = fe.path_pd_under_error(scenario, plan.cells, fe.FlightErrorModel(measured, args.corr_s),
                                         rng=np.random.default_rng(1), draws=args.draws, scan_s=args.scan_s)
    for name, m in (("model", mc), (f"at the flight's {1e3 * measured:.1f} mm", at_measured)):
        draws = (m.path_max_draws, m.cumulative_draws)
        lo, hi = np.percentile(draws[0], [2.5, 97.5]), np.percentile(draws[1], [2.5, 97.5])
        inside = sum(lo[0] <= f[0] <= lo[1] for f in flights), sum(hi[0] <= f[1] <= hi[1] for f in flights)
        print(f"Monte Carlo {name}: path max 95 % band [{lo[0]:.4g}, {lo[1]:.4g}] (median {np.median(draws[0]):.4g}), "
              f"cumulative [{hi[0]:.4g}, {hi[1]:.4g}]; sim flights inside: path max {inside[0]}/{len(flights)}, "
              f"cumulative {inside[1]}/{len(flights)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
