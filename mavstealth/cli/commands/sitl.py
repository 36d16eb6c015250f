"""``mavstealth sitl serve``: ArduCopter SITL vehicles on loopback TCP, one per mission."""

from __future__ import annotations

import argparse
import signal
import tempfile
import threading
import time

from rich.console import Console
from rich.table import Table

from mavstealth.model.errors import MavstealthError
from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.live_view import add_live_argument, check_live_address, flight_stream, live_sink, open_live
from mavstealth.cli.options import finite_float, int_in

# what the time-keeping achieved on this SITL build (tests/bench/bench_timekeeping.py, docs/sitl.md)
TIMEKEEPING_NOTE = ("Measured on this SITL build (x5, cells 0-2, the harness's SITL GPS/EKF parameters, clocks "
                    "aligned at each script's epoch, i.e. a shared clock): relative error mean 7 mm, p95 17 mm, "
                    "99.6 % of held-segment samples within 30 mm for 2 vehicles; 3 vehicles mean 8 mm, p95 21 mm, "
                    "98.0 % (without the time-keeping: 10-11 m, 0 %). Aligned at the switch to AUTO instead, the "
                    "scripts read their epoch 1-140 ms late (SITL instances share no clock unless --shared-clock): 0.1-2 m. "
                    "With --shared-clock and --gps-epoch, on one common GPS-time axis: 3 vehicles 94.9-98.9 %, 5 vehicles "
                    "90.7-97.7 % (three flights each; the host's load decides). At x10 on a loaded "
                    "host the scripting thread can starve for seconds (tests/bench/bench_timekeeping.py names it). "
                    "The schedule's lateness budget (NavigatorDelays) is calibrated for this build.")
DEFAULT_HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot's usual SITL home (CMAC)
HOME_ALT_RANGE_M = (-1000.0, 10000.0)  # AMSL: below the Dead Sea shore to above Everest
MAX_DURATION_S = 30 * 86400.0  # a finite bound: nan and inf never stopped
MAX_SPEEDUP = 1000.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sitl", help=COMMANDS["sitl"],
                       description="ArduCopter software-in-the-loop vehicles (the binary named by "
                       "$MAVSTEALTH_ARDUCOPTER_SITL).")
    sitlsub = p.add_subparsers(dest="sitl_command", metavar="SITL_COMMAND")
    s = sitlsub.add_parser(
        "serve", help="start N ArduCopter SITL instances (TCP 5760 + 10 N, loopback)",
        description="Start ArduCopter SITL instances one at a time, each in its own working directory, "
        "with the mission's sysid (MAV_SYSID), its pad as home and the parameters the missions need "
        "(ATC_ANGLE_MAX, WP_SPD, WP_SPD_UP, WP_SPD_DN). Instance N serves MAVLink on "
        "tcp:127.0.0.1:5760+10N: upload with `mavstealth upload DIR --endpoint "
        "'tcp:127.0.0.1:{5760+10*i}'`. Stops every instance by PID on Ctrl-C or SIGTERM.")
    s.add_argument("--count", type=int, help="number of instances (default: one per mission, else 1)")
    s.add_argument("--missions", metavar="DIR",
                   help="plan output directory or missions folder: instance N gets the N-th mission's "
                   "sysid and pad, and every instance the parameters all missions need")
    s.add_argument("--speedup", type=finite_float(0.0, MAX_SPEEDUP, low_open=True), default=1.0,
                   help="SITL speed-up (default 1; 5-10 on 2 cores)")
    s.add_argument("--workdir", metavar="DIR", help="parent of the instances' working directories "
                   "(inst<N>/: sitl.log, eeprom.bin, logs/*.BIN; default: a new temporary directory)")
    s.add_argument("--binary", metavar="PATH", help="SITL binary (default $MAVSTEALTH_ARDUCOPTER_SITL)")
    s.add_argument("--home", metavar="LAT,LON,ALT", help="home of instances without a mission, degrees "
                   "and metres AMSL (default ArduPilot's CMAC)")
    s.add_argument("--sysid-base", type=int_in(1, 255), default=1, help="sysid of the first instance without a mission")
    s.add_argument("--instance-base", type=int_in(0, 99), default=0, metavar="N",
                   help="instance number of the first vehicle (default 0): vehicle k is instance N + k and "
                   "serves MAVLink on tcp:127.0.0.1:5760+10(N+k), so fleets can run side by side; upload "
                   "with --endpoint 'tcp:127.0.0.1:{5760+10*(N+i)}' (N written out)")
    s.add_argument("--timekeeping", action="store_true",
                   help="give every instance the onboard time-keeping Lua script of its mission (scripts/, "
                   "SCR_ENABLE 1): the held segments are flown in GUIDED on the fleet's shared schedule "
                   "(docs/sitl.md, Time-keeping); needs --missions")
    s.add_argument("--gps-epoch", action="store_true",
                   help="with --timekeeping: the scripts start their schedule at a common GPS time (the next "
                   "whole 2 s GPS boundary at least 1 s after AUTO) instead of each at its own switch to AUTO; "
                   "without --shared-clock the SITL instances' GPS clocks are not one, so this is for comparison")
    s.add_argument("--shared-clock", action="store_true",
                   help="one clock for the fleet: every instance gets the same --start-time (GPS time = it + "
                   "simulated time) and the instances' simulated times are kept aligned while they run "
                   "(TIMESYNC on TCP 5762+10N, SIM_SPEEDUP; sim.sitl.clock, docs/sitl.md)")
    s.add_argument("--duration", type=finite_float(0.0, MAX_DURATION_S, low_open=True), default=None,
                   help="stop after this many wall seconds")
    add_live_argument(s, "with --missions (a plan directory gives the formation error), read from every "
                      "instance's SERIAL2 (TCP 5763 + 10 N) while a ground station flies them on SERIAL0: ")
    s.set_defaults(func=run_serve)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _parse_home(text: str | None) -> tuple[float, float, float]:
    if text is None:
        return DEFAULT_HOME
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise MavstealthError(f"--home {text[:80]!r}: must be LAT,LON,ALT in degrees and metres") from None
    lo, hi = HOME_ALT_RANGE_M
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and lo <= alt <= hi):  # nan fails every comparison
        raise MavstealthError(f"--home {text[:80]!r}: latitude must be in [-90, 90], longitude in [-180, 180], "
                              f"altitude in [{lo:g}, {hi:g}] m")
    return (lat, lon, alt)


def run_serve(args: argparse.Namespace) -> int:
    binary, vehicles, params, scripts, tk_notes, missions = _serve_inputs(args)
    live = open_live(args.live)
    try:
        return _serve(args, binary, vehicles, params, scripts, tk_notes, missions, live)
    finally:
        if live is not None:
            live.close()


def _serve(args, binary, vehicles, params, scripts, tk_notes, missions, live) -> int:
    from sim.sitl.harness import SitlFleet
    from sim.sitl.telemetry import FleetTelemetry

    workdir = args.workdir or tempfile.mkdtemp(prefix="mavstealth-sitl-")
    console = Console()
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    t0 = time.monotonic()
    shared = getattr(args, "shared_clock", False)
    try:
        from contextlib import nullcontext

        from sim.sitl.clock import FleetClock, shared_start_time_unix_s

        start_s = shared_start_time_unix_s() if shared else None
        fleet = SitlFleet(vehicles, workdir, binary=binary, speedup=args.speedup, params=params,
                           scripts=scripts, start_time_unix_s=start_s)
        with fleet, (FleetClock([v.instance for v in vehicles], args.speedup, start_time_unix_s=start_s)
                     if shared else nullcontext()) as clock:
            _print_fleet(console, fleet, vehicles, args, workdir, params, scripts, tk_notes)
            if clock is not None:
                aligned = clock.wait_aligned(0.02, timeout_s=120.0)
                console.print(f"  shared clock: --start-time {start_s} on every instance; simulated times within "
                              f"{1e3 * aligned.spread_s:.1f} ms of each other, kept so while they run")
            telemetry = None
            if live is not None:
                stream = flight_stream(missions, args.missions)
                live.advertise(stream.topics())
                telemetry = FleetTelemetry(vehicles, live_sink(stream, live))
                telemetry.start()
            try:
                status = _watch(console, fleet, stop, None if args.duration is None else t0 + args.duration)
            finally:
                if telemetry is not None:
                    telemetry.stop()
                    _print_live(console, telemetry, stream, live)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    console.print(f"stopped {len(vehicles)} instance(s) after {time.monotonic() - t0:.1f} s; logs in {workdir}")
    return status


def _serve_inputs(args: argparse.Namespace):
    """``(binary, vehicles, params, scripts or None, time-keeping notes)`` of the options, checked first."""
    from sim.sitl.harness import find_binary, vehicles_for_count, vehicles_for_missions
    from sim.sitl.params import mission_params

    if args.count is not None and not 1 <= args.count <= 255:
        raise MavstealthError(f"--count {args.count}: must be >= 1 and <= 255")
    if not args.speedup > 0:
        raise MavstealthError(f"--speedup {args.speedup}: must be > 0")
    home = _parse_home(args.home)  # every option before the binary is looked for
    if args.count is not None and args.instance_base + args.count - 1 > 99:
        raise MavstealthError(f"--instance-base {args.instance_base} with --count {args.count}: instance numbers "
                              "beyond 99 (TCP 5760 + 10 N must stay below 6760)")
    if not args.missions and (args.count or 1) + args.sysid_base - 1 > 255:
        raise MavstealthError(f"--sysid-base {args.sysid_base} with --count {args.count or 1}: sysids beyond 255")
    if getattr(args, "live", None) is not None and not args.missions:
        raise MavstealthError("--live needs --missions DIR (the vehicles of the formation)")
    check_live_address(getattr(args, "live", None))
    binary = find_binary(args.binary)  # before any work: a clear error when it is missing
    params = ()
    scripts = None
    missions = ()
    tk_notes: set[str] = set()
    if args.timekeeping and not args.missions:
        raise MavstealthError("--timekeeping needs --missions (the script is generated from each mission)")
    if getattr(args, "gps_epoch", False) and not args.timekeeping:
        raise MavstealthError("--gps-epoch needs --timekeeping (it sets the scripts' epoch)")
    if args.missions:
        from mavstealth.io.mission_files import read_mission_dir

        missions = read_mission_dir(args.missions)
        if args.count is not None:
            if args.count > len(missions):
                raise MavstealthError(f"--count {args.count}: {args.missions} has only {len(missions)} missions")
            missions = missions[:args.count]
        vehicles = vehicles_for_missions(missions, first_instance=args.instance_base)
        params = mission_params(missions)
        if args.timekeeping:
            from sim.sitl.harness import GPS_TIMING_PARAMS

            scripts, tk_notes = _timekeeping_scripts(missions, vehicles, getattr(args, "gps_epoch", False),
                                                     _abort_plan_of(args.missions))
            params = tuple(params) + GPS_TIMING_PARAMS
    else:
        vehicles = vehicles_for_count(args.count or 1, home, args.sysid_base, first_instance=args.instance_base)
    return binary, vehicles, params, scripts, tk_notes, missions


def _abort_plan_of(missions_dir):
    """The abort plan next to the missions (``missions/abort.json``), or None when there is none."""
    from pathlib import Path

    from mavstealth.io.abort_files import ABORT_FILE_NAME, read_abort_plan

    p = Path(missions_dir)
    for candidate in (p / ABORT_FILE_NAME, p / "missions" / ABORT_FILE_NAME):
        if candidate.is_file():
            return read_abort_plan(candidate)
    return None


def _timekeeping_scripts(missions, vehicles, gps_epoch: bool = False, abort_plan=None) -> tuple[dict, set[str]]:
    """Per instance, its time-keeping script (with its abort bound and escape when the missions have
    an abort plan); and the notes on segments the script's clock cannot reach."""
    from mavstealth.io.timekeeping_files import MAX_TIME_US, SCRIPT_NAME, escape_spec, lua_script
    from mavstealth.missions.timekeeping import GpsEpoch, TimekeepingError, track_table

    scripts = {}
    tk_notes: set[str] = set()
    for m, v in zip(missions, vehicles):
        try:
            table = track_table(m)
        except TimekeepingError as exc:
            raise MavstealthError(f"--timekeeping: {exc}") from None
        fits = sum(1 for t in table.tracks if t.t_exit_s * 1e6 <= MAX_TIME_US)
        if fits < len(table.tracks):  # the script's clock is 32-bit microseconds
            table = track_table(m, cells=fits)
            tk_notes.add(f"time-keeping for the first {fits} held segments only: the script's 32-bit "
                         f"millisecond clock ends {MAX_TIME_US * 1e-6:.0f} s after the start")
        escape = escape_spec(abort_plan, m.uav) if abort_plan is not None and m.uav < abort_plan.uav_count else None
        scripts[v.instance] = {SCRIPT_NAME: lua_script(table, gps_epoch=GpsEpoch() if gps_epoch else None,
                                                       escape=escape)}
    return scripts, tk_notes


def _print_fleet(console, fleet, vehicles, args, workdir, params, scripts, tk_notes) -> None:
    """The running instances' table, their parameters and the time-keeping notes."""
    table = Table(title=f"{len(vehicles)} ArduCopter SITL instance(s), speedup {args.speedup:g}, in {workdir}")
    for col in ("vehicle", "sysid", "endpoint (GCS side)", "home (pad)", "pid", "boot s"):
        table.add_column(col, overflow="fold")
    for sp in fleet.running:
        v = sp.vehicle
        table.add_row(v.label, str(v.sysid), v.endpoint, f"{v.home[0]:.7f}, {v.home[1]:.7f}", str(sp.pid), f"{sp.boot_s:.1f}")
    console.print(table)
    for p in params:
        console.print(f"  {p.name} = {p.value:g}  ({p.reason})")
    if scripts:
        from mavstealth.io.timekeeping_files import SCRIPT_NAME

        console.print(f"  time-keeping: scripts/{SCRIPT_NAME} in every instance (SCR_ENABLE 1). "
                      + TIMEKEEPING_NOTE)
        for note in sorted(tk_notes):
            console.print(f"  {note}")
    console.print("Ctrl-C to stop.")


def _print_live(console, telemetry, stream, live) -> None:
    """What the live view read and served, and any vehicle whose telemetry port failed."""
    frames = ", ".join(f"{name} {n}" for name, n in telemetry.frames.items())
    console.print(f"live: frames read (SERIAL2) {frames}; {live.published} messages served "
                  f"({stream.fixes} fixes, {stream.scenes} formation updates, {stream.alerts} alerts)")
    for name, error in telemetry.errors.items():
        console.print(f"[red]live: {name}: {error}[/red]")


def _watch(console, fleet, stop: threading.Event, deadline: float | None) -> int:
    """Wait for ``stop``, the ``deadline`` (monotonic s) or an instance's exit; 1 if one died, else 0."""
    while not stop.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            break
        dead = [sp for sp in fleet.running if sp.process.poll() is not None]
        if dead:
            for sp in dead:
                console.print(f"[red]{sp.vehicle.label} (pid {sp.pid}) exited with status "
                              f"{sp.process.returncode}[/red]; last lines of its log:\n{sp.log_tail()}")
            return 1
        stop.wait(0.5)
    return 0
