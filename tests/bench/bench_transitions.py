"""Benchmark: what lowers the Pd of formation changes (issue 11, item 5), python tests/bench/bench_transitions.py.

On the shipped scenario's stealth plan (``mavstealth plan``/``run`` output, ``--run DIR``; made
with ``mavstealth run SCENARIO --out DIR --no-sim`` when missing), every formation change
between two cells is priced by ``missions.exposure`` (planner-side true geometry: WGS84, 4/3
refraction, horizon, threat range; ideal |AF|^2 along the moving positions, densely sampled),
under each strategy, side by side:

* ``linear``: all UAVs at once on straight synchronized moves, as the missions did before
  (``ChangePath.LINEAR``; built);
* ``slow x3``: the same, every change flown 3 times slower (``change_slowdown = 3``; built);
* ``expand``: through an expanded intermediate (expand by 1.3 about the reference, move,
  contract; what-if on the same reference track as ``linear``);
* ``place``: the linear change moved along the path by the best of -3 ... +3 km (what-if: where
  the radars are farthest within a cell either side);
* ``balanced``: a few UAVs at a time in the order that keeps the array factor toward the radars
  small (``ChangePath.BALANCED``, the default; built);
* ``bal+place``: balanced, and each change started up to 2 km earlier along its held segment
  where it is seen least (``change_lead_max_m = 2000``; built).

Rows: the changes seen by a radar (ideal Pd); the last lines give per strategy the largest change,
how many exceed the plan's largest held cell (ideal), how many exceed 0.5, the same two under
the expected RCS (the tolerance's floor, against the held cells' expected figure), the time
spent in changes and the missions' build time.

Measured (shipped scenario, plan of 7fc7780, held cells max Pd 0.0305 ideal / 0.149 expected;
``python tests/bench/bench_transitions.py --run DIR``), changes above the held max (ideal):
linear 10, slow x3 10, expand 32, place 6, balanced 6, bal+place 6; above 0.5: 7 / 7 / 31 / 5 /
4 / 4; time in changes 486 / 833 / 646 / 486 / 735 / 935 s. The target (no change above the
held max) is not met: the 4 changes that need an expanded intermediate (cells 7->8, 15->16,
23->24, 31->32) stay at Pd ~1 under every strategy.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.io.plan_file import read_plan  # noqa: E402
from mavstealth.io.scenario_file import parse_scenario_toml  # noqa: E402
from mavstealth.missions import build  # noqa: E402
from mavstealth.missions.exposure import Leg, change_exposure  # noqa: E402
from mavstealth.missions.trajectory import transition_time_s  # noqa: E402

SCENARIO = ROOT / "missions" / "paper-six-radars.toml"
SHIFTS_KM = (-3.0, -2.0, -1.0, 1.0, 2.0, 3.0)
EXPANSION = 1.3


def _track(plan, scenario, opts):
    """Per cell change: the reference where it starts (plan plane), the heading, the linear path."""
    centers = np.array([c.center_m for c in plan.cells], dtype=float)
    chords = build._held_chords(plan, centers)
    moves = build._assign_slots(plan, scenario, opts)
    held = build._held_segments(plan, scenario, centers, chords, moves.infos)
    return held, moves


def _legs(path, start_en, heading, scenario, settle_s: float) -> list[Leg]:
    """The legs that missions.build lays out for a configuration path (gentle end, settle leg)."""
    sw, veh = scenario.swarm, scenario.vehicle
    configs, times = build._gentle_end(path, veh, sw.cruise_speed_m_s)
    legs, ref = [], np.asarray(start_en, dtype=float)
    bits = np.zeros(len(path[0]))
    for j, t in enumerate(list(times) + [settle_s], start=1):
        nxt = ref + sw.cruise_speed_m_s * t * heading
        a, b = configs[min(j - 1, len(configs) - 1)], configs[min(j, len(configs) - 1)]
        legs.append(Leg(np.array([*ref, sw.altitude_m]), np.array([*nxt, sw.altitude_m]), a, b, t, bits))
        ref = nxt
    return legs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--run", type=Path, default=Path("/tmp/bench_transitions/shipped"))
    args = ap.parse_args()
    if not (args.run / "plan.json").exists():
        subprocess.run([sys.executable, "-m", "mavstealth", "run", str(args.scenario), "--out", str(args.run),
                        "--no-sim"], check=True, capture_output=True)
    plan = read_plan(args.run / "plan.json")
    scenario = parse_scenario_toml(plan.scenario_toml)
    names = [r.name for r in scenario.radars]
    held_max = max(c.pd_stealth for c in plan.cells)
    t0 = time.perf_counter()
    built = {}
    for label, kw in (("linear", dict(change_path="linear")), ("slow x3", dict(change_path="linear", change_slowdown=3.0)),
                      ("balanced", dict(change_path="balanced")),
                      ("bal+place", dict(change_path="balanced", change_lead_max_m=2000.0))):
        t = time.perf_counter()
        rep = build.build_missions(plan, scenario, **kw)
        built[label] = (rep.cell_changes, time.perf_counter() - t)
    opts = build.MissionOptions(change_path="linear")
    held, moves = _track(plan, scenario, opts)
    expand, place = [], []
    for k, (configs, _times) in enumerate(moves.transitions):
        a, b = configs[0], configs[-1]
        start, head = held.exits[k], held.heads[k]
        e = EXPANSION
        expand.append(change_exposure(_legs((a, e * a, e * b, b), start, head, scenario, opts.settle_s), scenario))
        linear_path = (a, b) if moves.infos[k].resolution is not build.Resolution.EXPANDED else \
            (configs[0], configs[1], configs[2], configs[-1])
        best = built["linear"][0][k]
        for dx in SHIFTS_KM:
            c = change_exposure(_legs(linear_path, start + 1e3 * dx * head, head, scenario, opts.settle_s), scenario)
            best = c if c.pd_ideal < best.pd_ideal else best
        place.append(best)
    columns = {"linear": built["linear"][0], "slow x3": built["slow x3"][0], "expand": expand, "place": place,
               "balanced": built["balanced"][0], "bal+place": built["bal+place"][0]}
    print(f"{plan.scenario_name}: {len(plan.cells)} cells, held cells max Pd {held_max:.4g} (ideal), "
          f"{len(moves.transitions)} changes; evaluated in {time.perf_counter() - t0:.1f} s")
    print(f"{'change':>8} {'radar':>5} " + " ".join(f"{c:>9}" for c in columns))
    for k in range(len(moves.transitions)):
        row = [columns[c][k].pd_ideal for c in columns]
        if max(row) <= 0:
            continue
        w = columns["linear"][k].worst_radar
        print(f"{k:>3}->{k + 1:<4} {names[w] if w >= 0 else '-':>5} " + " ".join(f"{p:>9.4g}" for p in row))
    print(f"{'max':>14} " + " ".join(f"{max(c.pd_ideal for c in columns[s]):>9.4g}" for s in columns))
    print(f"{'> held max':>14} " + " ".join(f"{sum(c.pd_ideal > held_max for c in columns[s]):>9d}" for s in columns))
    print(f"{'> 0.5':>14} " + " ".join(f"{sum(c.pd_ideal > 0.5 for c in columns[s]):>9d}" for s in columns))
    held_exp = max(c.pd_stealth_expected for c in plan.cells)
    print(f"expected RCS (tolerance floor), held cells max {held_exp:.4g}:")
    print(f"{'max':>14} " + " ".join(f"{max(c.pd_expected for c in columns[s]):>9.4g}" for s in columns))
    print(f"{'> held max':>14} " + " ".join(f"{sum(c.pd_expected > held_exp for c in columns[s]):>9d}" for s in columns))
    print(f"{'change time s':>14} " + " ".join(f"{sum(c.duration_s for c in columns[s]):>9.0f}" for s in columns))
    print(f"{'build s':>14} " + " ".join(f"{built[s][1] if s in built else float('nan'):>9.2f}" for s in columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
