"""Benchmark: the independent truth of a plan's stealth (issue 11), python tests/bench/bench_truth.py.

For the shipped scenario and the variants generated from it (``VARIANTS``: 62 N, 34 S, 12 and
64 UAVs, 150 MHz, 3 GHz; ``--variant NAME``, ``--lat DEG`` for more latitudes):
plan it (``mavstealth run SCENARIO --out DIR --no-sim``, or take ``--run DIR``), build the
baseline plan's missions too (``mavstealth missions``), then read back what the vehicles are
told to fly: every UAV's ``.plan`` file (QGroundControl JSON, lat/lon at deg*1e7, altitudes
relative to the planned home) and, from the JSON missions, which items begin and end each
cell's held segment and which slot the UAV flies there. Every held segment then goes through
:mod:`sim.core.truth` (pymap3d, 4/3-earth refraction, radar horizon, |AF|^2 on a 0.005 deg grid
over the directions the radar takes along the segment; no planner geometry), and the table
prints per cell the Pd that plan.json promises next to the true one:

* ``plan``: the cell's combined Pd in plan.json (``pd_stealth`` for the stealth plan,
  ``pd_baseline`` for the baseline plan, which is priced with the incoherent swarm);
* ``printed``: the held figure plan.json counts for the cell (``changes.held_pd``, the plan's Pd
  kind: the larger of the cell's own and its held segment as the waypoints encode it);
* ``box``: the true bound over the rectangle of true directions along the segment;
* ``track``: the true Pd along the flown track (each point toward its own true direction);
* ``incoh``: the incoherent swarm (N UAV RCS) at the true ranges, horizon included;
* ``exact``: ``box`` with the plan's offsets laid out exactly (no int32 deg*1e7 rounding) in the
  local ENU at the decoded centroids of the entry and exit (``pymap3d.enu2geodetic``): what is
  left of the gap without the waypoint encoding.

and the path maxima. ``--cells all`` prints every cell (default: the 12 with the largest true Pd).

Formation changes (issue 11, item 5): every change between two held segments, flown through its
decoded waypoints (exit of cell k to entry of cell k + 1, the UAVs on straight ECEF lines with a
common schedule, sampled densely in phase) goes through ``truth.transition``; the table prints,
per change, the Pd that plan.json's ``changes`` record promises (the planner-side geometry of
``missions.exposure``) next to the true one, and the path maxima with and without the changes.
The last columns compare the whole flight (held segments and changes): the true max against the
printed one (plan.json ``changes.flight_max_pd``, the plan's Pd kind), the issue's target being
a ratio of at most 1.25.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from mavstealth.io.scenario_file import parse_scenario_toml  # noqa: E402
from mavstealth.physics import detection  # noqa: E402
from sim.core import truth  # noqa: E402

SCENARIO = ROOT / "missions" / "paper-six-radars.toml"


def _mavstealth(*args: str) -> None:
    cmd = [sys.executable, "-m", "mavstealth", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")


def moved_scenario(text: str, lat_deg: float) -> str:
    """The scenario text with ``[origin] lat_deg`` replaced (everything else verbatim)."""
    return variant_scenario(text, lat_deg=lat_deg)


def _replace_key(text: str, table: str, key: str, value: str) -> str:
    head, sep, rest = text.partition(f"[{table}]")
    body, nxt, tail = rest.partition("\n[")
    body, n = re.subn(rf"(?m)^{key}\s*=.*$", f"{key} = {value}", body, count=1)
    if not sep or n != 1:
        raise SystemExit(f"scenario has no [{table}] {key} line to change")
    return head + sep + body + nxt + tail


def variant_scenario(text: str, *, lat_deg: float | None = None, uav_count: int | None = None,
                     freq_hz: float | None = None) -> str:
    """The scenario text with the origin's latitude, the swarm's size or its frequency replaced
    (everything else verbatim; the name says what changed)."""
    tags = []
    if lat_deg is not None:
        text = _replace_key(text, "origin", "lat_deg", repr(float(lat_deg)))
        tags.append(f"lat{lat_deg:g}")
    if uav_count is not None:
        text = _replace_key(text, "swarm", "uav_count", str(int(uav_count)))
        tags.append(f"n{int(uav_count)}")
    if freq_hz is not None:
        text = _replace_key(text, "swarm", "freq_hz", f"{float(freq_hz):.6g}")
        tags.append(f"f{float(freq_hz) / 1e6:g}MHz")
    if tags:
        text = re.sub(r'(?m)^name\s*=\s*"([^"]*)"', lambda m: f'name = "{m.group(1)}-{"-".join(tags)}"', text,
                      count=1)
    return text


#: The generated variants (issue 21): two latitudes north and south, 12 and 64 UAVs, 150 MHz and
#: 3 GHz (the 3 GHz swarm's precision budget relaxed explicitly, as the issue ran it).
VARIANTS = {
    "lat62": dict(lat_deg=62.0),
    "lat-34": dict(lat_deg=-34.0),
    "n12": dict(uav_count=12),
    "n64": dict(uav_count=64),
    "f150MHz": dict(freq_hz=150e6),
    "f3GHz": dict(freq_hz=3e9),
    "n12-f3GHz": dict(uav_count=12, freq_hz=3e9),  # the CI case of tests/test_truth_bound.py
}
ALLOW_PRECISION_M = {"f3GHz": 0.02, "n12-f3GHz": 0.02}


def prepare(run_dir: Path) -> None:
    """Missions for the baseline plan (DIR/baseline/plan.json), once."""
    base = run_dir / "baseline"
    if not (base / "missions").is_dir():
        base.mkdir(exist_ok=True)
        shutil.copyfile(run_dir / "plan-baseline.json", base / "plan.json")
        _mavstealth("missions", str(base))


def read_flown(mission_dir: Path):
    """Per UAV: decoded positions by seq (lat, lon, h) and the held segments (cell, slot, entry, exit)."""
    uavs = []
    for plan_file in sorted(mission_dir.glob("uav-*.plan")):
        doc = json.loads(plan_file.read_text())
        m = doc["mission"]
        home_h = float(m["plannedHomePosition"][2])
        first_seq = 1 if m["firmwareType"] == 3 else 0  # ArduPilot: seq 0 (home) is not in the file
        pos = {}
        for i, it in enumerate(m["items"]):
            lat, lon, alt = it["params"][4:7]
            if it["frame"] == 3:  # GLOBAL_RELATIVE_ALT: above the planned home
                pos[i + first_seq] = (float(lat), float(lon), home_h + float(alt))
        meta = json.loads(plan_file.with_suffix(".json").read_text())
        for it in meta["items"]:  # the .plan decodes to the same MISSION_ITEM_INT positions
            if it["seq"] in pos:
                lat, lon, _ = pos[it["seq"]]
                assert round(lat * 1e7) == it["x"] and round(lon * 1e7) == it["y"], (plan_file, it["seq"])
        segs = {s["cell"]: (s["slot"], s["entry_seq"], s["exit_seq"]) for s in meta["segments"]}
        uavs.append((pos, segs, meta["metadata"]["waypoint_seqs"]))
    return uavs


def exact_layout(decoded_llh: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """The offsets (centred) laid out in the local ENU at the decoded positions' centroid, (N, 3) llh."""
    import pymap3d

    ecef = np.stack(pymap3d.geodetic2ecef(*decoded_llh.T), axis=-1).mean(axis=0)
    lat, lon, h = pymap3d.ecef2geodetic(*ecef)
    b = offsets_m - offsets_m.mean(axis=0)
    return np.stack(pymap3d.enu2geodetic(b[:, 0], b[:, 1], b[:, 2], lat, lon, h), axis=-1)


def evaluate(run_dir: Path, plan_name: str, grid_deg: float, k_factor: float):
    plan_dir = run_dir if plan_name == "stealth" else run_dir / "baseline"
    plan = json.loads((plan_dir / "plan.json").read_text())
    scenario = parse_scenario_toml(plan["scenario_toml"])
    radar_llh = truth.radar_geodetic(scenario)
    uavs = read_flown(plan_dir / "missions")
    sw = scenario.swarm
    rows = []
    for k, cell in enumerate(plan["cells"]):
        entry = np.array([u[0][u[1][k][1]] for u in uavs])
        exit_ = np.array([u[0][u[1][k][2]] for u in uavs])
        bits = np.array([cell["phase_bits"][u[1][k][0]] for u in uavs])
        t = truth.held_segment(entry, exit_, bits, scenario, radar_llh, k_factor=k_factor, grid_deg=grid_deg)
        planned = np.array(cell["offsets_m"])[[u[1][k][0] for u in uavs]]
        exact = truth.held_segment(exact_layout(entry, planned), exact_layout(exit_, planned), bits, scenario,
                                   radar_llh, k_factor=k_factor, grid_deg=grid_deg)
        incoh = [float(detection.pd_radar(r, sw.wavelength_m, t.range_min_m[i], sw.uav_count * sw.uav_rcs_m2,
                                          scenario.detection.model, scenario.detection.albersheim_low_snr))
                 if t.visible[i] else 0.0 for i, r in enumerate(scenario.radars)]
        planned = cell["pd_stealth"] if plan_name == "stealth" else cell["pd_baseline"]
        held_pd = (plan.get("changes") or {}).get("held_pd") or []
        rows.append(dict(k=k, ix=cell["ix"], iy=cell["iy"], plan=planned,
                         printed=held_pd[k] if len(held_pd) == len(plan["cells"]) else float("nan"),
                         box=t.pd_box_combined,
                         track=t.pd_track_combined, incoh=float(detection.combine(np.array(incoh))),
                         exact=exact.pd_box_combined,
                         worst=int(np.argmax(t.pd_box)) if t.visible.any() else -1,
                         az=t.az_span_deg, el=t.el_span_deg))
    index = plan_dir / "missions" / "index.json"  # the missions' own record (`missions` leaves plan.json as it is)
    built = json.loads(index.read_text()).get("changes", []) if index.is_file() else []
    return scenario, plan, rows, evaluate_changes(plan, scenario, radar_llh, uavs, k_factor, built)


def evaluate_changes(plan: dict, scenario, radar_llh, uavs, k_factor: float, built=()) -> list[dict]:
    """Every change between two cells through its decoded waypoints (``truth.transition``); the
    printed figure from plan.json's ``changes``, else from the missions' ``index.json`` (``built``)."""
    recorded = {(c["from_cell"], c["to_cell"]): c for c in (plan.get("changes") or {}).get("changes", []) or built}
    kind = "pd_expected" if plan["metrics"].get("planned_with") == "expected" else "pd_ideal"
    out = []
    for k in range(len(plan["cells"]) - 1):
        seqs = uavs[0][2]
        first, last = seqs.index(uavs[0][1][k][2]), seqs.index(uavs[0][1][k + 1][1])
        for u in uavs:  # every mission has the same stops
            assert u[2].index(u[1][k][2]) == first and u[2].index(u[1][k + 1][1]) == last
        wps = np.array([[u[0][u[2][j]] for u in uavs] for j in range(first, last + 1)])  # (W, N, 3)
        bits = np.array([[plan["cells"][c]["phase_bits"][u[1][c][0]] for u in uavs] for c in (k, k + 1)])
        t = truth.transition(wps, bits, scenario, radar_llh, k_factor=k_factor)
        rec = recorded.get((k, k + 1))
        out.append(dict(k=k, plan=rec[kind] if rec else float("nan"), true=t.pd_combined,
                        worst=int(np.argmax(t.pd)) if t.visible.any() else -1, samples=t.samples,
                        legs=last - first))
    return out


def report_changes(plan: dict, scenario, rows: list[dict], changes: list[dict]) -> dict:
    names = [r.name for r in scenario.radars]
    rec = plan.get("changes") or {}
    print(f"formation changes ({rec.get('path', 'not recorded')}): {len(changes)}, the 10 with the largest true Pd")
    print(f"{'change':>8} {'plan':>9} {'true':>9} {'legs':>5} {'samples':>8}  worst radar")
    for c in sorted(sorted(changes, key=lambda c: -c["true"])[:10], key=lambda c: c["k"]):
        print(f"{c['k']:>3}->{c['k'] + 1:<4} {c['plan']:>9.4g} {c['true']:>9.4g} {c['legs']:>5} {c['samples']:>8}  "
              f"{names[c['worst']] if c['worst'] >= 0 else '-'}")
    held = max(r["box"] for r in rows)
    worst = max((c["true"] for c in changes), default=0.0)
    cum = float(detection.combine(np.array([r["box"] for r in rows] + [c["true"] for c in changes])))
    print(f"changes: true max {worst:.4g} (plan {rec.get('max_pd', float('nan')):.4g}), "
          f"{sum(c['true'] > held for c in changes)} above the true held max {held:.4g}, "
          f"{sum(c['true'] > 0.5 for c in changes)} above 0.5; true cumulative with the changes {cum:.4g} "
          f"(plan {rec.get('cumulative_pd', float('nan')):.4g})")
    printed = rec.get("flight_max_pd", max(rec.get("max_pd", 0.0), plan["metrics"]["max_pd"]))
    flight = max(held, worst)
    print(f"flight (held segments and changes): true max {flight:.4g}, printed max {printed:.4g} "
          f"(plan.json changes.flight_max_pd), ratio {flight / printed if printed > 0 else float('inf'):.3g}")
    print(f"held segments: true max {held:.4g}, printed max {rec.get('held_max_pd', float('nan')):.4g} "
          f"(plan.json changes.held_max_pd: the cells as the waypoints encode them)")
    return {"change_plan": rec.get("max_pd", float("nan")), "change_true": worst, "flight_true": flight,
            "flight_printed": printed, "held_printed": rec.get("held_max_pd", float("nan"))}


def report(label: str, plan_name: str, scenario, plan, rows, cells: str) -> dict:
    names = [r.name for r in scenario.radars]
    show = rows if cells == "all" else sorted(rows, key=lambda r: -r["box"])[:12]
    print(f"\n{label}: {plan_name} plan, {len(rows)} cells, printed max Pd {plan['metrics']['max_pd']:.4g}")
    print(f"{'cell':>4} {'ix,iy':>7} {'plan':>9} {'printed':>9} {'box':>9} {'track':>9} {'incoh':>9} {'exact':>9}  "
          "worst radar (az deg, el deg)")
    for r in sorted(show, key=lambda r: r["k"]):
        w = r["worst"]
        where = (f"{names[w]} ({r['az'][w][0]:.2f}..{r['az'][w][1]:.2f}, {r['el'][w][0]:.3f}..{r['el'][w][1]:.3f})"
                 if w >= 0 else "-")
        print(f"{r['k']:>4} {r['ix']:>3},{r['iy']:<3} {r['plan']:>9.4g} {r['printed']:>9.4g} {r['box']:>9.4g} {r['track']:>9.4g} "
              f"{r['incoh']:>9.4g} {r['exact']:>9.4g}  {where}")
    summary = {key: max(r[key] for r in rows) for key in ("plan", "box", "track", "incoh", "exact")}
    worst = max(rows, key=lambda r: r["box"] / r["printed"] if r["printed"] > 0 else 0.0)
    print(f"held segments whose true box exceeds the printed figure: "
          f"{sum(r['box'] > r['printed'] for r in rows)} of {len(rows)} (worst ratio "
          f"{worst['box'] / worst['printed'] if worst['printed'] > 0 else float('nan'):.3g}, cell {worst['k']})")
    print(f"path max: plan {summary['plan']:.4g}, true box {summary['box']:.4g}, true track {summary['track']:.4g}, "
          f"incoherent {summary['incoh']:.4g}, exact layout {summary['exact']:.4g}")
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--run", type=Path, help="existing run directory of the scenario (plan.json, missions/)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_truth"), help="where the plans are made")
    ap.add_argument("--lat", type=float, action="append", help="latitude copies (besides --variant)")
    ap.add_argument("--variant", choices=sorted(VARIANTS) + ["all", "none"], action="append",
                    help="generated variants (default: all; 'none': only the shipped scenario and --lat)")
    ap.add_argument("--no-baseline", action="store_true", help="the stealth plans only")
    ap.add_argument("--grid-deg", type=float, default=0.005)
    ap.add_argument("--k-factor", type=float, default=truth.STANDARD_K)
    ap.add_argument("--cells", choices=("top", "all"), default="top")
    args = ap.parse_args()
    chosen = args.variant or ["all"]
    names = sorted(VARIANTS) if "all" in chosen else [v for v in chosen if v != "none"]
    text = args.scenario.read_text()
    cases = []
    run0 = args.run
    if run0 is None:
        run0 = args.work / "shipped"
        if not (run0 / "plan.json").exists():
            _mavstealth("run", str(args.scenario), "--out", str(run0), "--no-sim")
    cases.append(("shipped", run0))
    generated = [(name, VARIANTS[name]) for name in names] + [(f"lat{lat:g}", dict(lat_deg=lat))
                                                             for lat in args.lat or []]
    for name, change in generated:
        d = args.work / name
        if not (d / "plan.json").exists():
            d.mkdir(parents=True, exist_ok=True)
            toml = d.parent / f"scenario-{name}.toml"
            toml.write_text(variant_scenario(text, **change))
            extra = ["--allow-precision-m", str(ALLOW_PRECISION_M[name])] if name in ALLOW_PRECISION_M else []
            t0 = time.perf_counter()
            _mavstealth("run", str(toml), "--out", str(d), "--no-sim", *extra)
            print(f"{name}: planned and missions built in {time.perf_counter() - t0:.1f} s", flush=True)
        cases.append((name, d))
    summaries = []
    for label, run_dir in cases:
        if not args.no_baseline:
            prepare(run_dir)
        for plan_name in ("stealth",) if args.no_baseline else ("stealth", "baseline"):
            t0 = time.perf_counter()
            scenario, plan, rows, changes = evaluate(run_dir, plan_name, args.grid_deg, args.k_factor)
            s = report(f"{label} ({scenario.origin.lat_deg:g} N)", plan_name, scenario, plan, rows, args.cells)
            s |= report_changes(plan, scenario, rows, changes)
            summaries.append((label, plan_name, s, time.perf_counter() - t0))
    print(f"\nindependent truth (k = {args.k_factor:g}, grid {args.grid_deg:g} deg): path max Pd")
    print(f"{'case':>22} {'plan':>9} {'printed':>9} {'true box':>9} {'true track':>10} {'incoh':>9} {'exact':>9} "
          f"{'ratio':>7} {'held prt':>9} {'chg plan':>9} {'chg true':>9} {'flt print':>9} {'flt true':>9} {'ratio':>6} "
          f"{'s':>5}")
    for label, plan_name, s, dt in summaries:
        print(f"{label:>22} {plan_name:>9} {s['plan']:>9.4g} {s['box']:>9.4g} {s['track']:>10.4g} {s['incoh']:>9.4g} "
              f"{s['exact']:>9.4g} {s['box'] / s['plan'] if s['plan'] > 0 else float('inf'):>7.3g} "
              f"{s['held_printed']:>9.4g} "
              f"{s['change_plan']:>9.4g} {s['change_true']:>9.4g} {s['flight_printed']:>9.4g} {s['flight_true']:>9.4g} "
              f"{s['flight_true'] / s['flight_printed'] if s['flight_printed'] > 0 else float('inf'):>6.3g} {dt:>5.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
