"""``mavstealth abort DIR --endpoint ...``: the swarm-wide abort of a flying fleet (``mavlink.abort``).

Reads ``DIR/missions`` (the vehicles: names, sysids) and ``DIR/missions/abort.json`` (the abort
plan), stops every vehicle together (the formation brake: GUIDED targets along one common
deceleration profile; ``--hold brake|loiter``: each on its own), reads where each one holds, and uploads and
starts the abort missions (``missions.escape.swarm_abort_missions``) on all of them together.
Exit status: 0 every vehicle started its abort; 2 bad input, or a vehicle that could not be stopped,
located or started (each named: the others hold where they stopped).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mavstealth.cli.abort_run import DEFAULT_ENDPOINT, run_abort
from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.options import finite_float, int_in


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "abort", help=COMMANDS["abort"],
        description="Swarm-wide abort of the fleet flying DIR's missions: every vehicle stops now, all together "
                    "(the formation brake: GUIDED position/velocity/acceleration targets along one common deceleration "
                    "profile, as `check --abort-sweep` flies it), then climbs to its own altitude layer by altitude rank in one "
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
    p.add_argument("--hold", choices=["formation", "brake", "loiter"], default="formation",
                   help="the stop: formation (default: GUIDED targets streamed along the formation brake; a vehicle "
                   "that refuses GUIDED gets BRAKE, then LOITER), or each vehicle on its own: ArduCopter BRAKE (a "
                   "vehicle that refuses it gets LOITER) or LOITER. Braking on its own, a vehicle inside a formation "
                   "change can close on a neighbour (docs/missions.md)")
    p.add_argument("--uav", action="append", default=[], metavar="NAME",
                   help="abort only these UAVs (repeatable; a partial fleet flying alone, as `upload --uav`): the "
                   "lowest layers, by altitude rank among them, and their own pads")
    p.add_argument("--dry-run", action="store_true", help="print the abort missions from the vehicles' positions "
                   "after the hold, do not upload them (the vehicles stay in their hold mode)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_abort(Path(args.dir), fleet_file=args.fleet, endpoint=args.endpoint, sysid=args.sysid,
                     compid=args.compid, hold=args.hold, timeout_s=args.timeout_s, dry_run=args.dry_run,
                     uavs=args.uav)
