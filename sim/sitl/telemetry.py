"""The SITL fleet's telemetry as it flies, read beside the ground station: ``sitl serve --live``.

Each ArduCopter instance ``-I N`` serves MAVLink on three TCP ports: SERIAL0 (5760 + 10 N) is the
ground station's (``upload``), SERIAL1 (5762 + 10 N) the shared clock's (:mod:`sim.sitl.clock`),
and SERIAL2 (5763 + 10 N) is read here. ArduPilot sends HEARTBEAT, STATUSTEXT, the time-keeping
script's NAMED_VALUE_FLOAT and MISSION_ITEM_REACHED on every MAVLink port; the positions
(GLOBAL_POSITION_INT) and MISSION_CURRENT only at the rates asked on that port, so
:class:`FleetTelemetry` asks for them there (MAV_CMD_SET_MESSAGE_INTERVAL, at a rate of the vehicle's own clock: SITL's
``--speedup`` multiplies it on the wall clock) and asks again every few seconds, in case a
request was lost at boot.

Every frame from the instance's own system id goes to the sink as a
:class:`~mavstealth.model.frame_record.FrameRecord` received from the vehicle's label (the
mission's name), exactly as the ground station's link hands its frames to the run log, so
:class:`~mavstealth.runlog.flown_track.FlownTrackStream` builds the same ``/flown/*`` channels.

The reader is a system id of its own (254, component 191), never the ground station's: it
sends no HEARTBEAT, so the vehicle's ground-station failsafe still watches the real one.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Sequence

from mavstealth.model.frame_record import Direction, FrameRecord
from sim.sitl.harness import BASE_PORT, PORT_STRIDE

TELEMETRY_TCP_OFFSET = 3  # SERIAL2: TCP 5763 + 10 N
READER_SYSID = 254
READER_COMPID = 191
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GLOBAL_POSITION_INT_ID = 33
MISSION_CURRENT_ID = 42
MISSION_CURRENT_HZ = 1.0  # the held windows' fallback when a MISSION_ITEM_REACHED is lost
REQUEST_PERIOD_S = 5.0  # ask for the positions again this often (wall)
CONNECT_TIMEOUT_S = 30.0


def telemetry_endpoint(instance: int) -> str:
    """The instance's third MAVLink port (SERIAL2), read by :class:`FleetTelemetry`."""
    return f"tcp:127.0.0.1:{BASE_PORT + PORT_STRIDE * instance + TELEMETRY_TCP_OFFSET}"


class FleetTelemetry:
    """Reads every vehicle's SERIAL2 in a thread of its own and hands each frame to ``sink``.

    Parameters
    ----------
    vehicles : sequence of :class:`~sim.sitl.harness.SitlVehicle`
        The running instances (``instance``, ``sysid``, ``label``).
    sink : callable
        Called with each :class:`FrameRecord` (from the readers' threads: make it thread-safe,
        as :func:`mavstealth.cli.live_view.live_sink` is).
    position_hz : float
        GLOBAL_POSITION_INT rate asked for, per second of the vehicle's clock (in (0, 50]).
    """

    def __init__(self, vehicles: Sequence, sink: Callable[[FrameRecord], None], *, position_hz: float = 5.0):
        if not 0 < position_hz <= 50:
            raise ValueError(f"position_hz {position_hz!r}: must be in (0, 50]")
        self.vehicles = tuple(vehicles)
        self.sink = sink
        self.position_hz = float(position_hz)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.frames = {v.label: 0 for v in self.vehicles}
        self.errors: dict[str, str] = {}

    def __enter__(self) -> FleetTelemetry:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        for v in self.vehicles:
            t = threading.Thread(target=self._read, args=(v,), name=f"telemetry-{v.label}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
        self._threads.clear()

    def _connect(self, v):
        from pymavlink import mavutil

        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while not self._stop.is_set():
            try:
                return mavutil.mavlink_connection(telemetry_endpoint(v.instance), source_system=READER_SYSID,
                                                  source_component=READER_COMPID, autoreconnect=True)
            except OSError as exc:
                if time.monotonic() > deadline:
                    self.errors[v.label] = f"{telemetry_endpoint(v.instance)}: {exc}"
                    return None
                self._stop.wait(0.5)
        return None

    def _request(self, conn, v) -> None:
        for msg_id, hz in ((GLOBAL_POSITION_INT_ID, self.position_hz), (MISSION_CURRENT_ID, MISSION_CURRENT_HZ)):
            conn.mav.command_long_send(v.sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)

    def _read(self, v) -> None:
        conn = self._connect(v)
        if conn is None:
            return
        try:
            asked = -REQUEST_PERIOD_S
            while not self._stop.is_set():
                now = time.monotonic()
                if now - asked >= REQUEST_PERIOD_S:
                    self._request(conn, v)
                    asked = now
                msg = conn.recv_match(blocking=True, timeout=0.2)
                if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != v.sysid:
                    continue
                self.frames[v.label] += 1
                self.sink(FrameRecord(time.time_ns(), Direction.RECEIVED, v.label, msg.get_type(), msg.get_msgId(),
                                      msg.get_srcSystem(), msg.get_srcComponent(), bytes(msg.get_msgbuf()),
                                      msg.to_dict()))
        except OSError as exc:  # the instance stopped under us: said by the caller
            self.errors[v.label] = f"{telemetry_endpoint(v.instance)}: {exc}"
        finally:
            conn.close()


__all__ = ["FleetTelemetry", "telemetry_endpoint"]
