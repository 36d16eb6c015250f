"""The start gate on ArduCopter SITL: one vehicle's ARM held back, the fleet still takes off together.

Three instances of the shipped main job's first missions (cut after cell 0, ``through_cells``),
at speedup 5. uav-03's ARM is held back 1.5 s of vehicle time (``UploadOptions.arm_delay_s``,
0.3 s on this host) after the others'; before the start gate that made it take off 1.5 s late
(ArduCopter holds the motors for 2 s after each ARM and MISSION_START came right after uav-03's),
about 20 m behind at cruise (issue 19).

The telemetry analysis here is its own, not the upload's: a second MAVLink link to each
instance (SERIAL1, TCP 5762 + 10 N) reads GLOBAL_POSITION_INT at 20 Hz of vehicle time,
converts it to ENU with pymap3d about uav-01's pad, and takes each vehicle's take-off as the
first climb through 0.5 m above its pad (interpolated between samples).

One time axis: the instances have independent clocks (each ``time_boot_ms`` counts from its own
boot; a shared SITL clock is another part of issue 19). At speedup 1 this host's receive time
would be a fair common axis (loopback latency is milliseconds); at speedup 5 it is the same
axis, read through a map per vehicle (``bench_start_gate.clock_map``: a least-squares line
``host_s = a + b * time_boot_ms`` plus the rolling minimum of its residuals over +-1 s, since
latency only delays a receipt; an instance that falls behind on a loaded host bends the line and
the envelope follows). Each vehicle's events and positions are compared on that axis; durations
become vehicle seconds by the vehicle's own rate around its take-off. 150 s of vehicle time
(30 s wall at x5) covers take-off, staging, the run-up and the first formation's entry; the
whole test takes about 90 s wall, a third of it planning the shipped job. The analysis is
``tests/bench/bench_start_gate.py``'s (which also flies the old start and the built-in sim). Skipped unless
``$MAVSTEALTH_ARDUCOPTER_SITL`` names the binary; every instance is stopped by its PID.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

BENCH = Path(__file__).resolve().parents[1] / "bench"
SPEEDUP = 5.0
UAVS = 3
HELD_BACK = "uav-03"
ARM_HELD_VEHICLE_S = 1.5
WINDOW_VEHICLE_S = 150.0
MAX_TAKEOFF_SPREAD_S = 0.2
MIN_SEPARATION_M = 3.0
MAX_LATENCY_P50_MS = 30.0  # host ms over the clock map: the common axis is good to well under the spread bound
FIRST_INSTANCE = 10  # search free instances from here: the other SITL files try 0.. first, so this one can run beside them


@pytest.fixture(scope="module")
def missions(tmp_path_factory, shipped_scenario_path):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import read_mission_dir
    from sim.sitl.harness import through_cells

    out = tmp_path_factory.mktemp("plan") / "job"
    assert main(["run", str(shipped_scenario_path), "--out", str(out), "--no-sim", "--no-progress"]) == 0
    return [through_cells(m, 1) for m in read_mission_dir(out)[:UAVS]]


def test_held_back_arm_still_takes_off_together_and_keeps_separation(missions, tmp_path):
    sys.path.insert(0, str(BENCH))
    import bench_start_gate as bench

    report, tracks, start_host_s = bench.fly(missions, tmp_path, SPEEDUP, HELD_BACK, ARM_HELD_VEHICLE_S,
                                             WINDOW_VEHICLE_S, first_instance=FIRST_INSTANCE)
    assert report.ok and all(r.started for r in report.results), [(r.vehicle, r.error) for r in report.results]
    res = bench.analyse(missions, tracks, start_host_s, SPEEDUP, WINDOW_VEHICLE_S)
    print(f"gate wait {report.gate_wait_s:.2f} s host, MISSION_START spread {report.start_spread_s * 1e3:.1f} ms "
          f"host; take-off {[round(x, 2) for x in res['climb_s']]} s after MISSION_START, spread "
          f"{res['spread_s'] * 1e3:.0f} ms; min separation {res['min_sep_m']:.3f} m {res['pair']} at "
          f"{res['min_sep_at_s']:.1f} s; latency p50 {[round(x, 1) for x in res['latency_p50_ms']]} ms")
    held = next(r for r in report.results if r.vehicle == HELD_BACK)
    assert any("held back" in n for n in held.notes), held.notes
    assert all(r.arming_delay_s == 2.0 for r in report.results), [r.arming_delay_s for r in report.results]
    assert max(res["latency_p50_ms"]) < MAX_LATENCY_P50_MS, res["latency_p50_ms"]
    assert res["spread_s"] < MAX_TAKEOFF_SPREAD_S, res
    assert res["min_sep_m"] >= MIN_SEPARATION_M, res
