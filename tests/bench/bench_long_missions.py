"""Benchmark: the fine grid (2.5 km cells) of the shipped scenario, planned, built within the item
budget, flown in the built-in sim take-off to landing, and its first cells on ArduCopter SITL.

    python tests/bench/bench_long_missions.py --work DIR [--sitl-cells 1] [--no-sitl] [--reuse]

The scenario is generated from missions/paper-six-radars.toml: ``cell_size_km = 2.5`` (80 x 80
cells), start and goal in the corner cells as shipped. Today's missions of that plan need 700
items per UAV, over the 650 of ArduCopter 4.8 SITL. Prints: the plan's cells, the items per UAV
(most, least), the steps of the balanced changes, the speed commands left out and the worst
arrival error, the precision budget; the sim check (pass, formation error, separation, sim time,
wall); with SITL (``$MAVSTEALTH_ARDUCOPTER_SITL``), uav-01 and uav-02's whole missions uploaded
and read back with MAVSDK, then with pymavlink, started, and flown until the exit of
``--sitl-cells`` held segments (speedup 10, instances from 80). ``--reuse``: only the SITL part,
on WORK/plan.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from paths import SHIPPED_SCENARIO  # noqa: E402


def fine_grid_toml() -> str:
    """The shipped scenario on 2.5 km cells (start and goal in the corner cells)."""
    text = Path(SHIPPED_SCENARIO).read_text(encoding="utf-8")
    for old, new in (("cell_size_km = 5.0", "cell_size_km = 2.5"), ("x_km = 2.5\ny_km = 2.5", "x_km = 1.25\ny_km = 1.25"),
                     ("x_km = 197.5\ny_km = 197.5", "x_km = 198.75\ny_km = 198.75"),
                     ('name = "paper-six-radars"', 'name = "paper-six-radars-fine"')):
        if old not in text:
            raise SystemExit(f"{SHIPPED_SCENARIO}: '{old}' not found: update fine_grid_toml")
        text = text.replace(old, new)
    return text


def _reported(mission, seq: int) -> int:
    """MISSION_ITEM_REACHED's seq for waypoint ``seq`` on ArduCopter (tests/sitl/test_sitl_long_missions.py)."""
    from mavstealth.model.mission_item import MavCmd

    nxt = mission.items[seq + 1] if seq + 1 < len(mission.items) else None
    return seq + 1 if nxt is not None and nxt.command == MavCmd.DO_CHANGE_SPEED else seq


def fly_sitl(missions, workdir: Path, cells: int, speedup: float = 10.0, wall_s: float = 120.0) -> dict:
    from pymavlink import mavutil

    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions
    from sim.sitl.params import mission_params

    t0 = time.monotonic()
    with SitlFleet(vehicles_for_missions(missions, free_first_instance(len(missions), 80)), workdir, speedup=speedup,
                   params=mission_params(missions)) as sitl:
        pattern = "tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port
        from mavstealth.mavlink.upload import Backend

        t_sdk = time.monotonic()
        sdk = upload_fleet(missions, Fleet.from_pattern(pattern, missions), UploadOptions(backend=Backend.MAVSDK))
        mavsdk = {"verified": [r.verified for r in sdk.results], "errors": [r.error for r in sdk.results],
                  "s": round(time.monotonic() - t_sdk, 1)}
        t_up = time.monotonic()
        report = upload_fleet(missions, Fleet.from_pattern(pattern, missions), UploadOptions(start=True))
        t_up = time.monotonic() - t_up
        out = {"items": [len(m.items) for m in missions], "verified": [r.verified for r in report.results],
               "started": [r.started for r in report.results], "errors": [r.error for r in report.results],
               "upload_and_start_s": t_up, "mavsdk_upload": mavsdk}
        if not report.ok:
            return out
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
        reached: list[list[int]] = [[] for _ in conns]
        goal = [_reported(m, m.segments[cells - 1].exit_seq) for m in missions]
        t_fly = time.monotonic()
        try:
            while time.monotonic() < t_fly + wall_s and not all(r and r[-1] >= g for r, g in zip(reached, goal)):
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(type="MISSION_ITEM_REACHED", blocking=False)):
                        if not reached[k] or reached[k][-1] != msg.seq:
                            reached[k].append(msg.seq)
                time.sleep(0.05)
        finally:
            for c in conns:
                c.close()
        out["fly_wall_s"] = time.monotonic() - t_fly
        out["cells_flown"] = [sum(1 for s in m.segments if _reported(m, s.entry_seq) in r and _reported(m, s.exit_seq) in r)
                              for m, r in zip(missions, reached)]
        out["in_order"] = [r == sorted(r) for r in reached]
    out["wall_s"] = time.monotonic() - t0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="working directory (scenario, plan dir, SITL runs)")
    ap.add_argument("--sitl-cells", type=int, default=1, help="held segments to fly on SITL (default 1)")
    ap.add_argument("--no-sitl", action="store_true")
    ap.add_argument("--reuse", action="store_true", help="keep WORK/plan if it is there (no plan, no check)")
    args = ap.parse_args(argv)
    from mavstealth.cli.main import main as cli
    from mavstealth.io.mission_files import read_mission_dir

    args.work.mkdir(parents=True, exist_ok=True)
    scen = args.work / "fine.toml"
    scen.write_text(fine_grid_toml(), encoding="utf-8")
    out = args.work / "plan"
    if args.reuse and (out / "missions" / "index.json").is_file():
        missions = read_mission_dir(out / "missions")[:2]
        print(f"SITL: {fly_sitl(missions, args.work / 'sitl', args.sitl_cells)}")
        return 0
    t = time.perf_counter()
    rc = cli(["plan", str(scen), "--out", str(out), "--no-png"])
    plan_s = time.perf_counter() - t
    if rc != 0:
        print(f"plan: exit {rc}")
        return 1
    summary = json.loads((out / "missions" / "index.json").read_text())["summary"]
    plan = json.loads((out / "plan.json").read_text())
    t = time.perf_counter()
    rc_check = cli(["check", str(out), "--no-png"])
    check_s = time.perf_counter() - t
    check = json.loads((out / "check.json").read_text())
    print("\n== fine grid (2.5 km cells), item budget 650 ==")
    print(f"plan + missions: {plan_s:.0f} s wall; {len(plan['cells'])} cells; items per UAV {max(summary['item_counts'])} "
          f"most, {min(summary['item_counts'])} least; speed commands left out {summary['speed_items_left_out']} "
          f"(bound {summary['speed_merge_m']} m, worst {summary['speed_merge_worst_m']:.4f} m); "
          f"precision {1e3 * summary['encoding_error_rel_m']:.1f} mm rel + tracking, tolerance {1e3 * summary['tolerance_m']:.1f} mm")
    print(f"sim check: exit {rc_check}, passed {check['passed']}, completed {check['completed']}, "
          f"{check['t_end_s'] / 3600:.2f} h simulated in {check['wall_s']:.1f} s ({check_s:.0f} s with loading), "
          f"max formation error {1e3 * check['max_formation_error_m']:.2f} mm (tolerance {1e3 * check['tolerance_m']:.1f}), "
          f"min separation {check['min_separation_m']:.3f} m (required {check['required_separation_m']:g}), "
          f"cells {len(check['cells'])}")
    if not args.no_sitl and os.environ.get("MAVSTEALTH_ARDUCOPTER_SITL"):
        missions = read_mission_dir(out / "missions")[:2]
        r = fly_sitl(missions, args.work / "sitl", args.sitl_cells)
        print(f"SITL: {r}")
    elif not args.no_sitl:
        print("SITL: skipped ($MAVSTEALTH_ARDUCOPTER_SITL is not set)")
    return 0 if rc_check == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
