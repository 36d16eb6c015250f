"""Benchmark: how far apart free-running ArduCopter SITL instances drift in simulated time, and
how close the fleet clock (``sim.sitl.clock.FleetClock``) holds them (issue 19 part 2). Run by
hand:

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_sitl_clock.py [--count 3] [--speedup 5] [--free 60] [--steered 60] [--first-instance 0]

N idle instances (on the ground, no mission: what load each takes is then mostly the host's
other work) boot one by one with one ``--start-time``. Phase 1 measures them without steering
for ``--free`` wall seconds: each instance's simulated time against the first one's at matched
wall instants (TIMESYNC round trips), less its value at the phase's start, so the boot offsets
drop out and what is left is the drift. Phase 2 steers (SIM_SPEEDUP) for ``--steered`` seconds
and prints the spread the fleet clock keeps. On a shared 2-core host the numbers depend on the
other work: quote them with the load average the bench prints.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from sim.sitl.clock import FleetClock, shared_start_time_unix_s  # noqa: E402
from sim.sitl.harness import ENV_BINARY, SitlFleet, free_first_instance, vehicles_for_count  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--free", type=float, default=60.0, help="wall seconds without steering (default 60)")
    ap.add_argument("--steered", type=float, default=60.0, help="wall seconds with steering (default 60)")
    ap.add_argument("--first-instance", type=int, default=0)
    args = ap.parse_args(argv)
    if not os.environ.get(ENV_BINARY):
        raise SystemExit(f"set {ENV_BINARY} to the ArduCopter SITL binary")
    if not 2 <= args.count <= 10:
        raise SystemExit("--count must be in 2..10")
    start = shared_start_time_unix_s()
    vehicles = vehicles_for_count(args.count, (-35.363261, 149.165230, 584.0),
                                  first_instance=free_first_instance(args.count, args.first_instance))
    work = Path(tempfile.mkdtemp(prefix="bench-clock-"))
    print(f"{args.count} instances x{args.speedup:g}, --start-time {start}; load average {os.getloadavg()}")
    with SitlFleet(vehicles, work, speedup=args.speedup, start_time_unix_s=start) as fleet:
        insts = [v.instance for v in fleet.vehicles]
        with FleetClock(insts, args.speedup, start_time_unix_s=start, steer=False) as free:
            time.sleep(args.free)
        rows = np.array([s.sim_s for s in free.samples])
        wall = np.array([s.wall_s for s in free.samples])
        if len(rows) < 10:
            raise SystemExit(f"only {len(rows)} clock rounds in {args.free:g} s")
        rel = rows - rows[:, :1]  # each instance against the first, at matched wall instants
        print(f"boot offsets (simulated s, against {fleet.vehicles[0].label}): "
              + ", ".join(f"{v:+.3f}" for v in rel[0, 1:]))
        drift = rel - rel[:1]
        span = wall[-1] - wall[0]
        for k in range(1, args.count):
            d = drift[:, k]
            rate = np.polyfit(wall - wall[0], d, 1)[0]
            print(f"  free running, {fleet.vehicles[k].label} - {fleet.vehicles[0].label}: drift {1e3 * d[-1]:+.1f} ms of "
                  f"simulated time in {span:.0f} s wall (fit {1e3 * rate * 60:+.1f} ms per wall minute), "
                  f"largest {1e3 * np.abs(d).max():.1f} ms")
        print(f"  the fleet's pace: {(rows[-1, 0] - rows[0, 0]) / span:.2f} simulated s per wall s (asked x{args.speedup:g}); "
              f"TIMESYNC round trip median {1e3 * np.median([r for s in free.samples for r in s.rtt_s]):.1f} ms")
        with FleetClock(insts, args.speedup, start_time_unix_s=start) as clock:
            t_align = time.monotonic()
            clock.wait_aligned(0.02, timeout_s=120.0)
            aligned = time.monotonic()
            time.sleep(args.steered)
            st = clock.spread_stats(aligned)
        print(f"  steered: within 20 ms after {aligned - t_align:.1f} s wall; then over {args.steered:g} s: spread median "
              f"{1e3 * st['median_s']:.1f} ms, p95 {1e3 * st['p95_s']:.1f} ms, max {1e3 * st['max_s']:.1f} ms of simulated "
              f"time ({st['n']} rounds, {clock.param_sets} SIM_SPEEDUP changes); load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
