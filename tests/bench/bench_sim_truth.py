"""Benchmark: the sim's flown Pd against a Monte Carlo of the plan's, python tests/bench/bench_sim_truth.py.

Issue 11 target: "the sim's flown Pd, disturbances off, lies within the Monte Carlo 95 % band of
the plan's expected Pd". The plan and missions of a run directory (``--run DIR``, default: plan
the shipped scenario with ``mavstealth run SCENARIO --out DIR --no-sim``) are flown by the sim
check (:func:`sim.core.checks.run_check`, disturbances off), whose achieved Pd comes from the
truth (:mod:`sim.core.truth`: the flown positions on WGS84, pymap3d look directions, 4/3-earth
refraction, radar horizon).

The Monte Carlo takes the same statistic on the planned formation: along each cell's flown held
window, at every recorded instant, the cell's planned offsets in the local ENU at the flown
centroid, each UAV displaced by a random error that is constant over the window (``--draws``
draws per cell, independent across cells), toward every radar's true direction and range from
that centroid (``truth.sight``), Pd combined over radars, maximum over the window. Two error
models:

* ``plan``: what the plan's expected RCS is planned with: uniform in the tolerance ball plus the
  int32 deg*1e7 / whole-centimetre encoding (uniform over one step per axis);
* ``encoding``: the encoding alone (what a disturbance-free flight carries besides its tracking).

The table prints per cell the plan's ideal and expected Pd, the flown Pd, and the 2.5 / 50 /
97.5 % points of each model's distribution, with ``in`` when the flown Pd lies in the band; then
the same for the path maximum (per draw, the largest cell).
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
from mavstealth.physics import detection, geodesy, scattering  # noqa: E402
from sim.core import truth  # noqa: E402
from sim.core.checks import run_check  # noqa: E402

SCENARIO = ROOT / "missions" / "paper-six-radars.toml"
ALTITUDE_STEP_M = 0.01  # ArduPilot keeps whole centimetres
_BATCH = 25  # draws per array-factor batch


def _ball(rng, n, radius_m):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return v * (radius_m * rng.uniform(size=(n, 1)) ** (1.0 / 3.0))


def _encoding(rng, n, lat_deg):
    dn, de = geodesy.deg_e7_step_m(lat_deg)
    return rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([de, dn, ALTITUDE_STEP_M])


def cell_draws(scenario, offsets_m, bits, flown_llh, radar_llh, rng, draws: int, model: str) -> np.ndarray:
    """Max-over-window combined Pd of ``draws`` perturbed planned formations (see module doc)."""
    sw, det = scenario.swarm, scenario.detection
    centroid, _ = truth.track_frames(flown_llh)  # (T, 3)
    look = truth.sight(centroid[:, 0], centroid[:, 1], centroid[:, 2], radar_llh, scenario.origin.alt_m,
                       scenario.propagation.k_factor)  # (T, R)
    dirs = scattering.directions(look.az_rad, look.el_rad)  # (T, R, 3)
    n = offsets_m.shape[0]
    lat = float(np.mean(centroid[:, 0]))
    errs = np.stack([(_ball(rng, n, sw.tolerance_m) if model == "plan" else 0.0) + _encoding(rng, n, lat)
                     for _ in range(draws)])  # (D, N, 3)
    k2 = 4.0 * math.pi / sw.wavelength_m
    signs = 1.0 - 2.0 * np.asarray(bits, dtype=float)
    out = np.zeros(draws)
    for a in range(0, draws, _BATCH):
        b = offsets_m[None] + errs[a:a + _BATCH]  # (d, N, 3)
        phase = k2 * np.einsum("dnc,trc->dtrn", b, dirs)
        af = (np.exp(1j * phase) * signs).sum(axis=-1)  # (d, T, R)
        power = af.real**2 + af.imag**2
        pd = np.zeros(power.shape)
        for r, radar in enumerate(scenario.radars):
            vis = look.visible[:, r]
            if vis.any():
                pd[:, vis, r] = detection.pd_radar(radar, sw.wavelength_m, look.range_m[vis, r],
                                                   sw.uav_rcs_m2 * power[:, vis, r], det.model, det.albersheim_low_snr)
        out[a:a + _BATCH] = detection.combine(pd, axis=2).max(axis=1)
    return out


def _fmt(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.3g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="run directory with plan.json and missions/ (default: plan SCENARIO)")
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", default="threatened", help="'all' or 'threatened' (cells a radar sees)")
    args = ap.parse_args()
    run_dir = args.run
    if run_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix="bench_sim_truth_")) / "run"
        cmd = [sys.executable, "-m", "mavstealth", "run", str(args.scenario), "--out", str(run_dir), "--no-sim",
               "--no-progress"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode not in (0, 1):
            raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    plan, scenario, missions = _read_inputs(run_dir)
    t0 = time.perf_counter()
    report, result = run_check(plan, scenario, missions)
    sim_s = time.perf_counter() - t0
    monitor = result.extra["formation"]
    t_s, p = result.recorder.t_s, result.recorder.positions_m
    radar_llh = truth.radar_geodetic(scenario)
    rng = np.random.default_rng(args.seed)
    rows, path = [], {"plan": [], "encoding": []}
    t1 = time.perf_counter()
    for c, cc in enumerate(report.cells):
        if cc.t_open_s is None or cc.t_close_s is None:
            continue
        sel = np.nonzero((t_s >= cc.t_open_s) & (t_s < cc.t_close_s))[0]
        if sel.size == 0:
            continue
        lat, lon, h = result.extra["formation"].enu_to_geodetic(np.transpose(p[..., sel], (2, 1, 0)))
        flown_llh = np.stack([lat, lon, h], axis=-1)
        offsets = monitor.planned_rel[c].T
        bits = plan.cells[c].phase_bits[monitor.slots[c]]
        bands = {m: cell_draws(scenario, offsets, bits, flown_llh, radar_llh, rng, args.draws, m) for m in path}
        for m in path:
            path[m].append(bands[m])
        rows.append((c, cc, bands))
    mc_s = time.perf_counter() - t1

    def band(x):
        return np.percentile(x, [2.5, 50.0, 97.5])

    print(f"{scenario.name}: {len(missions)} UAVs, {len(rows)} held windows, sim {sim_s:.1f} s, "
          f"Monte Carlo {args.draws} draws per cell {mc_s:.1f} s; tolerance {1e3 * scenario.swarm.tolerance_m:.1f} mm")
    print(f"{'cell':>4} {'plan':>9} {'expect':>9} {'flown':>9} | {'plan model 2.5/50/97.5 %':>30} in | "
          f"{'encoding only 2.5/50/97.5 %':>30} in")
    inside = {m: 0 for m in path}
    shown = 0
    for c, cc, bands in rows:
        if args.cells != "all" and not (cc.pd_planned > 0 or cc.pd_achieved_max > 0):
            continue
        shown += 1
        line = f"{c:>4} {_fmt(cc.pd_planned):>9} {_fmt(cc.pd_planned_expected):>9} {_fmt(cc.pd_achieved_max):>9} |"
        for m in path:
            lo, mid, hi = band(bands[m])
            ok = lo <= cc.pd_achieved_max <= hi
            inside[m] += ok
            line += f" {_fmt(lo):>9} {_fmt(mid):>9} {_fmt(hi):>9}  {'in' if ok else '--'} |"
        print(line.rstrip("|"))
    flown_max = max(cc.pd_achieved_max for _, cc, _ in rows)
    planned_max = max(cc.pd_planned for _, cc, _ in rows)
    expected_max = max(cc.pd_planned_expected for _, cc, _ in rows)
    line = f"{'max':>4} {_fmt(planned_max):>9} {_fmt(expected_max):>9} {_fmt(flown_max):>9} |"
    for m in path:
        lo, mid, hi = band(np.max(np.stack(path[m]), axis=0))
        line += f" {_fmt(lo):>9} {_fmt(mid):>9} {_fmt(hi):>9}  {'in' if lo <= flown_max <= hi else '--'} |"
    print(line.rstrip("|"))
    print("flown Pd inside the 95 % band: " + ", ".join(f"{m} model {inside[m]} of {shown} cells" for m in path))
    print(f"sim check: max formation error {1e3 * report.max_error_m:.2f} mm, status {int(report.status)}, "
          f"stealth_ok {report.stealth_ok}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
