"""The start gate on ArduCopter SITL: one vehicle's ARM held back, the fleet still takes off together.

Three instances of the shipped main job's first missions (cut after cell 0, ``through_cells``),
at speedup 8. uav-03's ARM is held back 1.5 s of vehicle time (``UploadOptions.arm_delay_s``,
0.19 s on this host) after the others'; before the start gate that made it take off 1.5 s late
(ArduCopter holds the motors for 2 s after each ARM and MISSION_START came right after uav-03's),
about 20 m behind at cruise (issue 19).

The analysis here is its own, not the upload's (``tests/bench/bench_start_gate.py``): each
instance's dataflash log (``SIM2``, the simulator's truth at 400 Hz, read by
``mavstealth.io.dataflash``, converted to ENU with pymap3d about uav-01's pad), take-off = the
first climb through 0.5 m above the pad (interpolated).

One time axis: the instances have independent clocks (a shared SITL clock is another part of
issue 19). At speedup 1 this host's receive time would be a fair common axis (loopback latency
is milliseconds); at speedup 5-8 on a loaded 2-core host it is not (a second GCS link reading
GLOBAL_POSITION_INT saw median receipt delays of 5 ms unloaded and 56-122 ms at load average
13, i.e. up to 0.6 s of vehicle time). Each instance simulates in its own time, though, so
every vehicle's log is put on the axis "vehicle seconds since its switch to AUTO", i.e. since it
received MISSION_START; equal times there are equal moments of the flight however the host
stretched an instance. What that axis does not see is how far apart MISSION_START reached the
instances: the upload's COMMAND_ACK spread (host ms) times the speedup, which is added to the
take-off spread before it is compared with the bound. 150 s of vehicle time (19 s wall at x8)
covers take-off, staging, the run-up and the first formation's entry. The second GCS link
(GLOBAL_POSITION_INT at 2 Hz) only tells when every vehicle's clock has passed the window; the
bench reads it at 20 Hz and prints its own figures. About 75 s wall unloaded, a quarter of it
planning the shipped job.
Skipped unless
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
SPEEDUP = 8.0  # the truth axis does not care how the host paces each instance
TELEMETRY_HZ = 2.0  # the second link only tells when every vehicle's clock passed the window
UAVS = 3
HELD_BACK = "uav-03"
ARM_HELD_VEHICLE_S = 1.5
WINDOW_VEHICLE_S = 150.0
MAX_TAKEOFF_SPREAD_S = 0.2
MIN_SEPARATION_M = 3.0
FIRST_INSTANCE = 10  # search free instances from here: the other SITL files try 0.. first, so this one can run beside them


@pytest.fixture(scope="module")
def missions(shipped_missions):
    from sim.sitl.harness import through_cells

    return [through_cells(m, 1) for m in shipped_missions[:UAVS]]


def test_held_back_arm_still_takes_off_together_and_keeps_separation(missions, tmp_path):
    sys.path.insert(0, str(BENCH))
    import bench_start_gate as bench

    report, tracks, start_host_s, logs = bench.fly(missions, tmp_path, SPEEDUP, HELD_BACK, ARM_HELD_VEHICLE_S,
                                                   WINDOW_VEHICLE_S, first_instance=FIRST_INSTANCE,
                                                   position_hz=TELEMETRY_HZ)
    assert report.ok and all(r.started for r in report.results), [(r.vehicle, r.error) for r in report.results]
    res = bench.analyse_logs(missions, logs, WINDOW_VEHICLE_S)
    arrival_s = report.start_spread_s * SPEEDUP  # MISSION_START's spread in vehicle time
    spread_s = res["spread_s"] + arrival_s
    print(f"gate wait {report.gate_wait_s:.2f} s host; take-off {[round(x, 3) for x in res['climb_s']]} s after "
          f"AUTO, spread {res['spread_s'] * 1e3:.0f} ms + MISSION_START {arrival_s * 1e3:.0f} ms; min separation "
          f"{res['min_sep_m']:.3f} m {res['pair']} at {res['min_sep_at_s']:.1f} s")
    held = next(r for r in report.results if r.vehicle == HELD_BACK)
    assert any("held back" in n for n in held.notes), held.notes
    assert all(r.arming_delay_s == 2.0 for r in report.results), [r.arming_delay_s for r in report.results]
    assert spread_s < MAX_TAKEOFF_SPREAD_S, res
    assert res["min_sep_m"] >= MIN_SEPARATION_M, res
