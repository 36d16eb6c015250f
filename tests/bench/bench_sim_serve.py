"""Benchmark of ``mavstealth sim serve``: CPU of the server, achieved time factor, upload rate.

Run by hand: ``python tests/bench/bench_sim_serve.py`` (ports 20800-20899, loopback only;
``--help`` for the knobs: base port, vehicles, seconds measured, waypoints, time factors, upload sizes).

1. CPU of the serving process (one ``mavstealth sim serve`` subprocess, measured from
   /proc/PID/stat) for 31 vehicles, each heard by a pymavlink ground station: idle on the
   ground, and flying a 20-waypoint mission at time factors 1, 10 and 50, with the sim time the
   server achieved per wall second.
2. Upload of one mission of N items to one vehicle over loopback with a pymavlink client that
   sends each item as soon as it is requested: items per second (the vehicle's side of the
   protocol plus two loopback hops per item).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MAVLINK20", "1")

from mavstealth.model.mission_item import Autopilot, MavCmd, Mission, MissionItem  # noqa: E402
from sim_serve_helpers import HOME, Client  # noqa: E402

BASE_PORT = 20800
N_VEHICLES = 31
WAYPOINTS = 20
MEASURE_S = 5.0
TIME_FACTORS = (1.0, 10.0, 50.0)
UPLOAD_ITEMS = (10, 100, 1000)
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def long_mission(i: int, waypoints: int = WAYPOINTS) -> Mission:
    """Take-off, 10 m/s, ``waypoints`` legs of ~110 m in a lane per vehicle, land."""
    lat0, lon0 = round(HOME[0] * 1e7), round(HOME[1] * 1e7) + 300 * i
    items = [MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, x=lat0, y=lon0, z=30.0),
             MissionItem(seq=1, command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1, param2=10.0, param3=-1)]
    for k in range(waypoints):
        items.append(MissionItem(seq=len(items), command=MavCmd.NAV_WAYPOINT, param2=1.0,
                                 x=lat0 + 10_000 * (k + 1), y=lon0 + (k % 2) * 5000, z=30.0))
    items.append(MissionItem(seq=len(items), command=MavCmd.NAV_LAND, x=items[-1].x, y=items[-1].y, z=0.0))
    return Mission(uav=i, sysid=i + 1, autopilot=Autopilot.PX4, items=tuple(items),
                   home_lat_deg=HOME[0], home_lon_deg=HOME[1] + 300e-7 * i, home_alt_m=HOME[2])


def serve(tmp: Path, time_factor: float, missions_dir: Path | None, *, base_port: int = BASE_PORT,
          vehicles: int = N_VEHICLES) -> subprocess.Popen:
    args = [sys.executable, "-m", "mavstealth", "sim", "serve", "--base-port", str(base_port),
            "--time-factor", str(time_factor), "--autopilot", "px4"]
    args += ["--missions", str(missions_dir)] if missions_dir else ["--count", str(vehicles)]
    env = dict(os.environ, COLUMNS="200")
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)


def measure(proc, clients, fly: bool, seconds: float = MEASURE_S) -> tuple[float, float, int]:
    """(CPU fraction of one core, wall seconds measured, MISSION_ITEM_REACHED seen)."""
    for i, c in enumerate(clients):
        assert c.wait_heartbeat(i + 1, 20.0), f"vehicle {i + 1} silent"
    if fly:
        for i, c in enumerate(clients):
            c.command(i + 1, 400, 1)
            c.command(i + 1, 176, 1, 4, 4)
    time.sleep(0.5)
    t0, c0 = time.monotonic(), cpu_s(proc.pid)
    next_hb = t0
    reached = 0
    while time.monotonic() - t0 < seconds:
        for c in clients:
            while (m := c.conn.recv_match(blocking=False)) is not None:
                reached += m.get_type() == "MISSION_ITEM_REACHED"
        if time.monotonic() >= next_hb:
            for c in clients:
                c.mav.heartbeat_send(6, 8, 0, 0, 0)
            next_hb += 1.0
        time.sleep(0.02)
    wall = time.monotonic() - t0
    cpu = (cpu_s(proc.pid) - c0) / wall
    return cpu, wall, reached


def upload_rate(n_items: int, *, base_port: int = BASE_PORT) -> float:
    from sim.mavlink.serve import FleetOptions, build_server

    server = build_server(FleetOptions(count=1, base_port=base_port + 60, home=HOME), fly=False)
    items = tuple(MissionItem(seq=k, command=MavCmd.NAV_WAYPOINT, current=int(k == 0), param2=1.0,
                              x=round(HOME[0] * 1e7) + 100 * k, y=round(HOME[1] * 1e7), z=30.0)
                  for k in range(n_items))
    with server:
        c = Client(base_port + 60)
        c.wait_heartbeat(1)
        t0 = time.perf_counter()
        ack = c.upload(1, items)
        dt = time.perf_counter() - t0
        assert ack is not None and ack.type == 0
        assert server.vehicles[0].missions.mission == items
        c.close()
    return n_items / dt


def main(argv: list[str] | None = None) -> None:
    import tempfile

    from mavstealth.io.mission_files import write_mission_dir

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base-port", type=int, default=BASE_PORT,
                    help=f"first UDP port of the served vehicles; the upload case uses base + 60 (default {BASE_PORT})")
    ap.add_argument("--vehicles", type=int, default=N_VEHICLES, help=f"served vehicles (default {N_VEHICLES})")
    ap.add_argument("--seconds", type=float, default=MEASURE_S,
                    help=f"wall seconds each CPU case is measured over (default {MEASURE_S:g})")
    ap.add_argument("--waypoints", type=int, default=WAYPOINTS,
                    help=f"waypoints of each vehicle's mission (default {WAYPOINTS})")
    ap.add_argument("--time-factors", type=float, nargs="+", default=list(TIME_FACTORS), metavar="X",
                    help=f"time factors of the flying cases (default {' '.join(f'{x:g}' for x in TIME_FACTORS)})")
    ap.add_argument("--upload-items", type=int, nargs="+", default=list(UPLOAD_ITEMS), metavar="N",
                    help=f"mission sizes of the upload case (default {' '.join(map(str, UPLOAD_ITEMS))})")
    args = ap.parse_args(argv)

    console = Console()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_mission_dir(tmp, [long_mission(i, args.waypoints) for i in range(args.vehicles)])
        cases = [("idle, on the ground", 1.0, None, False)]
        cases += [(f"flying, time factor {x:g}", x, tmp, True) for x in args.time_factors]
        for label, factor, mdir, fly in cases:
            proc = serve(tmp, factor, mdir, base_port=args.base_port, vehicles=args.vehicles)
            try:
                clients = [Client(args.base_port + i) for i in range(args.vehicles)]
                cpu, wall, reached = measure(proc, clients, fly, args.seconds)
                for c in clients:
                    c.close()
            finally:
                proc.terminate()
                out, _ = proc.communicate(timeout=20)
            m = re.search(r"\(x([0-9.]+)\)", out)
            rows.append((label, f"{cpu * 100:.1f} %", m.group(1) if m else "?", str(reached), f"{wall:.1f} s"))
    table = Table(title=f"mavstealth sim serve: {args.vehicles} vehicles, 4 Hz position, 1 Hz heartbeat, one GCS each")
    for col in ("case", "server CPU (one core)", "achieved time factor", "items reached", "measured over"):
        table.add_column(col)
    for r in rows:
        table.add_row(*r)
    console.print(table)

    table = Table(title="upload to one served vehicle (pymavlink client, loopback)")
    for col in ("items", "items/s", "time"):
        table.add_column(col)
    for n in args.upload_items:
        rate = upload_rate(n, base_port=args.base_port)
        table.add_row(str(n), f"{rate:.0f}", f"{n / rate * 1000:.0f} ms")
    console.print(table)


if __name__ == "__main__":
    main()
