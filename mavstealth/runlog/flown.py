"""A run log's recorded telemetry as a :class:`~mavstealth.model.flown.FlownLog`.

``mavstealth upload --start --log RUN.mcap --record S`` logs every MAVLink frame each vehicle
sent (``/mavlink/<vehicle>``, decoded fields at the ground station's receive time). This module
picks, per vehicle, the received GLOBAL_POSITION_INT (position), MISSION_ITEM_REACHED (item
reached) and SYSTEM_TIME (the vehicle's UTC against its boot clock) frames.

Clock. A position is timed by the vehicle's own ``time_boot_ms`` (when the state was valid),
never by its receive time: link jitter would become along-track error (1 ms at 15 m/s is
15 mm). The boot clocks go onto one clock for all vehicles:

* when every vehicle sent SYSTEM_TIME with a UTC time (GPS time on a real autopilot; the
  model's epoch + time in the built-in sim), by each vehicle's median ``utc - boot``;
* else onto the ground station's clock: a line fitted through (boot, receive) per vehicle
  (its slope is 1 unless the vehicle's clock runs faster, as SITL's at ``--speedup``) shifted
  to the least-delayed frame. Independent vehicle clocks are then aligned only to the link's
  delay spread, which the report's formation error includes.

The log's clock is thus the vehicles' own (UTC) or the ground station's (receive line); the fitted
slopes give the other, so a span can be told in both (``FlownLog.vehicle_s_per_s``/``wall_s_per_s``).

A reached item carries no time of its own: its receive time goes onto the vehicle's boot clock
through the fitted line, then onto the common clock. Repeated positions (the same
``time_boot_ms``) are dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.model.errors import RunLogError
from mavstealth.model.flown import FlownLog, FlownVehicle
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import read_run_log


def _frames(contents, topic):
    name = topic[len(rs.MAVLINK_PREFIX):]
    pos, reached, utc = [], [], []
    for t_ns, msg in contents.timed(topic):
        if msg.get("direction") != "received":
            continue
        f = msg.get("fields", {})
        kind = msg.get("msg_name")
        name = msg.get("vehicle", name)
        if kind == "GLOBAL_POSITION_INT":
            pos.append((t_ns * 1e-9, f["time_boot_ms"] * 1e-3, f["lat"] * 1e-7, f["lon"] * 1e-7, f["alt"] * 1e-3))
        elif kind == "MISSION_ITEM_REACHED":
            reached.append((t_ns * 1e-9, int(f["seq"])))
        elif kind == "SYSTEM_TIME" and f.get("time_unix_usec", 0) > 0:
            utc.append(f["time_unix_usec"] * 1e-6 - f["time_boot_ms"] * 1e-3)
    return name, np.array(pos).reshape(-1, 5), reached, utc


def has_recorded_positions(contents) -> bool:
    """True when a vehicle's GLOBAL_POSITION_INT was received into the log (a flown log)."""
    return any(msg.get("direction") == "received" and msg.get("msg_name") == "GLOBAL_POSITION_INT"
               for t in contents.raw if t.startswith(rs.MAVLINK_PREFIX) for _, msg in contents.timed(t))


def flown_from_run_log(path: str | Path) -> FlownLog:
    """The vehicles whose positions ``path`` recorded (MAVLink frames received, per vehicle topic)."""
    return flown_from_contents(read_run_log(path), path)


def flown_from_contents(contents, path: str | Path) -> FlownLog:
    """:func:`flown_from_run_log` of a log already read (``contents`` of :func:`read_run_log`)."""
    found = [_frames(contents, t) for t in sorted(contents.raw) if t.startswith(rs.MAVLINK_PREFIX)]
    found = [f for f in found if len(f[1])]
    if not found:
        raise RunLogError(f"{path}: no recorded positions (GLOBAL_POSITION_INT received) in the run log; "
                          "record them with `mavstealth upload --start --log RUN.mcap --record S`")
    use_utc = all(f[3] for f in found)
    vehicles = []
    rates = []
    for name, pos, reached, utc in found:
        recv, boot = pos[:, 0], pos[:, 1]
        rate = 1.0
        if len(boot) > 2 and np.ptp(boot) > 0:
            rate = float(np.polyfit(boot, recv, 1)[0])  # ground s per vehicle s
            rates.append(rate)
        shift = float(np.min(recv - rate * boot))  # recv = rate * boot + shift for the least-delayed frame
        if use_utc:
            offset = float(np.median(utc))

            def to_common(b, offset=offset):
                return b + offset
        else:
            def to_common(b, rate=rate, shift=shift):
                return rate * b + shift
        order = np.argsort(boot, kind="stable")
        keep = order[np.concatenate([[True], np.diff(boot[order]) > 0])]
        events = tuple(sorted((float(to_common((t - shift) / rate)), seq) for t, seq in reached))
        vehicles.append(FlownVehicle(name, to_common(boot[keep]), pos[keep, 2], pos[keep, 3], pos[keep, 4], events))
    wall_per_vehicle = float(np.mean(rates)) if rates else float("nan")
    if use_utc:
        return FlownLog(tuple(vehicles), source=str(path), vehicle_s_per_s=1.0, wall_s_per_s=wall_per_vehicle)
    return FlownLog(tuple(vehicles), source=str(path), vehicle_s_per_s=1.0 / wall_per_vehicle, wall_s_per_s=1.0)
