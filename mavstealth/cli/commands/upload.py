"""``mavstealth upload DIR``: put every UAV's mission on its vehicle, verified by read-back.

The vehicles come from a fleet file (``--fleet``) or an endpoint pattern (``--endpoint``,
default ``udpout:127.0.0.1:{14550+i}``: the vehicles of ``mavstealth sim serve``).
Exit status 0 when every vehicle verified (and started, with ``--start``), 1 otherwise.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import replace
from pathlib import Path

from mavstealth.io.atomic import atomic_write_text
from mavstealth.model.errors import LinkError, MavstealthError
from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.live_view import add_live_argument, check_live_address, flight_stream, live_sink, open_live, plan_of
from mavstealth.cli.options import finite_float, int_in

DEFAULT_ENDPOINT = "udpout:127.0.0.1:{14550+i}"
_MAX_WAIT_S = 86400.0  # a finite bound on every wait: nan and inf are refused, not waited for
_seconds = finite_float(0.0, _MAX_WAIT_S, low_open=True)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "upload", help=COMMANDS["upload"],
        description="Upload every UAV's mission of a plan directory to its vehicle, all vehicles in "
                    "parallel, read each back and compare; optionally arm and start them together.")
    p.add_argument("dir", metavar="DIR", help="plan output directory (its missions/ folder) or a missions folder")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--fleet", metavar="FLEET.toml", help="fleet file: UAV -> connection, sysid, compid")
    where.add_argument("--endpoint", metavar="PATTERN", default=None,
                       help="connection per UAV, {..} evaluated with i (0-based), uav (1-based), sysid "
                            f"(default {DEFAULT_ENDPOINT}, the sim vehicles)")
    p.add_argument("--sysid", metavar="PATTERN", default="{sysid}",
                   help="with --endpoint: system id per UAV (default: the mission's sysid)")
    p.add_argument("--compid", type=int_in(0, 255), default=1, help="with --endpoint: component id (default 1)")
    p.add_argument("--sysid-from-heartbeat", action="store_true",
                   help="take each vehicle's system id from the heartbeat on its connection (one vehicle "
                        "per connection: e.g. ArduCopters that all report MAV_SYSID 1 on their own ports)")
    p.add_argument("--uav", action="append", metavar="NAME", help="upload only this UAV (repeatable), e.g. uav-03")
    p.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink",
                   help="protocol implementation (default pymavlink)")
    p.add_argument("--start", action="store_true",
                   help="after every vehicle verified: arm all, then MISSION_START to all together")
    p.add_argument("--gps-epoch", action="store_true",
                   help="with --start, for missions flown with the onboard time-keeping's GPS epoch "
                        "(`sitl serve --timekeeping --gps-epoch`): send MISSION_START so that every "
                        "vehicle's AUTO + 1 s falls at least 300 ms from a whole 2 s GPS boundary "
                        "(waits < 2 s; needs an NTP-synced host clock)")
    key = p.add_mutually_exclusive_group()
    key.add_argument("--signing-key", metavar="PASSPHRASE",
                     help="MAVLink 2 signing with SHA-256(PASSPHRASE) as the key")
    key.add_argument("--signing-key-file", metavar="FILE", help="signing key file: 32 raw bytes or 64 hex digits")
    p.add_argument("--verify", choices=["auto", "exact", "ardupilot", "none"], default="auto",
                   help="read-back comparison: auto (ArduPilot rules for ArduPilot heartbeats, else exact)")
    p.add_argument("--param-check", choices=["auto", "off"], default=None,
                   help="auto: read each ArduPilot vehicle's flight parameters (ATC_ANGLE_MAX, WP_SPD_UP, "
                        "WP_SPD_DN, ...) first and refuse a mission its limits cannot fly (default auto with "
                        "--backend pymavlink, off with mavsdk, which cannot read them)")
    p.add_argument("--set-params", action="store_true",
                   help="write the flight parameters the missions need (PARAM_SET, as `sitl serve` "
                        "derives them) before the check, verified by read-back")
    p.add_argument("--no-fence", action="store_true",
                   help="do not upload the missions' geofence (MISSION_TYPE_FENCE; uploaded and verified by default)")
    p.add_argument("--timeout", type=_seconds, default=None, metavar="S",
                   help="reply timeout (default 1.5 s; pymavlink backend, MAVSDK keeps its own)")
    p.add_argument("--item-timeout", type=_seconds, default=None, metavar="S",
                   help="per requested item during read-back (default 0.25 s; pymavlink backend)")
    p.add_argument("--retries", type=int_in(0, 1000), default=None,
                   help="resends without progress (default 5; pymavlink backend)")
    p.add_argument("--attempts", type=int_in(1, 1000), default=3, help="whole-transfer attempts per vehicle (default 3)")
    p.add_argument("--heartbeat-timeout", type=_seconds, default=5.0, metavar="S",
                   help="wait this long for each vehicle's heartbeat (default 5 s)")
    p.add_argument("--ready-timeout", type=finite_float(0.0, _MAX_WAIT_S), default=60.0, metavar="S",
                   help="with --start: wait this long for each vehicle to pass its pre-arm checks and "
                        "accept ARM, retrying refusals (default 60 s)")
    p.add_argument("--gcs-sysid", type=int_in(1, 255), default=255, help="our system id, 1-255 (default 255)")
    p.add_argument("--json", metavar="OUT", help="write the machine-readable result here")
    p.add_argument("--log", metavar="RUN.mcap", help="log every MAVLink frame and the results to this MCAP file")
    p.add_argument("--record", type=finite_float(0.0, _MAX_WAIT_S), default=0.0, metavar="S",
                   help="with --start and --log: keep recording the vehicles' telemetry (GLOBAL_POSITION_INT, "
                        "MISSION_ITEM_REACHED) into the log for S seconds after the start, or until all landed; "
                        "then `mavstealth check DIR --flown RUN.mcap`")
    p.add_argument("--abort-on-interrupt", action="store_true",
                   help="with --start: on Ctrl-C run the swarm abort (`mavstealth abort`, DIR/missions/abort.json); "
                   "without it Ctrl-C prints the exact abort command")
    p.add_argument("--record-hz", type=finite_float(0.0, 50.0, low_open=True), default=10.0, metavar="HZ",
                   help="with --record: GLOBAL_POSITION_INT rate asked of each vehicle (default 10 Hz)")
    add_live_argument(p, "with --start and --record: ")
    p.add_argument("--no-progress", action="store_true", help="no live progress display")
    p.set_defaults(func=run)


def run(args) -> int:
    missions, all_missions, fleet = _missions_and_fleet(args)
    key, timing, verify_mode = _link_settings(args)
    live = open_live(args.live)
    try:
        stream = flight_stream(missions, args.dir) if (args.record or live is not None) else None
        if live is not None:
            live.advertise(stream.topics())
        log = _open_log(args, missions, stream, live)
        options = _upload_options(args, all_missions, key, timing, verify_mode, log)
        if log is None and live is not None:  # no log: the frames feed the live view directly
            options = replace(options, frame_sink=live_sink(stream, live))
        report = _upload(args, missions, fleet, options, log)
        _print_report(args, report)
        _write_outputs(args, report, fleet, log)
    finally:
        if live is not None:
            live.close()
    return 0 if report.ok else 1


def _missions_and_fleet(args):
    """The missions to upload, all the directory's missions and the fleet, checked before any upload."""
    from mavstealth.io.atomic import check_output_file
    from mavstealth.io.mission_files import check_mission_dir, read_mission_dir
    from mavstealth.mavlink.fleet import Fleet

    if args.gps_epoch and not args.start:
        raise LinkError("--gps-epoch needs --start (it times the MISSION_START)")
    if args.record and not (args.start and (args.log or args.live is not None)):
        raise LinkError("--record needs --start and --log RUN.mcap or --live (the telemetry goes into the log "
                        "or the live view)")
    if args.live is not None and not (args.start and args.record):
        raise LinkError("--live needs --start and --record S (the links stay open for S seconds of flight)")
    check_live_address(args.live)  # a bad address before any upload
    for option, path in (("--json", args.json), ("--log", args.log)):  # before any upload
        if path is not None:
            check_output_file(path, option)
    missions = all_missions = read_mission_dir(args.dir)
    check_mission_dir(args.dir, all_missions)  # a damaged or edited directory: refused before any packet
    if args.start:
        _check_endurance(all_missions)
    if args.uav:
        names = {m.name for m in missions}
        unknown = sorted(set(args.uav) - names)
        if unknown:
            raise LinkError(f"--uav {', '.join(unknown)}: no such mission in {args.dir} "
                            f"(have {', '.join(sorted(names))})")
        missions = tuple(m for m in missions if m.name in set(args.uav))
    if args.fleet is not None:  # an empty --fleet or --endpoint is an error, not the default
        fleet = Fleet.from_file(args.fleet, missions)
    else:
        fleet = Fleet.from_pattern(DEFAULT_ENDPOINT if args.endpoint is None else args.endpoint, missions,
                                   sysid_pattern=args.sysid, compid=args.compid)
    if args.sysid_from_heartbeat:
        fleet = fleet.with_sysid_from_heartbeat()
    if args.backend == "mavsdk":
        _check_mavsdk_options(args)
        for entry in fleet.entries:
            entry.connection.mavsdk_url  # noqa: B018 (a FleetError for pymavlink-only connections, up front)
    return missions, all_missions, fleet


def _check_endurance(missions) -> None:
    """With ``--start``: refuse, before any packet, a fleet whose longest flight outlasts the battery
    the scenario states (the missions' ``metadata["endurance"]``) minus its reserve."""
    too_long = []
    for m in missions:
        e = m.metadata.get("endurance") or {}
        if e.get("usable_s") is not None and float(e["flight_s"]) > float(e["usable_s"]):
            too_long.append(f"{m.name}: the mission flies {float(e['flight_s']) / 60:.1f} min from take-off to "
                            f"landing, the battery gives {float(e['usable_s']) / 60:.1f} min before its "
                            f"{100 * float(e['reserve_fraction']):.0f} % reserve ({float(e['endurance_s']) / 60:.1f} min "
                            "of endurance)")
    if too_long:
        raise LinkError("--start refused: " + "; ".join(too_long[:3])
                        + (f"; and {len(too_long) - 3} more" if len(too_long) > 3 else ""))


# What the pymavlink backend does and the MAVSDK backend cannot: asked for with --backend mavsdk,
# each is refused before any work instead of being skipped.
_PYMAVLINK_ONLY = (
    ("set_params", "--set-params", "MAVSDK's binding writes no parameters here"),
    ("record", "--record", "MAVSDK's binding hands no MAVLink frames to the log"),
    ("sysid_from_heartbeat", "--sysid-from-heartbeat", "MAVSDK picks systems by sysid"),
    ("gps_epoch", "--gps-epoch", "MAVSDK's start cannot be held for a GPS boundary here"),
    ("signing_key", "--signing-key", "MAVSDK's binding exposes no MAVLink 2 signing"),
    ("signing_key_file", "--signing-key-file", "MAVSDK's binding exposes no MAVLink 2 signing"),
    ("timeout", "--timeout", "MAVSDK keeps its own timeouts, 0.5 s x 5"),
    ("item_timeout", "--item-timeout", "MAVSDK keeps its own timeouts, 0.5 s x 5"),
    ("retries", "--retries", "MAVSDK keeps its own retries, 0.5 s x 5"),
)


def _check_mavsdk_options(args) -> None:
    """Refuse, up front, what was asked for and only the pymavlink backend does."""
    if args.param_check == "auto":
        raise LinkError("--param-check auto is not supported with --backend mavsdk: use pymavlink (MAVSDK's "
                        "binding reads no flight parameters here)")
    for attr, option, why in _PYMAVLINK_ONLY:
        if getattr(args, attr) not in (None, False, 0, 0.0):
            raise LinkError(f"{option} is not supported with --backend mavsdk: use pymavlink ({why})")


def _link_settings(args):
    """``(signing key or None, ProtocolTiming, VerifyMode or None)`` of the options."""
    from mavstealth.mavlink.link import SigningKey
    from mavstealth.mavlink.protocol import ProtocolTiming
    from mavstealth.mavlink.verify import VerifyMode

    key = None
    if args.signing_key is not None:
        key = SigningKey.from_passphrase(args.signing_key)
    elif args.signing_key_file:
        key = SigningKey.from_file(args.signing_key_file)
    default = ProtocolTiming()
    try:
        timing = ProtocolTiming(ack_timeout_s=default.ack_timeout_s if args.timeout is None else args.timeout,
                                item_timeout_s=default.item_timeout_s if args.item_timeout is None else args.item_timeout,
                                retries=default.retries if args.retries is None else args.retries)
    except ValueError as exc:
        raise LinkError(f"timing option: {exc}") from None
    verify_mode = {"auto": None, "exact": VerifyMode.EXACT, "ardupilot": VerifyMode.ARDUPILOT,
                   "none": None}[args.verify]
    return key, timing, verify_mode


def _open_log(args, missions, stream=None, live=None):
    """The ``--log`` run log, opened with the run's metadata and missions (None without ``--log``);
    the flight's Foxglove channels (``stream``) go into it, and to ``live``, as the frames arrive."""
    if not args.log:
        return None
    from mavstealth.runlog.messages import mission_messages
    from mavstealth.runlog.writer import RunLog

    log = RunLog(args.log).open()
    log.write_run_metadata(command="upload", argv=sys.argv)
    log.write_messages(mission_messages(missions, log.now_ns()))
    if stream is not None:
        def observe(rec):
            messages = stream.on_frame(rec)
            if live is not None and messages:
                live.publish(messages)
            return messages

        log.add_frame_observer(observe)
    return log


def _write_flown_check(args, log) -> None:
    """The recorded flight's check (as ``check --flown``) on ``/flown/cells``, ``/flown/violations``,
    ``/flown/summary``, from the log written so far; a flight that cannot be checked gets a log line."""
    from mavstealth.runlog.flown import flown_from_contents
    from mavstealth.runlog.flown_track import flown_check_messages
    from mavstealth.runlog.foxglove import LogLevel
    from mavstealth.runlog.review import read_run_log
    from sim.core.flown import check_flown

    plan = plan_of(args.dir)
    if plan is None:
        log.log(LogLevel.INFO, f"flown: {args.dir} holds no plan.json: the recorded flight is not checked "
                               f"(`mavstealth check DIR --flown {args.log}`)")
        return
    log.flush()
    try:
        contents = read_run_log(args.log)
        report, _, _ = check_flown(*plan, flown_from_contents(contents, args.log),
                                   aligned=flown_from_contents(contents, args.log, clock="vehicle"))
    except (MavstealthError, KeyError, ValueError) as exc:
        log.log(LogLevel.WARNING, f"flown: the recorded flight was not checked: {exc}")
        return
    epoch_ns = int(round(report.stats["flown"]["t0_s"] * 1e9))  # the common clock is UTC or receive time
    log.write_messages(flown_check_messages(report, epoch_ns=epoch_ns, time_ns=log.now_ns()))


def _upload_options(args, all_missions, key, timing, verify_mode, log):
    """The :class:`UploadOptions` of the command line."""
    from mavstealth.mavlink.upload import Backend, ParamCheck, UploadOptions

    return UploadOptions(backend=Backend(args.backend), timing=timing,
                         heartbeat_timeout_s=args.heartbeat_timeout, attempts=args.attempts,
                         verify=args.verify != "none", verify_mode=verify_mode, start=args.start,
                         ready_timeout_s=args.ready_timeout,
                         param_check=ParamCheck(args.param_check or ("off" if args.backend == "mavsdk" else "auto")),
                         set_params=_set_params(all_missions) if args.set_params else (),
                         record_s=args.record, record_hz=args.record_hz,
                         start_epoch=_gps_epoch() if args.gps_epoch else None, fence=not args.no_fence,
                         signing_key=key, frame_sink=log.frame_sink() if log else None,
                         gcs_sysid=args.gcs_sysid)


def _gps_epoch():
    from mavstealth.missions.timekeeping import GpsEpoch

    return GpsEpoch()


def _upload(args, missions, fleet, options, log):
    """The fleet's upload report; on an exception the log is closed with its status first."""
    from rich.console import Console

    err = Console(stderr=True)
    try:
        report = _run_with_progress(missions, fleet, options, err, show=not args.no_progress)
        return _mavsdk_notes(report, options) if args.backend == "mavsdk" else report
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt) and args.start:
            _offer_abort(args, err)
        if log is not None:
            from mavstealth.runlog.writer import RunStatus
            status = RunStatus.INTERRUPTED if isinstance(exc, KeyboardInterrupt) else RunStatus.ERROR
            log.close(status, exit_code=130 if status is RunStatus.INTERRUPTED else 2, error=str(exc))
        if args.backend == "mavsdk" and isinstance(exc, Exception):
            from mavsdk.exceptions import MavsdkError

            if isinstance(exc, MavsdkError):  # e.g. BIND_ERROR: udpin: on a port in use
                raise LinkError(f"MAVSDK: {exc} ({fleet.source})") from None
        raise


def _offer_abort(args, err) -> None:
    """Ctrl-C while the fleet may be flying: the exact abort command, and with ``--abort-on-interrupt`` the abort."""
    from mavstealth.cli.abort_run import abort_command_line, run_abort

    line = abort_command_line(args.dir, endpoint=args.endpoint, fleet=args.fleet, sysid=args.sysid, compid=args.compid)
    if not getattr(args, "abort_on_interrupt", False):
        err.print("[bold yellow]interrupted: the vehicles fly on.[/bold yellow] To bring them all home:")
        err.print(line, soft_wrap=True, markup=False, highlight=False)  # one line, to copy
        return
    err.print(f"[bold yellow]interrupted: aborting the fleet[/bold yellow] ({line})")
    try:
        run_abort(Path(args.dir), fleet_file=args.fleet, endpoint=args.endpoint, sysid=args.sysid,
                  compid=args.compid, console=err)
    except Exception as exc:  # the interrupt is still reported; the command line stays valid
        err.print(f"[red]abort failed: {exc}[/red]; run: {line}")


def _mavsdk_notes(report, options):
    """What the MAVSDK backend did not do that the pymavlink backend would have, noted per vehicle."""
    import dataclasses

    def notes(r):
        extra = ["flight parameters not checked (MAVSDK backend; --backend pymavlink checks them)"]
        if options.frame_sink is not None:
            extra.append("MAVLink frames not logged (MAVSDK backend; --backend pymavlink logs them)")
        if r.verified is False:
            extra.append("previous mission not restored after the failed verify (MAVSDK backend; --backend "
                         "pymavlink restores it)")
        return tuple(n for n in extra if n not in r.notes)

    return dataclasses.replace(report, results=tuple(dataclasses.replace(r, notes=r.notes + notes(r))
                                                     for r in report.results))


def _print_report(args, report) -> None:
    """The results table, the summary line and every failure, on stdout."""
    from rich.console import Console

    out = Console()
    out.print(results_table(report))
    summary = (f"{sum(r.ok for r in report.results)}/{len(report.results)} vehicles ok in "
               f"{report.seconds:.2f} s ({args.backend})")
    if report.start_spread_s is not None:
        summary += f"; MISSION_START acknowledged within {report.start_spread_s * 1000:.0f} ms of each other"
        if report.gate_wait_s is not None:
            delays = sorted({r.arming_delay_s for r in report.results if r.arming_delay_s is not None})
            summary += (f", {report.gate_wait_s:.1f} s after the last ARM (start gate: arming delay "
                        f"{'/'.join(f'{d:g}' for d in delays)} s + guard, on each vehicle's clock)")
    out.print(summary)
    if report.brought_down:
        out.print(f"[red]brought down (LAND): {', '.join(report.brought_down)}[/red]: they had accepted "
                  "MISSION_START when the fleet could not start")
    disarmed = [r.vehicle for r in report.results if r.stood_down == "disarmed"]
    if disarmed:
        out.print(f"disarmed, not started: {', '.join(disarmed)}")
    for r in report.results:
        if r.stood_down not in (None, "disarmed", "landing"):
            out.print(f"[red]{r.vehicle}[/red]: {r.stood_down}")
    for r in report.failed:
        out.print(f"[red]{r.vehicle}[/red]: {r.error}")
        if r.restored is not None:
            out.print(f"{r.vehicle}: previous mission " + ("restored" if r.restored else "[red]NOT restored[/red]"))


def _write_outputs(args, report, fleet, log) -> None:
    """The ``--json`` report, and the upload's results and frames into the run log, which is closed."""
    import json

    if args.json:
        atomic_write_text(args.json, json.dumps(report.to_dict(), indent=1) + "\n")
    if log is not None:
        from mavstealth.runlog.messages import UploadResult, upload_messages
        from mavstealth.runlog.writer import RunStatus
        frames = log.write_queued_frames()
        if args.record and report.ok:
            _write_flown_check(args, log)
        log.write_messages(upload_messages([UploadResult(r.vehicle, r.connection, r.sysid, r.items, r.retries or 0,
                                                         r.seconds, bool(r.verified), r.ok, r.error or "")
                                            for r in report.results],
                                           target=fleet.source, backend=args.backend, seconds=report.seconds,
                                           frames=frames, time_ns=log.now_ns()))
        log.close(RunStatus.OK if report.ok else RunStatus.FAILED, exit_code=0 if report.ok else 1)


def _set_params(missions) -> tuple[tuple[str, float], ...]:
    """The fleet-wide flight parameters of ``missions`` (:func:`~mavstealth.missions.autopilot_params.mission_params`)."""
    from mavstealth.missions.autopilot_params import mission_params

    return tuple((p.name, p.value) for p in mission_params(missions))


def _run_with_progress(missions, fleet, options, console, show: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from mavstealth.mavlink.upload import upload_fleet

    if not show:
        return upload_fleet(missions, fleet, options)
    lock = threading.Lock()
    with Progress(TextColumn("{task.description:<8}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[phase]}"), TimeElapsedColumn(), console=console,
                  transient=False) as bar:
        tasks = {m.name: bar.add_task(m.name, total=len(m.items), phase="waiting") for m in missions}

        def progress(vehicle, phase, done, total):
            with lock:
                kw = {"phase": phase.value}
                if total:
                    kw.update(completed=done, total=total)
                bar.update(tasks[vehicle], **kw)

        return upload_fleet(missions, fleet, options, progress)


def results_table(report):
    """The final per-vehicle table (vehicle, endpoint, items, retries, seconds, verified, started)."""
    from rich.table import Table

    t = Table(title=f"mission upload ({report.backend})")
    for col, justify in (("vehicle", "left"), ("sysid", "right"), ("endpoint", "left"), ("items", "right"),
                         ("retries", "right"), ("seconds", "right"), ("verified", "center")):
        t.add_column(col, justify=justify, no_wrap=col != "endpoint", overflow="fold")
    if report.start_requested:
        t.add_column("started", justify="center")
    for r in report.results:
        verified = "-" if r.verified is None else ("[green]yes[/green]" if r.verified else "[red]no[/red]")
        if not r.uploaded and r.verified is None:
            verified = "[red]no[/red]"
        row = [r.vehicle, str(r.sysid), r.connection, str(r.items),
               "?" if r.retries is None else str(r.retries), f"{r.seconds:.2f}", verified]
        if report.start_requested:
            row.append("[green]yes[/green]" if r.started else "[red]no[/red]")
        t.add_row(*row)
    return t
