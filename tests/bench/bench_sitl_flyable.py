"""Benchmark: the flyable scenario's missions flown on ArduCopter SITL from take-off to landing,
with the geofence and the swarm's failsafes on. Run by hand:

    MAVSTEALTH_ARDUCOPTER_SITL=../shared/ardupilot-sitl/arducopter \\
        python tests/bench/bench_sitl_flyable.py --missions DIR [--uavs 3] [--speedup 10]

DIR from ``mavstealth run missions/flyable-5km.toml --out DIR --no-sim``. The first ``--uavs``
missions go to freshly booted SITL instances (their parameters: ``mission_params``, the flight
limits, the fence and the failsafes), are uploaded with their fence, verified, armed and started
together (``upload_fleet(start=True, record_s=...)``), and recorded until every vehicle disarmed
after its landing. Prints per vehicle: started, landed (disarmed again), flight time (airborne,
above 0.5 m, on the vehicle's own clock: GLOBAL_POSITION_INT time_boot_ms; and armed time in
wall seconds), the highest relative altitude seen against the
fence's ceiling, any fence breach or failsafe STATUSTEXT, and the battery the SITL's own model
reports at the end (BATTERY_STATUS / SYS_STATUS remaining, when it sends one).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("MAVLINK20", "1")

from mavstealth.io.mission_files import read_mission_dir  # noqa: E402
from mavstealth.mavlink.fleet import Fleet  # noqa: E402
from mavstealth.mavlink.upload import UploadOptions, upload_fleet  # noqa: E402
from sim.sitl.harness import ENV_BINARY, SitlFleet, free_first_instance, vehicles_for_missions  # noqa: E402
from sim.sitl.params import mission_params  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", required=True)
    ap.add_argument("--uavs", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--instance", type=int, default=50)
    args = ap.parse_args()
    if not os.environ.get(ENV_BINARY):
        print(f"{ENV_BINARY} is not set", file=sys.stderr)
        return 2
    missions = read_mission_dir(args.missions)[:args.uavs]
    planned_s = max(m.metadata["endurance"]["flight_s"] for m in missions)
    frames: list = []
    with tempfile.TemporaryDirectory(prefix="flyable-sitl-") as work:
        vehicles = vehicles_for_missions(missions, free_first_instance(len(missions), args.instance))
        with SitlFleet(vehicles, Path(work), speedup=args.speedup, params=mission_params(missions)) as sitl:
            fleet = Fleet.from_pattern("tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port, missions)
            t0 = time.monotonic()
            report = upload_fleet(missions, fleet, UploadOptions(start=True, record_s=3 * planned_s / args.speedup + 60,
                                                                 record_hz=2.0, frame_sink=frames.append))
            wall = time.monotonic() - t0
    print(f"{len(missions)} vehicles, planned flight {planned_s / 60:.1f} min (longest, take-off to landing), "
          f"SITL speedup {args.speedup:g}, {wall:.0f} s wall")
    for r in report.results:
        print(f"  {r.vehicle}: verified {r.verified}, fence {r.fence_items} vertices, started {r.started}"
              + (f", error {r.error}" if r.error else ""))
    for m in missions:
        mine = [f for f in frames if f.vehicle == m.name and f.direction.value == "received"]
        beats = [(f.time_ns, f.fields.get("base_mode", 0) & 128) for f in mine if f.msg_name == "HEARTBEAT"]
        armed = [t for t, a in beats if a]
        disarmed_after = [t for t, a in beats if not a and armed and t > armed[0]]
        alts = [f.fields["relative_alt"] / 1000 for f in mine if f.msg_name == "GLOBAL_POSITION_INT"]
        texts = sorted({f.fields.get("text", "") for f in mine if f.msg_name == "STATUSTEXT"
                        and any(w in f.fields.get("text", "") for w in ("Fence Breach", "ailsafe", "Battery", "EKF failsafe"))})
        batt = [f.fields.get("battery_remaining") for f in mine if f.msg_name == "SYS_STATUS"]
        airborne = [f.fields["time_boot_ms"] for f in mine if f.msg_name == "GLOBAL_POSITION_INT"
                    and f.fields["relative_alt"] > 500]  # above 0.5 m, on the vehicle's own clock
        flown = (airborne[-1] - airborne[0]) * 1e-3 if len(airborne) > 1 else None
        wall_armed = ((disarmed_after[0] - armed[0]) * 1e-9) if armed and disarmed_after else None
        print(f"  {m.name}: landed {bool(disarmed_after)}, flight {'-' if flown is None else f'{flown / 60:.1f} min'} "
              f"(planned {m.metadata['endurance']['flight_s'] / 60:.1f}; airborne on the vehicle's clock, "
              f"armed {'-' if wall_armed is None else f'{wall_armed:.0f}'} s wall), highest {max(alts, default=0):.1f} m "
              f"(fence ceiling {m.fence.alt_max_m:g} m), battery at the end {batt[-1] if batt else '-'} %, "
              f"texts: {texts or 'none'}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
