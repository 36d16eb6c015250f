"""Benchmark: skew/lag margins, the abort plan and the abort sweep for 31 UAVs
(python tests/bench/bench_contingency.py [diagonal|detour] [MOMENTS]).

A synthetic path on the shipped scenario's grid (``bench_missions``: random valid formations of 31
slots in the 30 x 30 x 10 m box at the planning separation, linear changes), its missions, then
timed: the margins of every window (:mod:`mavstealth.missions.margins`), the abort plan
(:mod:`mavstealth.missions.escape`), the sim's flight (50 Hz, recorded at 10 Hz) and the abort
sweep (:mod:`sim.core.contingency`: the swarm abort and every UAV's single escape from MOMENTS
random moments, default 100, plus the start, middle and end of every formation change). Prints
the worst margins, the blocked exits and the sweep's minimum separations.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mavstealth.io.scenario_file import read_scenario  # noqa: E402
from mavstealth.missions.build import build_missions  # noqa: E402
from mavstealth.missions.contingency import add_contingency  # noqa: E402
from missions_support import SCENARIO_PATH, make_plan  # noqa: E402
from sim.core.checks import run_check  # noqa: E402
from sim.core.contingency import FlownTrack, abort_sweep  # noqa: E402
from sim.core.runner import Recorder  # noqa: E402

PATHS = {
    "diagonal": "D" * 39,
    "detour": "E" * 12 + "D" * 10 + "N" * 10 + "D" * 10 + "E" * 7 + "D" * 7 + "N" * 5,
    "short": "EDNDE",
}


def main() -> int:
    name = sys.argv[1] if len(sys.argv) > 1 else "diagonal"
    moments = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    scenario = read_scenario(SCENARIO_PATH)
    plan = make_plan(scenario, PATHS[name], seed=1)
    t0 = time.perf_counter()
    report = build_missions(plan, scenario, change_path="linear", formation_schedule=False)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = add_contingency(report, scenario)
    t_cont = time.perf_counter() - t0
    m, a = report.margins, report.abort
    blocked = sum(int(w.blocked.sum()) for w in a.windows)
    print(f"path {name}: {len(plan.cells)} cells, {len(m.windows)} windows, flight {report.duration_s / 3600:.2f} h, "
          f"{len(report.missions)} UAVs")
    print(f"missions {t_build:.1f} s; margins + abort plan {t_cont:.1f} s")
    print(f"worst margins: {m.worst_text()}")
    print(f"per-UAV bound: median {1e3 * np.median([m.uav_bound_s(i) for i in range(31)]):.0f} ms, "
          f"min {1e3 * min(m.uav_bound_s(i) for i in range(31)):.0f} ms")
    print(f"abort plan: layers {a.layers_m[0]:.1f}-{a.layers_m[-1]:.1f} m, blocked exits {blocked} of "
          f"{a.uav_count * len(a.windows)}")
    rec = Recorder(50.0, 10.0)
    o = scenario.origin
    t0 = time.perf_counter()
    check, _ = run_check(report.plan or plan, scenario, report.missions, observe=lambda f, r: [rec])
    t_sim = time.perf_counter() - t0
    print(f"sim flight {t_sim:.1f} s (status {int(check.status)}, min separation {check.min_separation_m:.3f} m)")
    t0 = time.perf_counter()
    sweep = abort_sweep(FlownTrack.from_recorder(rec, (o.lat_deg, o.lon_deg, o.alt_m)), a,
                        end_s=report.duration_s, rng=np.random.default_rng(0), count=moments)
    t_sweep = time.perf_counter() - t0
    sw, si = sweep.worst(sweep.swarm), sweep.worst(sweep.single)
    print(f"sweep {t_sweep:.1f} s: {len(sweep.swarm)} moments, {len(sweep.single)} single escapes "
          f"({sweep.blocked} blocked: flown as the swarm abort)")
    print(f"  swarm abort min {sw.min_m:.3f} m ({sw.phase}, t = {sw.t_s:.0f} s, {sw.label})")
    print(f"  single escape min {si.min_m:.3f} m (uav-{si.uav + 1:02d}, {si.phase}, t = {si.t_s:.0f} s, {si.label})")
    print(f"  violations under {sweep.min_separation_m:g} m: {len(sweep.violations)}")
    for v in sweep.violations[:10]:
        print(f"    t = {v.t_s:.1f} s ({v.label}) {'swarm' if v.uav < 0 else f'uav-{v.uav + 1:02d}'}: "
              f"{v.min_m:.3f} m in {v.phase}")
    t0 = time.perf_counter()
    own = abort_sweep(FlownTrack.from_recorder(rec, (o.lat_deg, o.lon_deg, o.alt_m)), a, end_s=report.duration_s,
                      rng=np.random.default_rng(0), count=moments, single=False, brake="vehicle")
    w = own.worst(own.swarm)
    print(f"the same swarm aborts with each UAV braking on its own (ArduCopter BRAKE) [{time.perf_counter() - t0:.1f} s]: "
          f"min {w.min_m:.3f} m ({w.phase}, t = {w.t_s:.0f} s, {w.label}); {len(own.violations)} of {len(own.swarm)} "
          f"moments under {own.min_separation_m:g} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
