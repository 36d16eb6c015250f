"""Benchmark: the sim's ArduCopter navigator model against ArduCopter SITL flights. Run by hand:

    python tests/bench/bench_navigator.py --missions PLAN_DIR --logs FLY_DIR [--logs FLY_DIR2 ...]
        [--cells 3] [--save-timings FILE.json] | --timings FILE.json

``PLAN_DIR`` is the plan that was flown (``mavstealth run ... --no-sim``), ``FLY_DIR`` a SITL
working directory with ``inst<N>/logs/*.BIN`` (``tests/bench/bench_sitl.py --workdir``, its
``fly/``; uav-01 is ``inst0``, uav-02 ``inst1``). From each dataflash log: ``MISE`` (the start
of every mission item), ``MODE`` (the switch to AUTO, the synchronized start) and ``PARM`` (the
parameters flown: WP_SPD, WP_SPD_UP, WP_ACC, WP_JERK, ATC_ANGLE_MAX, ...). The same missions are
then flown by the built-in sim with ``navigator = arducopter`` and those parameters, and with
the ideal navigator, and every timed waypoint leg and held-segment entry is compared:

* a waypoint is reached on SITL when the item after it starts, less its hold (``MISE``), and
  in the sim at its ``REACHED`` event; both from the start (SITL: the switch to AUTO);
* leg time: from leaving waypoint a (reached + hold) to reaching waypoint b; target: within
  5 % or 0.5 s (issue 12);
* held-segment entry: the entry waypoint reached; target: within 1 s over the first 3 cells.

``--save-timings`` writes what was read from the logs (small JSON), ``--timings`` reads it back
instead of the logs (reading a 80 MB log takes ~30 s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from mavstealth.io.mission_files import read_mission_dir  # noqa: E402
from sim.core.executor import EventKind  # noqa: E402
from sim.core.navigator import ArduCopterParams, Navigator  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.core.runner import run_missions  # noqa: E402

ARDUCOPTER_AUTO = 3
LEG_REL_TOL, LEG_ABS_TOL_S, ENTRY_TOL_S = 0.05, 0.5, 1.0


def read_log(path: Path) -> dict:
    """``{"mise": {seq: first start s}, "auto_s": s, "params": {name: value}}`` of one BIN log."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    mise: dict[int, float] = {}
    params: dict[str, float] = {}
    auto_s = None
    while (m := r.recv_match(type=["MISE", "MODE", "PARM"])) is not None:
        kind = m.get_type()
        if kind == "MISE":
            mise.setdefault(int(m.CNum), m.TimeUS * 1e-6)
        elif kind == "MODE" and int(m.Mode) == ARDUCOPTER_AUTO and auto_s is None:
            auto_s = m.TimeUS * 1e-6
        elif kind == "PARM":
            params[m.Name] = float(m.Value)
    return {"mise": mise, "auto_s": auto_s, "params": params}


def sitl_reached(mission, log: dict) -> dict[int, float]:
    """Seconds from AUTO at which each waypoint was reached on SITL."""
    mise, auto = log["mise"], log["auto_s"]
    out = {}
    for seq in [mission.metadata["waypoint_seqs"][0] - 1] + list(mission.metadata["waypoint_seqs"]):
        if seq + 1 in mise:
            out[seq] = mise[seq + 1] - mission.items[seq].param1 * (mission.items[seq].command == 16) - auto
    return out


def sim_reached(missions, params: VehicleParams, max_time_s: float) -> list[dict[int, float]]:
    origin = (missions[0].home_lat_deg, missions[0].home_lon_deg, missions[0].home_alt_m)
    res = run_missions(missions, params, origin, max_time_s=max_time_s)
    out = [dict() for _ in missions]
    for e in res.events:
        if e.kind is EventKind.REACHED:
            out[e.vehicle].setdefault(e.seq, e.t_s)
    return out


def compare(mission, sitl: dict[int, float], nav: dict[int, float], ideal: dict[int, float], cells: int):
    """Rows per leg and per held-segment entry; returns (leg rows, entry rows)."""
    seqs = mission.metadata["waypoint_seqs"]
    last = mission.segments[cells - 1].exit_seq if len(mission.segments) >= cells else seqs[-1]
    hold = {s: mission.items[s].param1 for s in seqs}
    legs = []
    for j in range(len(seqs) - 1):
        a, b = seqs[j], seqs[j + 1]
        if b > last:
            break
        plan = mission.metadata["arrival_s"][j + 1] - mission.metadata["departure_s"][j]

        def leg(r):
            return r[b] - (r[a] + hold[a]) if a in r and b in r else float("nan")

        legs.append((j, b, plan, leg(sitl), leg(nav), leg(ideal)))
    entries = []
    for seg in mission.segments[:cells]:
        s = seg.entry_seq
        entries.append((seg.cell, s, sitl.get(s, float("nan")), nav.get(s, float("nan")), ideal.get(s, float("nan"))))
    return legs, entries


def leg_ok(sitl_s: float, sim_s: float) -> bool:
    return abs(sim_s - sitl_s) <= max(LEG_REL_TOL * sitl_s, LEG_ABS_TOL_S)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", required=True, help="the plan directory that was flown")
    ap.add_argument("--logs", action="append", default=[], help="SITL working directory (inst<N>/logs/*.BIN)")
    ap.add_argument("--timings", action="append", default=[], help="JSON written by --save-timings, instead of --logs")
    ap.add_argument("--save-timings", help="write the timings read from the logs here")
    ap.add_argument("--cells", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=2, help="uav-01.. flown (default 2)")
    args = ap.parse_args(argv)
    missions = read_mission_dir(args.missions)[:args.vehicles]
    flights = []  # (name, [log per vehicle])
    for d in args.logs:
        logs = []
        for i in range(len(missions)):
            paths = sorted((Path(d) / f"inst{i}" / "logs").glob("*.BIN"))
            if not paths:
                raise SystemExit(f"{d}: no inst{i}/logs/*.BIN")
            print(f"reading {paths[-1]} ...", file=sys.stderr, flush=True)
            logs.append(read_log(paths[-1]))
        flights.append((d, logs))
    for f in args.timings:
        data = json.loads(Path(f).read_text())
        for name, logs in data.items():
            flights.append((name, [{"mise": {int(k): v for k, v in lg["mise"].items()}, "auto_s": lg["auto_s"],
                                    "params": lg["params"]} for lg in logs]))
    if args.save_timings:
        Path(args.save_timings).write_text(json.dumps({name: logs for name, logs in flights}, indent=1))
    if not flights:
        raise SystemExit("give --logs or --timings")
    horizon = max(m.segments[min(args.cells, len(m.segments)) - 1].t_exit_s for m in missions)
    worst_leg = worst_entry = 0.0
    n_legs = n_ok = 0
    for name, logs in flights:
        p = logs[0]["params"]
        acp = ArduCopterParams.from_autopilot(p)
        print(f"\nSITL flight {name}: " + ", ".join(f"{k} {p[k]:g}" for k in sorted(ArduCopterParams.NAMES) if k in p))
        print(f"  model: {acp}")
        nav = sim_reached(missions, VehicleParams(navigator=Navigator.ARDUCOPTER, arducopter=acp), 3.0 * horizon + 600)
        ideal = sim_reached(missions, VehicleParams(), 3.0 * horizon + 600)
        for i, (m, lg) in enumerate(zip(missions, logs)):
            sitl = sitl_reached(m, lg)
            legs, entries = compare(m, sitl, nav[i], ideal[i], args.cells)
            print(f"  {m.name}: leg times s (waypoint leg j to item b; target: sim within 5 % or 0.5 s of SITL)")
            print("      j     b    plan    SITL   arducopter  err     ideal   err   ok")
            for j, b, plan, s, n, idl in legs:
                ok = leg_ok(s, n)
                n_legs += 1
                n_ok += ok
                worst_leg = max(worst_leg, abs(n - s) if n == n and s == s else 0.0)
                print(f"    {j:3d}  {b:4d}  {plan:6.2f}  {s:6.2f}  {n:9.2f}  {n - s:+6.2f}  {idl:7.2f}  {idl - s:+6.2f}  "
                      f"{'yes' if ok else 'NO'}")
            print("    held-segment entries, s from the start (SITL: switch to AUTO; target: within 1 s)")
            print("    cell   seq    plan    SITL   arducopter  err     ideal     err")
            for (cell, s_seq, s, n, idl), seg in zip(entries, m.segments):
                worst_entry = max(worst_entry, abs(n - s) if n == n and s == s else 0.0)
                print(f"    {cell:4d}  {s_seq:4d}  {seg.t_entry_s:6.1f}  {s:6.2f}  {n:9.2f}  {n - s:+6.2f}  {idl:7.2f}  {idl - s:+7.2f}")
    print(f"\nlegs within 5 % or 0.5 s: {n_ok}/{n_legs}; worst leg error {worst_leg:.2f} s; "
          f"worst entry error {worst_entry:.2f} s (target 1 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
