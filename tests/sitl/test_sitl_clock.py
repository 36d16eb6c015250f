"""One clock for the SITL fleet (issue 19 part 2): two ArduCopter SITL instances with the
common ``--start-time`` and the fleet clock (``sim.sitl.clock.FleetClock``).

What it pins, read from the vehicles themselves, not from the clock's own numbers:

- at matched simulated instants the two vehicles' GPS clocks agree: each vehicle's
  ``SYSTEM_TIME`` pairs its UTC (``time_unix_usec``, from its GPS) with its boot clock
  (``time_boot_ms``, simulated), and ``UTC - boot`` is the same on both within a few ms
  (without the common start time it differs by the instances' launch seconds: whole seconds);
- the instances, booted one after the other (seconds of simulated time apart at x5), are
  brought to one simulated time: ``TIMESYNC`` answers read on the ground station's own port,
  interleaved, put them within tens of ms at matched wall instants.

Skipped unless ``$MAVSTEALTH_ARDUCOPTER_SITL`` names the binary. About 30-40 s wall.
"""

from __future__ import annotations

import os
import statistics
import time

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

SPEEDUP = 5.0
SYSTEM_TIME_ID = 2
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GPS_AGREE_MS = 5.0  # SYSTEM_TIME's boot clock is whole ms, its UTC comes from 5 Hz fixes
ALIGN_S = 0.06  # TIMESYNC round trips of 1-7 ms wall on a loaded host, x5


def _utc_minus_boot_ms(conn, want: int, timeout_s: float) -> list[float]:
    """``time_unix_usec / 1000 - time_boot_ms`` of ``want`` SYSTEM_TIME messages with a UTC."""
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        msg = conn.recv_match(type="SYSTEM_TIME", blocking=True, timeout=1.0)
        if msg is not None and msg.time_unix_usec > 0:
            out.append(msg.time_unix_usec / 1000.0 - msg.time_boot_ms)
    return out


def test_two_instances_share_one_gps_clock_and_one_simulated_time(tmp_path):
    from pymavlink import mavutil

    from sim.sitl.clock import FleetClock, probe_sim_time, shared_start_time_unix_s
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_count

    vehicles = vehicles_for_count(2, (-35.363261, 149.165230, 584.0), first_instance=free_first_instance(2, 20))
    start = shared_start_time_unix_s()
    with SitlFleet(vehicles, tmp_path, speedup=SPEEDUP, start_time_unix_s=start) as fleet:
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=255, retries=3) for v in fleet.vehicles]
        try:
            for c in conns:
                assert c.wait_heartbeat(timeout=20) is not None
            # booted one after the other: seconds apart in simulated time before the clock steers
            before = [probe_sim_time(c) for c in conns]
            assert None not in before
            booted_apart_s = before[0][1] - before[1][1] - SPEEDUP * (before[0][0] - before[1][0])
            with FleetClock([v.instance for v in fleet.vehicles], SPEEDUP, start_time_unix_s=start) as clock:
                clock.wait_aligned(0.02, timeout_s=30.0)
                # the vehicles' own answer, on the ground station's port: TIMESYNC to both, interleaved
                offsets = []
                for _ in range(15):
                    a, b, a2 = probe_sim_time(conns[0]), probe_sim_time(conns[1]), probe_sim_time(conns[0])
                    assert None not in (a, b, a2)
                    # vehicle 0's simulated time at b's wall instant, interpolated between its two answers
                    s0 = a[1] + (a2[1] - a[1]) * (b[0] - a[0]) / (a2[0] - a[0])
                    offsets.append(s0 - b[1])
                    time.sleep(0.1)
                for c in conns:
                    c.mav.command_long_send(c.target_system, c.target_component, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            SYSTEM_TIME_ID, 100_000, 0, 0, 0, 0, 0)
                utc = [_utc_minus_boot_ms(c, 10, 40.0) for c in conns]
        finally:
            for c in conns:
                c.close()
    print(f"booted apart {booted_apart_s:.3f} s; offsets ms {[round(1e3 * o, 1) for o in offsets]}; "
          f"UTC-boot-start ms {[round(statistics.median(u) - 1000 * start, 1) for u in utc]} {[len(u) for u in utc]}")
    assert abs(booted_apart_s) > 0.5, f"instances booted only {booted_apart_s:.3f} s of sim time apart"
    assert statistics.median(abs(o) for o in offsets) <= ALIGN_S, (
        f"simulated times at matched wall instants differ by {[round(1e3 * o, 1) for o in offsets]} ms")
    assert all(len(u) >= 5 for u in utc), f"SYSTEM_TIME with a UTC: {[len(u) for u in utc]} (no GPS time?)"
    gps_a, gps_b = statistics.median(utc[0]), statistics.median(utc[1])
    # 1000 * start is the common part; what is left is each boot clock's offset (ms)
    assert abs(gps_a - gps_b) <= GPS_AGREE_MS, (
        f"UTC - boot: {gps_a - 1000 * start:.1f} vs {gps_b - 1000 * start:.1f} ms (start {start})")
    assert abs(gps_a - 1000 * start) <= 1000.0  # the GPS clock is the common start plus simulated time
