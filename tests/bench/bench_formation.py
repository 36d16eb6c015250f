"""Benchmark of formation synthesis on the paper's Fig. 5 case (run by hand, not collected by pytest).

    python tests/bench/bench_formation.py [--seeds 5] [--quick]

31 UAVs, 1 GHz, sectors phi in (0, 20) and (63, 67) deg, box 30 x 30 x 10 m, minimum 3D
separation 3 m, positioning tolerance lambda/10, once over an elevation span of 0-1 deg (the figure
that counts) and once at the horizon (the paper's 2D case). One BLAS/OpenMP thread. Every row is
re-measured on sector samples 8x denser than Nyquist ("dense") and its peak checked by a dense
sphere search, so no figure rewards nulls placed between optimization samples.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from mavstealth.physics import formation as fm  # noqa: E402
from mavstealth.physics.formation import FormationSpec, Sector, evaluate, synthesize  # noqa: E402
from mavstealth.model.scenario import FormationMethod  # noqa: E402

LAM = 299_792_458.0 / 1e9
SPEC = FormationSpec(uav_count=31, wavelength_m=LAM, box_m=(30.0, 30.0, 10.0), min_separation_m=3.0,
                     phase_bits=False, tolerance_m=LAM / 10)
SPEC_BITS = FormationSpec(31, LAM, (30.0, 30.0, 10.0), 3.0, True, LAM / 10)
DENSE_OVERSAMPLE = 8.0
DENSE_PEAK_BUDGET = 3_000_000


def sectors(el_max_deg: float) -> tuple[Sector, ...]:
    return (Sector.from_deg(0, 20, 0, el_max_deg), Sector.from_deg(63, 67, 0, el_max_deg))


def measure(spec, secs, fn):
    """Run ``fn`` -> FormationResult; returns (result, dense result, wall s, cpu s)."""
    w0, c0 = time.perf_counter(), time.process_time()
    res = fn()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    dense = evaluate(spec, res.offsets_m, res.phase_bits, secs, oversample=DENSE_OVERSAMPLE,
                     peak_budget=DENSE_PEAK_BUDGET)
    return res, dense, wall, cpu


def row(name, spec, res, dense, wall, cpu):
    n = spec.uav_count
    peak = max(10 ** (res.peak_rel_db / 10), 10 ** (dense.peak_rel_db / 10)) * n
    s_dense = 10 ** (dense.sector_mean_rel_db / 10) * n / peak
    req = res.required_tolerance_m
    return (f"| {name} | {res.sector_mean_S:.4f} | {s_dense:.4f} | {res.sector_mean_rel_db:.2f} | "
            f"{dense.sector_mean_rel_db:.2f} | {10 * math.log10(peak / n):.2f} | {res.min_separation_m:.3f} | "
            f"{wall:.2f} | {cpu:.2f} | {dense.expected_rel_db:.2f} | "
            f"{'any' if math.isinf(req) else f'{req * 1e3:.1f}'} |")


HEADER = ("| method | S | S dense | dB rel. incoh. | dB dense | peak dB | min sep m | wall s | CPU s | "
          "expected dB (lambda/10) | tol. for 1 dB, mm |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def case(el_max_deg: float, seeds: int, quick: bool) -> None:
    secs = sectors(el_max_deg)
    label = f"elevation 0-{el_max_deg:g} deg" if el_max_deg > 0 else "horizon (elevation 0)"
    print(f"\n### {label}\n")
    print(HEADER)
    rng = np.random.default_rng(99)
    rand = [evaluate(SPEC, fm.random_formation(SPEC, rng, 1.0), None, secs) for _ in range(20)]
    print(f"| random formations (mean of 20) | {np.mean([r.sector_mean_S for r in rand]):.4f} | | "
          f"{10 * math.log10(np.mean([r.sector_mean_rel for r in rand])):.2f} | | "
          f"{np.mean([r.peak_rel_db for r in rand]):.2f} | {np.mean([r.min_separation_m for r in rand]):.3f} | | | | |")
    results = {}
    runs = [
        ("L-BFGS, 8 starts x 200 it. (default)", SPEC,
         lambda: synthesize(SPEC, secs, rng=np.random.default_rng(0))),
        ("L-BFGS + zenith alignment", SPEC,
         lambda: synthesize(SPEC, secs, rng=np.random.default_rng(0), zenith=True)),
        ("L-BFGS + phase bits", SPEC_BITS,
         lambda: synthesize(SPEC_BITS, secs, rng=np.random.default_rng(0))),
        ("L-BFGS, peak objective", SPEC,
         lambda: synthesize(SPEC, secs, rng=np.random.default_rng(0), objective="peak")),
    ]
    if not quick:
        runs.append(("GA (paper), 300 gen. x 60", SPEC,
                     lambda: synthesize(SPEC, secs, method=FormationMethod.GA, generations=300, population=60,
                                        rng=np.random.default_rng(0))))
        runs.append(("GA (paper) + phase bits", SPEC_BITS,
                     lambda: synthesize(SPEC_BITS, secs, method=FormationMethod.GA, generations=300,
                                        population=60, rng=np.random.default_rng(0))))
    for name, spec, fn in runs:
        res, dense, wall, cpu = measure(spec, secs, fn)
        results[name] = res
        print(row(name, spec, res, dense, wall, cpu), flush=True)
    # seeds: the spread of the default, with the zenith alignment, with phase bits
    print(f"\nOver seeds 1-{seeds} (dense figures):\n")
    print("| variant | dB mean | dB best | dB worst | S mean | S worst | CPU s mean | CPU s max |\n"
          "|---|---|---|---|---|---|---|---|")
    for name, spec, zenith in (("L-BFGS default", SPEC, False), ("L-BFGS + zenith alignment", SPEC, True),
                               ("L-BFGS + phase bits", SPEC_BITS, False)):
        rel, s_vals, cpus = [], [], []
        for seed in range(1, seeds + 1):
            res, dense, _wall, cpu = measure(
                spec, secs,
                lambda seed=seed: synthesize(spec, secs, rng=np.random.default_rng(seed), zenith=zenith))
            rel.append(dense.sector_mean_rel_db)
            s_vals.append(dense.sector_mean_S)
            cpus.append(cpu)
        print(f"| {name} | {np.mean(rel):.2f} | {min(rel):.2f} | {max(rel):.2f} | {np.mean(s_vals):.4f} | "
              f"{max(s_vals):.4f} | {np.mean(cpus):.2f} | {max(cpus):.2f} |", flush=True)
    # warm starts: the neighbouring cell sees the radars a little rotated
    base = results["L-BFGS, 8 starts x 200 it. (default)"]
    print("\nWarm start from the default result, sectors rotated by d_az (planner neighbour cells):\n")
    print("| d_az deg | iterations | start dB | result dB | S | min sep m | ms per cell |\n|---|---|---|---|---|---|---|")
    for shift in (0.5, 1.0, 2.0, 5.0):
        moved = tuple(Sector(s.az_min_rad + math.radians(shift), s.az_max_rad + math.radians(shift),
                             s.el_min_rad, s.el_max_rad) for s in secs)
        start = evaluate(SPEC, base.offsets_m, base.phase_bits, moved)
        for iterations in (20, 60):
            w0 = time.perf_counter()
            res = synthesize(SPEC, moved, starts=1, iterations=iterations, rng=np.random.default_rng(1),
                             warm_start=base.offsets_m, warm_bits=base.phase_bits)
            ms = 1e3 * (time.perf_counter() - w0)
            print(f"| {shift:g} | {iterations} | {start.sector_mean_rel_db:.2f} | {res.sector_mean_rel_db:.2f} | "
                  f"{res.sector_mean_S:.4f} | {res.min_separation_m:.3f} | {ms:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="extra seeds of the default method (default 5)")
    parser.add_argument("--quick", action="store_true", help="skip the GA rows")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    print(f"# formation benchmark: 31 UAVs, 1 GHz, box 30x30x10 m, min sep 3 m, tolerance lambda/10 = "
          f"{LAM / 10 * 1e3:.0f} mm; 1 thread; load average {load:.1f} on {os.cpu_count()} cores "
          f"(wall s inflates under load, CPU s does not)")
    print("S = |AF|^2 / max|AF|^2 sector mean; 'dense' = re-measured on 8x Nyquist sector samples and a "
          f"{DENSE_PEAK_BUDGET // 1000}k-point sphere search; peak dB rel. incoherent (31 UAVs: N^2 = 14.91 dB)")
    for el in (1.0, 0.0):
        case(el, args.seeds, args.quick)


if __name__ == "__main__":
    main()
