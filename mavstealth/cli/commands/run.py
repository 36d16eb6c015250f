"""``mavstealth run SCENARIO --out DIR``: the main job, plan -> missions -> sim check -> upload,
all logged to ``DIR/run.mcap``."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mavstealth.cli.live_view import add_live_argument, check_live_address
from mavstealth.cli.options import MAX_SIM_RATE_HZ, add_disturbance_arguments, disturbance_from_args, finite_float
from mavstealth.cli.options import add_max_items_argument
from mavstealth.cli.commands import COMMANDS


MAX_RECORD_S = 86400.0  # a finite bound on the recording: nan and inf are refused


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help=COMMANDS["run"],
        description="Plan SCENARIO (a formation per cell, ant colony path checked against Dijkstra), write one "
        "synchronized MAVLink mission per UAV (DIR/missions/), fly them all in the built-in sim and check "
        "the lambda/10 tolerance, the separation and the stealth achieved (DIR/check.json), optionally "
        "upload them (DIR/upload.json); everything is logged to DIR/run.mcap (Foxglove-ready; "
        "`mavstealth review DIR/run.mcap`). Exit status 0 when every check and upload passed, 1 when "
        "one failed, 2 on bad input, 130 when interrupted.",
    )
    p.add_argument("scenario", help="scenario TOML file (e.g. missions/paper-six-radars.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--upload", metavar="FLEET|sim",
                   help="upload the missions: 'sim' (fresh sim vehicles on loopback), a fleet TOML file, or an "
                   "endpoint pattern such as 'udpout:127.0.0.1:{14550+i}'")
    p.add_argument("--seed", type=int, help="seed of the ant colony (default: the scenario's planner.seed) and of the sim "
                   "disturbances (default 0, as in `mavstealth check`)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                   help="mission flavour (default ardupilot: item 0 is home)")
    p.add_argument("--no-sim", action="store_true", help="skip the sim check")
    add_max_items_argument(p)
    p.add_argument("--allow-precision-m", type=finite_float(0.0), metavar="M",
                   help="missions: accept int32 deg*1e7 encoding errors up to M metres (lowers the tolerance "
                   "explicitly, as `mavstealth missions --allow-precision-m`)")
    p.add_argument("--sim-rate-hz", type=float, default=50.0, help="sim rate (default 50 Hz)")
    add_disturbance_arguments(p)  # the same --disturbance, --wind, --gnss-* as `mavstealth check`
    p.add_argument("--sim-base-port", type=int, default=14550,
                   help="first UDP port of the vehicles started by --upload sim (default 14550)")
    p.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink", help="upload backend")
    p.add_argument("--start", action="store_true",
                   help="with --upload (vehicles that fly: `sim serve`, SITL, real ones): after every vehicle "
                   "verified, arm all and MISSION_START them together")
    p.add_argument("--record", type=finite_float(0.0, MAX_RECORD_S), default=0.0, metavar="S",
                   help="with --start: record the vehicles' telemetry (GLOBAL_POSITION_INT, MISSION_ITEM_REACHED, "
                   "SYSTEM_TIME) into DIR/run.mcap for S seconds after the start, or until every vehicle landed; "
                   "`mavstealth review DIR/run.mcap` then checks the flight against the plan as the sim's "
                   "(pymavlink backend)")
    add_live_argument(p, "with --start and --record: ")
    p.add_argument("--record-hz", type=finite_float(0.0, 50.0, low_open=True), default=10.0, metavar="HZ",
                   help="with --record: GLOBAL_POSITION_INT rate asked of each vehicle (default 10 Hz)")
    p.add_argument("--log-period-s", type=float, default=5.0,
                   help="formation error and separation in the log every this many sim seconds (window peaks kept), "
                   "UAV tracks every 2x, swarm scene every 6x (default 5)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt in the main thread, so the log is finished in ``finally``."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.atomic import check_output_dir
    from mavstealth.model.errors import MavstealthError, ScenarioError
    from mavstealth.runlog.foxglove import LogLevel
    from mavstealth.model.mission_item import Autopilot
    from mavstealth.cli.run_job import Progress, RichProgress, RunJob, RunOptions, check_upload_target
    from mavstealth.runlog.messages import SimLogRates
    from mavstealth.runlog.writer import RunLog, RunStatus
    from mavstealth.io.scenario_file import read_scenario

    scenario = read_scenario(args.scenario)  # every input error before any work
    for name in ("sim_rate_hz", "log_period_s"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ScenarioError(f"--{name.replace('_', '-')}", v, "must be > 0")
    if args.sim_rate_hz > MAX_SIM_RATE_HZ:  # would step for ever
        raise ScenarioError("--sim-rate-hz", args.sim_rate_hz, f"must be <= {MAX_SIM_RATE_HZ:g}")
    disturbance = disturbance_from_args(args)
    if args.seed is not None and args.seed < 0:
        raise ScenarioError("--seed", args.seed, "must be >= 0")
    if args.upload is not None and args.upload != "sim" and not Path(args.upload).is_file() and ":" not in args.upload:
        raise ScenarioError("--upload", args.upload, "must be 'sim', an existing fleet TOML file or an endpoint "
                            "pattern like 'udpout:127.0.0.1:{14550+i}'")
    _check_start_and_record(args)
    if args.upload is not None:
        check_upload_target(args.upload, scenario.swarm.uav_count, args.sim_base_port)
    if args.upload == "sim":  # was found only after planning and the sim
        check_sim_ports_free(args.sim_base_port, scenario.swarm.uav_count)
    out_dir = check_output_dir(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    options = RunOptions(out_dir=out_dir, upload=args.upload, seed=args.seed, autopilot=Autopilot(args.autopilot),
                         sim=not args.no_sim, allow_precision_m=args.allow_precision_m, max_items=args.max_items, sim_rate_hz=args.sim_rate_hz, disturbance=disturbance,
                         sim_base_port=args.sim_base_port, backend=args.backend, start=args.start,
                         record_s=args.record, record_hz=args.record_hz, live=args.live,
                         log_rates=SimLogRates(track_period_s=args.log_period_s, fix_period_s=2 * args.log_period_s,
                                               scene_period_s=6 * args.log_period_s))
    console = Console()
    err_console = Console(stderr=True)
    log_path = out_dir / "run.mcap"
    with _sigterm_as_interrupt(), RunLog(log_path) as log:
        log.write_run_metadata(command="run", argv=sys.argv, seed=args.seed, scenario=scenario,
                               scenario_path=args.scenario,
                               extra={"out": str(out_dir), "upload": args.upload or "", "sim": str(not args.no_sim)})
        progress = Progress() if args.no_progress else RichProgress(err_console)
        job = RunJob(scenario, options, log, progress)
        try:
            with progress if isinstance(progress, RichProgress) else contextlib.nullcontext():
                outcome = job.execute()
        except MavstealthError as exc:
            if not log.failed:  # (a log that cannot be written was removed: the error names it)
                log.log(LogLevel.ERROR, f"{type(exc).__name__}: {exc}")
            log.set_outcome(RunStatus.ERROR, 2)
            raise
        except KeyboardInterrupt:
            log.set_outcome(RunStatus.INTERRUPTED, 130)
            if args.start and args.upload is not None:
                _offer_abort(args, out_dir, err_console)
            raise
        code = outcome.exit_code
        log.set_outcome(RunStatus.OK if code == 0 else RunStatus.FAILED, code)
        log.log(LogLevel.INFO if code == 0 else LogLevel.WARNING, f"run finished with exit status {code}")
    print_summary(console, scenario, outcome, log_path, log)
    return code


def _offer_abort(args: argparse.Namespace, out_dir, err) -> None:
    """Ctrl-C in ``run --upload ... --start``: the vehicles may be flying: the exact abort command
    (``mavstealth abort OUT``, the missions and abort plan the run wrote), as ``upload --start``."""
    from mavstealth.cli.abort_run import abort_command_line

    fleet = args.upload if Path(args.upload).is_file() else None
    line = abort_command_line(out_dir, endpoint=None if fleet else args.upload, fleet=fleet)
    err.print("[bold yellow]interrupted: started vehicles fly on.[/bold yellow] To bring them all home:")
    err.print(line, soft_wrap=True, markup=False, highlight=False)  # one line, to copy


def _check_start_and_record(args: argparse.Namespace) -> None:
    """``--start`` and ``--record`` need an upload to vehicles that fly, and the pymavlink backend."""
    from mavstealth.model.errors import MavstealthError

    if args.start and args.upload is None:
        raise MavstealthError("--start needs --upload FLEET|PATTERN (the vehicles to start)")
    if args.start and args.upload == "sim":
        raise MavstealthError("--start with --upload sim: the vehicles started for the upload do not fly; serve "
                              "flying ones with `mavstealth sim serve` and give their endpoints to --upload")
    if args.live is not None and not args.record:
        raise MavstealthError("--live needs --start and --record S (the flight the vehicles fly, served live)")
    check_live_address(args.live)
    if args.record and not args.start:
        raise MavstealthError("--record needs --start (the telemetry of the started flight goes into the log)")
    if args.record and args.backend == "mavsdk":
        raise MavstealthError("--record is not supported with --backend mavsdk: use pymavlink (MAVSDK's binding "
                              "hands no MAVLink frames to the log)")


def check_sim_ports_free(base_port: int, count: int, host: str = "127.0.0.1") -> None:
    """Refuse ``--upload sim`` up front when one of the sim vehicles' UDP ports is taken.

    Each port is bound and released again (as the vehicles bind them, without SO_REUSEADDR); a
    port taken between this check and the upload still fails there, with the same message.
    """
    import socket

    from mavstealth.model.errors import MavstealthError

    for port in range(base_port, base_port + count):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise MavstealthError(f"--sim-base-port {base_port}: cannot bind the sim vehicles' ports "
                                  f"{base_port}..{base_port + count - 1}: udp {host}:{port}: "
                                  f"{exc.strerror or exc}") from None
        finally:
            sock.close()


def print_summary(console: Console, scenario, outcome, log_path: Path, log) -> None:
    """The closing summary: what was planned, flown and uploaded, and where the files are."""
    t = outcome.times
    table = Table(title=f"mavstealth run: {scenario.name}", show_header=False)
    table.add_column("what")
    table.add_column("result")
    for plan in (outcome.plan, outcome.baseline):
        if plan is None:
            continue
        m = plan.metrics or {}
        figures = [f"{len(plan.cells)} cells"]
        kind = m.get("planned_with", "")
        for key, label, fmt in (("length_km", "", "{:.1f} km"), ("max_pd", f"held max Pd ({kind}) ", "{:.3g}"),
                                ("mean_pd", "mean Pd ", "{:.3g}"),
                                ("cumulative_pd", "held cumulative Pd ", "{:.3g}"),
                                ("aco_gap", "colony gap ", "{:.2%}")):
            v = m.get(key)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                figures.append(label + fmt.format(v))
        suffix = f"  [{t.plan_s:.1f} s]" if plan is outcome.plan else ""
        table.add_row(f"plan ({plan.mode})", ", ".join(figures) + suffix)
    mr = outcome.mission_report
    if mr is not None:
        table.add_row("missions", f"{len(mr.missions)} UAVs, {min(mr.item_counts)}-{max(mr.item_counts)} items, leg "
                      f"spread {mr.max_leg_spread_s * 1e3:.2f} ms, min separation {mr.min_separation_decoded_m:.2f} m, "
                      f"encoding error {mr.encoding_error_rel_m * 1e3:.1f} mm  [{t.missions_s:.1f} s]")
        if any(c.is_cell_change for c in mr.changes):  # what the radars see between the held segments
            from mavstealth.cli.mission_report import change_summary

            table.add_row("formation changes", change_summary(mr, outcome.plan))
        if mr.margins is not None:  # missions.margins: how late one UAV may be before a pair closes
            table.add_row("skew/lag margins", mr.margins.worst_text())
    c = outcome.check
    if c is not None:
        d = c.to_dict(max_violations=0)
        verdict = "[green]passed[/green]" if d["passed"] else "[red]FAILED[/red]"
        table.add_row("sim check", (
            f"{verdict}: max formation error {_mm(d.get('max_formation_error_m'))} (tolerance {_mm(d['tolerance_m'])}), "
            f"min separation {_short(d.get('min_separation_m'))} m (required {_short(d['required_separation_m'])} m), "
            f"{d['violation_count']} violations; max Pd planned {_short(d.get('max_pd_planned'))}, achieved "
            f"{_short(d.get('max_pd_achieved'))}; {_short(d['t_end_s'])} s flown  [{t.sim_s:.1f} s]"))
    u = outcome.upload
    if u is not None:
        ok = sum(r.ok for r in u.results)
        verdict = "[green]ok[/green]" if u.ok else "[red]FAILED[/red]"
        table.add_row("upload", f"{verdict}: {ok}/{len(u.results)} vehicles uploaded and verified in "
                      f"{u.seconds:.2f} s" + (f"; failed: {', '.join(r.vehicle for r in u.failed)}" if u.failed else ""))
    size = log_path.stat().st_size if log_path.exists() else 0
    table.add_row("run log", f"{log_path} ({size / 1e6:.2f} MB, {log.message_count} messages, "
                  f"{log.frame_count} MAVLink frames; logging took {t.log_s:.1f} s)")
    for name, path in outcome.files.items():
        table.add_row(name, path)
    console.print(table)
    if outcome.plan is not None:  # the named figures, as every command prints them
        from mavstealth.model.figures import figures_text

        console.print(figures_text(outcome.plan))
        from mavstealth.model.figures import fallback_text

        if text := fallback_text(outcome.plan):  # formations that hurt: where and why (issue 21)
            console.print(text, markup=False, highlight=False)
        if outcome.plan.mode == "stealth":  # the Pd under the measured flight error (issue 21)
            from mavstealth.cli.mission_report import flight_error_text

            console.print(flight_error_text(outcome.plan, scenario))
    if outcome.plan is not None:  # the plan as flown (missions.schedule) once the missions are built
        from mavstealth.cli.range_table import range_table

        console.print(range_table(outcome.plan, scenario))
    console.print(f"next: mavstealth review {log_path} --plot {log_path.parent / 'plots'}")


def _mm(x) -> str:
    return "n/a" if x is None else f"{x * 1e3:.2f} mm"


def _short(x) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)
