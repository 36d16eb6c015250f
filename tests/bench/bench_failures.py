"""One vehicle's fault in the middle of a held segment, on ArduCopter SITL: what it does, and the
separation of every pair still flying (issue 20 part 4, issue 19 part 3). Run by hand:

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_failures.py --fault gps|battery|link|held-back [--speedup 10] [--watch 30]

uav-01..03 of ``missions/flyable-5km.toml`` (``mavstealth run --no-sim``), cut after cell 1
(``through_cells``; the RTL it appends after cell 1 is no plan, and the flight stops long before
it): the three are each other's nearest neighbours in cell 0 (3.3-3.5 m apart),
uav-02 between the other two along the track and 3.1 m above uav-01. Each vehicle flies with its
time-keeping script, its abort bound and planned escape (``escape_spec`` of the run's
``abort.json``), the GPS-time epoch, the shared SITL clock, and the parameters a swarm vehicle
boots with (``mission_params``: flight limits, fence, the failsafes of
``missions.autopilot_params.FAILSAFES``). At a moment of uav-02's own clock (its time-keeping's
take-over, or its held segment's entry, plus a delay) the fault is injected on uav-02 only:

* ``gps``: ``SIM_GPS1_ENABLE 0`` (this 4.8 build's name; no ``SIM_GPS_DISABLE``);
* ``battery``: ``SIM_BATT_VOLTAGE`` dropped below ``BATT_LOW_VOLT`` (10.5 V, ArduCopter's default),
  6 s later below ``BATT_CRT_VOLT`` (10 V here; ArduCopter's default 0 is off), with
  ``BATT_LOW_TIMER`` 4 s (default 10 s) so that both fire inside the 19.4 s held segment;
* ``link``: ``SIM_RC_FAIL 1`` (no RC pulses: the throttle failsafe) and the ground station's
  link to it closed (no heartbeats, no streams);
* ``held-back``: a head wind (``SIM_WIND_SPD``, blowing against the track) it cannot fly against
  at the formation's speed.

The flight stops ``--watch`` vehicle seconds after the injection. The analysis is this file's own,
on the dataflash truth: every instance's ``SIM2`` (400 Hz, decimated to 50 Hz) placed on ONE time
axis, GPS time (each log's boot clock plus its GPS - boot offset, the median over its fixes of
``GPS.GMS - GPA.SMS``: with the shared clock every instance's GPS clock is the same), converted
to ENU about uav-01's home (pymap3d); a vehicle is flying while it is more than 1 m above its own
pad; the victim's behaviour from its ``MODE``, ``MSTK`` (the script's events: 5 = escape) and
``ERR``/``MSG`` records.
"""

from __future__ import annotations

import argparse
import math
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

from bench_sitl import LOG_PARAMS  # noqa: E402

from sim.sitl.harness import GPS_TIMING_PARAMS, ENV_BINARY  # noqa: E402
from sim.sitl.params import SitlParam  # noqa: E402

REPO = HERE.parents[1]
SCENARIO = REPO / "missions" / "flyable-5km.toml"
UAVS = 3
CELLS = 2  # flown through cell 1: the others are still in the plan (the change, cell 1) while the victim leaves
VICTIM = 1  # uav-02: between uav-01 and uav-03 along the track, 3.1 m above uav-01
FLYING_ABOVE_PAD_M = 1.0
TRUTH_HZ = 50.0
# the GPS epoch's period: the start gate takes every vehicle off at the epoch, and refuses one whose
# AUTO + lead fell outside the middle half of the period (skewed by more than a quarter of it, 1.5 s;
# the shared clock let the start split by 1.8-2.9 s at load 11-14, which a 2 s period aliases). The
# gate waits lead + period / 2 = 4 s armed on the pad: with the start gate's 2.5 s that stays under
# ArduCopter's DISARM_DELAY 10 s (a 10 s period, 6 s of waiting, had all three disarm on the pad)
EPOCH_PERIOD_S = 6
# simulated seconds between instances before the start (20 ms timed out at load 9; 50 ms took 5-55 s
# of wall at load 6-11): the start gate takes the fleet off at one GPS instant from a start spread
# up to a quarter of the epoch period (1.5 s), so the alignment only keeps the start well inside it
ALIGN_TOLERANCE_S = 0.3
COPTER_MODES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
                17: "BRAKE", 21: "SMART_RTL"}
MSTK_EVENTS = {0: "epoch", 1: "take-over", 2: "entry", 3: "exit", 4: "ended", 5: "escape", 6: "start"}
# a pack's voltage levels (BATT_LOW_VOLT is ArduCopter's default 10.5 V for the SITL's 3S pack;
# BATT_CRT_VOLT is 0 = off by default: the critical failsafe then never fires)
BATT_CRT_VOLT_V = 10.0
BATT_LOW_TIMER_S = 4.0


@dataclass(frozen=True)
class Fault:
    """What is done to the victim, and when: ``after`` its time-keeping's event (``"take-over"``
    or ``"entry"``) plus ``delay_s`` of its own clock; ``params`` set on it then; ``close_link``:
    the ground station's link to it is closed right after."""

    name: str
    after: str
    delay_s: float
    params: tuple[tuple[str, float], ...]
    close_link: bool = False
    boot_params: tuple[SitlParam, ...] = ()
    later: tuple[tuple[float, tuple[tuple[str, float], ...]], ...] = ()  # (s after the first, params)


def faults(track_heading_deg: float) -> dict[str, Fault]:
    """The four faults; ``track_heading_deg`` the formation's course in cell 0 (deg from north)."""
    return {
        # at once at the entry: the script sees the fix drop below 3D and leaves; the EKF's own
        # failsafe (FS_EKF_ACTION) follows once its position variance grows
        "gps": Fault("gps", "entry", 2.0, (("SIM_GPS1_ENABLE", 0.0),)),
        # below BATT_LOW_VOLT 0.5 s after the entry: BATT_LOW_TIMER (4 s here, 10 s by default, so
        # that both fire in the 19.4 s held segment) later the low failsafe (warn, go on); 6 s after
        # the first drop below BATT_CRT_VOLT: the critical one (Land), ~10 s into the segment
        "battery": Fault("battery", "entry", 0.5, (("SIM_BATT_VOLTAGE", 10.2),),
                         boot_params=(SitlParam("BATT_CRT_VOLT", BATT_CRT_VOLT_V,
                                                "a pack's critical level (default 0: off)"),
                                      SitlParam("BATT_LOW_TIMER", BATT_LOW_TIMER_S,
                                                "both battery failsafes inside one held segment (default 10 s)")),
                         later=((6.0, (("SIM_BATT_VOLTAGE", 9.6),)),)),
        "link": Fault("link", "entry", 2.0, (("SIM_RC_FAIL", 1.0),), close_link=True),
        # SIM_WIND_DIR is where the wind comes from: the track's course, so it blows against it;
        # 8 s after the entry (the bound holds from SETTLE_S = 10 s), the wind's time constant 5 s
        "held-back": Fault("held-back", "entry", 6.0, (("SIM_WIND_DIR", track_heading_deg % 360.0),
                                                       ("SIM_WIND_SPD", 14.0))),
    }


def plan(out: Path):
    """The flyable scenario planned (``mavstealth run --no-sim``): its first three missions cut after
    cell ``CELLS - 1``, and the run's abort plan."""
    from mavstealth.cli.main import main
    from mavstealth.io.abort_files import read_abort_plan
    from mavstealth.io.mission_files import read_mission_dir
    from sim.sitl.harness import through_cells

    if main(["run", str(SCENARIO), "--out", str(out), "--no-sim", "--no-progress"]) != 0:
        raise SystemExit("plan: mavstealth run failed")
    missions = [through_cells(m, CELLS) for m in read_mission_dir(out)[:UAVS]]
    return missions, read_abort_plan(out / "missions" / "abort.json")


def track_heading_deg(mission) -> float:
    """Course (deg from north) from cell 0's entry waypoint to its exit waypoint."""
    import pymap3d

    seg = mission.segments[0]
    a, b = mission.items[seg.entry_seq], mission.items[seg.exit_seq]
    e, n, _u = pymap3d.geodetic2enu(b.x / 1e7, b.y / 1e7, b.z, a.x / 1e7, a.y / 1e7, a.z)
    return math.degrees(math.atan2(e, n))


def scripts_for(missions, vehicles, abort_plan, gps_epoch):
    from mavstealth.io.timekeeping_files import SCRIPT_NAME, escape_spec, lua_script
    from mavstealth.missions.timekeeping import track_table

    return {v.instance: {SCRIPT_NAME: lua_script(track_table(m, cells=CELLS), gps_epoch=gps_epoch,
                                                 escape=escape_spec(abort_plan, m.uav))}
            for m, v in zip(missions, vehicles)}


def boot_params(missions, extra=()) -> tuple[SitlParam, ...]:
    from mavstealth.missions.autopilot_params import mission_params

    merged: dict[str, SitlParam] = {}
    for p in tuple(mission_params(missions)) + LOG_PARAMS + GPS_TIMING_PARAMS + tuple(extra):
        merged.pop(p.name, None)
        merged[p.name] = p
    return tuple(merged.values())


@dataclass
class Flight:
    logs: list
    texts: list = field(default_factory=list)  # (vehicle, text) seen live
    injected_boot_s: float | None = None  # the victim's boot clock at the injection
    wall_s: float = 0.0
    phases: dict = field(default_factory=dict)  # wall seconds per phase
    start_spread_s: float = 0.0  # the upload's MISSION_START acknowledgements, host seconds


def aligned_clock(clock):
    """The fleet's GPS clock for the upload's start hold, which reads it right before
    MISSION_START: its first reading waits (up to 0.3 s wall) until the instances are aligned again
    (the upload's seconds of CPU let them drift 1.8-1.9 s apart at load 11 after a 50 ms
    alignment); if they are not, the start goes ahead and the scripts' start gate takes the fleet
    off together, or refuses a vehicle whose start is skewed by more than a quarter period. Not
    longer: the fleet is armed on the pads by then, and a 15 s wait (7 s of vehicle time at x10)
    plus the gate's 4.6 s had two vehicles disarm (DISARM_DELAY 10 s) before the gate held the
    throttle."""
    from sim.sitl.harness import SitlError

    first = [True]

    def read() -> int:
        if first[0]:
            first[0] = False
            try:
                clock.wait_aligned(ALIGN_TOLERANCE_S, timeout_s=0.3, rounds=1)
            except SitlError as exc:
                print(f"fly: starting unaligned: {exc}", file=sys.stderr)
        return clock.gps_unix_ms()
    return read


def fly(missions, abort_plan, fault: Fault, workdir: Path, speedup: float = 10.0, watch_s: float = 30.0,
        first_instance: int = 40, timeout_s: float = 150.0) -> Flight:
    """Boot, align the clocks, upload and start; inject ``fault`` on the victim; stop ``watch_s``
    vehicle seconds after it (read on another vehicle's clock, the victim's link may be closed)."""
    from pymavlink import mavutil

    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from mavstealth.missions.timekeeping import GpsEpoch
    from sim.sitl.clock import FleetClock, shared_start_time_unix_s
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions

    t_wall = time.monotonic()
    phases = {}
    epoch = GpsEpoch(period_s=EPOCH_PERIOD_S)
    vehicles = vehicles_for_missions(missions, free_first_instance(len(missions), first_instance))
    start_s = shared_start_time_unix_s()
    fleet_map = Fleet.from_pattern("tcp:127.0.0.1:{%d+10*i}" % vehicles[0].port, missions)
    flight = Flight(logs=[])
    want_event = {"take-over": 1, "entry": 2}[fault.after]
    with SitlFleet(vehicles, workdir, speedup=speedup, params=boot_params(missions, fault.boot_params),
                   scripts=scripts_for(missions, vehicles, abort_plan, epoch), start_time_unix_s=start_s) as sitl, \
            FleetClock([v.instance for v in vehicles], speedup, start_time_unix_s=start_s) as clock:
        phases["boot"] = time.monotonic() - t_wall
        clock.wait_aligned(ALIGN_TOLERANCE_S, timeout_s=60.0)
        phases["clock"] = time.monotonic() - t_wall - phases["boot"]
        t = time.monotonic()
        report = upload_fleet(missions, fleet_map, UploadOptions(start=True, start_epoch=epoch,
                                                                 start_clock_unix_ms=aligned_clock(clock)))
        phases["upload+start"] = time.monotonic() - t
        flight.start_spread_s = report.start_spread_s
        if not report.ok:
            raise SystemExit(f"fly: start failed: {[(r.vehicle, r.error) for r in report.results]}")
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
        for c, v in zip(conns, vehicles):  # the vehicles' clocks, 5 Hz (SYSTEM_TIME)
            c.mav.command_long_send(v.sysid, 1, 511, 0, 2, 200_000, 0, 0, 0, 0, 0)
        boot_ms = [None] * len(conns)
        event_ms = None
        ref = 0 if VICTIM != 0 else 1
        ref_at_injection = None
        pending = list(fault.later)
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < timeout_s:
                for k, c in enumerate(conns):
                    if c is None:
                        continue
                    while (msg := c.recv_match(blocking=False)) is not None:
                        kind = msg.get_type()
                        if kind == "SYSTEM_TIME":
                            boot_ms[k] = msg.time_boot_ms
                        elif kind == "STATUSTEXT":
                            flight.texts.append((missions[k].name, msg.text))
                        elif (kind == "NAMED_VALUE_FLOAT" and k == VICTIM and event_ms is None
                              and msg.name == f"MSTK{want_event}" and int(msg.value) == 0):
                            event_ms = msg.time_boot_ms
                if (flight.injected_boot_s is None and event_ms is not None and boot_ms[VICTIM] is not None
                        and boot_ms[VICTIM] >= event_ms + 1000 * fault.delay_s):
                    victim = vehicles[VICTIM]
                    for name, value in fault.params:
                        conns[VICTIM].mav.param_set_send(victim.sysid, 1, name.encode(), float(value),
                                                         mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                    flight.injected_boot_s = boot_ms[VICTIM] * 1e-3
                    ref_at_injection = boot_ms[ref]
                    if fault.close_link:
                        time.sleep(0.05)
                        conns[VICTIM].close()
                        conns[VICTIM] = None
                while (pending and flight.injected_boot_s is not None and boot_ms[VICTIM] is not None
                       and boot_ms[VICTIM] >= 1000 * (flight.injected_boot_s + pending[0][0])):
                    for name, value in pending.pop(0)[1]:
                        conns[VICTIM].mav.param_set_send(vehicles[VICTIM].sysid, 1, name.encode(), float(value),
                                                         mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                if ref_at_injection is not None and boot_ms[ref] >= ref_at_injection + 1000 * watch_s:
                    break
                time.sleep(0.05)
        finally:
            for c in conns:
                if c is not None:
                    c.close()
        phases["flight"] = time.monotonic() - t0
        flight.logs = [sitl.logs(v)[-1] for v in sitl.vehicles]
    flight.phases = phases
    flight.wall_s = time.monotonic() - t_wall
    if flight.injected_boot_s is None:
        raise SystemExit(f"fly: the fault was never injected (event {fault.after} of uav-02 not seen in "
                         f"{timeout_s:g} s): {flight.texts[-8:]}")
    return flight


def _records(reader, name: str, columns, step: int = 1) -> list[tuple]:
    """Every ``step``-th record of type ``name`` as tuples of ``columns`` (scaled, strings decoded),
    unpacked straight from the log at the offsets pymavlink's index holds: SIM2 at 400 Hz read
    through ``recv_match`` took 1.5 s a log, this 0.3 s."""
    import struct

    tid = reader.name_to_id.get(name)
    if tid is None:
        return []
    fmt = reader.formats[tid]
    unpack = struct.Struct(fmt.msg_struct).unpack_from
    idx = [fmt.columns.index(c) for c in columns]
    mults = [fmt.msg_mults[i] if fmt.msg_mults else None for i in idx]
    out = []
    size = struct.calcsize(fmt.msg_struct)
    for off in reader.offsets[tid][::step]:
        if off + 3 + size > len(reader.data_map):  # the last record of a log cut at the stop
            break
        row = unpack(reader.data_map, off + 3)
        vals = []
        for i, mult in zip(idx, mults):
            v = row[i]
            if isinstance(v, bytes):
                v = v.rstrip(b"\0").decode("utf-8", "replace")
            elif mult is not None:
                v = v * mult
            vals.append(v)
        out.append(tuple(vals))
    return out


def read_truth(path: Path):
    """One SITL log: SIM2 truth (t boot s, NED m from home; decimated to TRUTH_HZ), home (lat, lon,
    alt), GPS - boot offset s, and the events: modes [(t, name)], MSTK [(t, cell, event, tau, err)],
    messages [(t, text)], errors [(t, subsys, code)]."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    sim2 = _records(r, "SIM2", ("TimeUS", "PN", "PE", "PD"), max(1, int(round(400.0 / TRUTH_HZ))))
    sim = _records(r, "SIM", ("TimeUS", "Lat", "Lng", "Alt"))
    if not sim2 or not sim:
        raise SystemExit(f"{path}: no SIM/SIM2 records")
    # home: the first SIM record's position (the --home the instance started with) less SIM2's PD then
    home = (float(sim[0][1]), float(sim[0][2]), float(sim[0][3]) + float(sim2[0][3]))
    gps = {tu: (int(wk), int(ms)) for tu, st, wk, ms in _records(r, "GPS", ("TimeUS", "Status", "GWk", "GMS"))
           if int(st) >= 3}
    gpa = {tu: int(sms) for tu, sms in _records(r, "GPA", ("TimeUS", "SMS"))}
    offsets = [week * 604_800_000 + ms - gpa[tu] for tu, (week, ms) in gps.items() if tu in gpa]
    modes = [(tu * 1e-6, COPTER_MODES.get(int(m), str(int(m)))) for tu, m in _records(r, "MODE", ("TimeUS", "Mode"))]
    mstk = [(tu * 1e-6, int(c), MSTK_EVENTS.get(int(e), str(int(e))), float(tau), float(err))
            for tu, c, e, tau, err in _records(r, "MSTK", ("TimeUS", "Cell", "Ev", "Tau", "Err"))]
    msgs = [(tu * 1e-6, text) for tu, text in _records(r, "MSG", ("TimeUS", "Message"))]
    errs = [(tu * 1e-6, int(a), int(b)) for tu, a, b in _records(r, "ERR", ("TimeUS", "Subsys", "ECode"))]
    a = np.array(sim2, dtype=float)
    t = a[:, 0] * 1e-6
    keep = np.nonzero(np.concatenate([[True], np.diff(t) > 0]))[0]
    return dict(t=t[keep], ned=a[keep, 1:4], home=home,
                gps_minus_boot_s=float(np.median(offsets)) * 1e-3 if offsets else None,
                modes=modes, mstk=mstk, msgs=msgs, errs=errs)


def analyse(missions, logs, victim: int = VICTIM, injected_boot_s: float | None = None) -> dict:
    """Pairwise separation of the vehicles still flying, on one GPS-time axis, and what the victim did."""
    import pymap3d

    from mavstealth.io.dataflash import ned_to_geodetic

    tr = [read_truth(p) for p in logs]
    if any(x["gps_minus_boot_s"] is None for x in tr):
        raise SystemExit("analyse: a log without GPS fixes: no common time axis")
    ref = tr[0]["home"]
    tracks = []
    for x in tr:
        lat, lon, alt = ned_to_geodetic(x["ned"], x["home"])
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, ref[0], ref[1], ref[2])
        tracks.append((x["t"] + x["gps_minus_boot_s"], np.column_stack([e, n, u]), -x["ned"][:, 2]))
    lo = max(tk[0][0] for tk in tracks)
    hi = min(tk[0][-1] for tk in tracks)
    grid = np.arange(lo, hi, 1.0 / TRUTH_HZ)
    pos = np.stack([np.column_stack([np.interp(grid, tk[0], tk[1][:, j]) for j in range(3)]) for tk in tracks], 1)
    height = np.stack([np.interp(grid, tk[0], tk[2]) for tk in tracks], 1)  # above each one's own home (pad)
    flying = height > FLYING_ABOVE_PAD_M
    n = len(logs)
    pairs = {}
    for i in range(n):
        for j in range(i + 1, n):
            both = flying[:, i] & flying[:, j]
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            if both.any():
                k = int(np.argmin(np.where(both, d, np.inf)))
                pairs[(i, j)] = (float(d[k]), float(grid[k]))
    v = tr[victim]
    off = v["gps_minus_boot_s"]
    inj = None if injected_boot_s is None else injected_boot_s + off
    # the end of cell 0's held segment of each vehicle on the common axis (its script's exit event)
    exits = [next((ts + x["gps_minus_boot_s"] for ts, c, e, *_ in x["mstk"] if e == "exit" and c == 0), np.inf)
             for x in tr]
    after = {}
    if inj is not None:  # the pairs' minima from the injection on: the victim's to the end of the
        # flight, the others' to the end of the held segment (after it they fly the plan's formation
        # change in AUTO, the nominal flight, reported in ``nominal``)
        for i in range(n):
            for j in range(i + 1, n):
                end = np.inf if victim in (i, j) else min(exits[i], exits[j])
                sel = (grid >= inj) & (grid <= end) & flying[:, i] & flying[:, j]
                d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
                if sel.any():
                    k = int(np.argmin(np.where(sel, d, np.inf)))
                    after[(i, j)] = (float(d[k]), float(grid[k] - inj))
    # the nominal flight, before any fault: every pair from the take-off to the end of cell 0's held
    # segment (the victim's pairs to the injection if it comes first), s after the first AUTO
    autos = [next((ts + x["gps_minus_boot_s"] for ts, m in x["modes"] if m == "AUTO"), None) for x in tr]
    t_auto = min((a for a in autos if a is not None), default=float(lo))
    nominal = {}
    for i in range(n):
        for j in range(i + 1, n):
            end = min(exits[i], exits[j])
            if inj is not None and victim in (i, j):
                end = min(end, inj)
            sel = (grid <= end) & flying[:, i] & flying[:, j]
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            if sel.any():
                k = int(np.argmin(np.where(sel, d, np.inf)))
                nominal[(i, j)] = (float(d[k]), float(grid[k] - t_auto))
    rel = (lambda ts: ts + off - inj) if inj is not None else (lambda ts: ts)
    vi = np.arange(len(grid)) if inj is None else np.flatnonzero(grid >= inj)
    return dict(
        pairs=pairs, after=after, nominal=nominal, t_axis=(float(lo), float(hi)),
        modes=[(rel(ts), m) for ts, m in v["modes"]],
        mstk=[(rel(ts), c, e, tau, err) for ts, c, e, tau, err in v["mstk"]],
        msgs=[(rel(ts), s) for ts, s in v["msgs"]],
        errs=[(rel(ts), s, c) for ts, s, c in v["errs"]],
        others_modes=[[m for _ts, m in x["modes"]] for k, x in enumerate(tr) if k != victim],
        others_mstk=[[e for _ts, _c, e, *_ in x["mstk"]] for k, x in enumerate(tr) if k != victim],
        victim_height=(float(height[vi, victim].min()), float(height[vi, victim].max())) if vi.size else None,
        victim_start_height=float(height[vi[0], victim]) if vi.size else None,
        victim_flying_at_end=bool(flying[-1, victim]),
        gps_minus_boot_s=[x["gps_minus_boot_s"] for x in tr],
        # each vehicle's switch to AUTO (the start) on the common axis, s after the first one's
        auto_s=_auto_spread([next((ts + x["gps_minus_boot_s"] for ts, m in x["modes"] if m == "AUTO"), None)
                             for x in tr]),
        # the start gate's take-off (its script's start event) on the common axis, s after the first one's
        gate_s=_auto_spread([next((ts + x["gps_minus_boot_s"] for ts, _c, e, *_ in x["mstk"] if e == "start"), None)
                             for x in tr]),
    )


def _auto_spread(ts):
    if any(t is None for t in ts):
        return None
    return [t - min(ts) for t in ts]


def summary(name: str, flight: Flight, res: dict, missions) -> str:
    names = [m.name for m in missions]
    lines = [f"fault {name} on {names[VICTIM]}: wall {flight.wall_s:.0f} s "
             + ", ".join(f"{k} {v:.1f} s" for k, v in flight.phases.items())]
    lines.append("  closest approach of every pair while both fly (whole flight; after the injection, s after it):")
    for (i, j), (d, _t) in sorted(res["pairs"].items()):
        a = res["after"].get((i, j))
        lines.append(f"    {names[i]}/{names[j]}: {d:.3f} m; after: " + ("-" if a is None else f"{a[0]:.3f} m at +{a[1]:.1f} s"))
    lines.append("  the nominal flight (take-off to the end of cell 0, the victim's pairs to the injection): "
                 + ", ".join(f"{names[i]}/{names[j]} {d:.3f} m at {t:.1f} s after AUTO"
                             for (i, j), (d, t) in sorted(res["nominal"].items())))
    lines.append(f"  {names[VICTIM]} modes (s after the injection): "
                 + ", ".join(f"{m} {t:+.1f}" for t, m in res["modes"] if t > -60))
    lines.append("  its time-keeping: " + ", ".join(f"{e} cell {c} {t:+.1f} s (tau {tau:.1f}, err {err:+.2f} m)"
                                                  for t, c, e, tau, err in res["mstk"]))
    lines.append("  its messages after the injection: " + "; ".join(f"{t:+.1f} {s}" for t, s in res["msgs"] if t > -1))
    lines.append(f"  its height over its pad after the injection {res['victim_start_height']:.1f} m, "
                 f"min {res['victim_height'][0]:.1f} / max {res['victim_height'][1]:.1f} m, "
                 f"flying at the end {res['victim_flying_at_end']}")
    lines.append(f"  switch to AUTO on the common axis (s after the first): {res['auto_s']}, MISSION_START "
                 f"acknowledged within {flight.start_spread_s * 1e3:.0f} ms host; the start gate's take-off "
                 f"(s after the first): {res['gate_s']}")
    lines.append(f"  the others' modes: {res['others_modes']}, time-keeping {res['others_mstk']}")
    scripts = [f"{v}: {s}" for v, s in flight.texts if s.startswith(("mavstealth", "Lua", "Scripting"))]
    lines.append("  the scripts' messages (live): " + "; ".join(scripts[:12]))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fault", choices=("gps", "battery", "link", "held-back"), required=True)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--watch", type=float, default=30.0, help="vehicle seconds flown after the injection")
    ap.add_argument("--first-instance", type=int, default=40)
    ap.add_argument("--keep", help="a directory to keep the plan and the instances' logs in")
    args = ap.parse_args(argv)
    if not os.environ.get(ENV_BINARY):
        print(f"{ENV_BINARY} is not set", file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="failures-"))
    work.mkdir(parents=True, exist_ok=True)
    missions, abort_plan = plan(work / "job")
    fault = faults(track_heading_deg(missions[0]))[args.fault]
    flight = fly(missions, abort_plan, fault, work / "sitl", args.speedup, args.watch, args.first_instance)
    res = analyse(missions, flight.logs, VICTIM, flight.injected_boot_s)
    print(summary(args.fault, flight, res, missions))
    print(f"  logs: {[str(p) for p in flight.logs]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
