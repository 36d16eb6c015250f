"""The swarm abort (``mavstealth abort``'s formation brake, climb to the layers, pads, landing in
order) flown on 3 ArduCopter SITL vehicles in the middle of cell 0's held segment (issue 20 part 3).
Run by hand:

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_abort_sitl.py [--speedup 5] [--delay 4] [--first-instance 20]

uav-01..03 of ``missions/flyable-5km.toml`` (``mavstealth run --no-sim``) cut after cell 0, booted
as ``bench_failures.py`` boots them (time-keeping script, escape, GPS-time epoch, shared clock, the
swarm parameters); ``--delay`` vehicle seconds after uav-02's held-segment entry (its script's
``MSTK2``), the monitor's links are closed and ``run_abort`` (the ``mavstealth abort job --uav
uav-01 --uav uav-02 --uav uav-03 --endpoint ...`` code) stops the three; the flight ends when all
three are disarmed. The analysis is the dataflash truth of ``bench_failures.py``: SIM2 on one GPS
time axis; every pair's minimum distance from the abort's first GUIDED on, and each vehicle's
touchdown distance from its own pad (its ``--home``).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("MAVLINK20", "1")

import bench_failures as bf  # noqa: E402

from sim.sitl.harness import ENV_BINARY  # noqa: E402

CELLS = 1  # flown up to cell 0, aborted in its held segment
UAVS = 3
PAD_TOLERANCE_M = 1.0  # horizontal touchdown error allowed against the pad (WPNAV lands within decimetres)
MIN_SEPARATION_M = 3.0


def plan(out: Path):
    from mavstealth.cli.main import main
    from mavstealth.io.abort_files import read_abort_plan
    from mavstealth.io.mission_files import read_mission_dir
    from sim.sitl.harness import through_cells

    if main(["run", str(bf.SCENARIO), "--out", str(out), "--no-sim", "--no-progress"]) != 0:
        raise SystemExit("plan: mavstealth run failed")
    missions = [through_cells(m, CELLS) for m in read_mission_dir(out)[:UAVS]]
    return missions, read_abort_plan(out / "missions" / "abort.json")


@dataclass
class Flight:
    logs: list
    abort_boot_s: float | None = None  # uav-01's boot clock when the abort was called
    abort_rc: int | None = None
    abort_output: str = ""
    landed: bool = False
    texts: list = field(default_factory=list)
    phases: dict = field(default_factory=dict)
    wall_s: float = 0.0


def fly(job: Path, missions, abort_plan, workdir: Path, speedup: float, delay_s: float, first_instance: int,
        timeout_s: float = 240.0) -> Flight:
    import io

    from pymavlink import mavutil
    from rich.console import Console

    from mavstealth.cli.abort_run import run_abort
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.timekeeping import GpsEpoch
    from sim.sitl.clock import FleetClock, shared_start_time_unix_s
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    t_wall = time.monotonic()
    phases: dict = {}
    epoch = GpsEpoch()
    vehicles = vehicles_for_missions(missions, free_first_instance(len(missions), first_instance))
    start_s = shared_start_time_unix_s()
    pattern = "tcp:127.0.0.1:{%d+10*i}" % vehicles[0].port
    fleet_map = Fleet.from_pattern(pattern, missions)
    flight = Flight(logs=[])
    with SitlFleet(vehicles, workdir, speedup=speedup, params=bf.boot_params(missions),
                   scripts=bf.scripts_for(missions, vehicles, abort_plan, epoch), start_time_unix_s=start_s) as sitl, \
            FleetClock([v.instance for v in vehicles], speedup, start_time_unix_s=start_s) as clock:
        phases["boot"] = time.monotonic() - t_wall
        clock.wait_aligned(bf.ALIGN_TOLERANCE_S, timeout_s=60.0)
        t = time.monotonic()
        report = upload_fleet(missions, fleet_map, UploadOptions(start=True, start_epoch=epoch,
                                                                 start_clock_unix_ms=clock.gps_unix_ms))
        phases["upload+start"] = time.monotonic() - t
        if not report.ok:
            raise SystemExit(f"fly: start failed: {[(r.vehicle, r.error) for r in report.results]}")

        def connect():
            conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
            for c, v in zip(conns, vehicles):  # the vehicles' clocks, 5 Hz (SYSTEM_TIME)
                c.mav.command_long_send(v.sysid, 1, 511, 0, 2, 200_000, 0, 0, 0, 0, 0)
            return conns

        conns = connect()
        boot_ms = [None] * len(conns)
        entry_ms = None
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < timeout_s:
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(blocking=False)) is not None:
                        kind = msg.get_type()
                        if kind == "SYSTEM_TIME":
                            boot_ms[k] = msg.time_boot_ms
                        elif kind == "STATUSTEXT":
                            flight.texts.append((missions[k].name, msg.text))
                        elif (kind == "NAMED_VALUE_FLOAT" and k == 1 and entry_ms is None
                              and msg.name == "MSTK2" and int(msg.value) == 0):
                            entry_ms = msg.time_boot_ms
                if entry_ms is not None and boot_ms[1] is not None and boot_ms[1] >= entry_ms + 1000 * delay_s:
                    break
                time.sleep(0.02)
            else:
                raise SystemExit(f"fly: uav-02's held-segment entry not seen in {timeout_s:g} s: {flight.texts[-8:]}")
        finally:
            for c in conns:
                c.close()
        phases["to the abort"] = time.monotonic() - t0
        flight.abort_boot_s = boot_ms[0] * 1e-3 if boot_ms[0] is not None else None
        buf = io.StringIO()
        t = time.monotonic()
        try:
            flight.abort_rc = run_abort(job, endpoint=pattern, uavs=[m.name for m in missions],
                                        console=Console(file=buf, width=160))
        except Exception as exc:  # reported, the flight still analysed
            flight.abort_rc = -1
            buf.write(f"abort raised {type(exc).__name__}: {exc}\n")
        flight.abort_output = buf.getvalue()
        phases["abort command"] = time.monotonic() - t
        t = time.monotonic()
        conns = connect()
        armed = [True] * len(conns)
        seen = [False] * len(conns)
        try:
            while time.monotonic() - t < timeout_s:
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(blocking=False)) is not None:
                        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == vehicles[k].sysid:
                            seen[k] = True
                            armed[k] = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                        elif msg.get_type() == "STATUSTEXT":
                            flight.texts.append((missions[k].name, msg.text))
                if all(seen) and not any(armed):
                    flight.landed = True
                    break
                time.sleep(0.05)
        finally:
            for c in conns:
                c.close()
        phases["abort flight"] = time.monotonic() - t
        time.sleep(0.5)
        flight.logs = [sitl.logs(v)[-1] for v in sitl.vehicles]
    flight.phases = phases
    flight.wall_s = time.monotonic() - t_wall
    return flight


def analyse(logs, abort_boot_s: float) -> dict:
    """Every pair's minimum distance from the abort on (``abort_boot_s``: uav-01's boot clock just
    before the abort command's first packet), and each vehicle's touchdown position against its own
    pad, on the SIM2 truth (GPS time axis)."""
    import pymap3d

    from mavstealth.io.dataflash import ned_to_geodetic

    tr = [bf.read_truth(p) for p in logs]
    if any(x["gps_minus_boot_s"] is None for x in tr):
        raise SystemExit("analyse: a log without GPS fixes: no common time axis")
    ref = tr[0]["home"]
    tracks = []
    for x in tr:
        lat, lon, alt = ned_to_geodetic(x["ned"], x["home"])
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, ref[0], ref[1], ref[2])
        tracks.append((x["t"] + x["gps_minus_boot_s"], np.column_stack([e, n, u]), -x["ned"][:, 2], x["ned"]))
    t_abort = abort_boot_s + tr[0]["gps_minus_boot_s"]
    # the time-keeping's end (MSTK event 4: its GUIDED taken over by the abort's), s after the abort
    ended = [next((ts + x["gps_minus_boot_s"] - t_abort for ts, _c, e, *_ in x["mstk"]
                   if e == "ended" and ts + x["gps_minus_boot_s"] >= t_abort), None) for x in tr]
    lo = max(tk[0][0] for tk in tracks)
    hi = min(tk[0][-1] for tk in tracks)
    grid = np.arange(max(lo, t_abort), hi, 1.0 / bf.TRUTH_HZ)
    pos = np.stack([np.column_stack([np.interp(grid, tk[0], tk[1][:, j]) for j in range(3)]) for tk in tracks], 1)
    height = np.stack([np.interp(grid, tk[0], tk[2]) for tk in tracks], 1)
    n = len(logs)
    pairs = {}
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            k = int(np.argmin(d))
            pairs[(i, j)] = (float(d[k]), float(grid[k] - t_abort), float(height[k, i]), float(height[k, j]))
    pads = []
    for x, tk in zip(tr, tracks):
        ned = tk[3]
        pads.append((float(np.hypot(ned[-1, 0], ned[-1, 1])), float(-ned[-1, 2])))  # from its own home
    # landing order: each vehicle's last time above FLYING_ABOVE_PAD_M
    last_up = [float(grid[np.flatnonzero(height[:, k] > bf.FLYING_ABOVE_PAD_M)[-1]] - t_abort)
               if (height[:, k] > bf.FLYING_ABOVE_PAD_M).any() else None for k in range(n)]
    return dict(pairs=pairs, pads=pads, ended_s=ended,
                modes=[[(round(ts + x["gps_minus_boot_s"] - t_abort, 1), m) for ts, m in x["modes"]
                        if ts + x["gps_minus_boot_s"] >= t_abort - 1] for x in tr],
                last_up_s=last_up, height_at_abort=[float(h) for h in height[0]],
                top_m=[float(h) for h in height.max(axis=0)],  # each one's highest: its layer (+ overshoot)
                msgs=[[(round(ts + x["gps_minus_boot_s"] - t_abort, 1), s) for ts, s in x["msgs"]
                       if ts + x["gps_minus_boot_s"] >= t_abort - 1] for x in tr])


def landing_in_layer_order(res) -> bool:
    """The last one down is the highest: landed in the order of their layers, lowest first."""
    order = sorted(range(len(res["top_m"])), key=lambda k: res["last_up_s"][k])
    return [res["top_m"][k] for k in order] == sorted(res["top_m"])


def summary(flight: Flight, res: dict, names) -> str:
    lines = [f"abort on SITL: wall {flight.wall_s:.0f} s " + ", ".join(f"{k} {v:.1f} s" for k, v in flight.phases.items()),
             f"  abort command rc {flight.abort_rc}, all disarmed: {flight.landed}"]
    lines += ["  | " + s for s in flight.abort_output.rstrip().splitlines()]
    lines.append("  time-keeping ended by the abort (s after the abort command, common axis): "
                 + str([None if e is None else round(e, 3) for e in res["ended_s"]]))
    lines.append(f"  heights over the pads at the abort: {[round(h, 2) for h in res['height_at_abort']]} m")
    for (i, j), (d, t, hi, hj) in sorted(res["pairs"].items()):
        lines.append(f"  {names[i]}/{names[j]}: min {d:.3f} m at +{t:.1f} s (heights {hi:.1f} / {hj:.1f} m)")
    for nm, (dh, h), up, top, modes in zip(names, res["pads"], res["last_up_s"], res["top_m"], res["modes"]):
        lines.append(f"  {nm}: highest {top:.1f} m over its pad; ends {dh:.2f} m from its pad, {h:.2f} m up; "
                     f"last above 1 m at +{up if up is None else round(up, 1)} s; modes {modes}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--delay", type=float, default=4.0, help="vehicle seconds after uav-02's held-segment entry")
    ap.add_argument("--first-instance", type=int, default=20)
    ap.add_argument("--keep", help="a directory to keep the plan and the instances' logs in")
    args = ap.parse_args(argv)
    if not os.environ.get(ENV_BINARY):
        print(f"{ENV_BINARY} is not set", file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="abort-sitl-"))
    work.mkdir(parents=True, exist_ok=True)
    missions, abort_plan = plan(work / "job")
    flight = fly(work / "job", missions, abort_plan, work / "sitl", args.speedup, args.delay, args.first_instance)
    res = analyse(flight.logs, flight.abort_boot_s)
    names = [m.name for m in missions]
    print(summary(flight, res, names))
    print(f"  logs: {[str(p) for p in flight.logs]}")
    ok = (flight.abort_rc == 0 and flight.landed and all(d >= MIN_SEPARATION_M for d, *_ in res["pairs"].values())
          and all(dh <= PAD_TOLERANCE_M and h < bf.FLYING_ABOVE_PAD_M for dh, h in res["pads"])
          and landing_in_layer_order(res))
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
