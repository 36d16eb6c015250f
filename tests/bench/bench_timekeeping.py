"""Benchmark: the formation in the held segments on ArduCopter SITL, with and without the
onboard time-keeping (issue 12 item 4). Run by hand (2 or 3 instances, 2-5 min wall each flight;
at x5 through 3 cells 4.5 min, so run ``--mode with`` and ``--mode without`` separately):

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_timekeeping.py [--missions DIR] [--uavs 2] [--speedup 5] [--cells 3] \\
            [--mode both|with|without] [--gps-gain 0.3] [--param NAME=VALUE ...] [--workdir DIR] [--logs DIR] \\
            [--epoch auto|gps] [--shared-clock] [--first-instance N]

uav-01..N fly their missions, cut after cell CELLS-1 (``sim.sitl.harness.through_cells``), uploaded and started together
(``upload --start``). With the time-keeping each instance also gets its Lua script
(``mavstealth.io.timekeeping_files``). Every instance gets the SITL GPS/EKF parameters
``sim.sitl.harness.GPS_TIMING_PARAMS`` (``--param`` adds or overrides one, to measure a
hypothesis) and its own free ports (``free_first_instance``). Truth is SITL's ``SIM2`` (400 Hz),
read by ``mavstealth.io.dataflash`` and turned into WGS84 ENU; every vehicle's clock is aligned
at its switch to AUTO (the synchronized start: SITL instances have no shared clock) and, with
the time-keeping, at its script's epoch (what a shared clock, GPS time on real vehicles, gives). The held-segment window of a cell
is from the last vehicle's entry to the first vehicle's exit: ``MISE`` item starts without the
time-keeping, the script's ``MSTK`` entry/exit events with it. The error is the relative
position of uav-k to uav-01 against the planned one (from the waypoints as ArduPilot stores
them): per cell and pair, mean / 95th percentile / max, and the share of samples <= 30 mm.
Then the diagnosis per vehicle: its EKF position against the truth, its GPS fixes against the
truth at their stamp, the script's GPS-referenced EKF time offset ``phi`` and its silences, and
a verdict that names what kept the target from being met, as measured.

Measured 06:00-06:35 (x5, cells 0-2 of the shipped plan of 05:30, aligned at the scripts' epochs):
2 vehicles mean 7 mm / p95 17 mm / 99.6 % within 30 mm, 3 vehicles 8 mm / 21 mm / 98.0 %;
without the time-keeping 10-11 m, 0 %. At x10 on a loaded 2-core host 93-96 %: the scripting
thread starves (``silent`` in the verdict).

With the GPS epoch (``--epoch gps``, ``GpsEpoch``: next whole 2 s GPS boundary >= 1 s after AUTO),
06:55-07:00, x5, 2 vehicles, cells 0-2: aligned at the GPS epoch (each schedule's t = 0) mean
8.7 mm / p95 19.8 mm / max 64 mm, 98.6 % within 30 mm (cells 97.9 / 99.1 / 98.6 %); aligned at
AUTO 8.60 m, 0 %: SITL's GPS time is each instance's launch second (``start_time_UTC``) plus its
own simulated time, so the two GPS clocks (GPS - boot 284007837 / 284008837 ms) are not one
clock and the common boundary fell 1.80 / 2.39 s after each vehicle saw AUTO (573 ms apart).

With one clock for the fleet (``--shared-clock``, ``sim.sitl.clock``: one ``--start-time``, the
instances' simulated times aligned, the start hold on the fleet's GPS clock) the formation is
also measured on ONE common GPS-time axis (every sample at its vehicle's GPS time, all from
uav-01's schedule t = 0, no per-vehicle alignment), printed beside the per-vehicle axes
(``SUMMARY``). 2026-12-25, x5, ``--epoch gps --shared-clock``, cells 0-2, shared 2-core host:
3 vehicles 98.3 / 94.9 / 98.9 % within 30 mm on the common axis in three flights (per-vehicle
epoch the same, AUTO 0-8 %),
5 vehicles 97.7 / 94.2 / 90.7 % in three flights (load average 7-9, 7-9, 9-14), 6 and 8 vehicles
85.5 / 91.2 % (load 10-17); every vehicle's GPS - boot offset equal to 0.0 ms. Without
``--shared-clock`` (3 vehicles) 49.2 % on the common axis: one vehicle took the GPS boundary 2 s
before the others (its clock seconds behind at the same wall instant), 98.0 % per vehicle.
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
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("MAVLINK20", "1")

from bench_sitl import LOG_PARAMS, logs_by_sysid, waypoint_enu  # noqa: E402

from mavstealth.io.dataflash import ned_to_geodetic  # noqa: E402
from mavstealth.mavlink.fleet import Fleet  # noqa: E402
from mavstealth.mavlink.upload import UploadOptions, upload_fleet  # noqa: E402
from sim.sitl.harness import (ENV_BINARY, GPS_TIMING_PARAMS, SitlFleet, free_first_instance,  # noqa: E402
                              through_cells, vehicles_for_missions)
from sim.sitl.params import SitlParam  # noqa: E402

TOLERANCE_M = 0.03
TARGET_SHARE = 0.95
EV_EPOCH, EV_TAKEOVER, EV_ENTRY, EV_EXIT, EV_ABORT = 0, 1, 2, 3, 4


def parse_params(texts) -> tuple[SitlParam, ...]:
    """``NAME=VALUE`` strings (``--param``, or comma-separated in ``$MAVSTEALTH_TK_PARAMS``)."""
    out = []
    for kv in texts:
        name, sep, value = kv.partition("=")
        if not sep or not name.strip():
            raise SystemExit(f"--param {kv!r}: must be NAME=VALUE")
        out.append(SitlParam(name.strip(), float(value), "bench_timekeeping --param"))
    return tuple(out)


def flight_params(missions, extra=()) -> tuple[SitlParam, ...]:
    """The missions' parameters, the log's, the SITL GPS/EKF ones, then ``extra`` (a later
    value of a name replaces an earlier one)."""
    from mavstealth.missions.autopilot_params import mission_params

    merged: dict[str, SitlParam] = {}
    for p in tuple(mission_params(missions)) + LOG_PARAMS + GPS_TIMING_PARAMS + tuple(extra):
        merged.pop(p.name, None)
        merged[p.name] = p
    return tuple(merged.values())


def timekeeping_scripts(missions, vehicles, cells, gps_gain: float = 0.3, gps_epoch=None):
    from mavstealth.io.timekeeping_files import SCRIPT_NAME, lua_script
    from mavstealth.missions.timekeeping import track_table

    # start_gate=False: this bench measures the time-keeping from the AUTO switch (its analysis
    # puts t = 0 there), not the gated start of bench_failures
    return {v.instance: {SCRIPT_NAME: lua_script(track_table(m, cells=cells), gps_gain=gps_gain, gps_epoch=gps_epoch,
                                                 start_gate=False)}
            for m, v in zip(missions, vehicles)}


def fly(missions, workdir: Path, speedup: float, cells: int, timekeeping: bool, timeout_s: float,
        extra_params=(), gps_gain: float = 0.3, gps_epoch=None, shared_clock: bool = False, first_instance: int = 0):
    """Upload + start, wait until every vehicle started the item after cell CELLS-1's exit.
    The instances get the first free instance numbers from ``first_instance`` (their own ports,
    never a fixed 5760). ``shared_clock``: one ``--start-time`` and the fleet clock
    (``sim.sitl.clock``), the start hold reading the fleet's GPS clock."""
    from contextlib import nullcontext

    from pymavlink import mavutil

    from sim.sitl.clock import FleetClock, shared_start_time_unix_s

    vehicles = vehicles_for_missions(missions, free_first_instance(len(missions), first_instance))
    scripts = timekeeping_scripts(missions, vehicles, cells, gps_gain, gps_epoch) if timekeeping else None
    done_seq = missions[0].segments[cells - 1].exit_seq
    fleet_map = Fleet.from_pattern("tcp:127.0.0.1:{%d+10*i}" % vehicles[0].port, missions)
    start_s = shared_start_time_unix_s() if shared_clock else None
    fly.clock = None
    with SitlFleet(vehicles, workdir, speedup=speedup, params=flight_params(missions, extra_params),
                   scripts=scripts, start_time_unix_s=start_s) as sitl, \
            (FleetClock([v.instance for v in vehicles], speedup, start_time_unix_s=start_s)
             if shared_clock else nullcontext()) as clock:
        if clock is not None:
            fly.clock = clock
            t_align = time.monotonic()
            clock.wait_aligned(0.02, timeout_s=120.0)
            print(f"fleet clock: {len(vehicles)} instances within 20 ms of simulated time after "
                  f"{time.monotonic() - t_align:.1f} s wall (start time {start_s})")
        report = upload_fleet(missions, fleet_map, UploadOptions(
            start=True, start_epoch=gps_epoch, start_clock_unix_ms=clock.gps_unix_ms if clock is not None else None))
        fly.t_start = time.monotonic()
        if not report.ok:
            raise SystemExit(f"fly: start failed: {[r.error for r in report.results]}")
        t0 = time.monotonic()
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
        current = [0] * len(conns)
        texts = set()
        try:
            while min(current) < done_seq and time.monotonic() - t0 < timeout_s:
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(type=["MISSION_ITEM_REACHED", "STATUSTEXT"], blocking=False)) is not None:
                        if msg.get_type() == "STATUSTEXT":
                            if "mavstealth" in msg.text or "Lua" in msg.text or "script" in msg.text.lower():
                                texts.add(f"{missions[k].name}: {msg.text}")
                        else:
                            current[k] = max(current[k], msg.seq)
                time.sleep(0.2)
            time.sleep(2.0)  # the exit event is logged at the hand-back
        finally:
            for c in conns:
                c.close()
        wall = time.monotonic() - t0
        logs = [sitl.logs(v)[-1] for v in sitl.vehicles]
    return vehicles, logs, wall, current, done_seq, report.start_spread_s, sorted(texts)


_LOGS: dict = {}


def read_log(path: Path):
    """:func:`read_log_uncached`, once per log (``analyse`` runs once per axis)."""
    key = str(path)
    if key not in _LOGS:
        out = read_log_uncached(path)
        _LOGS[key] = (out, read_log_uncached.extra)
    out, read_log.extra = _LOGS[key]
    return out


def read_log_uncached(path: Path):
    """SIM2 (t s, NED m), home, MISE {seq: first start s}, AUTO switch s (``mavstealth.io.dataflash``),
    and the script's and the EKF's records: MSTK [(t s, cell, ev, tau, err, blend)],
    MSTG [(t s, phi s, raw s, speed m/s)] and POS, the EKF's position (t s, lat deg, lon deg,
    alt m AMSL; 10 Hz)."""
    from pymavlink import DFReader

    from mavstealth.io.dataflash import read_dataflash

    _sysid, home, t, ned, mise, auto_s = read_dataflash(path)
    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    mstk, mstg, pos, gps, sms, gms = [], [], [], [], {}, {}
    delay_ms = 0.0
    mste = []
    while (m := r.recv_match(type=["MSTK", "MSTG", "MSTE", "POS", "GPS", "GPA", "PARM"])) is not None:
        kind = m.get_type()
        if kind == "GPS":
            gps.append((m.TimeUS, m.Lat, m.Lng, m.Alt))
            gms[m.TimeUS] = (int(m.GWk), int(m.GMS))
        elif kind == "MSTE":
            mste.append(dict(t=m.TimeUS * 1e-6, week=int(m.Wk), ems=int(m.EMs), boot_ms=int(m.BMs),
                             lead_s=float(m.Lead), now_ms=int(m.Now)))
        elif kind == "GPA":
            sms[m.TimeUS] = m.SMS * 1e-3  # the fix's time stamp, the EKF's (last_message_time_ms)
        elif kind == "PARM":
            if m.Name == "GPS1_DELAY_MS":
                delay_ms = float(m.Value)
        elif kind == "POS":
            pos.append((m.TimeUS * 1e-6, m.Lat, m.Lng, m.Alt))
        elif kind == "MSTK":
            mstk.append((m.TimeUS * 1e-6, int(m.Cell), int(m.Ev), float(m.Tau), float(m.Err), float(m.Blend)))
        else:
            mstg.append((m.TimeUS * 1e-6, float(m.Phi), float(m.Raw), float(m.Spd)))
    # GPS fixes: (stamp less GPS1_DELAY_MS s, lat deg, lon deg, alt m), GPS and GPA share a TimeUS
    fixes = np.array([(sms[tu] - 1e-3 * delay_ms, la, lo, al) for tu, la, lo, al in gps if tu in sms]).reshape(-1, 4)
    # each fix's GPS time of week less its arrival (boot ms): constant per boot in SITL
    per_fix = [gms[tu][1] - int(round(sms[tu] * 1e3)) for tu in gms if tu in sms]
    gps_minus_boot = sorted(set(per_fix))
    read_log_uncached.extra = dict(mste=mste, gps_minus_boot_ms=gps_minus_boot,
                          gps_minus_boot_median_ms=float(np.median(per_fix)) if per_fix else None)
    return t, ned, home, mise, auto_s, mstk, np.array(mstg).reshape(-1, 4), np.array(pos).reshape(-1, 4), fixes


def analyse(missions, vehicles, logs, cells: int, timekeeping: bool, align: str = "auto"):
    """Per (uav, cell): error statistics of uav-k relative to uav-01; and the script events.

    ``align``: each vehicle's clock starts at its switch to AUTO (``"auto"``, the MODE log
    message) or at the script's epoch (``"epoch"``, its MSTK event 0: the shared clock the
    script plays against, read by the script some ms after the switch), or ``"common"``: every
    sample on its vehicle's GPS time (boot time + the vehicle's GPS - boot offset, read from its
    own GPS fixes), all measured from ONE instant, uav-01's schedule t = 0: no per-vehicle
    re-alignment (with the shared clock the GPS - boot offsets are equal, so this is each
    log's boot clock less one common constant).
    """
    import pymap3d

    ref = vehicles[0].home[:3]
    tracks = []
    origin_gps_ms = None
    for v, path in zip(vehicles, logs):
        t, ned, home, mise, auto_s, mstk, mstg, ekf, fixes = read_log(path)
        extra = read_log.extra
        if auto_s is None:
            raise SystemExit(f"{path}: no switch to AUTO")
        # the schedule's t = 0 on the vehicle's boot clock: the epoch event's time less the
        # schedule time it logged (0 for the AUTO epoch; with the GPS epoch, E less its schedule time)
        epoch = [s - tau for s, _c, e, tau, *_ in mstk if e == EV_EPOCH]
        switch_s = auto_s
        if align == "epoch":
            if not epoch:
                raise SystemExit(f"{path}: no time-keeping epoch (MSTK event 0)")
            auto_s = epoch[0]
        elif align == "common":
            gmb = extra["gps_minus_boot_median_ms"]
            if gmb is None:
                raise SystemExit(f"{path}: no GPS fixes with a time stamp (GPS + GPA)")
            if origin_gps_ms is None:  # uav-01 defines the one origin
                if not epoch:
                    raise SystemExit(f"{path}: no time-keeping epoch (MSTK event 0)")
                origin_gps_ms = 1e3 * epoch[0] + gmb
            auto_s = (origin_gps_ms - gmb) * 1e-3
        lat, lon, h = ned_to_geodetic(ned, home)
        enu = np.column_stack(pymap3d.geodetic2enu(lat, lon, h, *ref))
        ekf_enu = (np.column_stack(pymap3d.geodetic2enu(ekf[:, 1], ekf[:, 2], ekf[:, 3], *ref)) if len(ekf)
                   else np.zeros((0, 3)))
        tracks.append(dict(ekf_t=(ekf[:, 0] - auto_s) if len(ekf) else np.zeros(0), ekf_enu=ekf_enu, t=t - auto_s,
                           enu=enu, mise={k: s - auto_s for k, s in mise.items()},
                           mstk=[(s - auto_s, *rest) for s, *rest in mstk], auto_s=auto_s,
                           mstg_t=mstg[:, 0] - auto_s, mstg_phi=mstg[:, 1], fix_t=fixes[:, 0] - auto_s,
                           fix_enu=(np.column_stack(pymap3d.geodetic2enu(fixes[:, 1], fixes[:, 2], fixes[:, 3], *ref))
                                    if len(fixes) else np.zeros((0, 3))),
                           epoch_after_auto_s=(epoch[0] - switch_s) if epoch else None,
                           mste=extra["mste"], gps_minus_boot_ms=extra["gps_minus_boot_ms"],
                           gps_minus_boot_median_ms=extra["gps_minus_boot_median_ms"]))
    rows = []
    for k in range(cells):
        spans = []
        for m, tr in zip(missions, tracks):
            seg = m.segments[k]
            if timekeeping:
                ev = {e: s for s, c, e, *_ in tr["mstk"] if c == seg.cell}
                spans.append((ev[EV_ENTRY], ev[EV_EXIT]) if EV_ENTRY in ev and EV_EXIT in ev else None)
            else:
                mi = tr["mise"]
                spans.append((mi[seg.exit_seq], mi[seg.exit_seq + 1])
                             if seg.exit_seq in mi and seg.exit_seq + 1 in mi else None)
        if None in spans:
            rows.append((k, None))
            continue
        lo, hi = max(a for a, _ in spans), min(b for _, b in spans)
        t1, e1 = tracks[0]["t"], tracks[0]["enu"]
        sel = (t1 >= lo) & (t1 <= hi)
        tau, p1 = t1[sel], e1[sel]
        w_in0 = waypoint_enu(missions[0], missions[0].segments[k].entry_seq, ref)
        w_out0 = waypoint_enu(missions[0], missions[0].segments[k].exit_seq, ref)
        leg = w_out0 - w_in0
        u = leg / np.linalg.norm(leg)
        f = np.clip(((p1 - w_in0) @ u) / np.linalg.norm(leg), 0.0, 1.0)[:, None]
        per_uav = []
        for j in range(1, len(missions)):
            tr, m = tracks[j], missions[j]
            pj = np.column_stack([np.interp(tau, tr["t"], tr["enu"][:, a]) for a in range(3)])
            d_in = waypoint_enu(m, m.segments[k].entry_seq, ref) - w_in0
            d_out = waypoint_enu(m, m.segments[k].exit_seq, ref) - w_out0
            err = (pj - p1) - (d_in + f * (d_out - d_in))
            mag = np.linalg.norm(err, axis=1)
            per_uav.append(dict(uav=m.name, n=int(sel.sum()), mean=float(mag.mean()),
                                p95=float(np.percentile(mag, 95)), max=float(mag.max()),
                                along_mean=float((err @ u).mean()), within=float((mag <= TOLERANCE_M).mean()),
                                mags=mag))
        ekf_bias = []  # the EKF's position minus the truth, along track, in the window (mean, std m)
        for tr in tracks:
            w = (tr["ekf_t"] >= lo) & (tr["ekf_t"] <= hi)
            if w.sum() < 10:
                ekf_bias.append(None)
                continue
            truth = np.column_stack([np.interp(tr["ekf_t"][w], tr["t"], tr["enu"][:, a]) for a in range(3)])
            along = (tr["ekf_enu"][w] - truth) @ u
            ekf_bias.append((float(along.mean()), float(along.std())))
        gps_lag = []  # the GPS fix minus the truth at its stamp less GPS1_DELAY_MS, along track (mean ms, std ms)
        for tr in tracks:
            w = (tr["fix_t"] >= lo) & (tr["fix_t"] <= hi)
            if w.sum() < 10:
                gps_lag.append(None)
                continue
            truth = np.column_stack([np.interp(tr["fix_t"][w], tr["t"], tr["enu"][:, a]) for a in range(3)])
            along = (tr["fix_enu"][w] - truth) @ u
            gps_lag.append((float(along.mean()), float(along.std())))
        phis, silences = [], []  # the script's GPS-referenced EKF time offset in the window (mean s),
        for tr in tracks:        # and its longest silence (s between its MSTG records, one per fix)
            w = (tr["mstg_t"] >= lo) & (tr["mstg_t"] <= hi)
            phis.append(float(tr["mstg_phi"][w].mean()) if w.sum() else None)
            silences.append(float(np.diff(tr["mstg_t"][w]).max()) if w.sum() > 1 else None)
        seg = missions[0].segments[k]
        speed = float(np.linalg.norm(leg)) / max(1e-9, seg.t_exit_s - seg.t_entry_s)
        rows.append((k, dict(span=(lo, hi), per_uav=per_uav, ekf_bias=ekf_bias, gps_lag=gps_lag, phi=phis, silence=silences,
                             speed=speed)))
    return rows, tracks


def report(label, rows, tracks, missions, timekeeping: bool, align: str = "auto") -> float:
    where = {"auto": "each vehicle's switch to AUTO", "epoch": "each script's epoch (per vehicle)",
             "common": "ONE common GPS-time axis (no per-vehicle alignment)"}[align]
    print(f"\n  {label}: relative error to uav-01 in the held segments (SIM2 truth), clocks aligned at {where}")
    print("     cell  uav     window s        samples  mean m   p95 m    max m   along mean m  <=30mm")
    pooled = []
    for k, r in rows:
        if r is None:
            print(f"     {k:>4}  (not flown by every vehicle)")
            continue
        for p in r["per_uav"]:
            pooled.append(p["mags"])
            print(f"     {k:>4}  {p['uav']}  {r['span'][0]:7.1f}-{r['span'][1]:7.1f}  {p['n']:>7}  {p['mean']:7.4f}"
                  f"  {p['p95']:7.4f}  {p['max']:7.4f}  {p['along_mean']:+11.4f}  {100 * p['within']:5.1f}%")
    print("     the vehicles' own position (EKF, POS at 10 Hz, 1.1 cm steps) minus the truth, along track, "
          "mean +- std m per cell: " + "; ".join(
              f"cell {k}: " + ", ".join(f"{m.name} {b[0]:+.3f} +- {b[1]:.3f}" if b else f"{m.name} -"
                                        for m, b in zip(missions, r["ekf_bias"]))
              for k, r in rows if r is not None))
    print("     the GPS fixes minus the truth at (their stamp - GPS1_DELAY_MS), along track, as time at the held speed, "
          "mean +- std ms per cell: " + "; ".join(
              f"cell {k}: " + ", ".join(f"{m.name} {1e3 * g[0] / r['speed']:+.2f} +- {1e3 * g[1] / r['speed']:.2f}"
                                        if g else f"{m.name} -" for m, g in zip(missions, r["gps_lag"]))
              for k, r in rows if r is not None))
    if any(p is not None for _k, r in rows if r is not None for p in r["phi"]):
        print("     the scripts' GPS-referenced EKF time offset phi (MSTG), mean ms per cell: " + "; ".join(
            f"cell {k}: " + ", ".join(f"{m.name} {1e3 * f:+.2f}" if f is not None else f"{m.name} -"
                                      for m, f in zip(missions, r["phi"]))
            for k, r in rows if r is not None))
    allm = np.concatenate(pooled) if pooled else np.zeros(0)
    share = float((allm <= TOLERANCE_M).mean()) if pooled else 0.0
    if pooled:
        print(f"     all held-segment samples: mean {allm.mean():.4f} m, p95 {np.percentile(allm, 95):.4f} m, "
              f"max {allm.max():.4f} m; within {1e3 * TOLERANCE_M:.0f} mm: {100 * share:.1f}%")
    for line in verdict(rows, tracks, missions, share, timekeeping, align):
        print(f"     {line}")
    if timekeeping:
        print("     script events (s from AUTO): epoch - AUTO switch ms; take-over tau s, along error m, blend s; "
              "entry along error m")
        for m, tr in zip(missions, tracks):
            ev = tr["mstk"]
            lag = tr["epoch_after_auto_s"]
            parts = [f"schedule t=0 {1e3 * lag:.1f} ms after AUTO" if lag is not None else "no epoch"]
            for e in tr["mste"]:
                off = tr["gps_minus_boot_ms"]
                parts.append(f"GPS epoch week {e['week']} {e['ems']} ms ({e['lead_s']:.3f} s after AUTO seen, "
                             f"boot {e['boot_ms']} ms; fixes' GPS - boot ms {off[:3]})")
            for s, c, e, tau, err, bl in ev:
                if e == EV_TAKEOVER:
                    parts.append(f"c{c} take-over tau {tau:+.2f} err {err:+.2f} blend {bl:.1f}")
                elif e == EV_ENTRY:
                    parts.append(f"entry err {err:+.3f}")
                elif e == EV_ABORT:
                    parts.append(f"c{c} ABORT at tau {tau:+.2f}")
            print(f"     {m.name}: " + "; ".join(parts))
    return share


def verdict(rows, tracks, missions, share: float, timekeeping: bool, align: str) -> list[str]:
    """The target's verdict and, when it is missed, the measured obstacle (issue 12 item 4)."""
    target = f">= {100 * TARGET_SHARE:.0f} % of the held-segment samples within {1e3 * TOLERANCE_M:.0f} mm"
    if share >= TARGET_SHARE:
        return [f"TARGET MET: {100 * share:.1f} % ({target})"]
    out = [f"TARGET NOT MET: {100 * share:.1f} % ({target}); obstacle, as measured in this flight:"]
    for k, r in rows:
        if r is None:
            continue
        if not timekeeping:
            out.append(f"  cell {k}: no time-keeping, the navigator's own schedule (AUTO): along track "
                       + ", ".join(f"{p['uav']} {p['along_mean']:+.3f} m ({p['along_mean'] / r['speed']:+.3f} s)"
                                   for p in r["per_uav"]) + " relative to uav-01")
            continue
        lags = [g[0] / r["speed"] for g in r["gps_lag"] if g is not None]
        if len(lags) >= 2 and max(lags) - min(lags) > 1e-3:
            out.append(f"  cell {k}: the GPS fixes' time stamps differ between the vehicles by "
                       f"{1e3 * (max(lags) - min(lags)):.1f} ms ({(max(lags) - min(lags)) * r['speed']:.3f} m)")
        biases = [b[0] for b in r["ekf_bias"] if b is not None]
        if len(biases) >= 2:
            spread = max(biases) - min(biases)
            out.append(f"  cell {k}: the vehicles' EKF positions are off the truth along track by "
                       f"{min(biases):+.3f} .. {max(biases):+.3f} m: {spread:.3f} m apart, "
                       f"{1e3 * spread / r['speed']:.1f} ms at {r['speed']:.1f} m/s"
                       + ("" if any(f is not None for f in r["phi"]) else
                          " (no GPS reference in the script: the EKF fuses each fix at its own 12.5 ms step)"))
        silent = [(m.name, g) for m, g in zip(missions, r.get("silence") or ()) if g is not None and g > 1.0]
        if silent:
            out.append(f"  cell {k}: the script went silent (SITL's scripting thread starved on this host) for "
                       + ", ".join(f"{g:.1f} s ({name})" for name, g in silent)
                       + ": GUIDED carries its last target on for GUID_TIMEOUT, then brakes")
    if timekeeping and align == "auto":
        lags = [tr["epoch_after_auto_s"] for tr in tracks if tr["epoch_after_auto_s"] is not None]
        if len(lags) >= 2:
            spread = max(lags) - min(lags)
            speed = max((r["speed"] for _k, r in rows if r is not None), default=15.0)
            out.append(f"  the scripts' schedule t = 0 is {1e3 * min(lags):.1f} .. {1e3 * max(lags):.1f} ms after the switch "
                       f"to AUTO (SITL's scripting thread, or each instance's own GPS clock with the GPS epoch; "
                       f"no shared clock in SITL): {1e3 * spread:.1f} ms, "
                       f"{spread * speed:.3f} m at {speed:.1f} m/s; aligned at the epochs this is gone "
                       "(a shared clock, GPS time on real vehicles)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", help="plan directory (default: `mavstealth run ... --no-sim` into the workdir)")
    ap.add_argument("--uavs", type=int, default=2, help="uav-01..N (default 2, at most 3)")
    ap.add_argument("--speedup", type=float, default=5.0, help="SITL speed-up (default 5; x10 starves the Lua thread on 2 loaded cores)")
    ap.add_argument("--cells", type=int, default=3, help="fly through cells 0..CELLS-1 (default 3)")
    ap.add_argument("--mode", choices=("both", "with", "without"), default="both")
    ap.add_argument("--timeout", type=float, default=480.0, help="wall seconds per flight (default 480)")
    ap.add_argument("--gps-gain", type=float, default=0.3,
                    help="the script's GPS reference gain per fix (default 0.3; 0: off, the EKF's schedule)")
    ap.add_argument("--epoch", choices=("auto", "gps"), default="auto",
                    help="the scripts' epoch: the switch to AUTO (default) or GPS time (GpsEpoch: next 2 s boundary >= 1 s on)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="one more SITL parameter (after the harness's; repeatable; also $MAVSTEALTH_TK_PARAMS, comma-separated)")
    ap.add_argument("--workdir", help="keep the SITL working directories here (default: a temp dir)")
    ap.add_argument("--logs", metavar="DIR", help="only analyse an earlier run's logs (its with/ or without/ dir)")
    ap.add_argument("--shared-clock", action="store_true",
                    help="one clock for the fleet (sim.sitl.clock): a common --start-time and the instances' simulated "
                    "times aligned; with --epoch gps the formation is then measured on one common GPS-time axis")
    ap.add_argument("--first-instance", type=int, default=0, metavar="N",
                    help="take free SITL instance numbers from N on (default 0)")
    args = ap.parse_args(argv)
    if not 2 <= args.uavs <= 10:
        raise SystemExit("--uavs must be in 2..10")
    if not os.environ.get(ENV_BINARY) and not args.logs:
        raise SystemExit(f"set {ENV_BINARY} to the ArduCopter SITL binary")
    from mavstealth.io.mission_files import read_mission_dir

    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench-tk-"))
    plan = args.missions
    if plan is None:
        from mavstealth.cli.main import main as cli

        plan = str(work / "plan")
        if cli(["run", str(HERE.parents[1] / "missions" / "paper-six-radars.toml"), "--out", plan,
                "--no-sim", "--no-progress"]) != 0:
            raise SystemExit("planning failed")
    missions = [through_cells(m, args.cells) for m in read_mission_dir(plan)[:args.uavs]]
    print(f"missions: {', '.join(m.name for m in missions)} through cells 0-{args.cells - 1} "
          f"({len(missions[0].items)} items each) from {plan}; SITL x{args.speedup:g}")
    if args.logs:
        tk = "without" not in Path(args.logs).name
        vehicles = vehicles_for_missions(missions)
        logs = logs_by_sysid(Path(args.logs), missions)
        shares = {}
        for align in ("auto", "epoch", "common") if tk else ("auto",):
            rows, tracks = analyse(missions, vehicles, logs, args.cells, tk, align)
            shares[align] = report("with time-keeping" if tk else "without time-keeping", rows, tracks, missions, tk, align)
        print_axes(shares, tracks, missions)
        return 0
    extra = parse_params([kv for kv in os.environ.get("MAVSTEALTH_TK_PARAMS", "").split(",") if kv] + args.param)
    if extra:
        print("extra SITL parameters: " + ", ".join(p.line() for p in extra))
    modes = {"both": (False, True), "with": (True,), "without": (False,)}[args.mode]
    for tk in modes:
        name = "with" if tk else "without"
        from mavstealth.missions.timekeeping import GpsEpoch

        vehicles, logs, wall, current, done_seq, spread, texts = fly(
            missions, work / name, args.speedup, args.cells, tk, args.timeout, extra, args.gps_gain,
            GpsEpoch() if args.epoch == "gps" else None, args.shared_clock, args.first_instance)
        reached = "reached" if min(current) >= done_seq else f"NOT reached (items {current})"
        print(f"\n{name} time-keeping: item {done_seq} {reached} in {wall:.0f} s wall; start spread "
              f"{1e3 * (spread or 0):.1f} ms wall; logs in {work / name}")
        for t in texts:
            print(f"     {t}")
        if fly.clock is not None:
            c = fly.clock
            with open(work / name / "clock.csv", "w") as f:  # every round: wall s, then each instance's sim s
                f.write("wall_s," + ",".join(m.name for m in missions) + "\n")
                for smp in c.samples:
                    f.write(f"{smp.wall_s:.4f}," + ",".join(f"{x:.4f}" for x in smp.sim_s) + "\n")
            after = [smp for smp in c.samples if smp.wall_s >= fly.t_start]
            if len(after) > 1:
                print(f"fleet pace after the start: {(min(after[-1].sim_s) - min(after[0].sim_s)) / (after[-1].wall_s - after[0].wall_s):.2f}"
                      f" simulated s per wall s (asked x{c.speedup:g}; the laggard's pace)")
            near = [smp for smp in c.samples if abs(smp.wall_s - fly.t_start) < 1.0]
            if near:
                print(f"fleet clock within 1 s wall of the start's end: spread {1e3 * min(x.spread_s for x in near):.1f}"
                      f"-{1e3 * max(x.spread_s for x in near):.1f} ms of simulated time")
            for label, since in (("boot to the end", float("-inf")), ("start to the end", fly.t_start)):
                st = c.spread_stats(since)
                if st.get("n"):
                    print(f"fleet clock, {label}: simulated-time spread between the instances at matched wall instants "
                          f"median {1e3 * st['median_s']:.1f} ms, p95 {1e3 * st['p95_s']:.1f} ms, max {1e3 * st['max_s']:.1f} ms "
                          f"({st['n']} rounds, TIMESYNC round trip median {1e3 * st['rtt_median_s']:.1f} ms wall, "
                          f"{c.param_sets} SIM_SPEEDUP changes)")
        shares = {}
        for align in ("auto", "epoch", "common") if tk else ("auto",):
            rows, tracks = analyse(missions, vehicles, logs, args.cells, tk, align)
            shares[align] = report(f"{name} time-keeping", rows, tracks, missions, tk, align)
        if tk:
            print_axes(shares, tracks, missions)
    return 0


def print_axes(shares: dict, tracks, missions) -> None:
    """The common-axis figure beside the per-vehicle one, and whether the clocks were one."""
    gmb = [tr["gps_minus_boot_median_ms"] for tr in tracks]
    if None not in gmb:
        print("\n  GPS - boot clock offset per vehicle (from its own GPS fixes), ms: "
              + ", ".join(f"{m.name} {g:.1f}" for m, g in zip(missions, gmb))
              + f"; spread {max(gmb) - min(gmb):.1f} ms (0 with the shared clock; whole seconds or more without)")
    if "common" in shares:
        print(f"  SUMMARY within {1e3 * TOLERANCE_M:.0f} mm: common GPS-time axis {100 * shares['common']:.1f} % | "
              f"per-vehicle epoch {100 * shares['epoch']:.1f} % | per-vehicle AUTO {100 * shares['auto']:.1f} %")


if __name__ == "__main__":
    sys.exit(main())
