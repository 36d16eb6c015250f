"""A run log's recorded telemetry as a :class:`~mavstealth.model.flown.FlownLog`.

``mavstealth upload --start --log RUN.mcap --record S`` logs every MAVLink frame each vehicle
sent (``/mavlink/<vehicle>``, decoded fields at the ground station's receive time). This module
picks, per vehicle, the received GLOBAL_POSITION_INT (position), MISSION_ITEM_REACHED (item
reached), SYSTEM_TIME (the vehicle's UTC against its boot clock), the time-keeping script's
NAMED_VALUE_FLOAT ``MSTK<ev>`` (its held-segment events, value = cell, at the vehicle's
``time_boot_ms``) and the autopilot's HEARTBEAT (flight-mode changes: GUIDED while the
time-keeping flies a held segment) frames.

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

A reached item and a HEARTBEAT carry no time of its own: the receive time goes onto the
vehicle's boot clock through the fitted line, then onto the common clock. Repeated positions (the same
``time_boot_ms``) are dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.model.errors import RunLogError
from mavstealth.model.flown import COPTER_MODES, HELD_EVENTS, FlownLog, FlownVehicle
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import read_run_log


MAV_TYPE_GCS = 6
HELD_PREFIX = "MSTK"  # the time-keeping's NAMED_VALUE_FLOAT names: MSTK<event number>


def _frames(contents, topic):
    name = topic[len(rs.MAVLINK_PREFIX):]
    pos, reached, utc, held, modes = [], [], [], [], []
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
        elif kind == "NAMED_VALUE_FLOAT" and str(f.get("name", "")).startswith(HELD_PREFIX):
            ev = str(f["name"])[len(HELD_PREFIX):]
            if ev.isdigit() and int(ev) < len(HELD_EVENTS):
                held.append((f["time_boot_ms"] * 1e-3, int(round(f["value"])), HELD_EVENTS[int(ev)]))
        elif kind == "HEARTBEAT" and f.get("type") != MAV_TYPE_GCS and msg.get("src_component", 1) == 1:
            mode = COPTER_MODES.get(int(f.get("custom_mode", -1)), str(f.get("custom_mode")))
            if not modes or modes[-1][1] != mode:
                modes.append((t_ns * 1e-9, mode))
    return name, np.array(pos).reshape(-1, 5), reached, utc, held, modes


def has_recorded_positions(contents) -> bool:
    """True when a vehicle's GLOBAL_POSITION_INT was received into the log (a flown log)."""
    return any(msg.get("direction") == "received" and msg.get("msg_name") == "GLOBAL_POSITION_INT"
               for t in contents.raw if t.startswith(rs.MAVLINK_PREFIX) for _, msg in contents.timed(t))


def flown_from_run_log(path: str | Path) -> FlownLog:
    """The vehicles whose positions ``path`` recorded (MAVLink frames received, per vehicle topic)."""
    return flown_from_contents(read_run_log(path), path)


def flown_from_contents(contents, path: str | Path, *, clock: str = "common") -> FlownLog:
    """:func:`flown_from_run_log` of a log already read (``contents`` of :func:`read_run_log`).

    ``clock="vehicle"``: each vehicle on its own boot clock (``time_boot_ms``), from its
    time-keeping epoch (the ``MSTK0`` event) when it reported one, else from its first position:
    the clocks are not brought together (the check fits one time shift per vehicle on it)."""
    if clock not in ("common", "vehicle"):
        raise ValueError(f"clock {clock!r}: must be 'common' or 'vehicle'")
    found = [_frames(contents, t) for t in sorted(contents.raw) if t.startswith(rs.MAVLINK_PREFIX)]
    found = [f for f in found if len(f[1])]
    if not found:
        raise RunLogError(f"{path}: no recorded positions (GLOBAL_POSITION_INT received) in the run log; "
                          "record them with `mavstealth upload --start --log RUN.mcap --record S`")
    use_utc = all(f[3] for f in found)
    vehicles = []
    rates = []
    for name, pos, reached, utc, held, modes in found:
        recv, boot = pos[:, 0], pos[:, 1]
        rate = 1.0
        if len(boot) > 2 and np.ptp(boot) > 0:
            rate = float(np.polyfit(boot, recv, 1)[0])  # ground s per vehicle s
            rates.append(rate)
        shift = float(np.min(recv - rate * boot))  # recv = rate * boot + shift for the least-delayed frame
        if clock == "vehicle":
            epochs = [b for b, _cell, ev in held if ev == "epoch"]
            offset = -float(min(epochs) if epochs else boot.min())

            def to_common(b, offset=offset):
                return b + offset
        elif use_utc:
            offset = float(np.median(utc))

            def to_common(b, offset=offset):
                return b + offset
        else:
            def to_common(b, rate=rate, shift=shift):
                return rate * b + shift
        order = np.argsort(boot, kind="stable")
        keep = order[np.concatenate([[True], np.diff(boot[order]) > 0])]
        events = tuple(sorted((float(to_common((t - shift) / rate)), seq) for t, seq in reached))
        held_events = tuple(sorted((float(to_common(b)), cell, ev) for b, cell, ev in held))
        mode_changes = tuple((float(to_common((t - shift) / rate)), mode) for t, mode in modes)
        vehicles.append(FlownVehicle(name, to_common(boot[keep]), pos[keep, 2], pos[keep, 3], pos[keep, 4], events,
                                     held_events, mode_changes))
    wall_per_vehicle = float(np.mean(rates)) if rates else float("nan")
    if clock == "vehicle":
        return FlownLog(tuple(vehicles), source=str(path), vehicle_s_per_s=1.0, wall_s_per_s=wall_per_vehicle,
                        clock="each vehicle's own clock (time_boot_ms) from its time-keeping epoch")
    if use_utc:
        return FlownLog(tuple(vehicles), source=str(path), vehicle_s_per_s=1.0, wall_s_per_s=wall_per_vehicle,
                        clock="the vehicles' UTC (SYSTEM_TIME against time_boot_ms)")
    return FlownLog(tuple(vehicles), source=str(path), vehicle_s_per_s=1.0 / wall_per_vehicle, wall_s_per_s=1.0,
                    clock="the ground station's receive time (time_boot_ms through a line fitted per vehicle)")
