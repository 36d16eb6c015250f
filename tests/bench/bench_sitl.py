"""Benchmark: the shipped missions on ArduCopter SITL beside the built-in sim. Run by hand:

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_sitl.py [--missions DIR] [--speedup 5] [--fly-speedup 10] [--cells 3]

1. Upload + verify, and upload + verify + start, of uav-01..03 with the default verify, to
   three ``mavstealth sim serve`` vehicles (ArduPilot flavour) and to three freshly booted SITL
   instances (``sim.sitl.harness``, parameters from the missions), with both backends: wall
   seconds, verified and started counts. SITL's start includes ``--start``'s wait for readiness (home, EKF, pre-arm).
2. Unless ``--no-fly``: uav-01 and uav-02 fly on SITL through cells 0..CELLS-1; their
   dataflash logs (``logs/*.BIN``, ``SIM2`` truth at 400 Hz, ``MISE`` item starts) give the
   relative position error in every held segment, per cell: mean / 95th percentile / max, and
   its along-track (mean, as a time offset at the held speed, and max - min in the segment),
   cross-track and vertical parts; with
   the two clocks aligned at each
   vehicle's own ``t = 0`` (the start of the item after the take-off hover hold) and at each
   vehicle's switch to AUTO (the synchronized start), and the entry lateness against the plan.

SITL's truth position (``SIM2`` PN/PE/PD, metres from the instance's ``--home``) is read by
``mavstealth.io.dataflash`` (the one ``.BIN`` reader), turned into latitude/longitude with
ArduPilot's own flat-earth offset (``Location::offset``, ``dataflash.ned_to_geodetic``) and then
into WGS84 ENU with pymap3d, the frame in which the missions were planned.

Ports: the SITL instances take the first instance numbers whose ports are all free
(``sim.sitl.harness.free_first_instance``), the ``sim serve`` vehicles a free UDP range, so the
bench never talks to somebody else's vehicles on 5760.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("MAVLINK20", "1")

from mavstealth.mavlink.fleet import Fleet  # noqa: E402
from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet  # noqa: E402
from mavstealth.io.dataflash import ned_to_geodetic, read_dataflash  # noqa: E402
from mavstealth.mavlink.verify import ardupilot_stored_alt_cm  # noqa: E402
from sim.sitl.harness import ENV_BINARY, SitlFleet, free_first_instance, through_cells, vehicles_for_missions  # noqa: E402
from sim.sitl.params import SitlParam, mission_params  # noqa: E402
from sim_serve_helpers import unused_port_block  # noqa: E402 (tests/: the sim serve vehicles' free UDP range)

LOG_PARAMS = (SitlParam("LOG_BITMASK", 4 + 256, "GPS + CMD (MISE); SIM2 is logged regardless"),)



def _pattern(vehicles) -> str:
    """The fleet pattern of SITL vehicles (consecutive instances): ``tcp:127.0.0.1:{PORT+10*i}``."""
    return "tcp:127.0.0.1:{%d+10*i}" % vehicles[0].port


# --- 1. upload + verify + start ------------------------------------------------------------
def _say(text: str) -> None:
    print(f"  ... {text}", file=sys.stderr, flush=True)


def _summary(report) -> str:
    rs = report.results
    started = sum(bool(r.started) for r in rs) if report.start_requested else None
    text = f"{report.seconds:6.2f} s  verified {sum(r.verified is True for r in rs)}/{len(rs)}"
    if started is not None:
        spread = f", start spread {1e3 * report.start_spread_s:.1f} ms" if report.start_spread_s is not None else ""
        text += f"  started {started}/{len(rs)}{spread}"
    bad = [f"{r.vehicle}: {r.error}" for r in rs if r.error]
    return text + ("".join(f"\n      {b[:300]}" for b in bad))


BACKENDS = ("pymavlink", "mavsdk")


def bench_sim(missions, backend: str) -> list[tuple[str, str]]:
    """Fresh ``sim serve`` vehicles per backend (MAVSDK's native library aborted when it uploaded
    to sim vehicles that pymavlink had just started)."""
    sim_port = unused_port_block(len(missions))
    proc = subprocess.Popen([sys.executable, "-m", "mavstealth", "sim", "serve", "--count", str(len(missions)),
                             "--base-port", str(sim_port), "--autopilot", "ardupilot",
                             # the scenario's vehicle limits, which the upload's flight-parameter check reads
                             "--scenario", str(HERE.parents[1] / "missions" / "paper-six-radars.toml")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _say(f"sim serve, {backend}")
        fleet = Fleet.from_pattern(f"udpout:127.0.0.1:{{{sim_port}+i}}", missions)
        opts = UploadOptions(backend=Backend(backend))
        upload_fleet(missions, fleet, UploadOptions(heartbeat_timeout_s=30.0))  # warm-up: the server is up
        return [(f"sim serve, {backend}: upload + verify", _summary(upload_fleet(missions, fleet, opts))),
                (f"sim serve, {backend}: upload + verify + start",
                 _summary(upload_fleet(missions, fleet, UploadOptions(backend=Backend(backend), start=True))))]
    finally:
        proc.terminate()
        proc.wait(10)


def bench_sitl_upload(missions, workdir: Path, speedup: float, backend: str) -> list[tuple[str, str]]:
    """Fresh instances: upload + verify right after boot, then upload + verify + start."""
    vehicles = vehicles_for_missions(missions, free_first_instance(len(missions)))
    fleet_map = Fleet.from_pattern(_pattern(vehicles), missions)
    t0 = time.monotonic()
    with SitlFleet(vehicles, workdir, speedup=speedup,
                   params=mission_params(missions)):
        boot = time.monotonic() - t0
        _say(f"SITL, {backend}")
        verify = upload_fleet(missions, fleet_map, UploadOptions(backend=Backend(backend)))
        start = upload_fleet(missions, fleet_map, UploadOptions(backend=Backend(backend), start=True))
        notes = sorted({n for r in start.results for n in r.notes if "refus" in n})
    rows = [(f"SITL x{speedup:g}, {backend}: boot {len(missions)} instances one by one", f"{boot:6.2f} s"),
            (f"SITL, {backend}: upload + verify (right after boot)", _summary(verify)),
            (f"SITL, {backend}: upload + verify + start (waits for readiness)", _summary(start))]
    rows += [("    note", n[:160]) for n in notes[:3]]
    return rows


# --- 2. fly two vehicles, read their logs ----------------------------------------------------
def fly(missions, workdir: Path, speedup: float, cells: int, timeout_s: float):
    """Upload + start uav-01/02, wait until both reached cell CELLS-1's exit; their BIN logs."""
    from pymavlink import mavutil

    pair = [through_cells(m, cells) for m in missions[:2]]  # a plan's whole missions may exceed SITL's 650 items
    done_seq = pair[0].segments[cells - 1].exit_seq
    vehicles = vehicles_for_missions(pair, free_first_instance(len(pair)))
    fleet_map = Fleet.from_pattern(_pattern(vehicles), pair)
    with SitlFleet(vehicles, workdir, speedup=speedup,
                   params=mission_params(pair) + LOG_PARAMS) as sitl:
        report = upload_fleet(pair, fleet_map, UploadOptions(start=True))
        if not report.ok:
            raise SystemExit(f"fly: start failed: {[r.error for r in report.results]}")
        t0 = time.monotonic()
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
        current = [0] * len(conns)  # the last MISSION_ITEM_REACHED (sent unasked, unlike MISSION_CURRENT)
        try:
            while min(current) < done_seq and time.monotonic() - t0 < timeout_s:
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(type="MISSION_ITEM_REACHED", blocking=False)) is not None:
                        current[k] = max(current[k], msg.seq)
                time.sleep(0.2)
        finally:
            for c in conns:
                c.close()
        wall = time.monotonic() - t0
        logs = [sitl.logs(v)[-1] for v in sitl.vehicles]
        vehicles = sitl.vehicles
    return pair, vehicles, logs, wall, current, done_seq, report.start_spread_s


def logs_by_sysid(workdir: Path, missions) -> list[Path]:
    """The newest log of every ``inst*/`` under ``workdir``, in the order of ``missions`` (by MAV_SYSID)."""
    from pymavlink import DFReader

    from mavstealth.io.dataflash import find_logs

    by_sysid = {}
    for path in find_logs(workdir):
        r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        while (m := r.recv_match(type="PARM")) is not None:
            if m.Name == "MAV_SYSID":
                by_sysid[int(m.Value)] = path
                break
    missing = [m.name for m in missions if m.sysid not in by_sysid]
    if missing:
        raise SystemExit(f"{workdir}: no log with the sysid of {', '.join(missing)}")
    return [by_sysid[m.sysid] for m in missions]


def waypoint_enu(mission, seq, ref):
    import pymap3d

    it = mission.items[seq]
    alt = mission.home_alt_m + ardupilot_stored_alt_cm(it.z) / 100.0  # what ArduPilot flies
    return np.array(pymap3d.geodetic2enu(it.x / 1e7, it.y / 1e7, alt, *ref))


def leg_times(mission, mise: dict[int, float], cells: int):
    """Per waypoint leg up to cell CELLS-1's exit: (kind of the target, planned s, flown s).

    Flown: from the start of the nav command to waypoint s (MISE s) to the start of the item
    after it (MISE s+1), less the planned hold at s."""
    md = mission.metadata
    seqs, kinds, cells_of = md["waypoint_seqs"], md["waypoint_kinds"], md["waypoint_cells"]
    arrival, departure = md["arrival_s"], md["departure_s"]
    last = mission.segments[cells - 1].exit_seq
    out = []
    for j in range(1, len(seqs)):
        s = seqs[j]
        if s > last:
            break
        if s in mise and s + 1 in mise:
            hold = departure[j] - arrival[j]
            out.append((kinds[j], cells_of[j], arrival[j] - departure[j - 1], mise[s + 1] - mise[s] - hold))
    return out


def analyse(pair, vehicles, logs, cells: int):
    import pymap3d

    ref = vehicles[0].home[:3]
    tracks = []
    for v, path in zip(vehicles, logs):
        _sysid, home, t, ned, mise, auto_s = read_dataflash(path)
        lat, lon, h = ned_to_geodetic(ned, home)
        enu = np.column_stack(pymap3d.geodetic2enu(lat, lon, h, *ref))
        tracks.append((t, enu, mise, auto_s))
    t_zero_seq = pair[0].metadata["waypoint_seqs"][0] + 1  # the item after the take-off hover hold
    out = {"legs": [leg_times(m, tr[2], cells) for m, tr in zip(pair, tracks)]}
    for align in ("t=0", "AUTO"):
        rows = []
        zero = []
        for (t, enu, mise, auto_s) in tracks:
            zero.append(mise.get(t_zero_seq) if align == "t=0" else auto_s)
        if None in zero:
            out[align] = None
            continue
        for k in range(cells):
            seg = [m.segments[k] for m in pair]
            spans = []
            for (t, enu, mise, _), z, s in zip(tracks, zero, seg):
                if s.exit_seq not in mise or s.exit_seq + 1 not in mise:
                    spans.append(None)
                else:
                    spans.append((mise[s.exit_seq] - z, mise[s.exit_seq + 1] - z))
            if None in spans:
                rows.append((k, None))
                continue
            lo, hi = max(a for a, _ in spans), min(b for _, b in spans)
            t1, e1 = tracks[0][0] - zero[0], tracks[0][1]
            t2, e2 = tracks[1][0] - zero[1], tracks[1][1]
            sel = (t1 >= lo) & (t1 <= hi)
            if sel.sum() < 10:
                rows.append((k, None))
                continue
            tau = t1[sel]
            p2 = np.column_stack([np.interp(tau, t2, e2[:, a]) for a in range(3)])
            rel = p2 - e1[sel]
            w_in = [waypoint_enu(m, sg.entry_seq, ref) for m, sg in zip(pair, seg)]
            w_out = [waypoint_enu(m, sg.exit_seq, ref) for m, sg in zip(pair, seg)]
            d_entry, d_exit = w_in[1] - w_in[0], w_out[1] - w_out[0]
            leg = w_out[0] - w_in[0]
            u = leg / np.linalg.norm(leg)
            # planned relative vector at uav-01's progress along its leg (the local frames of the
            # waypoints turn by ~1e-4 rad over a 5 km segment: mm over the formation)
            f = np.clip(((e1[sel] - w_in[0]) @ u) / np.linalg.norm(leg), 0.0, 1.0)[:, None]
            err = rel - (d_entry + f * (d_exit - d_entry))
            cross = np.cross([0.0, 0.0, 1.0], u)
            cross /= np.linalg.norm(cross)
            along_e, cross_e, vert_e = err @ u, err @ cross, err[:, 2]
            mag = np.linalg.norm(err, axis=1)
            late = [spans[i][0] - seg[i].t_entry_s for i in range(2)]
            rows.append((k, dict(n=int(sel.sum()), mean=float(mag.mean()), p95=float(np.percentile(mag, 95)),
                                 max=float(mag.max()), along=float(np.abs(along_e).max()),
                                 along_mean=float(along_e.mean()), along_span=float(np.ptp(along_e)),
                                 lag_ms=float(1e3 * along_e.mean() * (seg[0].t_exit_s - seg[0].t_entry_s) / np.linalg.norm(leg)),
                                 cross=float(np.abs(cross_e).max()),
                                 vert=float(np.abs(vert_e).max()), within_30mm=float((mag <= 0.03).mean()),
                                 late=late, plan_drift=float(np.linalg.norm(d_exit - d_entry)))))
        out[align] = rows
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", help="plan directory (default: `mavstealth run ... --no-sim` into a temp dir)")
    ap.add_argument("--speedup", type=float, default=5.0, help="SITL speed-up for the upload part (default 5)")
    ap.add_argument("--fly-speedup", type=float, default=10.0, help="SITL speed-up of the flight (default 10)")
    ap.add_argument("--cells", type=int, default=3, help="fly through cells 0..CELLS-1 (default 3)")
    ap.add_argument("--fly-timeout", type=float, default=420.0, help="wall seconds for the flight (default 420)")
    ap.add_argument("--no-fly", action="store_true", help="only the upload part")
    ap.add_argument("--workdir", help="keep the SITL working directories here (default: a temp dir)")
    ap.add_argument("--logs", metavar="DIR", help="only analyse the flight logs of an earlier run (its fly/ "
                    "directory, with --missions the same plan)")
    args = ap.parse_args(argv)
    if not os.environ.get(ENV_BINARY):
        raise SystemExit(f"set {ENV_BINARY} to the ArduCopter SITL binary")
    from mavstealth.io.mission_files import read_mission_dir

    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench-sitl-"))
    plan = args.missions
    if plan is None:
        from mavstealth.cli.main import main as cli

        plan = str(work / "plan")
        t = time.monotonic()
        if cli(["run", str(HERE.parents[1] / "missions" / "paper-six-radars.toml"), "--out", plan,
                "--no-sim", "--no-progress"]) != 0:
            raise SystemExit("planning failed")
        print(f"plan: {time.monotonic() - t:.1f} s")
    missions = read_mission_dir(plan)[:3]
    print(f"missions: {', '.join(m.name for m in missions)} ({len(missions[0].items)} items each) from {plan}")
    for p in mission_params(missions):
        print(f"  SITL {p.name} = {p.value:g}  ({p.reason})")

    if args.logs:
        pair = missions[:2]
        vehicles = vehicles_for_missions(pair)
        report_flight(analyse(pair, vehicles, logs_by_sysid(Path(args.logs), pair), args.cells))
        return 0
    rows = []
    for b in BACKENDS:
        rows += bench_sim(missions, b)
    for b in BACKENDS:
        rows += bench_sitl_upload(missions, work / f"upload-{b}", args.speedup, b)
    width = max(len(a) for a, _ in rows)
    print("\n1. upload + verify + start, 3 vehicles, default verify")
    for a, b in rows:
        print(f"  {a:<{width}}  {b}")
    if args.no_fly:
        return 0

    pair, vehicles, logs, wall, current, done_seq, spread = fly(missions, work / "fly", args.fly_speedup,
                                                                 args.cells, args.fly_timeout)
    reached = "reached" if min(current) >= done_seq else f"NOT reached (items {current})"
    print(f"\n2. uav-01 + uav-02 on SITL x{args.fly_speedup:g} through cells 0-{args.cells - 1}: item {done_seq} "
          f"{reached} in {wall:.0f} s wall; start spread {1e3 * (spread or 0):.1f} ms wall; logs {logs[0].parent.parent.parent}")
    t = time.monotonic()
    result = analyse(pair, vehicles, logs, args.cells)
    print(f"   logs read in {time.monotonic() - t:.0f} s")
    report_flight(result)
    return 0


def report_flight(result) -> None:
    legs = result.pop("legs")
    print("   leg times, planned vs flown (MISE item starts), uav-01 / uav-02, by the kind of waypoint flown to:")
    print("     kind           legs   planned s        flown s (uav-01)     flown s (uav-02)    flown - planned, total s")
    kinds = list(dict.fromkeys(k for k, *_ in legs[0]))
    for kind in kinds:
        a = [(p, f) for k, _c, p, f in legs[0] if k == kind]
        b = [f for k, _c, _p, f in legs[1] if k == kind]
        pl = [p for p, _ in a]
        fa = [f for _, f in a]
        print(f"     {kind:<13} {len(a):>5}   {min(pl):6.1f}-{max(pl):6.1f}   {min(fa):7.1f}-{max(fa):7.1f}"
              f"      {min(b):7.1f}-{max(b):7.1f}      {sum(fa) - sum(pl):+7.1f} / {sum(b) - sum(pl):+7.1f}")
    print("   relative position error of uav-02 to uav-01 in held segments (SIM2 truth, 400 Hz):")
    for align, rows in result.items():
        print(f"   clocks aligned at each vehicle's {align}:")
        if rows is None:
            print("     (event missing from a log)")
            continue
        print("     cell  samples   mean m    p95 m    max m  |along| max  along mean  = ms at v  along span"
              "  |cross| max  |vert| max  <=30mm" + ("   entry late s (uav-01, uav-02)" if align == "t=0" else ""))
        for k, r in rows:
            if r is None:
                print(f"     {k:>4}  (not flown by both)")
                continue
            print(f"     {k:>4}  {r['n']:>7}  {r['mean']:7.3f}  {r['p95']:7.3f}  {r['max']:7.3f}  {r['along']:11.3f}"
                  f"  {r['along_mean']:10.3f}  {r['lag_ms']:+8.1f}  {r['along_span']:10.3f}  {r['cross']:11.4f}  {r['vert']:10.4f}  {100 * r['within_30mm']:5.1f}%"
                  + (f"   {r['late'][0]:+7.1f}, {r['late'][1]:+7.1f}" if align == "t=0" else ""))
    drift = max((r["plan_drift"] for _, r in result["t=0"] or [] if r), default=math.nan)
    print(f"   (planned relative vector interpolated along each segment; it turns by up to {1e3 * drift:.1f} mm)")


if __name__ == "__main__":
    sys.exit(main())
