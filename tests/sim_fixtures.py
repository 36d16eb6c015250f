"""Hand-built MAVLink missions for the sim tests (independent of mavstealth.missions.build).

A small swarm flies east at 100 m: take-off from pads under its first formation, vertical
climb, a UTC NAV_DELAY that re-synchronizes everyone, a run-in leg, cell 0 held, a transition
to cell 1's formation, a settle leg with the new formation, cell 1 held, land. Every leg
after the delay lasts the same time for all UAVs (speed = horizontal length / leg time, from
the int32-decoded positions, as the contract with mission generation says).
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import pymap3d

from mavstealth.model.mission_item import Autopilot, HeldSegment, MavCmd, MavFrame, Mission, MissionItem
from mavstealth.model.plan import Plan, PlannedCell

ORIGIN = (35.0, -117.0, 700.0)
EPOCH = dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=dt.timezone.utc)
SYNC_AT_S = 90.0  # the UTC NAV_DELAY ends at EPOCH + 90 s
ALT_M = 100.0


def formations(n: int, seed: int = 0, box=(12.0, 12.0, 4.0), min_sep=3.0):
    """Formation 0 (random, apart horizontally too, so landing keeps separation) and formation 1
    = formation 0 expanded by 1.3 (every distance grows along a straight transition)."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        p = rng.uniform(-np.array(box) / 2, np.array(box) / 2)
        if all(np.linalg.norm((p - q)[:2]) >= min_sep for q in pts):
            pts.append(p)
    f0 = np.array(pts)
    return [f0, 1.3 * f0]


def _enc(enu):
    lat, lon, h = pymap3d.enu2geodetic(enu[..., 0], enu[..., 1], enu[..., 2], *ORIGIN)
    x = np.round(np.asarray(lat) * 1e7).astype(np.int64)
    y = np.round(np.asarray(lon) * 1e7).astype(np.int64)
    z = np.asarray(h) - ORIGIN[2]
    e, n, u = pymap3d.geodetic2enu(x * 1e-7, y * 1e-7, ORIGIN[2] + z, *ORIGIN)
    return x, y, z, np.stack([e, n, u], axis=-1)


def build(n: int = 5, speed_m_s: float = 10.0, held_m=(600.0, 500.0), transition_m: float = 300.0,
          runin_m: float = 200.0, settle_m: float = 150.0, seed: int = 0, speed_factor=None, box=(12.0, 12.0, 4.0)):
    """Missions, plan and offsets for ``n`` UAVs.

    ``speed_factor``: optional ``(uav, leg_name, factor)`` that makes one UAV's leg faster or
    slower (an unsynchronized mission); leg names: runin, held0, transition, settle, held1.
    ``box``: the formation's extent (m; 31 UAVs need more than the default to keep 3 m apart).
    """
    f0, f1 = formations(n, seed, box)
    east = np.array([1.0, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    start = np.zeros(3)
    stops = {
        "staging": (start + ALT_M * up, f0),
        "entry0": (start + runin_m * east + ALT_M * up, f0),
        "exit0": (start + (runin_m + held_m[0]) * east + ALT_M * up, f0),
        "settle1": (start + (runin_m + held_m[0] + transition_m) * east + ALT_M * up, f1),
        "entry1": (start + (runin_m + held_m[0] + transition_m + settle_m) * east + ALT_M * up, f1),
        "exit1": (start + (runin_m + held_m[0] + transition_m + settle_m + held_m[1]) * east + ALT_M * up, f1),
    }
    legs = [("runin", "staging", "entry0", runin_m), ("held0", "entry0", "exit0", held_m[0]),
            ("transition", "exit0", "settle1", transition_m), ("settle", "settle1", "entry1", settle_m),
            ("held1", "entry1", "exit1", held_m[1])]
    enc = {name: _enc(ref[None, :] + off) for name, (ref, off) in stops.items()}
    pads = _enc(start[None, :] + f0 * np.array([1.0, 1.0, 0.0]))
    missions = []
    t = 0.0
    times = {"entry0": 0.0}
    for leg, a, b, dist in legs:
        t += dist / speed_m_s
        times[b] = t
    times["entry0"] = runin_m / speed_m_s
    for i in range(n):
        items = []

        def add(**f):
            items.append(MissionItem(seq=len(items), **f))

        add(command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=int(pads[0][i]), y=int(pads[1][i]), z=ORIGIN[2])
        add(command=MavCmd.NAV_TAKEOFF, current=1, x=int(pads[0][i]), y=int(pads[1][i]), z=20.0)
        x, y, z, _ = enc["staging"]
        add(command=MavCmd.NAV_WAYPOINT, param2=1.0, x=int(x[i]), y=int(y[i]), z=float(z[i]))
        add(command=MavCmd.NAV_DELAY, frame=MavFrame.MISSION, param1=-1.0, param2=12.0, param3=1.0,
            param4=SYNC_AT_S - 60.0)
        seqs = {}
        for leg, a, b, dist in legs:
            d = enc[b][3][i] - enc[a][3][i]
            v = float(np.hypot(d[0], d[1])) / (dist / speed_m_s)
            if speed_factor is not None and speed_factor[0] == i and speed_factor[1] == leg:
                v *= speed_factor[2]
            add(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param1=1.0, param2=v, param3=-1.0)
            x, y, z, _ = enc[b]
            add(command=MavCmd.NAV_WAYPOINT, param2=1.0, x=int(x[i]), y=int(y[i]), z=float(z[i]))
            seqs[b] = items[-1].seq
        x, y, z, _ = enc["exit1"]
        add(command=MavCmd.NAV_LAND, x=int(x[i]), y=int(y[i]), z=0.0)
        segments = (
            HeldSegment(0, i, seqs["entry0"], seqs["exit0"], times["entry0"], times["exit0"]),
            HeldSegment(1, i, seqs["entry1"], seqs["exit1"], times["entry1"], times["exit1"]),
        )
        lat, lon = float(pads[0][i]) * 1e-7, float(pads[1][i]) * 1e-7
        missions.append(Mission(uav=i, sysid=i + 1, autopilot=Autopilot.ARDUPILOT, items=tuple(items),
                                home_lat_deg=lat, home_lon_deg=lon, home_alt_m=ORIGIN[2], slots=(i, i),
                                segments=segments, metadata={"arrival_s": [SYNC_AT_S + times["exit1"]]}))
    cells = tuple(PlannedCell(ix=k, iy=0, center_m=(0.0, 0.0), offsets_m=f, phase_bits=np.zeros(n, dtype=np.int8),
                              pd_stealth=0.01, pd_stealth_expected=0.02, pd_baseline=0.5)
                  for k, f in enumerate((f0, f1)))
    plan = Plan(scenario_name="sim-test", scenario_toml="", mode="stealth", cells=cells)
    return missions, plan


SCENARIO_TOML = """
[scenario]
name = "sim-test"
[origin]
lat_deg = 35.0
lon_deg = -117.0
alt_m = 700.0
[region]
width_km = 20.0
height_km = 20.0
cell_size_km = 5.0
[start]
x_km = 2.5
y_km = 2.5
[goal]
x_km = 17.5
y_km = 17.5
[swarm]
uav_count = {n}
uav_rcs_m2 = 0.05
freq_hz = 1.0e9
min_separation_m = 2.0
box_m = [12.0, 12.0, 4.0]
altitude_m = 100.0
cruise_speed_m_s = 10.0
[[radars]]
name = "R1"
x_km = 6.0
y_km = 3.0
tx_power_w = 24470.0
gain_db = 34.0
bandwidth_hz = 10.0e6
"""


def scenario(n: int = 5):
    from mavstealth.io.scenario_file import parse_scenario_toml

    return parse_scenario_toml(SCENARIO_TOML.format(n=n), source="sim_fixtures")
