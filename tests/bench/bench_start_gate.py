"""Benchmark: the start gate on ArduCopter SITL, and the take-off timing beside the built-in sim.

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_start_gate.py [--missions DIR] [--uavs 3] [--speedup 5] \\
            [--held-back uav-03] [--arm-delay 1.5] [--window 150] [--first-instance 10] [--no-gate-too]

``--missions DIR``: a ``mavstealth run ... --no-sim`` output (default: the shipped scenario is
planned into a temporary directory). The first ``--uavs`` missions, cut after cell 0
(``through_cells``), fly on freshly booted SITL instances; ``--held-back``'s ARM is held
``--arm-delay`` s of vehicle time after the others' (``UploadOptions.arm_delay_s``). With
``--no-gate-too`` a second flight starts the old way (MISSION_START right after the last ARM:
arming delay and guard set to 0), the case of issue 19.

Printed per flight: for every vehicle the take-off (first climb through 0.5 m above its pad,
interpolated) and the take-off's end (within 0.5 m of the take-off altitude) after MISSION_START
in vehicle seconds, the take-off spread, the minimum separation over the window and the
clock-fit residuals. Then the built-in sim (``sim.core`` with the ``arducopter`` navigator and the
same autopilot parameters) for the same missions started together: the same two times.

The telemetry is our own, not the upload's: a second MAVLink link per instance (SERIAL1, TCP
5762 + 10 N) reads GLOBAL_POSITION_INT at 20 Hz of vehicle time, converted to ENU with pymap3d.
The instances have independent clocks; each vehicle's ``time_boot_ms`` is mapped onto this
host's receive time by a least-squares fit ``host_s = a + b * time_boot_ms`` (at speedup 1 the
receive time itself would do: loopback latency is milliseconds), and durations are converted
back to vehicle seconds by the mean slope. ``tests/sitl/test_sitl_start_gate.py`` uses
:func:`fly` and :func:`analyse`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

TAKEOFF_CLIMB_M = 0.5
TAKEOFF_DONE_M = 0.5  # the take-off ends within this of its altitude
POSITION_HZ = 20.0  # of vehicle time
CHECK_HEIGHTS_M = (1.0, 2.0, 5.0)  # the spread is also shown at these heights (EKF noise matters less there)
ENVELOPE_S = 1.0  # host seconds each side: the clock map's latency envelope
SERIAL1_OFFSET = 2  # TCP 5762 + 10 N
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GLOBAL_POSITION_INT_ID = 33


class Telemetry(threading.Thread):
    """GLOBAL_POSITION_INT of one instance on its SERIAL1, with our receive time."""

    def __init__(self, port: int, sysid: int, rate_hz: float = POSITION_HZ):
        super().__init__(daemon=True, name=f"telemetry {port}")
        self.rate_hz = rate_hz
        from pymavlink import mavutil

        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=253, retries=10)
        self.rows: list[tuple[float, int, int, int, int, int]] = []  # host s, boot ms, lat, lon, alt mm, rel mm
        self.stop = threading.Event()

    def run(self) -> None:
        asked = 0.0
        while not self.stop.is_set():
            if not self.rows and time.monotonic() - asked > 2.0:  # until it streams
                self.conn.mav.command_long_send(self.sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                GLOBAL_POSITION_INT_ID, 1e6 / self.rate_hz, 0, 0, 0, 0, 0)
                asked = time.monotonic()
            msg = self.conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == self.sysid:
                self.rows.append((time.monotonic(), msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt))

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.conn.close()


@contextlib.contextmanager
def _gate_off():
    """The start before issue 19: no arming delay waited for (MISSION_START right after the last ARM)."""
    import mavstealth.mavlink.upload.pymavlink_backend as backend

    saved = backend.arming_delay_s
    backend.arming_delay_s = lambda value, ardupilot: (0.0, "gate off (bench_start_gate --no-gate-too)")
    try:
        yield
    finally:
        backend.arming_delay_s = saved


def fly(missions, workdir, speedup: float, held_back: str, arm_delay_vehicle_s: float, window_s: float,
        gate: bool = True, first_instance: int = 10, position_hz: float = POSITION_HZ):
    """Boot one SITL instance per mission, start them (``held_back``'s ARM late), record
    GLOBAL_POSITION_INT at ``position_hz`` (vehicle time) until every vehicle's clock passed
    the window.

    Returns (UploadReport, telemetry rows per vehicle, host time of MISSION_START, the
    instances' dataflash logs, one per vehicle)."""
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import Phase, UploadOptions, upload_fleet
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions
    from sim.sitl.params import mission_params

    vehicles = vehicles_for_missions(missions, free_first_instance(len(missions), first_instance))
    starts: list[float] = []

    def progress(vehicle, phase, done, total):
        if phase is Phase.START:
            starts.append(time.monotonic())

    with SitlFleet(vehicles, workdir, speedup=speedup, params=mission_params(missions)) as fleet:
        readers = [Telemetry(v.port + SERIAL1_OFFSET, v.sysid, position_hz) for v in fleet.vehicles]
        for r in readers:
            r.start()
        try:
            pattern = "tcp:127.0.0.1:{%d+10*i}" % fleet.vehicles[0].port
            options = UploadOptions(start=True, arm_delay_s=((held_back, arm_delay_vehicle_s / speedup),),
                                    **({} if gate else {"start_guard_s": 0.0}))
            with contextlib.nullcontext() if gate else _gate_off():
                report = upload_fleet(missions, Fleet.from_pattern(pattern, missions), options, progress)
            if report.ok:  # until every vehicle's own clock passed the window (a loaded host slows SITL)
                at_start = [r.rows[-1][1] if r.rows else 0 for r in readers]
                deadline = time.monotonic() + 3.0 * window_s / speedup + 10.0
                while time.monotonic() < deadline and not all(
                        r.rows and r.rows[-1][1] - t0 > window_s * 1e3 + 2000 for r, t0 in zip(readers, at_start)):
                    time.sleep(0.2)
        finally:
            for r in readers:
                r.close()
        logs = [fleet.logs(v)[-1] if fleet.logs(v) else None for v in fleet.vehicles]
    start_host_s = float(np.mean(starts[-len(missions):])) if starts else float("nan")
    return report, [r.rows for r in readers], start_host_s, logs


def clock_map(rows, window_s: float = ENVELOPE_S):
    """Each sample's vehicle time on this host's axis: ``host_s = a + b * boot_ms + e``, a
    least-squares line plus ``e``, the rolling minimum of its residuals over +-``window_s``
    (link and reader latency only ever delay a sample, so the earliest receipts in a window mark
    when the vehicle sent; a SITL instance that falls behind on a loaded host bends the line,
    which the envelope follows).

    Returns (host time of every sample as sent (array), residual latency of every sample s)."""
    host = np.array([r[0] for r in rows])
    boot = np.array([r[1] for r in rows], dtype=float)
    b, a = np.polyfit(boot - boot[0], host, 1)
    line = a + b * (boot - boot[0])
    resid = host - line
    lo = np.searchsorted(host, host - window_s, side="left")
    hi = np.searchsorted(host, host + window_s, side="right")
    env = np.array([resid[i:j].min() for i, j in zip(lo, hi)])
    sent = line + env
    return sent, host - sent


def _crossing(t, h, level) -> float:
    """The first time ``h`` rises through ``level`` (linear between samples); nan if never."""
    up = np.nonzero(h >= level)[0]
    if not up.size or up[0] == 0:
        return float("nan")
    k = up[0]
    return float(t[k - 1] + (level - h[k - 1]) / (h[k] - h[k - 1]) * (t[k] - t[k - 1]))


def takeoff_times(t, height_m, target_m) -> tuple[float, float]:
    """(climb through TAKEOFF_CLIMB_M, within TAKEOFF_DONE_M of ``target_m``) on the axis ``t``."""
    return _crossing(t, height_m, TAKEOFF_CLIMB_M), _crossing(t, height_m, target_m - TAKEOFF_DONE_M)


def _takeoff_alt_m(mission) -> float:
    return float(next(it.z for it in mission.items if int(it.command) == 22))


def min_separation(tracks, axes, t0_host: float, t1_host: float, step_s: float):
    """Smallest distance between any two vehicles at common host times in [t0, t1] (ENU about
    the first vehicle's first fix, pymap3d); returns (metres, host time, pair)."""
    import pymap3d

    lat0, lon0, alt0 = tracks[0][0][2] * 1e-7, tracks[0][0][3] * 1e-7, tracks[0][0][4] * 1e-3
    grid = np.arange(t0_host, t1_host, step_s)
    enu = []
    for rows, on_axis in zip(tracks, axes):
        e, n, u = pymap3d.geodetic2enu(np.array([r[2] for r in rows]) * 1e-7, np.array([r[3] for r in rows]) * 1e-7,
                                       np.array([r[4] for r in rows]) * 1e-3, lat0, lon0, alt0)
        if not (on_axis[0] <= t0_host and on_axis[-1] >= t1_host):
            raise ValueError(f"telemetry covers {on_axis[0]:.1f}-{on_axis[-1]:.1f} s, not the window "
                             f"{t0_host:.1f}-{t1_host:.1f} s (host)")
        enu.append(np.stack([np.interp(grid, on_axis, c) for c in (e, n, u)], axis=1))
    best = (np.inf, 0.0, (0, 0))
    for i in range(len(enu)):
        for j in range(i + 1, len(enu)):
            d = np.linalg.norm(enu[i] - enu[j], axis=1)
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), float(grid[k]), (i, j))
    return best


def analyse(missions, tracks, start_host_s: float, speedup: float, window_s: float) -> dict:
    """Take-off times after the start (vehicle s), their spread and the minimum separation.

    Host seconds become vehicle seconds by each vehicle's own rate around its take-off (boot ms
    per host s over +-5 s there), the window's end by the slowest vehicle's mean rate."""
    axes, latency = zip(*(clock_map(rows) for rows in tracks))
    climb, done, rates, higher = [], [], [], []
    for rows, on_axis, m in zip(tracks, axes, missions):
        boot = np.array([r[1] for r in rows], dtype=float)
        rel_m = np.array([r[5] for r in rows], dtype=float) * 1e-3
        pad_m = float(np.median(rel_m[on_axis < start_host_s]))  # on the ground before the start
        c, d = takeoff_times(on_axis, rel_m - pad_m, _takeoff_alt_m(m))
        higher.append([_crossing(on_axis, rel_m - pad_m, h) for h in CHECK_HEIGHTS_M])
        near = np.abs(on_axis - c) < 5.0
        rate = float(np.polyfit(on_axis[near], boot[near], 1)[0]) * 1e-3  # vehicle s per host s
        rates.append(rate)
        climb.append((c - start_host_s) * rate)
        done.append((d - start_host_s) * rate)
    takeoff_host = [start_host_s + c / r for c, r in zip(climb, rates)]
    spread_at = [float(np.ptp([h[k] for h in higher])) * float(np.mean(rates)) for k in range(len(CHECK_HEIGHTS_M))]
    mean_rate = [float(np.polyfit(ax, [r[1] for r in rows], 1)[0]) * 1e-3 for ax, rows in zip(axes, tracks)]
    sep_m, when, pair = min_separation(tracks, axes, start_host_s, start_host_s + window_s / min(mean_rate),
                                       1.0 / (POSITION_HZ * speedup))
    return {"climb_s": climb, "spread_at_s": dict(zip(CHECK_HEIGHTS_M, spread_at)), "done_s": done, "spread_s": float(np.ptp(takeoff_host)) * float(np.mean(rates)),
            "min_sep_m": sep_m, "min_sep_at_s": (when - start_host_s) * float(np.mean(mean_rate)),
            "pair": (missions[pair[0]].name, missions[pair[1]].name),
            "latency_p50_ms": [float(np.median(x)) * 1e3 for x in latency],
            "latency_p99_ms": [float(np.quantile(x, 0.99)) * 1e3 for x in latency],
            "vehicle_s_per_host_s": float(np.mean(mean_rate))}


def analyse_logs(missions, logs, window_s: float) -> dict:
    """The same figures from the instances' own dataflash logs: ``SIM2`` (the simulator's truth,
    400 Hz) on each vehicle's clock, read by :mod:`mavstealth.io.dataflash`, with every vehicle's
    ``t = 0`` at its switch to AUTO (``MODE`` 3), i.e. at its receipt of MISSION_START.

    Each instance simulates in its own time, so equal times since AUTO are equal moments of the
    flight wherever the host's scheduling stretched an instance; what this axis cannot see is
    how far apart MISSION_START reached the instances (the report's ``start_spread_s`` in host
    time, times the speedup in vehicle time), which is added to the take-off spread here."""
    import pymap3d

    from mavstealth.io.dataflash import ned_to_geodetic, read_dataflash

    per = []
    for m, path in zip(missions, logs):
        sysid, home, t_s, ned, _mise, auto_s = read_dataflash(path)
        if sysid != m.sysid or auto_s is None:
            raise ValueError(f"{path}: sysid {sysid} (want {m.sysid}), AUTO at {auto_s}")
        rel = t_s - auto_s
        up = -ned[:, 2]
        ground = float(np.median(up[(rel > -2.0) & (rel < 0.0)]))
        after = rel >= 0.0
        climb, done = takeoff_times(rel[after], up[after] - ground, _takeoff_alt_m(m))
        lat, lon, alt = ned_to_geodetic(ned, home)
        per.append((rel, lat, lon, alt, climb, done))
    lat0, lon0, alt0 = per[0][1][0], per[0][2][0], per[0][3][0]
    grid = np.arange(0.0, window_s, 0.01)
    enu = []
    for rel, lat, lon, alt, _c, _d in per:
        if rel[-1] < window_s:
            raise ValueError(f"a log ends {rel[-1]:.1f} s after AUTO, before the window of {window_s:g} s")
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)
        enu.append(np.stack([np.interp(grid, rel, c) for c in (e, n, u)], axis=1))
    best = (np.inf, 0.0, (0, 0))
    for i in range(len(enu)):
        for j in range(i + 1, len(enu)):
            d = np.linalg.norm(enu[i] - enu[j], axis=1)
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), float(grid[k]), (i, j))
    climb = [p[4] for p in per]
    return {"climb_s": climb, "done_s": [p[5] for p in per], "spread_s": float(np.ptp(climb)),
            "min_sep_m": best[0], "min_sep_at_s": best[1], "pair": (missions[best[2][0]].name, missions[best[2][1]].name)}


def sim_takeoff(missions) -> list[tuple[float, float]]:
    """The built-in sim (``arducopter`` navigator, the SITL instances' parameters), all started
    at t = 0: (climb through 0.5 m, take-off end) per vehicle, s."""
    from mavstealth.missions.autopilot_params import mission_params
    from sim.core.navigator import ArduCopterParams, Navigator
    from sim.core.params import VehicleParams
    from sim.core.runner import run_missions

    nav = ArduCopterParams.from_autopilot({p.name: p.value for p in mission_params(missions)})
    params = VehicleParams(navigator=Navigator.ARDUCOPTER, arducopter=nav)
    m0 = missions[0]
    result = run_missions(missions, params, (m0.home_lat_deg, m0.home_lon_deg, m0.home_alt_m),
                          max_time_s=40.0, record_hz=50.0)
    t = result.recorder.t_s
    up = result.recorder.positions_m[2]  # (N, M)
    return [takeoff_times(t, up[i] - up[i, 0], _takeoff_alt_m(m)) for i, m in enumerate(missions)]


def _print(label, report, res) -> None:
    print(f"\n{label}: ok {report.ok}, gate wait {report.gate_wait_s if report.gate_wait_s is None else round(report.gate_wait_s, 2)} s host, "
          f"MISSION_START spread {None if report.start_spread_s is None else round(report.start_spread_s * 1e3, 1)} ms host")
    for r, c, d in zip(report.results, res["climb_s"], res["done_s"]):
        print(f"  {r.vehicle}: take-off {c:6.2f} s, take-off done {d:6.2f} s after MISSION_START (vehicle s)")
    print(f"  take-off spread {res['spread_s'] * 1e3:.0f} ms; min separation {res['min_sep_m']:.3f} m "
          f"({res['pair'][0]}-{res['pair'][1]}, {res['min_sep_at_s']:.1f} s after the start); receipt latency "
          f"over the clock map p50 {', '.join(f'{x:.1f}' for x in res['latency_p50_ms'])} / p99 "
          f"{', '.join(f'{x:.1f}' for x in res['latency_p99_ms'])} ms host; {res['vehicle_s_per_host_s']:.3f} "
          "vehicle s per host s")
    print("  spread at " + ", ".join(f"{h:g} m {v * 1e3:.0f} ms" for h, v in res["spread_at_s"].items()))


def main(argv=None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=Path)
    ap.add_argument("--uavs", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--held-back", default="uav-03")
    ap.add_argument("--arm-delay", type=float, default=1.5, help="vehicle seconds")
    ap.add_argument("--window", type=float, default=150.0, help="vehicle seconds from the start")
    ap.add_argument("--first-instance", type=int, default=10)
    ap.add_argument("--no-gate-too", action="store_true")
    ap.add_argument("--save", type=Path, help="write each flight's telemetry rows here (JSON)")
    args = ap.parse_args(argv)
    from mavstealth.io.mission_files import read_mission_dir
    from sim.sitl.harness import through_cells

    with tempfile.TemporaryDirectory() as tmp:
        src = args.missions
        if src is None:
            from mavstealth.cli.main import main as cli

            src = Path(tmp) / "job"
            scenario = Path(__file__).resolve().parents[2] / "missions" / "paper-six-radars.toml"
            if cli(["run", str(scenario), "--out", str(src), "--no-sim", "--no-progress"]) != 0:
                return 1
        missions = [through_cells(m, 1) for m in read_mission_dir(src)[:args.uavs]]
        for gate in (True, False) if args.no_gate_too else (True,):
            report, tracks, start, logs = fly(missions, Path(tmp) / ("gate" if gate else "nogate"), args.speedup,
                                        args.held_back, args.arm_delay, args.window, gate, args.first_instance)
            if not report.ok:
                print([(r.vehicle, r.error) for r in report.results])
                return 1
            if args.save is not None:
                import json

                args.save.mkdir(parents=True, exist_ok=True)
                (args.save / f"{'gate' if gate else 'nogate'}.json").write_text(json.dumps(
                    {"start_host_s": start, "tracks": tracks}))
            label = "start gate on" if gate else "start gate off (MISSION_START right after the last ARM)"
            _print(label + ", telemetry on this host's axis", report,
                   analyse(missions, tracks, start, args.speedup, args.window))
            res = analyse_logs(missions, logs, args.window)
            print(f"  dataflash truth, aligned at each AUTO: take-off {', '.join(f'{x:.3f}' for x in res['climb_s'])} s, "
                  f"done {', '.join(f'{x:.2f}' for x in res['done_s'])} s, spread {res['spread_s'] * 1e3:.0f} ms "
                  f"(+ MISSION_START spread {report.start_spread_s * args.speedup * 1e3:.0f} ms of vehicle time); "
                  f"min separation {res['min_sep_m']:.3f} m ({res['pair'][0]}-{res['pair'][1]}, "
                  f"{res['min_sep_at_s']:.1f} s)")
    sim = sim_takeoff(missions)
    print("\nbuilt-in sim (arducopter navigator, the same parameters), started together:")
    for m, (c, d) in zip(missions, sim):
        print(f"  {m.name}: take-off {c:6.2f} s, take-off done {d:6.2f} s after the start")
    return 0


if __name__ == "__main__":
    sys.exit(main())
