"""The swarm abort as the CLI runs it: ``mavstealth abort`` and ``upload --start``'s Ctrl-C."""

from __future__ import annotations

import shlex
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mavstealth.model.errors import LinkError, MissionFileError

DEFAULT_ENDPOINT = "udpout:127.0.0.1:{14550+i}"  # the sim vehicles (as `upload`)


def abort_command_line(directory, endpoint: str | None = None, fleet: str | None = None, sysid: str = "{sysid}",
                       compid: int = 1) -> str:
    """The exact ``mavstealth abort`` command for a plan directory and its vehicles (``upload`` prints it)."""
    q = shlex.quote
    if fleet:
        where = f" --fleet {q(str(fleet))}"
    else:
        where = f" --endpoint {q(endpoint or DEFAULT_ENDPOINT)}"
        where += "" if sysid == "{sysid}" else f" --sysid {q(sysid)}"
        where += "" if compid == 1 else f" --compid {compid}"
    return f"mavstealth abort {q(str(directory))}{where}"


def run_abort(directory: Path, *, fleet_file=None, endpoint=None, sysid: str = "{sysid}", compid: int = 1,
              hold: str = "formation", timeout_s: float = 1.0, dry_run: bool = False, console=None,
              uavs=()) -> int:
    """Stop the fleet flying ``directory``'s missions and start the swarm abort (``mavstealth abort``);
    ``uavs``: the names of a partial fleet flying alone (``--uav``; the plan's subset for them)."""
    from mavstealth.io.abort_files import read_abort_plan
    from mavstealth.io.mission_files import read_mission_dir
    from mavstealth.mavlink.abort import brake_fleet, hold_fleet, positions_of
    from mavstealth.mavlink.fleet import Fleet

    # (the missions and the upload are imported after the stop: scipy alone is 1.5 s of imports)

    missions = read_mission_dir(directory)
    plan = read_abort_plan(directory)
    if plan.uav_count != len(missions):
        raise MissionFileError(f"{directory}: abort plan for {plan.uav_count} UAVs, {len(missions)} missions")
    if uavs:
        known = [m.name for m in missions]
        unknown = [u for u in uavs if u not in known]
        if unknown:
            raise MissionFileError(f"--uav {', '.join(unknown)}: not in {directory}/missions ({known[0]}..{known[-1]})")
        idx = [known.index(u) for u in dict.fromkeys(uavs)]
        missions = [missions[i] for i in idx]
        plan = plan.subset(idx)
    if fleet_file is not None:
        fleet = Fleet.from_file(fleet_file, missions)
    else:
        fleet = Fleet.from_pattern(endpoint or DEFAULT_ENDPOINT, missions, sysid_pattern=sysid, compid=compid)
    console = console or Console()
    names = [m.name for m in missions]
    if hold == "formation":
        held = brake_fleet(fleet, names, accel_m_s2=plan.brake_accel_m_s2, plan=plan, timeout_s=timeout_s)
    else:
        held = hold_fleet(fleet, names, hold=hold, timeout_s=timeout_s)
    for h in held:
        state = f"[green]{h.mode}[/green]" if h.mode else "[red]not held[/red]"
        where = (f" at {h.position[0]:.7f}, {h.position[1]:.7f}, {h.position[2]:.1f} m" if h.position else "")
        console.print(f"{h.vehicle}: {state}{where}" + (f" ({h.error})" if h.error else ""))
    lat, lon, alt = positions_of(held)
    from mavstealth.mavlink.upload import ParamCheck, UploadOptions, upload_fleet
    from mavstealth.missions.escape import swarm_abort_missions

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
    if dry_run:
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
