"""Benchmark of the built-in sim: all UAVs of the shipped scenario flying the whole mission at 50 Hz.

    python tests/bench/bench_sim.py [PLAN_DIR] [--quick]

With PLAN_DIR (``plan.json`` + ``missions/`` from ``mavstealth plan``) the real plan is flown.
Without it, a stand-in plan is built: the straight diagonal cell path of the shipped scenario
(40 cells, start (2.5, 2.5) km to goal (197.5, 197.5) km, ~282 km, ~5.3 h at 15 m/s) with a
random 3D formation per cell (3 m apart in the 30 x 30 x 10 m box, phase bits 0), turned into
missions by ``mavstealth.missions.build.build_missions``. Prints one table: raw flight speed
(no checks), then the full check with disturbances off and with the documented ``moderate``
setting (``sim.core.disturbance.MODERATE``), with formation errors, separation and max Pd.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.model.plan import Plan, PlannedCell  # noqa: E402
from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from mavstealth.model.scenario import Scenario  # noqa: E402
from sim.core.checks import run_check  # noqa: E402
from sim.core.disturbance import MODERATE, DisturbanceConfig  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.core.runner import FleetSim  # noqa: E402


def _formation(rng, n, box, d_min):
    pts = []
    while len(pts) < n:
        p = rng.uniform(-np.array(box) / 2, np.array(box) / 2)
        if all(np.linalg.norm(p - q) >= d_min * 1.05 for q in pts):
            pts.append(p)
    return np.array(pts)


def stand_in(scenario: Scenario, cells: int | None = None):
    from mavstealth.missions.build import build_missions

    sw = scenario.swarm
    size = scenario.region.cell_size_km * 1e3
    c0 = int(scenario.start.x_km * 1e3 // size)
    c1 = int(scenario.goal.x_km * 1e3 // size)
    path = [(k, k) for k in range(c0, c1 + 1)][: cells or None]
    rng = np.random.default_rng(0)
    plan_cells = tuple(
        PlannedCell(ix=i, iy=j, center_m=((i + 0.5) * size, (j + 0.5) * size),
                    offsets_m=_formation(rng, sw.uav_count, sw.box_m, sw.min_separation_m),
                    phase_bits=np.zeros(sw.uav_count, dtype=np.int8), pd_stealth=float("nan"),
                    pd_stealth_expected=float("nan"), pd_baseline=float("nan"))
        for i, j in path)
    plan = Plan(scenario_name=scenario.name, scenario_toml="", mode="stealth", cells=plan_cells)
    return plan, build_missions(plan, scenario).missions


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plan_dir", nargs="?", help="plan directory (plan.json + missions/)")
    ap.add_argument("--quick", action="store_true", help="stand-in plan of 6 cells only")
    ap.add_argument("--seed", type=int, default=0, help="seed of the moderate run")
    args = ap.parse_args()
    console = Console()
    if args.plan_dir:
        from mavstealth.cli.commands.check import _read_inputs

        plan, scenario, missions = _read_inputs(Path(args.plan_dir))
        source = args.plan_dir
    else:
        scenario = read_scenario(ROOT / "missions" / "paper-six-radars.toml")
        t = time.perf_counter()
        plan, missions = stand_in(scenario, 6 if args.quick else None)
        source = f"stand-in diagonal plan, {len(plan.cells)} cells (built in {time.perf_counter() - t:.1f} s)"
    params = VehicleParams.from_scenario(scenario)
    origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
    console.print(f"{len(missions)} UAVs, {source}")

    table = Table(title="built-in sim, 50 Hz")
    for col in ("run", "sim time h", "wall s", "CPU s", "x real time (CPU)", "steps", "closed-form / step-by-step steps",
                "max err mm", "cells > tol", "min sep m", "status", "max Pd plan", "max Pd plan@track", "max Pd flown", "mean Pd flown"):
        table.add_column(col, justify="right")

    sim = FleetSim(len(missions), params, origin, 50.0)
    for i, m in enumerate(missions):
        sim.load_mission(i, m)
    sim.start()
    t, c = time.perf_counter(), time.process_time()
    done = sim.run(86400.0)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    st = sim.stats
    table.add_row("flight only", f"{sim.t_s / 3600:.2f}", f"{wall:.1f}", f"{cpu:.1f}", f"{sim.t_s / cpu:.0f}", str(sim.k),
                  f"{st['linear_steps']} / {st['nonlinear_steps']}", "-", "-", "-", "done" if done else "INCOMPLETE",
                  "-", "-", "-", "-")

    def fmt(x):
        return "-" if x is None else f"{x:.4f}"

    reports = {}
    for name, dist in (("check, disturbance off", DisturbanceConfig()), ("check, moderate", MODERATE)):
        t, c = time.perf_counter(), time.process_time()
        report, _ = run_check(plan, scenario, missions, disturbance=dist, seed=args.seed)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        d = report.to_dict(max_violations=0)
        reports[name] = report
        st = report.stats
        table.add_row(name, f"{report.t_end_s / 3600:.2f}", f"{wall:.1f}", f"{cpu:.1f}", f"{report.t_end_s / cpu:.0f}",
                      str(report.steps), f"{st['linear_steps']} / {st['nonlinear_steps']}",
                      f"{1e3 * report.max_error_m:.1f}",
                      f"{sum(1 for c in report.cells if c.max_error_m and c.max_m > report.tolerance_m)}/{len(report.cells)}",
                      f"{report.min_separation_m:.2f}", str(int(report.status)), fmt(d["max_pd_planned"]),
                      fmt(d["max_pd_ideal_track"]), fmt(d["max_pd_achieved"]), fmt(d["mean_pd_achieved"]))
    console.print(table)
    console.print(f"moderate = {MODERATE.describe()}")
    console.print("x real time = simulated time / process CPU time (one core; the machine is shared)")
    for name, report in reports.items():
        errs = np.array([c.max_m for c in report.cells if c.max_error_m])
        rms = np.array([c.rms_m for c in report.cells if c.rms_error_m])
        settle = np.array([c.settle_s for c in report.cells])
        spread = np.array([c.entry_spread_s for c in report.cells])
        if errs.size:
            console.print(f"{name}: per-cell max error median {1e3 * np.median(errs):.1f} mm, worst "
                          f"{1e3 * errs.max():.1f} mm; per-cell RMS median {1e3 * np.median(rms):.2f} mm; settle "
                          f"median {np.median(settle):.1f} s, worst {settle.max():.1f} s; entry spread worst "
                          f"{1e3 * spread.max():.1f} ms; {len(report.violations)} violations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
