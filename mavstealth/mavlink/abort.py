"""The swarm abort over MAVLink: stop every vehicle now, then fly the abort plan's missions.

1. **Hold**: ``MAV_CMD_DO_SET_MODE`` to every vehicle at once, ArduCopter BRAKE (17); a vehicle
   that refuses it (the sim's vehicles, PX4) gets LOITER / hold. Every vehicle stops where it
   is, the formation with it.
2. **Where**: each vehicle's ``GLOBAL_POSITION_INT`` (asked for with ``MAV_CMD_REQUEST_MESSAGE``).
3. **Missions**: :func:`mavstealth.missions.escape.swarm_abort_missions` from those positions
   (the climb to the layers by altitude rank in one synchronized leg, level flight to the pads,
   the planned descent order), uploaded, verified and started on every vehicle together
   (:func:`mavstealth.mavlink.upload.upload_fleet`, the same transfer as ``upload --start``).
"""

from __future__ import annotations

import threading

from dataclasses import dataclass, field

import numpy as np

from mavstealth.mavlink.fleet import Fleet
from mavstealth.mavlink.link import Link
from mavstealth.model.errors import LinkError, MissionTimeout

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MODE_FLAG_CUSTOM = 1
ARDUCOPTER_BRAKE, ARDUCOPTER_LOITER = 17, 5
GLOBAL_POSITION_INT_ID = 33


class PositionRead:
    """``MAV_CMD_REQUEST_MESSAGE(GLOBAL_POSITION_INT)`` until one arrives from the vehicle (sans-IO);
    a streamed one counts as well."""

    phase = "position"

    def __init__(self, ids, vehicle: str, timeout_s: float = 1.0, retries: int = 5):
        from pymavlink.dialects.v20 import all as mavlink

        self._mavlink = mavlink
        self.ids, self.vehicle = ids, vehicle
        self.timeout_s, self.max_retries = timeout_s, retries
        self.retries = 0
        self.deadline_s: float | None = None
        self.error: Exception | None = None
        self.position = None  # (lat_deg, lon_deg, relative_alt_m)
        self._t0 = 0.0

    @property
    def finished(self) -> bool:
        return self.position is not None or self.error is not None

    def _msg(self):
        return self._mavlink.MAVLink_command_long_message(self.ids.target_system, self.ids.target_component,
                                                          MAV_CMD_REQUEST_MESSAGE, self.retries,
                                                          GLOBAL_POSITION_INT_ID, 0, 0, 0, 0, 0, 0)

    def start(self, now_s: float) -> list:
        self._t0 = now_s
        self.deadline_s = now_s + self.timeout_s
        return [self._msg()]

    def handle(self, msg, now_s: float) -> list:
        if self.finished or msg.get_type() != "GLOBAL_POSITION_INT" or msg.get_srcSystem() != self.ids.target_system:
            return []
        self.position = (msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3)
        self.deadline_s = None
        return []

    def poll(self, now_s: float) -> list:
        if self.finished or self.deadline_s is None or now_s < self.deadline_s:
            return []
        if self.retries >= self.max_retries:
            self.error = MissionTimeout(self.vehicle, "position", "GLOBAL_POSITION_INT", self.retries, now_s - self._t0)
            return []
        self.retries += 1
        self.deadline_s = now_s + self.timeout_s
        return [self._msg()]


@dataclass
class HoldResult:
    """One vehicle after the hold: the mode it took, where it holds, or why not."""

    vehicle: str
    mode: str = ""
    position: tuple[float, float, float] | None = None
    error: str | None = None
    notes: list = field(default_factory=list)


def _set_mode_msg(ch, number: int):
    from pymavlink.dialects.v20 import all as mavlink

    return mavlink.MAVLink_command_long_message(ch.ids.target_system, ch.ids.target_component, MAV_CMD_DO_SET_MODE,
                                                0, MODE_FLAG_CUSTOM, number, 0, 0, 0, 0, 0)


def _confirm(ch, name: str, modes, timeout_s: float, retries: int) -> HoldResult:
    """The hold mode acknowledged (a refused one falls back to the next), then where it holds."""
    out = HoldResult(name)
    for mode, number in modes:
        try:
            ch.command(MAV_CMD_DO_SET_MODE, (MODE_FLAG_CUSTOM, number), timeout_s, retries, f"DO_SET_MODE {mode}")
            out.mode = mode
            break
        except LinkError as exc:
            out.notes.append(f"{mode} refused: {exc}")
    if not out.mode:
        out.error = "; ".join(out.notes) or "no hold mode accepted"
        return out
    try:
        out.position = ch.run(PositionRead(ch.ids, name, timeout_s, retries)).position
    except LinkError as exc:
        out.error = f"position: {exc}"
    return out


def hold_fleet(fleet: Fleet, names, *, hold: str = "BRAKE", timeout_s: float = 1.0, retries: int = 5,
               gcs_sysid: int = 255, gcs_compid: int = 190, signing_key=None) -> list[HoldResult]:
    """Steps 1 and 2 (module docstring) on every vehicle of ``fleet``, in ``names`` order.

    The hold goes out to every vehicle back to back from one thread first (a vehicle that stops
    later than another by ``dt`` ends ``v dt`` out of place: 15 cm per 10 ms at 15 m/s, against skew
    margins of tens of ms), then each vehicle's acknowledgement is waited for in parallel (resent,
    or LOITER after a refused BRAKE)."""
    modes = [("BRAKE", ARDUCOPTER_BRAKE), ("LOITER", ARDUCOPTER_LOITER)]
    if hold.upper() == "LOITER":
        modes = modes[1:]
    elif hold.upper() != "BRAKE":
        raise ValueError(f"hold {hold!r}: must be BRAKE or LOITER")
    links: dict = {}
    results: dict[str, HoldResult] = {}
    channels = []
    try:
        for name in names:
            entry = next(e for e in fleet.entries if e.vehicle == name)
            link = links.get(entry.connection)
            if link is None:
                link = Link(entry.connection, gcs_sysid=gcs_sysid, gcs_compid=gcs_compid, signing_key=signing_key)
                try:
                    link.open()
                except LinkError as exc:
                    results[name] = HoldResult(name, error=str(exc))
                    continue
                links[entry.connection] = link
            channels.append((name, link.channel(entry.sysid, entry.compid, name)))
        for _name, ch in channels:  # all at once
            ch.send(_set_mode_msg(ch, modes[0][1]))
        threads = []
        for name, ch in channels:
            def work(ch=ch, name=name):
                try:
                    results[name] = _confirm(ch, name, modes, timeout_s, retries)
                except Exception as exc:  # one vehicle's bug must not leave the others flying
                    results[name] = HoldResult(name, error=f"{type(exc).__name__}: {exc}")

            t = threading.Thread(target=work, name=f"abort {name}", daemon=True)
            t.start()
            threads.append(t)
        for t in threads:
            t.join()
    finally:
        for link in links.values():
            link.close()
    return [results[n] for n in names]


def positions_of(held: list[HoldResult]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat, lon, alt) arrays of the held vehicles; a :class:`LinkError` naming any without one."""
    missing = [h for h in held if h.position is None]
    if missing:
        raise LinkError("abort: " + "; ".join(f"{h.vehicle}: {h.error}" for h in missing))
    p = np.array([h.position for h in held])
    return p[:, 0], p[:, 1], p[:, 2]



