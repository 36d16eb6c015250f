"""Benchmark: what lowers the Pd of formation changes (issue 11, item 5), python tests/bench/bench_transitions.py.

On the shipped scenario's stealth plan as the planner makes it (``planning.planner.plan_scenario``
with the formation cache; or ``--run DIR``'s plan.json, which since the formation schedule carries
the formations as flown, not the planner's), every formation change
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
  where it is seen least (``change_lead_max_m = 2000``; built);
* ``park`` (what-if, on the changes ``balanced`` leaves above the held max, toward the radars at
  the cell boundary): balanced with parking layers (``balanced_configurations(park=True)``: a
  blocked UAV waits straight above or below the formations, a UAV may finish only where every
  slot still to fill keeps a vertical way in);
* ``capt``: the same with the sum-of-squares assignment instead of the bottleneck one (a
  different slot assignment, so that the next change would start from other rows);
* ``synth``: through an intermediate synthesized for the boundary radars (``synthesize``, box
  36 x 36 x 12 m, warm start from the midpoint, bottleneck assignments a -> m -> b), both halves
  balanced with parking;
* ``detours`` / ``det+place``: balanced, and where that stays above the held max, parking and
  the lifted change (balanced to the next formation raised or lowered clear of both, then all
  together back: a rigid translation, ``|AF|`` unchanged) ordered toward the radars 1.5 km
  either side and priced along the track; the least seen (``change_detours = True``; built).

``schedule`` (the default since the formation schedule, :mod:`mavstealth.missions.schedule`):
each path cell flies the planner's formation or the path's continuation, chosen with the
changes; printed on its own lines (its held cells have their own figures). The other columns are
built with ``formation_schedule = False`` (the planner's formations).

Rows: the changes seen by a radar (ideal Pd); the last lines give per strategy the largest change,
how many exceed the plan's largest held cell (ideal), how many exceed 0.5, the same two under
the expected RCS (the tolerance's floor, against the held cells' expected figure), the time
spent in changes, the mission items per UAV and the missions' build time. A what-if that finds
no separation-safe path keeps the ``balanced`` figure (counted as "no safe path").

Measured at 06:05 on commit 0f18b3a (shipped scenario, planner's formations: held cells max Pd
0.0305 ideal / 0.149 expected; 2 shared cores, load 1.7, 73 s): changes above the held max
(ideal): linear 10, slow x3 10, expand 32, place 6, balanced 8, bal+place 8, park 8, capt 8,
synth 8, detours 8, det+place 8; above 0.5: 7 / 7 / 31 / 5 / 4 / 4 / 4 / 4 / 5 / 4 / 4; under the
expected RCS 5 above the held max for every balanced variant; largest change Pd 1 everywhere
(7->8, 15->16, 23->24, 31->32: the planner's chunk boundaries, unrelated formations metres
apart). Balanced: 596 items per UAV, 724 s in changes, built in 5.7 s. The formation schedule
(the default): held cells max 0.000343 ideal / 0.0448 expected, changes max 0.0112 ideal /
0.0414 expected (13->14), none above 0.5; under the expected RCS (the plan's Pd) no change above
the held max, the flight's max is the held one (0.0448); in ideal terms 13 changes exceed the
held cells' 0.000343. 8 of 40 cells keep the planner's formation, 444 items per UAV, 553 s in
changes, built in 2.9 s (schedule 2.4 s).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.io.plan_file import read_plan  # noqa: E402
from mavstealth.io.scenario_file import parse_scenario_toml  # noqa: E402
from mavstealth.missions import build  # noqa: E402
from mavstealth.missions.assignment import bottleneck_assignment, min_square_assignment  # noqa: E402
from mavstealth.missions.exposure import Leg, balanced_configurations, change_exposure, estimate_peak  # noqa: E402
from mavstealth.physics.formation import FormationSpec, Sector, SynthesisRequest, synthesize  # noqa: E402

SCENARIO = ROOT / "missions" / "paper-six-radars.toml"
SHIFTS_KM = (-3.0, -2.0, -1.0, 1.0, 2.0, 3.0)
EXPANSION = 1.3
STEPS = 16  # balanced steps, as the missions' default
SYNTH_BOX_M = (36.0, 36.0, 12.0)
SYNTH_PAD_RAD = np.radians(0.5), np.radians(0.05)  # azimuth, elevation half-widths of the intermediate's sectors


def _what_ifs(plan, scenario, k, a, b, margin_m):
    """Change k (a -> b, assigned) balanced four more ways, on the boundary radars' directions:
    the configuration paths, None where the ordering finds no separation-safe path."""
    sw = scenario.swarm
    boundary = 0.5 * (np.asarray(plan.cells[k].center_m) + np.asarray(plan.cells[k + 1].center_m))
    dirs = estimate_peak((a, b), boundary, scenario).dirs
    args = (dirs, sw.wavelength_m, sw.min_separation_m, margin_m, STEPS)
    out = {"park": balanced_configurations(a, b, *args, park=True)}
    nxt = plan.cells[k + 1].offsets_m
    out["capt"] = balanced_configurations(a, nxt[min_square_assignment(a, nxt)], *args, park=True)
    # a synthesized intermediate nulled toward the boundary radars, in a larger box
    az, el = np.arctan2(dirs[:, 1], dirs[:, 0]), np.abs(np.arcsin(dirs[:, 2]))
    sectors = [Sector(float(z - SYNTH_PAD_RAD[0]), float(z + SYNTH_PAD_RAD[0]), float(max(e - SYNTH_PAD_RAD[1], 0.0)),
                      float(e + SYNTH_PAD_RAD[1])) for z, e in zip(az, el)]
    spec = FormationSpec.from_swarm(sw)
    spec = FormationSpec(spec.uav_count, spec.wavelength_m, SYNTH_BOX_M, spec.min_separation_m, spec.phase_bits,
                         spec.tolerance_m)
    m = synthesize(spec, sectors, SynthesisRequest(starts=4, iterations=150), rng=np.random.default_rng(k),
                   warm_start=0.5 * (a + b)).offsets_m
    m = m[bottleneck_assignment(a, m)]
    first = balanced_configurations(a, m, *args, park=True)
    second = balanced_configurations(m, nxt[bottleneck_assignment(m, nxt)], *args, park=True)
    out["synth"] = None if first is None or second is None else first + second[1:]
    return out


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
    ap.add_argument("--run", type=Path, help="a run directory whose plan.json to take (default: plan the scenario)")
    args = ap.parse_args()
    if args.run is not None:
        plan = read_plan(args.run / "plan.json")
        scenario = parse_scenario_toml(plan.scenario_toml)
    else:
        from mavstealth.io.cellmap_cache import DiskCellMapCache
        from mavstealth.io.scenario_file import read_scenario
        from mavstealth.planning.planner import plan_scenario

        scenario = read_scenario(args.scenario)
        plan = plan_scenario(scenario, cache=DiskCellMapCache()).stealth
    names = [r.name for r in scenario.radars]
    held_max = max(c.pd_stealth for c in plan.cells)
    t0 = time.perf_counter()
    built = {}
    sched = build.build_missions(plan, scenario)  # the default: the formation schedule, balanced changes
    t_sched = time.perf_counter() - t0
    for label, kw in (("linear", dict(change_path="linear")), ("slow x3", dict(change_path="linear", change_slowdown=3.0)),
                      ("balanced", dict(change_path="balanced", change_detours=False)),
                      ("bal+place", dict(change_path="balanced", change_detours=False, change_lead_max_m=2000.0)),
                      ("detours", dict(change_path="balanced", change_detours=True)),
                      ("det+place", dict(change_path="balanced", change_detours=True, change_lead_max_m=2000.0))):
        t = time.perf_counter()
        rep = build.build_missions(plan, scenario, formation_schedule=False, **kw)
        built[label] = (rep.cell_changes, time.perf_counter() - t, rep.item_counts)
    opts = build.MissionOptions(change_path="linear", formation_schedule=False)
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
    items = {c: max(built[c][2]) for c in built}
    # what-ifs on the changes the default (balanced) leaves above the held max, same track as linear
    sw = scenario.swarm
    margin_m = max(2.0 * sw.tolerance_m, sw.separation_margin_m)
    extra = {c: list(columns["balanced"]) for c in ("park", "capt", "synth")}
    extra["detours"], extra["det+place"] = built["detours"][0], built["det+place"][0]
    failed = {c: 0 for c in ("park", "capt", "synth")}
    t_what = time.perf_counter()
    for k, ex in enumerate(columns["balanced"]):
        if ex.pd_ideal <= held_max:
            continue
        configs = moves.transitions[k][0]
        for c, path in _what_ifs(plan, scenario, k, configs[0], configs[-1], margin_m).items():
            if c not in extra:
                continue
            if path is None:
                failed[c] += 1  # the default's figure stays in the column
                continue
            extra[c][k] = change_exposure(_legs(path, held.exits[k], held.heads[k], scenario, opts.settle_s), scenario)
    columns.update(extra)
    print(f"what-ifs on the balanced changes above the held max: {time.perf_counter() - t_what:.1f} s, no safe path: "
          + ", ".join(f"{c} {n}" for c, n in failed.items()))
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
    print(f"{'items/UAV':>14} " + " ".join(f"{items[s] if s in items else -1:>9d}" for s in columns))
    print(f"{'build s':>14} " + " ".join(f"{built[s][1] if s in built else float('nan'):>9.2f}" for s in columns))
    # the formation schedule (missions.schedule, the default): other formations, so other held figures
    flown, ch = sched.plan, sched.cell_changes
    for kind, held_of, pd_of in (("ideal", lambda c: c.pd_stealth, lambda c: c.pd_ideal),
                                 ("expected", lambda c: c.pd_stealth_expected, lambda c: c.pd_expected)):
        h = max(held_of(c) for c in flown.cells)
        worst = max(ch, key=pd_of)
        print(f"schedule ({kind}): held cells max {h:.4g} (planner's formations {max(held_of(c) for c in plan.cells):.4g}), "
              f"changes max {pd_of(worst):.4g} ({worst.label}), {sum(pd_of(c) > h for c in ch)} above the held max, "
              f"{sum(pd_of(c) > 0.5 for c in ch)} above 0.5; flight max {max(h, pd_of(worst)):.4g}")
    print(f"schedule: {sched.schedule.sources.count('planner')} of {len(flown.cells)} cells keep the planner's formation, "
          f"{sum(c.duration_s for c in ch):.0f} s in changes, {max(sched.item_counts)} items/UAV, "
          f"{sched.change_steps} balanced steps; built in {t_sched:.2f} s (schedule {sched.schedule.seconds:.2f} s, "
          f"{sched.schedule.changes_priced} changes priced)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
