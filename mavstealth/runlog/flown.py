"""A run log's recorded telemetry as a :class:`~mavstealth.model.flown.FlownLog`.

``mavstealth upload --start --log RUN.mcap --record S`` logs every MAVLink frame each vehicle
sent (``/mavlink/<vehicle>``, decoded fields at the ground station's receive time). This module
picks, per vehicle, the received GLOBAL_POSITION_INT (position) and MISSION_ITEM_REACHED (item
reached) frames.

Timing: a position's time is the vehicle's own ``time_boot_ms`` carried onto the ground
station's clock by the vehicle's smallest seen ``receive - boot`` offset (the least delayed
frame), so link jitter does not become along-track error (1 ms at 15 m/s is 15 mm); a vehicle
clock that runs at another rate than the ground station's (SITL at ``--speedup``) is scaled by
the fitted rate, so every vehicle is on the ground station's clock. A reached item is timed at
its receive time (the message carries no time of its own). Repeated positions (the same
``time_boot_ms``) are dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.model.errors import RunLogError
from mavstealth.model.flown import FlownLog, FlownVehicle
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import read_run_log


def flown_from_run_log(path: str | Path) -> FlownLog:
    """The vehicles whose positions ``path`` recorded (MAVLink frames received, per vehicle topic)."""
    contents = read_run_log(path)
    vehicles = []
    for topic in sorted(t for t in contents.raw if t.startswith(rs.MAVLINK_PREFIX)):
        recv_s, boot_s, lat, lon, alt, reached = [], [], [], [], [], []
        name = topic[len(rs.MAVLINK_PREFIX):]
        for t_ns, msg in contents.timed(topic):
            if msg.get("direction") != "received":
                continue
            f = msg.get("fields", {})
            kind = msg.get("msg_name")
            name = msg.get("vehicle", name)
            if kind == "GLOBAL_POSITION_INT":
                recv_s.append(t_ns * 1e-9)
                boot_s.append(f["time_boot_ms"] * 1e-3)
                lat.append(f["lat"] * 1e-7)
                lon.append(f["lon"] * 1e-7)
                alt.append(f["alt"] * 1e-3)
            elif kind == "MISSION_ITEM_REACHED":
                reached.append((t_ns * 1e-9, int(f["seq"])))
        if not recv_s:
            continue
        recv, boot = np.array(recv_s), np.array(boot_s)
        rate = 1.0
        if len(boot) > 2 and np.ptp(boot) > 0:
            rate = float(np.polyfit(boot, recv, 1)[0])  # SITL at --speedup K: 1/K wall s per vehicle s
        t = rate * boot + float(np.min(recv - rate * boot))
        order = np.argsort(boot, kind="stable")
        keep = order[np.concatenate([[True], np.diff(boot[order]) > 0])]
        vehicles.append(FlownVehicle(name, t[keep], np.array(lat)[keep], np.array(lon)[keep], np.array(alt)[keep],
                                     tuple(sorted(reached))))
    if not vehicles:
        raise RunLogError(f"{path}: no recorded positions (GLOBAL_POSITION_INT received) in the run log; "
                          "record them with `mavstealth upload --start --log RUN.mcap --record S`")
    return FlownLog(tuple(vehicles), source=str(path))
