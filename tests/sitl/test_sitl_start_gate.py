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
axis, read through a fit per vehicle: ``host_s = a + b * time_boot_ms`` (least squares over
every sample of the flight; the residuals are printed and bounded, so a stalled instance shows
up as a failed fit rather than as a false skew). Each vehicle's events and positions are mapped
to host time by its own fit and compared there; durations are converted back to vehicle seconds
by the mean slope. 150 s of vehicle time (30 s wall) covers take-off, staging, the run-up and the
first formation's entry; the whole test takes about 75 s wall. Skipped unless
``$MAVSTEALTH_ARDUCOPTER_SITL`` names the binary; every instance is stopped by its PID.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

SPEEDUP = 5.0
UAVS = 3
HELD_BACK = "uav-03"
ARM_HELD_VEHICLE_S = 1.5  # of vehicle time (the hook sleeps on this host's clock: / SPEEDUP)
WINDOW_VEHICLE_S = 150.0  # from the start
TAKEOFF_CLIMB_M = 0.5
MAX_TAKEOFF_SPREAD_S = 0.2
MIN_SEPARATION_M = 3.0
MAX_FIT_RESIDUAL_S = 0.05  # host seconds: the clock fit is good to well under the spread bound
POSITION_HZ = 20.0
SERIAL1_OFFSET = 2  # TCP 5762 + 10 N
FIRST_INSTANCE = 10  # search free instances from here: the other SITL files try 0.. first, so this one can run beside them
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GLOBAL_POSITION_INT_ID = 33


@pytest.fixture(scope="module")
def missions(tmp_path_factory, shipped_scenario_path):
    from mavstealth.cli.main import main
    from mavstealth.io.mission_files import read_mission_dir
    from sim.sitl.harness import through_cells

    out = tmp_path_factory.mktemp("plan") / "job"
    assert main(["run", str(shipped_scenario_path), "--out", str(out), "--no-sim", "--no-progress"]) == 0
    return [through_cells(m, 1) for m in read_mission_dir(out)[:UAVS]]


class _Telemetry(threading.Thread):
    """GLOBAL_POSITION_INT of one instance on its SERIAL1, with our receive time."""

    def __init__(self, port: int, sysid: int):
        super().__init__(daemon=True, name=f"telemetry {port}")
        from pymavlink import mavutil

        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=253, retries=10)
        self.rows: list[tuple[float, int, int, int, int, int]] = []  # host s, boot ms, lat, lon, alt mm, rel mm
        self.stop = threading.Event()

    def ask(self) -> None:
        self.conn.mav.command_long_send(self.sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, GLOBAL_POSITION_INT_ID,
                                        1e6 / POSITION_HZ, 0, 0, 0, 0, 0)

    def run(self) -> None:
        asked = 0.0
        while not self.stop.is_set():
            if time.monotonic() - asked > 2.0:  # until it streams (the instance may still boot)
                self.ask()
                asked = time.monotonic() if not self.rows else float("inf")
            msg = self.conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == self.sysid:
                self.rows.append((time.monotonic(), msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt))

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.conn.close()


def _clock_fit(rows) -> tuple[float, float, float]:
    """host_s = a + b * boot_ms by least squares; returns (a, b, max |residual| s)."""
    host = np.array([r[0] for r in rows])
    boot = np.array([r[1] for r in rows], dtype=float)
    b, a = np.polyfit(boot - boot[0], host, 1)
    a -= b * boot[0]
    return a, b, float(np.max(np.abs(host - (a + b * boot))))


def _takeoff_boot_ms(rows, pad_rel_mm: float) -> float:
    """The first climb through TAKEOFF_CLIMB_M above the pad, interpolated (vehicle ms)."""
    boot = np.array([r[1] for r in rows], dtype=float)
    rel = np.array([r[5] for r in rows], dtype=float) - pad_rel_mm
    up = np.nonzero(rel > TAKEOFF_CLIMB_M * 1e3)[0]
    assert up.size and up[0] > 0, "no take-off seen"
    k = up[0]
    f = (TAKEOFF_CLIMB_M * 1e3 - rel[k - 1]) / (rel[k] - rel[k - 1])
    return boot[k - 1] + f * (boot[k] - boot[k - 1])


def _min_separation(tracks, fits, t0_host: float, t1_host: float) -> tuple[float, float, tuple[int, int]]:
    """Smallest distance between any two vehicles at common host times in [t0, t1] (ENU about
    the first vehicle's first fix, pymap3d); returns (metres, host time, pair)."""
    import pymap3d

    lat0, lon0, alt0 = tracks[0][0][2] * 1e-7, tracks[0][0][3] * 1e-7, tracks[0][0][4] * 1e-3
    step_s = 1.0 / (POSITION_HZ * SPEEDUP)
    grid = np.arange(t0_host, t1_host, step_s)
    enu = []
    for rows, (a, b, _) in zip(tracks, fits):
        boot = np.array([r[1] for r in rows], dtype=float)
        e, n, u = pymap3d.geodetic2enu(np.array([r[2] for r in rows]) * 1e-7, np.array([r[3] for r in rows]) * 1e-7,
                                       np.array([r[4] for r in rows]) * 1e-3, lat0, lon0, alt0)
        on_axis = a + b * boot
        assert on_axis[0] <= t0_host and on_axis[-1] >= t1_host, "telemetry does not cover the window"
        enu.append(np.stack([np.interp(grid, on_axis, c) for c in (e, n, u)], axis=1))
    best = (np.inf, 0.0, (0, 0))
    for i in range(len(enu)):
        for j in range(i + 1, len(enu)):
            d = np.linalg.norm(enu[i] - enu[j], axis=1)
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), float(grid[k]), (i, j))
    return best


def test_held_back_arm_still_takes_off_together_and_keeps_separation(missions, tmp_path):
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions
    from sim.sitl.params import mission_params

    vehicles = vehicles_for_missions(missions, free_first_instance(UAVS, FIRST_INSTANCE))
    with SitlFleet(vehicles, tmp_path, speedup=SPEEDUP, params=mission_params(missions)) as fleet:
        readers = [_Telemetry(v.port + SERIAL1_OFFSET, v.sysid) for v in fleet.vehicles]
        for r in readers:
            r.start()
        try:
            pattern = "tcp:127.0.0.1:{%d+10*i}" % fleet.vehicles[0].port
            report = upload_fleet(missions, Fleet.from_pattern(pattern, missions), UploadOptions(
                start=True, arm_delay_s=((HELD_BACK, ARM_HELD_VEHICLE_S / SPEEDUP),)))
            start_host_s = time.monotonic()
            assert report.ok and all(r.started for r in report.results), [(r.vehicle, r.error) for r in report.results]
            time.sleep(WINDOW_VEHICLE_S / SPEEDUP + 2.0)
        finally:
            for r in readers:
                r.close()
    tracks = [r.rows for r in readers]
    fits = [_clock_fit(rows) for rows in tracks]
    slope_s_per_ms = float(np.mean([b for _, b, _ in fits]))
    to_vehicle_s = 1e-3 / slope_s_per_ms  # host seconds -> vehicle seconds
    pads = [min(r[5] for r in rows[:20]) for rows in tracks]  # on the ground before the start
    takeoff_host = np.array([a + b * _takeoff_boot_ms(rows, pad)
                             for rows, (a, b, _), pad in zip(tracks, fits, pads)])
    spread_s = float(np.ptp(takeoff_host)) * to_vehicle_s
    after_start_s = (takeoff_host - start_host_s) * to_vehicle_s
    sep_m, when, pair = _min_separation(tracks, fits, start_host_s, start_host_s + WINDOW_VEHICLE_S / to_vehicle_s)
    print(f"start gate waited {report.gate_wait_s:.2f} s host; MISSION_START spread {report.start_spread_s * 1e3:.1f} ms;"
          f" clock fit residuals {[round(f[2] * 1e3, 1) for f in fits]} ms host; take-off (0.5 m) "
          f"{[round(x, 2) for x in after_start_s]} s after MISSION_START, spread {spread_s * 1e3:.0f} ms;"
          f" min separation {sep_m:.3f} m ({missions[pair[0]].name}-{missions[pair[1]].name}, "
          f"{(when - start_host_s) * to_vehicle_s:.1f} s after the start)")
    assert all(f[2] < MAX_FIT_RESIDUAL_S for f in fits), fits
    held = next(r for r in report.results if r.vehicle == HELD_BACK)
    assert any("held back" in n for n in held.notes), held.notes
    assert all(r.arming_delay_s == 2.0 for r in report.results), [r.arming_delay_s for r in report.results]
    assert spread_s < MAX_TAKEOFF_SPREAD_S, (spread_s, after_start_s)
    assert sep_m >= MIN_SEPARATION_M, (sep_m, pair, when)
