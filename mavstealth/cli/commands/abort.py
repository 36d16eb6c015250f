"""``mavstealth abort DIR --endpoint ...``: the swarm-wide abort of a flying fleet (``mavlink.abort``).

Reads ``DIR/missions`` (the vehicles: names, sysids) and ``DIR/missions/abort.json`` (the abort
plan), stops every vehicle (BRAKE, else LOITER), reads where each one holds, and uploads and
starts the abort missions (``missions.escape.swarm_abort_missions``) on all of them together.
Exit status: 0 every vehicle started its abort, 1 one did not (named), 2 bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import finite_float, int_in
from mavstealth.model.errors import LinkError, MissionFileError

DEFAULT_ENDPOINT = "udpout:127.0.0.1:{14550+i}"  # the sim vehicles (as `upload`)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "abort", help=COMMANDS["abort"],
        description="Swarm-wide abort of the fleet flying DIR's missions: every vehicle stops now (BRAKE, or "
                    "LOITER where BRAKE is refused), then climbs to its own altitude layer by altitude rank in one "
                    "synchronized leg, flies level to over its own launch pad and lands, lowest layer first "
                    "(DIR/missions/abort.json, written by `mavstealth missions`).")
    p.add_argument("dir", metavar="DIR", help="plan directory (its missions/ folder with abort.json)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--fleet", metavar="FLEET.toml", help="fleet file: UAV -> connection, sysid, compid")
    where.add_argument("--endpoint", metavar="PATTERN", default=None,
                       help=f"connection per UAV, as for `upload` (default {DEFAULT_ENDPOINT}, the sim vehicles)")
    p.add_argument("--sysid", metavar="PATTERN", default="{sysid}", help="with --endpoint: system id per UAV")
    p.add_argument("--compid", type=int_in(0, 255), default=1, help="with --endpoint: component id (default 1)")
    p.add_argument("--timeout-s", type=finite_float(0.0, 60.0, low_open=True), default=1.0,
                   help="per command and position request (default 1 s, 5 retries)")
    p.add_argument("--hold", choices=["brake", "loiter"], default="brake",
                   help="the stop sent to every vehicle at once: ArduCopter BRAKE (default; a vehicle that refuses it "
                   "gets LOITER) or LOITER (the sim's vehicles, which have no BRAKE)")
    p.add_argument("--dry-run", action="store_true", help="print the abort missions from the vehicles' positions "
                   "after the hold, do not upload them (the vehicles stay in their hold mode)")
    p.set_defaults(func=run)


def abort_command_line(directory, endpoint: str | None = None, fleet: str | None = None) -> str:
    """The exact ``mavstealth abort`` command for a plan directory and its vehicles (``upload`` prints it)."""
    import shlex

    where = f" --fleet {shlex.quote(str(fleet))}" if fleet else f" --endpoint {shlex.quote(endpoint or DEFAULT_ENDPOINT)}"
    return f"mavstealth abort {shlex.quote(str(directory))}{where}"


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.abort_files import read_abort_plan
    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.mavlink.abort import hold_fleet, positions_of
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import ParamCheck, UploadOptions, upload_fleet
    from mavstealth.missions.escape import swarm_abort_missions

    directory = Path(args.dir)
    missions = read_mission_dir(directory)
    plan = read_abort_plan(directory)
    if plan.uav_count != len(missions):
        raise MissionFileError(f"{directory}: abort plan for {plan.uav_count} UAVs, {len(missions)} missions")
    if args.fleet is not None:
        fleet = Fleet.from_file(args.fleet, missions)
    else:
        fleet = Fleet.from_pattern(args.endpoint or DEFAULT_ENDPOINT, missions, sysid_pattern=args.sysid,
                                   compid=args.compid)
    console = Console()
    names = [m.name for m in missions]
    held = hold_fleet(fleet, names, hold=args.hold, timeout_s=args.timeout_s)
    for h in held:
        state = f"[green]{h.mode}[/green]" if h.mode else "[red]not held[/red]"
        where = (f" at {h.position[0]:.7f}, {h.position[1]:.7f}, {h.position[2]:.1f} m" if h.position else "")
        console.print(f"{h.vehicle}: {state}{where}" + (f" ({h.error})" if h.error else ""))
    lat, lon, alt = positions_of(held)
    entries = {e.vehicle: e for e in fleet.entries}
    aborts = swarm_abort_missions(plan, lat, lon, alt, missions[0].autopilot,
                                  sysid_of=lambda i: entries[names[i]].sysid)
    table = Table(title="swarm abort: climb to the layer, level to the pad, land in order")
    for col in ("UAV", "layer m", "climb s", "transit s", "hold over pad s"):
        table.add_column(col, justify="right")
    for m in aborts:
        md = m.metadata
        table.add_row(m.name, f"{md['layer_m']:.1f}", f"{md['climb_s']:.1f}", f"{md['transit_s']:.1f}",
                      f"{md['hold_s']:.0f}")
    console.print(table)
    if args.dry_run:
        console.print("dry run: the vehicles hold; nothing uploaded")
        return 0
    report = upload_fleet(aborts, fleet, UploadOptions(start=True, param_check=ParamCheck.OFF, ready_timeout_s=5.0))
    bad = [r for r in report.results if not (r.ok and r.started)]
    for r in report.results:
        console.print(f"{r.vehicle}: {'abort started' if r.ok and r.started else 'FAILED: ' + str(r.error)}")
    if bad:
        raise LinkError(f"abort not started on {', '.join(r.vehicle for r in bad)}: they hold where they stopped")
    console.print(f"[bold]abort started on {len(report.results)} vehicles[/bold] in {report.seconds:.1f} s")
    return 0
