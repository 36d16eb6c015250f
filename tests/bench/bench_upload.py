"""Benchmark of ``mavstealth upload``: run by hand, prints a table.

    python tests/bench/bench_upload.py [--missions DIR] [--repeat 3] [--loss 0.3]

31 missions (those of a plan directory, e.g. ``mavstealth run missions/paper-six-radars.toml
--out DIR --no-sim``; without ``--missions`` synthetic ones) uploaded and verified to 31 sim
vehicles served by ``mavstealth sim serve`` in its own process (as in use) on loopback,
measured side by side in one run:

* pymavlink backend vs MAVSDK backend (target: ours no slower);
* 1 vehicle vs 31 in parallel (target: 31 <= 3x the time of 1);
* under 30 % loss each way (fault proxy): time and retries.

Ports 21400-21499 (vehicles) and 21900-21999 (proxies). The time is the whole
``upload_fleet`` call: links opened, first heartbeat of every vehicle, upload, read-back,
compare.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from faultproxy import FaultProxy, Faults, Route  # noqa: E402
from mavstealth.mavlink.fleet import Fleet  # noqa: E402
from mavstealth.mavlink.protocol import ProtocolTiming  # noqa: E402
from mavstealth.mavlink.upload import Backend, UploadOptions, upload_fleet  # noqa: E402
from mavstealth.model.mission_item import Autopilot  # noqa: E402
from upload_helpers import make_mission  # noqa: E402

VEH, PROXY = 21400, 21900


def load_missions(path: str | None, n: int):
    if path:
        from mavstealth.io.mission_files import read_mission_dir
        missions = read_mission_dir(path)[:n]
        return missions, f"{path} ({len(missions[0].items)} items per mission)"
    missions = [make_mission(i, 40) for i in range(n)]
    return missions, f"synthetic ({len(missions[0].items)} items per mission)"


def serve(n: int, autopilot: str, scenario: str) -> subprocess.Popen:
    """``mavstealth sim serve`` with ``n`` vehicles on VEH.. (sysid 1..n), ready to answer, with
    the scenario's vehicle limits (the upload's flight-parameter check reads them)."""
    proc = subprocess.Popen([sys.executable, "-m", "mavstealth", "sim", "serve", "--count", str(n),
                             "--base-port", str(VEH), "--autopilot", autopilot, "--scenario", scenario],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    from mavstealth.mavlink.fleet import ConnectionString
    from mavstealth.mavlink.link import Link
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        with Link(ConnectionString.parse(f"udpout:127.0.0.1:{VEH + n - 1}")) as link:
            try:
                link.channel(n, 1).wait_heartbeat(1.0)
                return proc
            except Exception:
                continue
    proc.terminate()
    raise SystemExit("sim serve did not come up")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    import os
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_run(missions, backend: Backend, loss: float = 0.0, seed: int = 1, sim_pid: int | None = None):
    """(seconds, retries, ok, failed, our CPU s, sim CPU s) of uploading + verifying ``missions``."""
    n = len(missions)
    timing = ProtocolTiming(retries=12) if loss else ProtocolTiming()
    proxy = None
    base = VEH
    if loss:
        f = Faults(drop=loss, duplicate=0.02, reorder=0.02)
        proxy = FaultProxy([Route(PROXY + i, (VEH + i,)) for i in range(n)], up=f, down=f, seed=seed,
                           lifetime_s=3600.0).start()
        base = PROXY
    try:
        fleet = Fleet.from_pattern(f"udpout:127.0.0.1:{{{base}+i}}", missions)
        sim0, our0 = (cpu_s(sim_pid) if sim_pid else 0.0), time.process_time()
        t0 = time.perf_counter()
        report = upload_fleet(missions, fleet, UploadOptions(backend=backend, timing=timing,
                                                             heartbeat_timeout_s=15.0))
        seconds = time.perf_counter() - t0
        our = time.process_time() - our0
        sim = (cpu_s(sim_pid) - sim0) if sim_pid else float("nan")
    finally:
        if proxy is not None:
            proxy.stop()
    retries = sum(r.retries for r in report.results) if all(r.retries is not None for r in report.results) else None
    return seconds, retries, report.ok, len(report.failed), our, sim


def run_cases(cases, missions, args, results, sim_pid):
    rows = []
    for name, backend, n, loss in cases:
        repeat = args.loss_repeat if loss else args.repeat
        if repeat == 0:
            continue  # e.g. --loss-repeat 0: the lossy cases are skipped
        runs = [one_run(missions[:n], backend, loss, seed=k + 1, sim_pid=sim_pid) for k in range(repeat)]
        med = statistics.median(r[0] for r in runs)
        retries = [r[1] for r in runs]
        ok = sum(r[2] for r in runs)
        failed = statistics.median(r[3] for r in runs)
        results[(name, n, loss)] = med
        our = statistics.median(r[4] for r in runs)
        sim = statistics.median(r[5] for r in runs)
        rows.append((name, n, f"{loss:.0%}", f"{med:.2f}", "-" if None in retries else
                     f"{statistics.median(retries):.0f}", f"{ok}/{len(runs)}", f"{failed:g}",
                     f"{our:.2f}", f"{sim:.2f}"))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--missions", help="plan directory whose missions are uploaded")
    p.add_argument("--scenario", default=str(HERE.parents[1] / "missions" / "paper-six-radars.toml"),
                   help="scenario whose vehicle limits the sim vehicles report (default: the shipped one)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--loss", type=float, default=0.3)
    p.add_argument("--loss-repeat", type=int, default=1, help="runs of the lossy cases (each takes ~1 min)")
    args = p.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    missions, what = load_missions(args.missions, 31)
    console = Console(width=150)
    console.print(f"missions: {what}; median of {args.repeat} runs ({args.loss_repeat} with loss)")
    rows = []
    cases = [("pymavlink", Backend.PYMAVLINK, 1, 0.0), ("mavsdk", Backend.MAVSDK, 1, 0.0),
             ("pymavlink", Backend.PYMAVLINK, 31, 0.0), ("mavsdk", Backend.MAVSDK, 31, 0.0),
             ("pymavlink", Backend.PYMAVLINK, 31, args.loss), ("mavsdk", Backend.MAVSDK, 31, args.loss)]
    results = {}
    flavour = "ardupilot" if missions[0].autopilot is Autopilot.ARDUPILOT else "px4"
    server = serve(31, flavour, args.scenario)
    try:
        rows = run_cases(cases, missions, args, results, server.pid)
    finally:
        server.terminate()
        server.wait(10)
    t = Table(title="upload + read-back verify, loopback, 31 sim vehicles (mavstealth sim serve)")
    for col in ("backend", "vehicles", "loss each way", "seconds (median)", "retries", "all verified",
                "vehicles failed", "our CPU s", "sim CPU s"):
        t.add_column(col, justify="right")
    for row in rows:
        t.add_row(*map(str, row))
    console.print(t)
    p1, p31 = results[("pymavlink", 1, 0.0)], results[("pymavlink", 31, 0.0)]
    m31 = results[("mavsdk", 31, 0.0)]
    console.print(f"31 vs 1 vehicle (pymavlink): {p31 / p1:.2f}x (target <= 3x)")
    console.print(f"pymavlink vs MAVSDK, 31 vehicles: {p31:.2f} s vs {m31:.2f} s "
                  f"({'ours no slower' if p31 <= m31 else 'ours slower'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
