"""``mavstealth check DIR``: fly every mission in the built-in sim and enforce the tolerance.

Reads ``DIR/plan.json`` and ``DIR/missions``, flies all UAVs together (``sim.core.checks.run_check``),
prints a per-cell table (formation error against the tolerance, separation, planned vs
achieved Pd), writes ``DIR/check.json`` and ``DIR/check.png`` and exits 1 when the formation
tolerance or the separation is violated (3 when a mission did not finish). ``--flown LOG``
checks a recorded flight instead (``sim.core.flown.check_flown``): verdicts per cell, exit 0 /
1 / 3 for pass / a measured violation / not everything measured.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import add_disturbance_arguments, disturbance_from_args, finite_float, int_at_least
from mavstealth.io.atomic import atomic_write_bytes, atomic_write_text
from mavstealth.model.errors import MissionFileError

MAX_RATE_HZ = 1000.0  # 1e9 Hz would step for ever


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help=COMMANDS["check"],
        description="Fly every mission of DIR/missions in the built-in multirotor sim (all UAVs started "
        "together), check each UAV's formation error in every held cell segment against the scenario's "
        "tolerance (lambda/10 by default), the minimum separation at every step, and the Pd achieved "
        "from the simulated positions next to the planned one. Writes DIR/check.json and DIR/check.png. "
        "Exit status: 0 pass, 1 tolerance or separation violated, 2 bad input, 3 a mission did not finish. "
        "With --flown: each cell's verdict is pass, fail or unknown with its reason (unknown: not flown within "
        "the log, or the log ends inside its window); 0 every cell measured and passed, 1 a measured violation "
        "(a cell over the tolerance, a separation below the minimum), 3 nothing failed but not everything was "
        "measured (a partial flight), 2 bad input.",
    )
    p.add_argument("dir", metavar="DIR", help="plan directory: plan.json and missions/")
    add_disturbance_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbance generator (default 0)")
    p.add_argument("--rate-hz", type=finite_float(0.0, MAX_RATE_HZ, low_open=True), default=50.0,
                   help=f"simulation rate, at most {MAX_RATE_HZ:g} Hz (default 50 Hz)")
    p.add_argument("--epoch-utc", metavar="ISO", default="2026-01-01T12:00:00+00:00",
                   help="UTC time of the start, for NAV_DELAY to a time of day (default 2026-01-01T12:00:00Z)")
    p.add_argument("--navigator", choices=("ideal", "arducopter"), default="ideal",
                   help="how the sim flies the legs: ideal (the planned timeline, default) or arducopter "
                   "(ArduCopter's S-curve waypoint navigator: slow-downs at waypoints, lean and climb limits, "
                   "take-off; docs/sim.md)")
    p.add_argument("--autopilot-param", metavar="NAME=VALUE", action="append", default=[],
                   help="an ArduCopter parameter of the arducopter navigator (WP_SPD, WP_SPD_UP, WP_SPD_DN, "
                   "WP_ACC, WP_ACC_Z, WP_ACC_CNR, WP_JERK, WP_RADIUS_M, ATC_INPUT_TC, ATC_ANGLE_MAX, PSC_JERK_D); "
                   "repeatable; others keep ArduCopter 4.8's defaults")
    p.add_argument("--flown", metavar="LOG", action="append",
                   help="check a flown log instead of flying the sim, with the same monitors, truth and report: "
                   "a run log RUN.mcap (`upload --start --log RUN.mcap --record S`), or ArduPilot SITL dataflash "
                   "logs (.BIN, repeatable, or a `sitl serve` working directory: SIM2 truth, vehicles by "
                   "MAV_SYSID, clocks aligned at the switch to AUTO). Held windows from the time-keeping's own "
                   "events (MSTK), else MISSION_ITEM_REACHED, else the track crossing the entry/exit waypoints; the "
                   "formation error on the common clock and per-vehicle aligned, per cell and pair")
    p.add_argument("--flown-hz", type=finite_float(0.0, MAX_RATE_HZ, low_open=True), default=10.0,
                   help="with --flown: the common time grid the positions are resampled onto (default 10 Hz)")
    p.add_argument("--json", metavar="PATH", help="report path (default DIR/check.json)")
    p.add_argument("--png", metavar="PATH", help="figure path (default DIR/check.png)")
    p.add_argument("--no-png", action="store_true", help="do not draw the figure")
    p.add_argument("--max-rows", type=int_at_least(0), default=80, help="cells shown in the table (default 80)")
    from mavstealth.cli import contingency_report

    contingency_report.add_arguments(p)
    p.set_defaults(func=run)


def _read_inputs(directory: Path):
    """``(plan, scenario, missions)`` of a plan directory (:func:`mavstealth.io.plan_dir.read_plan_dir`)."""
    from mavstealth.io.plan_dir import read_plan_dir

    return read_plan_dir(directory)


def _fmt_pd(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4f}"


def print_report(report, console: Console, max_rows: int = 80) -> None:
    tol_mm = 1e3 * report.tolerance_m
    table = Table(title=f"{report.scenario}: formation tolerance {tol_mm:.1f} mm, disturbance {report.disturbance}")
    for col in ("cell", "ix,iy", "window s", "entry spread ms", "max err mm", "rms mm", "steps > tol",
                "settle s", "min sep m", "Pd plan", "Pd plan@track", "Pd flown max", "Pd flown mean"):
        table.add_column(col, justify="right")
    for c in report.cells[:max_rows]:
        bad = c.max_error_m and c.max_m > report.tolerance_m
        window = "-" if c.t_open_s is None or c.t_close_s is None else f"{c.t_close_s - c.t_open_s:.0f}"
        max_txt = f"{1e3 * c.max_m:.2f}" if c.max_error_m else "-"
        table.add_row(
            str(c.cell), f"{c.ix},{c.iy}", window, f"{1e3 * c.entry_spread_s:.1f}",
            f"[red]{max_txt}[/red]" if bad else max_txt,
            f"{1e3 * c.rms_m:.2f}" if c.rms_error_m else "-", str(c.violation_steps), f"{c.settle_s:.1f}",
            f"{c.min_separation_m:.2f}" if math.isfinite(c.min_separation_m) else "-",
            _fmt_pd(c.pd_planned), _fmt_pd(c.pd_ideal_track_max), _fmt_pd(c.pd_achieved_max),
            _fmt_pd(c.pd_achieved_mean),
        )
    if len(report.cells) > max_rows:
        table.caption = f"{len(report.cells) - max_rows} more cells in the JSON report"
    console.print(table)
    d = report.to_dict(max_violations=0)
    if report.disturbance.startswith("flown: "):
        console.print(f"flown log: {report.t_end_s / 3600:.2f} h of positions resampled at {report.rate_hz:g} Hz; "
                      f"completed: {report.completed}")
        if report.stats.get("subset"):
            console.print(f"[yellow]only {', '.join(report.stats['vehicles'])} in the log[/yellow]: formation error, "
                          "separation and Pd among these vehicles alone")
    else:
        console.print(
            f"flight {report.t_end_s / 3600:.2f} h simulated at {report.rate_hz:g} Hz in {report.wall_s:.1f} s "
            f"({d['real_time_factor']:.0f}x real time); completed: {report.completed}"
        )
    console.print(
        f"max formation error {1e3 * report.max_error_m:.2f} mm (tolerance {tol_mm:.1f} mm); "
        f"min separation {report.min_separation_m:.3f} m at t = {report.min_separation_t_s:.1f} s "
        f"(UAVs {report.min_separation_pair[0] + 1} and {report.min_separation_pair[1] + 1}; required "
        f"{report.required_separation_m:g} m)"
    )
    console.print(
        f"max Pd per cell: planned {_fmt_pd(d['max_pd_planned'])}, planned formation on the flown track "
        f"{_fmt_pd(d['max_pd_ideal_track'])}, flown {_fmt_pd(d['max_pd_achieved'])} "
        f"(flown mean over the windows, averaged over cells: {_fmt_pd(d['mean_pd_achieved'])})"
    )
    if report.violations:
        console.print(f"[red]{len(report.violations)} violations[/red] (first 15):")
        for v in report.violations[:15]:
            who = f"UAV {v.uav + 1}" if v.uav >= 0 else "swarm"
            where = f"cell {v.cell}" if v.cell >= 0 else "flight"
            size = f"{1e3 * v.size_m:.1f} mm" if v.kind == "formation" else (
                f"{v.size_m:.3f} m" if math.isfinite(v.size_m) else "")
            console.print(f"  {v.kind:10s} {where:9s} {who:8s} t {v.t_start_s:9.2f}-{v.t_end_s:9.2f} s "
                          f"max {size} at {v.t_max_s:.2f} s {v.detail}")
    fl = report.stats.get("flown") if report.disturbance.startswith("flown: ") else None
    if fl:
        from mavstealth.runlog.review import _render_held, flown_section

        section, _ = flown_section(report, plan_dir="")
        _render_held(section, console, max_rows)
        tol, sep = fl["tolerance"], fl["separation"]
        verdict = {0: "PASS", 1: "FAIL", 3: "UNKNOWN"}.get(int(report.status), "FAIL")
        console.print(f"[bold]{verdict}[/bold] (exit status {int(report.status)}): formation {tol['verdict']} "
                      f"({tol['reason']}); separation {sep['verdict']} ({sep['reason']})")
        return
    fence, battery = getattr(report, "fence", None), getattr(report, "battery", None)
    if fence:
        console.print(f"fence: {fence['vertices']} vertices, ceiling {fence['alt_max_m']:g} m, highest flown "
                      f"{fence['highest_m']:.1f} m, {len(fence['breaches'])} breach(es)"
                      + "".join(f"; UAV {b['vehicle'] + 1} at {b['t_s']:.1f} s: {b['detail']}" for b in fence["breaches"][:5]))
    if battery:
        console.print(f"battery: {battery['endurance_s'] / 60:.1f} min, lowest left "
                      f"{100 * battery['min_remaining_fraction']:.0f} % (reserve {100 * battery['reserve_fraction']:.0f} %), "
                      f"{len(battery['events'])} failsafe event(s)"
                      + "".join(f"; UAV {e['vehicle'] + 1} at {e['t_s']:.0f} s: {e['kind']} ({e['detail']})"
                                for e in battery["events"][:5]))
    verdict = "PASS" if report.status == 0 else ("INCOMPLETE" if report.status == 3 else "FAIL")
    extra = ""
    if fence:
        extra += f", fence {'ok' if report.fence_ok else 'breached'}"
    if battery:
        extra += f", battery {'ok' if report.battery_ok else 'failsafe'}"
    console.print(f"[bold]{verdict}[/bold]: formation {'ok' if report.formation_ok else 'violated'}, "
                  f"separation {'ok' if report.separation_ok else 'violated'}{extra}")


def plot_report(report, formation, separation, path: Path) -> None:
    """Formation error (worst UAV) and minimum separation against time, with their limits."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t, err, _ = formation.series()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    if t.size:
        ax1.semilogy(t / 60.0, np.maximum(err, 1e-7) * 1e3, ".", ms=1.5, color="tab:blue",
                     label="worst UAV formation error (held windows)")
    ax1.axhline(report.tolerance_m * 1e3, color="tab:red", lw=1.2, label=f"tolerance {report.tolerance_m * 1e3:.1f} mm")
    ax1.set_ylabel("formation error, mm")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.set_title(f"{report.scenario}: disturbance {report.disturbance}", fontsize=9)
    if separation.block_t:
        ax2.plot(np.array(separation.block_t) / 60.0, separation.block_min, ".", ms=2, color="tab:green",
                 label="minimum separation per block")
    ax2.axhline(report.required_separation_m, color="tab:red", lw=1.2, label=f"required {report.required_separation_m:g} m")
    ax2.set_ylabel("separation, m")
    ax2.set_xlabel("time, min")
    ax2.legend(loc="upper right", fontsize=8)
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _autopilot_params(args: argparse.Namespace):
    """The navigator's ArduCopter parameters from ``--autopilot-param`` (None: ideal navigator)."""
    from sim.core.navigator import ArduCopterParams

    values = {}
    for text in args.autopilot_param:
        name, sep, value = text.partition("=")
        name = name.strip().upper()
        if not sep or name not in ArduCopterParams.NAMES:
            raise MissionFileError(f"--autopilot-param {text!r}: expected NAME=VALUE with NAME one of "
                                   f"{', '.join(ArduCopterParams.NAMES)}")
        try:
            values[name] = float(value)
        except ValueError:
            raise MissionFileError(f"--autopilot-param {text!r}: {value!r} is not a number") from None
    if args.navigator != "arducopter":
        if values:
            raise MissionFileError("--autopilot-param needs --navigator arducopter")
        return None
    try:
        return ArduCopterParams.from_autopilot(values)
    except ValueError as exc:
        raise MissionFileError(f"--autopilot-param: {exc}") from None


def _sim_params(scenario, autopilot):
    """The sim's vehicle parameters: the scenario's, with the arducopter navigator if asked."""
    if autopilot is None:
        return None  # run_check's default: VehicleParams.from_scenario
    from sim.core.navigator import Navigator
    from sim.core.params import VehicleParams

    return VehicleParams.from_scenario(scenario, navigator=Navigator.ARDUCOPTER, arducopter=autopilot)


def run(args: argparse.Namespace) -> int:
    from sim.core.checks import run_check

    directory = Path(args.dir)
    if not args.rate_hz > 0:
        raise MissionFileError(f"--rate-hz = {args.rate_hz}: must be > 0")
    disturbance = disturbance_from_args(args)  # options first: cheap, before reading the plan
    autopilot = _autopilot_params(args)
    from mavstealth.io.atomic import check_output_file

    json_path = check_output_file(args.json if args.json else directory / "check.json", "--json")
    png_path = None if args.no_png else check_output_file(args.png if args.png else directory / "check.png", "--png")
    plan, scenario, missions = _read_inputs(directory)
    try:
        epoch = dt.datetime.fromisoformat(args.epoch_utc.replace("Z", "+00:00"))
    except ValueError:
        raise MissionFileError(f"--epoch-utc = {args.epoch_utc!r}: must be an ISO 8601 time, e.g. 2026-01-01T12:00:00Z") from None
    if epoch.tzinfo is None:
        epoch = epoch.replace(tzinfo=dt.timezone.utc)
    console = Console()
    from mavstealth.model.figures import figures_text

    console.print(figures_text(plan))  # the plan's named figures, as `plan` and `run` print them
    if args.flown:
        if args.lag or args.skew or args.fail or args.abort_sweep:
            raise MissionFileError("--lag, --skew, --fail and --abort-sweep fly the sim: not with --flown")
        return _check_flown(args, plan, scenario, missions, console, json_path, png_path)
    from mavstealth.cli import contingency_report as off_nominal

    injections = off_nominal.injections_from_args(args, len(missions))
    abort = off_nominal.read_abort(directory, args.abort_sweep or any(i.kind.value == "gps" for i in injections))
    planned = max(max(m.metadata.get("arrival_s", [0.0]) or [0.0]) for m in missions)
    from sim.core.injection import actions as injected
    from sim.core.runner import Recorder

    acts = [a for inj in injections for a in injected(inj, abort, escape=not args.no_escape)]
    sweep_rec = Recorder(args.rate_hz, min(off_nominal.SWEEP_HZ, args.rate_hz))
    with Progress(TextColumn("flying {task.fields[n]} UAVs"), BarColumn(), TextColumn("{task.completed:.0f} s sim"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task("sim", total=max(planned, 1.0), n=len(missions))
        report, result = run_check(plan, scenario, missions, disturbance=disturbance, seed=args.seed,
                                   rate_hz=args.rate_hz, epoch_utc=epoch, params=_sim_params(scenario, autopilot),
                                   progress=lambda t: bar.update(task, completed=t),
                                   observe=lambda formation, recorder: [sweep_rec], actions=acts,
                                   max_time_s=planned + 900.0 if injections else None)
    print_report(report, console, args.max_rows)
    doc = report.to_dict()
    status = int(report.status)
    if injections:
        doc |= off_nominal.print_injection(console, injections, report, sweep_rec, result.extra["formation"], scenario,
                                           missions, _enu_to_geodetic(scenario), not args.no_escape, abort)
    if args.abort_sweep:
        import numpy as np

        from sim.core.contingency import FlownTrack, abort_sweep

        o = scenario.origin
        sweep = abort_sweep(FlownTrack.from_recorder(sweep_rec, (o.lat_deg, o.lon_deg, o.alt_m)), abort, end_s=planned,
                            rng=np.random.default_rng(args.seed), count=args.abort_moments)
        doc |= off_nominal.print_sweep(console, sweep)
        if not sweep.ok and status == 0:
            status = 1
    atomic_write_text(json_path, json.dumps(doc, indent=1) + "\n")
    console.print(f"wrote {json_path}")
    if png_path is not None:
        plot_report(report, result.extra["formation"], result.extra["separation"], png_path)
        console.print(f"wrote {png_path}")
    return status


def _enu_to_geodetic(scenario):
    """The sim's ENU (at the scenario origin) -> geodetic, as its executor converts."""
    import numpy as np
    import pymap3d

    o = scenario.origin

    def convert(enu_m):
        p = np.asarray(enu_m, dtype=float)
        return pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], o.lat_deg, o.lon_deg, o.alt_m)

    return convert


def _check_flown(args, plan, scenario, missions, console, json_path, png_path) -> int:
    """``--flown RUN.mcap``: the recorded flight, checked as the sim's (``sim.core.flown.check_flown``)."""
    from sim.core.flown import check_flown

    if len(args.flown) == 1 and str(args.flown[0]).endswith(".mcap"):
        from mavstealth.runlog.flown import flown_from_contents
        from mavstealth.runlog.review import read_run_log

        contents = read_run_log(args.flown[0])
        flown = flown_from_contents(contents, args.flown[0])
        aligned = flown_from_contents(contents, args.flown[0], clock="vehicle")
    else:
        aligned = None
        from mavstealth.io.dataflash import find_logs, flown_from_dataflash

        flown = flown_from_dataflash([log for p in args.flown for log in find_logs(p)], missions)
    try:
        report, formation, separation = check_flown(plan, scenario, missions, flown, sample_hz=args.flown_hz,
                                                    aligned=aligned)
    except (KeyError, ValueError) as exc:
        raise MissionFileError(f"--flown {args.flown}: {exc.args[0] if exc.args else exc}") from None
    print_report(report, console, args.max_rows)
    atomic_write_text(json_path, json.dumps(report.to_dict(), indent=1) + "\n")
    console.print(f"wrote {json_path}")
    if png_path is not None:
        plot_report(report, formation, separation, png_path)
        console.print(f"wrote {png_path}")
    return int(report.status)
