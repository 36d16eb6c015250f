"""Benchmark: ``mavstealth abort`` against a fleet of ``sim serve`` vehicles flying their missions.

    python tests/bench/bench_abort.py [--uavs 31] [--moments held:0,change:0] [--time-factor 10]
                                      [--hold formation|brake|loiter] [--seed 3]

The shipped scenario (``missions/paper-six-radars.toml``) with ``--uavs`` UAVs, a six-cell path
of random formations (``missions_support.make_plan``, moves EDNE), its missions and abort plan
(``mavstealth missions`` as a library call). For every moment: a fresh in-process ``sim serve``
fleet (real UDP on loopback, one port each picked by the OS), the missions uploaded and started
(``upload_fleet``), and at the moment the ``mavstealth abort DIR --fleet FLEET.toml`` console
script run as its own process (a ground station beside the vehicles). Moments: ``held:K`` the
middle of cell K's held segment, ``change:K`` the middle of the formation change from cell K to
K+1, ``forming`` the middle of the forming (pads to cell 0); mission times are put on the sim's
clock by the time vehicle 0's reference reaches cell 0's entry item.

Measured here, with this file's own code (not the command's): every vehicle's true position
(the sim's state, ENU of the fleet's frame) sampled every ~5 ms wall from the abort's start
to the last landing; from the command's first message on (the first vehicle out of its
mission; before it, the missions as flown so far), the closest pair of all pairs over all
samples, before and after the stop
(the stop: every vehicle's horizontal speed under 0.5 m/s); every vehicle on its own pad (horizontal
distance), and the wall time of the command.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mavstealth.io.abort_files import read_abort_plan  # noqa: E402
from mavstealth.io.mission_files import read_mission_dir, write_missions_for_plan  # noqa: E402
from mavstealth.io.plan_file import PLAN_FILE_NAME, write_plan  # noqa: E402
from mavstealth.io.scenario_file import parse_scenario_toml  # noqa: E402
from missions_support import make_plan  # noqa: E402
from paths import SHIPPED_SCENARIO  # noqa: E402


def _closest(p) -> float:
    n = p.shape[1]
    iu = np.triu_indices(n, 1)
    return float(np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=-1).min())


def make_job(uavs: int, seed: int, out: Path) -> Path:
    """The plan directory of ``uavs`` UAVs on the shipped scenario (module docstring)."""
    text = SHIPPED_SCENARIO.read_text(encoding="utf-8").replace("uav_count = 31", f"uav_count = {uavs}")
    scenario = parse_scenario_toml(text, source=str(SHIPPED_SCENARIO))
    plan = replace(make_plan(scenario, moves="EDNE", seed=seed), scenario_toml=text)
    write_plan(out / PLAN_FILE_NAME, plan)
    write_missions_for_plan(out, plan, scenario)
    return out


def moment_time_s(plan, moment: str) -> float:
    """Mission time of ``held:K``, ``change:K`` or ``forming`` (module docstring)."""
    kind, _, k = moment.partition(":")
    if kind == "forming":
        label = "forming cell 0"
    elif kind == "held":
        label = f"cell {int(k)} held"
    elif kind == "change":
        label = f"cell {int(k)} -> cell {int(k) + 1}"
    else:
        raise ValueError(f"moment {moment!r}: must be held:K, change:K or forming")
    w = next((w for w in plan.windows if w.label == label), None)
    if w is None:
        raise ValueError(f"moment {moment!r}: no window {label!r} in the plan")
    return 0.5 * (w.t0_s + w.t1_s)


def abort_script() -> list[str]:
    if os.environ.get("BENCH_ABORT_COMMAND"):  # another ground station (e.g. a traced one)
        return os.environ["BENCH_ABORT_COMMAND"].split()
    path = Path(sys.executable).with_name("mavstealth")
    return [str(path) if path.is_file() else shutil.which("mavstealth") or "mavstealth"]


def fly_and_abort(job: Path, moment: str, *, time_factor: float, hold: str, landed_timeout_s: float = 240.0) -> dict:
    """One moment (module docstring): the figures of that abort."""
    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import ParamCheck, UploadOptions, upload_fleet
    from sim.mavlink.serve import FleetOptions, build_server

    missions = list(read_mission_dir(job))
    plan = read_abort_plan(job)
    t_mission = moment_time_s(plan, moment)
    home = (missions[0].home_lat_deg, missions[0].home_lon_deg, missions[0].home_alt_m)
    server = build_server(FleetOptions(time_factor=time_factor, home=home, telemetry_hz=4.0),
                          missions=missions, ports=[0] * len(missions))
    out: dict = {"moment": moment, "t_mission_s": t_mission}
    with server:
        fleet_file = job / "fleet.toml"
        fleet_file.write_text("".join(f'[[vehicle]]\nuav = "{m.name}"\nconnection = "udpout:127.0.0.1:{port}"\n'
                                      for m, port in zip(missions, server.ports)))
        fleet = Fleet.from_file(fleet_file, missions)
        started = upload_fleet(missions, fleet, UploadOptions(start=True, param_check=ParamCheck.OFF))
        if not all(r.started for r in started.results):
            raise RuntimeError(f"not started: {[r.error for r in started.results if not r.started]}")
        sim = server.flight.sim
        seg = missions[0].segments[0]
        tl = sim.executor._tl[0]  # vehicle 0's reference: it arrives at cell 0's entry item at t1
        offset = float(tl.t1[int(np.flatnonzero(tl.seq == seg.entry_seq)[0])]) - seg.t_entry_s
        while sim.t_s < t_mission + offset:
            time.sleep(0.005)
        samples, sample_t = [], []
        stop = threading.Event()

        first_command = []  # sim time of the first vehicle out of its mission (the abort's first message)

        def sample():
            while not stop.is_set():
                samples.append(sim.state.position_m.copy())
                sample_t.append(sim.t_s)
                if not first_command and any(v.mode.value != "mission" for v in server.vehicles):
                    first_command.append(sim.t_s)
                time.sleep(0.005)

        watcher = threading.Thread(target=sample, daemon=True)
        watcher.start()
        out["t_abort_sim_s"] = sim.t_s - offset
        w0 = time.monotonic()
        res = subprocess.run([*abort_script(), "abort", str(job), "--fleet", str(fleet_file), "--hold", hold],
                             capture_output=True, text=True, timeout=120)
        out["command_wall_s"] = time.monotonic() - w0
        out["returncode"] = res.returncode
        out["guided"] = res.stdout.count(": GUIDED")
        out["trace"] = [x for x in res.stderr.splitlines() if x.startswith("TRACE")]
        if res.returncode != 0:
            out["error"] = (res.stdout + res.stderr)[-2000:]
        landed = set()
        deadline = time.monotonic() + landed_timeout_s
        while time.monotonic() < deadline and len(landed) < len(missions) and res.returncode == 0:
            landed |= {i for i in range(len(missions)) if sim.landed(i)}
            time.sleep(0.02)
        stop.set()
        watcher.join()
        final = sim.state.position_m.copy()
        pads = np.array([[m.home_lat_deg, m.home_lon_deg] for m in missions])
        at = sim.executor.geodetic_to_enu(pads[:, 0], pads[:, 1], np.full(len(pads), home[2]))
    p = np.array(samples[:len(sample_t)])
    t = np.array(sample_t[:len(p)])
    t_cmd = first_command[0] if first_command else t[-1]
    out["command_mission_s"] = float(t_cmd - offset)
    if os.environ.get("BENCH_ABORT_DUMP"):
        np.savez(f"{os.environ['BENCH_ABORT_DUMP']}-{moment.replace(':', '')}.npz", p=p, t=t, t_cmd=t_cmd,
                 offset=offset)
    keep = np.concatenate([[True], np.diff(t) > 0])  # one sample per sim step
    p, t = p[keep], t[keep]
    before = t < t_cmd  # still flying the missions: the command's first message not there yet
    if before.any():
        out["nominal_min_m"] = float(_closest(p[before]))
    p, t = p[~before], t[~before]
    n = p.shape[1]
    iu = np.triu_indices(n, 1)
    gaps = np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=-1)  # (S, pairs)
    speed = np.linalg.norm(np.diff(p[..., :2], axis=0), axis=-1) / np.diff(t)[:, None]  # horizontal
    moving = speed.max(axis=1) > 0.5
    was = np.flatnonzero(moving)
    # the stop: the first sample at rest after the fleet moved (or at once, if it held)
    k_stop = next((k + 1 for k in range(len(speed)) if not moving[k] and (was.size == 0 or k > was[0])), len(p))
    out["stop_mission_s"] = float(t[min(k_stop, len(t) - 1)] - offset)
    k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    out.update(landed=len(landed), uavs=n, min_m=float(gaps.min()), pair=(int(iu[0][k[1]]) + 1, int(iu[1][k[1]]) + 1),
               at_s=float(t[k[0]] - t[0]), brake_min_m=float(gaps[:k_stop].min()),
               after_min_m=float(gaps[k_stop:].min()) if k_stop < len(p) else float("nan"),
               stop_s=float(t[min(k_stop, len(t) - 1)] - t[0]),
               pad_err_m=float(np.hypot(final[:, 0] - at[:, 0], final[:, 1] - at[:, 1]).max()),
               samples=len(p))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=31)
    ap.add_argument("--moments", default="held:0,change:0,change:2")
    ap.add_argument("--time-factor", type=float, default=10.0)
    ap.add_argument("--hold", default="formation", choices=["formation", "brake", "loiter"])
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    os.environ.setdefault("MAVLINK20", "1")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        job = make_job(args.uavs, args.seed, Path(tmp) / "job")
        print(f"{args.uavs} UAVs: missions and abort plan in {time.perf_counter() - t0:.1f} s; "
              f"sim serve x{args.time_factor:g}, hold {args.hold}")
        worst = np.inf
        for moment in args.moments.split(","):
            w0 = time.perf_counter()
            r = fly_and_abort(job, moment.strip(), time_factor=args.time_factor, hold=args.hold)
            worst = min(worst, r.get("min_m", 0.0))
            print(f"{r['moment']:>9} (mission t {r['t_abort_sim_s']:.1f} s, first message at "
                  f"{r['command_mission_s']:.1f} s, flown so far: min pair {r.get('nominal_min_m', np.nan):.3f} m): "
                  f"exit {r['returncode']}, "
                  f"{r['guided']} GUIDED, command {r['command_wall_s']:.1f} s wall; min pair {r['min_m']:.3f} m "
                  f"(uav {r['pair'][0]}-{r['pair'][1]}, {r['at_s']:.1f} s after the first message); brake min "
                  f"{r['brake_min_m']:.3f} m (at rest {r['stop_s']:.1f} s after, mission t {r['stop_mission_s']:.1f} s), after {r['after_min_m']:.3f} m; "
                  f"landed {r['landed']}/{r['uavs']}, farthest from its pad {r['pad_err_m']:.2f} m; "
                  f"{r['samples']} samples, {time.perf_counter() - w0:.0f} s wall")
            for line in r["trace"]:
                print("   ", line)
            if r.get("error"):
                print(r["error"])
        print(f"worst pair over all moments: {worst:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
