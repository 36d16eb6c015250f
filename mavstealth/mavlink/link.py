"""A pymavlink connection shared by the vehicles behind it, with per-vehicle routing and signing.

:class:`Link` opens one connection string (MAVLink 2 always), sends our ground-station
heartbeat at 1 Hz, and runs one reader thread that hands every received message to the
:class:`VehicleChannel` of its source (system, component). Several vehicles behind one router
each get their own channel, so replies are never mixed up. A channel runs the sans-IO
transfers of :mod:`mavstealth.mavlink.protocol` (and :class:`CommandExchange`) to completion.

Signing (MAVLink 2): the key is SHA-256 of a passphrase (as MAVProxy's ``signing setup`` and
Mission Planner derive it) or 32 bytes from a key file (raw, or 64 hex digits). With a key every
frame we send is signed, and frames we receive are accepted only when correctly signed with a
timestamp that moves forward per stream (hash checked first: :func:`check_signature_hash_first`,
the verifier of :mod:`mavstealth.mavlink.signing`).

Signing across restarts (the MAVLink signing spec's timestamp rules, as the vehicles keep
theirs): a link keeps its signing state in a :class:`~mavstealth.mavlink.signing.SigningState`
file of its own (:func:`gcs_state_path`: per key, our ids and the connection), read at
:meth:`Link.open`. We never send a timestamp at or above the persisted one (a lease, renewed
:data:`SIGNING_LEASE_UNITS` ahead and saved *before* the frame that needs it is sent), and a
restarted link starts from ``max(wall clock, lease)``: it never reuses a timestamp it sent
before, even after a kill or a clock stepped back. The streams received are saved with each
lease and at :meth:`Link.close`, so a vehicle frame captured before a restart is replayed after
it only if it arrived in the last lease period before a kill.

Every frame sent or received can be handed to a ``frame_sink`` (:class:`FrameRecord`) for the
MCAP log.
"""

from __future__ import annotations

import collections
import os
import selectors
import threading
import time
import types
from dataclasses import dataclass

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 framing and signing
from pymavlink import mavutil  # noqa: E402

from mavstealth.mavlink.datagram import parse_datagram  # noqa: E402
from mavstealth.model.errors import LinkError, MissionTimeout  # noqa: E402
from mavstealth.mavlink.fleet import ConnectionString, Transport  # noqa: E402
from mavstealth.model.frame_record import Direction, FrameRecord, FrameSink  # noqa: E402
from mavstealth.mavlink.protocol import Ids, mavlink  # noqa: E402
from mavstealth.mavlink.params import ParamRead, ParamSet  # noqa: E402
from mavstealth.mavlink.signing import (  # noqa: E402,F401  (SigningKey: re-exported for callers)
    TIMESTAMP_UNITS_PER_S, SignatureCheck, SigningKey, SigningState, check_signed_frame, default_state_dir,
    frame_timestamp,
)

GCS_SYSID = 255
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_RESULT_ACCEPTED = 0
MAV_CMD_REQUEST_MESSAGE = 512
MAV_RESULT_IN_PROGRESS = 5
SIGNING_LEASE_UNITS = TIMESTAMP_UNITS_PER_S  # 1 s of signing timestamps ahead of the last frame sent


def gcs_state_path(state_dir, secret: bytes, connection, gcs_sysid: int, gcs_compid: int):
    """The signing state file of one ground-station link: ``state_dir`` (default
    :func:`~mavstealth.mavlink.signing.default_state_dir` of the key) /
    ``gcs-<sysid>-<compid>-<connection id>.json``; one per connection, since vehicles on
    separate connections may share a sysid (ArduCopters all report MAV_SYSID 1)."""
    import hashlib
    import pathlib

    base = pathlib.Path(state_dir) if state_dir is not None else default_state_dir(secret)
    conn_id = hashlib.sha256(str(connection).encode("utf-8")).hexdigest()[:12]
    return base / f"gcs-{gcs_sysid}-{gcs_compid}-{conn_id}.json"


@dataclass(frozen=True)
class HeartbeatInfo:
    """What a vehicle's HEARTBEAT says about it; ``time_s`` is our monotonic clock."""

    autopilot: int
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    time_s: float

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def is_px4(self) -> bool:
        return self.autopilot == MAV_AUTOPILOT_PX4


class CommandExchange:
    """COMMAND_LONG until its COMMAND_ACK, resent with an increasing confirmation (sans-IO)."""

    phase = "command"

    def __init__(self, ids: Ids, vehicle: str, command: int, params=(0, 0, 0, 0, 0, 0, 0),
                 timeout_s: float = 1.5, retries: int = 5, name: str | None = None):
        self.ids = ids
        self.vehicle = vehicle
        self.command = int(command)
        self.params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        self.timeout_s = timeout_s
        self.max_retries = retries
        self.name = name or _enum_name("MAV_CMD", command)
        self.phase = self.name
        self.done = False
        self.error: Exception | None = None
        self.deadline_s: float | None = None
        self.retries = 0
        self.ignored = 0
        self.result: int | None = None
        self._started_s = 0.0

    @property
    def finished(self) -> bool:
        return self.done or self.error is not None

    def _msg(self):
        return mavlink.MAVLink_command_long_message(self.ids.target_system, self.ids.target_component,
                                                    self.command, self.retries, *self.params)

    def start(self, now_s: float) -> list:
        self._started_s = now_s
        self.deadline_s = now_s + self.timeout_s
        return [self._msg()]

    def handle(self, msg, now_s: float) -> list:
        if self.finished or msg.get_type() != "COMMAND_ACK" or msg.command != self.command:
            return []
        if (msg.get_srcSystem() != self.ids.target_system
                or getattr(msg, "target_system", 0) not in (0, self.ids.own_system)):
            self.ignored += 1
            return []
        if msg.result == MAV_RESULT_IN_PROGRESS:
            self.deadline_s = now_s + self.timeout_s
            return []
        self.result = msg.result
        self.deadline_s = None
        if msg.result == MAV_RESULT_ACCEPTED:
            self.done = True
        else:
            self.error = LinkError(f"{self.vehicle}: {self.name} refused with "
                                   f"{_enum_name('MAV_RESULT', msg.result)} ({msg.result})")
        return []

    def poll(self, now_s: float) -> list:
        if self.finished or self.deadline_s is None or now_s < self.deadline_s:
            return []
        if self.retries >= self.max_retries:
            self.error = MissionTimeout(self.vehicle, self.name, "COMMAND_ACK", self.retries,
                                        now_s - self._started_s)
            self.deadline_s = None
            return []
        self.retries += 1
        self.deadline_s = now_s + self.timeout_s
        return [self._msg()]


def check_signature_hash_first(mav, msgbuf, src_system: int, src_component: int) -> bool:
    """pymavlink's ``MAVLink.check_signature`` with the hash checked before the timestamp.

    The verdict is :func:`mavstealth.mavlink.signing.check_signed_frame`'s, on pymavlink's own
    signing state (``mav.signing.stream_timestamps`` and ``timestamp``).
    """
    verdict = check_signed_frame(mav.signing.secret_key, bytes(msgbuf), src_system, src_component,
                                 mav.signing.stream_timestamps, mav.signing.timestamp)
    if verdict is not SignatureCheck.OK:
        return False
    mav.signing.timestamp = max(mav.signing.timestamp, frame_timestamp(msgbuf))
    return True


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


class VehicleChannel:
    """The messages of one vehicle (system, component) on a :class:`Link`."""

    def __init__(self, link: "Link", sysid: int, compid: int, name: str):
        self.link = link
        self.sysid = sysid
        self.compid = compid
        self.name = name
        self.ids = Ids(link.gcs_sysid, link.gcs_compid, sysid, compid)
        self.heartbeat: HeartbeatInfo | None = None
        self.first_heartbeat_s: float | None = None
        self._heartbeat_event = threading.Event()
        self._lock = threading.Lock()  # guards the active transfer
        self._active = None
        self._on_progress = None
        self._wake = threading.Event()
        self._armed_s = 0.0  # when the driver of the active transfer wakes on its own (monotonic)
        self.statustexts: collections.deque = collections.deque(maxlen=64)  # (time_s, severity, text)
        self.sys_status = None  # the latest SYS_STATUS (pre-arm health), if the vehicle sends one
        self.position = None  # (our monotonic receive time, the latest GLOBAL_POSITION_INT)
        # the vehicle's own clock: (our monotonic receive time, time_boot_ms) of its latest
        # time-stamped messages (SYSTEM_TIME, GLOBAL_POSITION_INT, ATTITUDE, ...)
        self.clock: collections.deque = collections.deque(maxlen=256)

    def _deliver(self, msg, now_s: float) -> None:
        """Called by the link's reader thread: replies go out from here, with no thread hop."""
        if msg.get_type() == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS:
                return
            self.heartbeat = HeartbeatInfo(msg.autopilot, msg.type, msg.base_mode, msg.custom_mode,
                                           msg.system_status, now_s)
            if self.first_heartbeat_s is None:
                self.first_heartbeat_s = now_s
            self._heartbeat_event.set()
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            self.clock.append((now_s, boot_ms))
        if msg.get_type() == "STATUSTEXT":  # the vehicle's reasons (e.g. why it refuses to arm)
            self.statustexts.append((now_s, msg.severity, msg.text))
        elif msg.get_type() == "SYS_STATUS":
            self.sys_status = msg
        elif msg.get_type() == "GLOBAL_POSITION_INT":
            self.position = (now_s, msg)  # the latest, with our monotonic receive time
        with self._lock:
            transfer = self._active
            if transfer is None or transfer.finished:
                return
            outs = transfer.handle(msg, now_s)
            for out in outs:
                self.send(out)
            # Wake the driver only when it must act before it would wake anyway: the transfer
            # ended, or its deadline moved earlier than the one the driver sleeps until. A
            # deadline moved later is served when the driver wakes at the old one and re-arms
            # (one thread switch per timeout period instead of one per reply).
            deadline = transfer.deadline_s
            wake = transfer.finished or (deadline is not None and deadline < self._armed_s)
            if wake:
                self._wake.set()
        if self._on_progress is not None:
            self._on_progress(transfer)

    def wait_heartbeat(self, timeout_s: float, request_period_s: float = 0.5) -> HeartbeatInfo:
        """The vehicle's first HEARTBEAT; :class:`MissionTimeout` if none comes in time.

        While waiting, a REQUEST_MESSAGE(HEARTBEAT) goes out every ``request_period_s`` so that a
        vehicle that supports it answers at once instead of at its next 1 Hz beat (one that
        does not simply refuses the command, which is ignored here).
        """
        t0 = time.monotonic()
        request = mavlink.MAVLink_command_long_message(self.sysid, self.compid, MAV_CMD_REQUEST_MESSAGE,
                                                       0, 0, 0, 0, 0, 0, 0, 0)
        tries = 0
        while not self._heartbeat_event.is_set():
            left = timeout_s - (time.monotonic() - t0)
            if left <= 0:
                break
            self.send(request)
            tries += 1
            self._heartbeat_event.wait(min(request_period_s, left))
        if not self._heartbeat_event.is_set():
            hint = ""
            if self.link.signing_key is not None and self.link.bad_signatures:
                hint = (f"; {self.link.bad_signatures} frames on this link failed the signature "
                        "check (is the key the vehicle's?)")
            elif self.link.unrouted_sources:
                seen = ", ".join(f"{s}/{c}" for s, c in sorted(self.link.unrouted_sources)[:5])
                hint = f"; the link hears other systems (sysid/compid {seen}): wrong sysid?"
            raise MissionTimeout(self.name, f"heartbeat on {self.link.connection}",
                                 f"HEARTBEAT from sysid {self.sysid} compid {self.compid}{hint}",
                                 tries, time.monotonic() - t0)
        return self.heartbeat

    def send(self, msg) -> None:
        self.link.send(msg, self.name)

    def boot_ms_after(self, host_s: float) -> int | None:
        """The vehicle clock (``time_boot_ms``) of its first time-stamped message received after
        our monotonic ``host_s``; None if none came since. (Should the first one have left the
        kept history, the oldest kept is later still: a later reading, never an earlier one.)"""
        return next((ms for t, ms in list(self.clock) if t > host_s), None)

    def boot_ms_now(self) -> int | None:
        """The vehicle clock of its latest time-stamped message (None: it sent none)."""
        return self.clock[-1][1] if self.clock else None

    def run(self, transfer, on_progress=None):
        """Drive a sans-IO transfer to its end; returns it, or raises its error.

        Replies are handled in the link's reader thread as they arrive (:meth:`_deliver`);
        this thread only starts the transfer and serves its deadlines.
        """
        with self._lock:
            self._on_progress = on_progress
            self._wake.clear()
            for out in transfer.start(time.monotonic()):
                self.send(out)
            self._active = transfer
        try:
            while True:
                with self._lock:
                    now = time.monotonic()
                    for out in transfer.poll(now):
                        self.send(out)
                    if transfer.finished:
                        break
                    deadline = transfer.deadline_s
                    self._armed_s = deadline if deadline is not None else now + 0.5
                    self._wake.clear()  # under the lock: a later _deliver's set() is never lost
                self._wake.wait(max(0.0, self._armed_s - time.monotonic()))
        finally:
            with self._lock:
                self._active = None
                self._on_progress = None
        if transfer.error is not None:
            raise transfer.error
        return transfer

    def command(self, command: int, params=(), timeout_s: float = 1.5, retries: int = 5,
                name: str | None = None) -> CommandExchange:
        """Send a COMMAND_LONG and wait for its accepted COMMAND_ACK."""
        return self.run(CommandExchange(self.ids, self.name, command, params, timeout_s, retries, name))

    def read_params(self, names, timeout_s: float = 1.5, retries: int = 2) -> ParamRead:
        """PARAM_REQUEST_READ of ``names``: the transfer, with ``values`` and ``missing``."""
        return self.run(ParamRead(self.ids, self.name, names, timeout_s, retries))

    def set_params(self, values, timeout_s: float = 1.5, retries: int = 5) -> ParamSet:
        """PARAM_SET of ``values`` (name -> value); each answered with the value the vehicle holds."""
        return self.run(ParamSet(self.ids, self.name, values, timeout_s, retries))


class Link:
    """One MAVLink connection, opened on :meth:`open` (or ``with Link(...) as link``).

    Parameters
    ----------
    connection : ConnectionString
    gcs_sysid, gcs_compid : int
        Our ids (255/190, a mission planner, by default).
    signing_key : SigningKey, optional
        Sign every frame sent; accept only frames signed with this key.
    frame_sink : callable, optional
        Called with a :class:`FrameRecord` for every frame sent and received (from the
        reader thread for received ones).
    heartbeat_period_s : float
        Period of our GCS HEARTBEAT (a vehicle behind ``udpout`` learns our address from it).
    signing_state_dir : path, optional
        With ``signing_key``: the directory of the link's signing state file
        (:func:`gcs_state_path`; default ``$XDG_STATE_HOME/mavstealth/signing/<key id>``).
    """

    def __init__(self, connection: ConnectionString, *, gcs_sysid: int = GCS_SYSID,
                 gcs_compid: int = GCS_COMPID, signing_key: SigningKey | None = None,
                 frame_sink: FrameSink | None = None, heartbeat_period_s: float = 1.0,
                 signing_state_dir=None):
        self.connection = connection
        self.signing_state: SigningState | None = None
        if signing_key is not None:
            self.signing_state = SigningState(gcs_state_path(signing_state_dir, signing_key.secret, connection,
                                                             gcs_sysid, gcs_compid), signing_key.secret)
        self._signing_lease = 0  # every timestamp sent is below this saved one
        self.gcs_sysid = gcs_sysid
        self.gcs_compid = gcs_compid
        self.signing_key = signing_key
        self.frame_sink = frame_sink
        self.heartbeat_period_s = heartbeat_period_s
        self.conn = None
        self.bad_signatures = 0
        self.bad_frames = 0
        self.unrouted_sources: set[tuple[int, int]] = set()
        self.frames_sent = 0
        self.frames_received = 0
        self._channels: dict[tuple[int, int], VehicleChannel] = {}
        self.vehicles_heard: dict[tuple[int, int], float] = {}  # autopilot heartbeats: (sysid, compid) -> first time
        self._vehicle_heard = threading.Event()
        self._names_by_sysid: dict[int, str] = {}
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def channel(self, sysid: int, compid: int = 1, name: str | None = None) -> VehicleChannel:
        """The channel of the vehicle (sysid, compid); created on first use."""
        key = (sysid, compid)
        if key not in self._channels:
            self._channels[key] = VehicleChannel(self, sysid, compid, name or f"sysid {sysid}")
            self._names_by_sysid[sysid] = self._channels[key].name
        return self._channels[key]

    def vehicle_ids(self, timeout_s: float, settle_s: float = 0.0) -> tuple[int, int]:
        """(sysid, compid) of the one autopilot heartbeating on this connection (``sysid = "auto"``).

        Waits up to ``timeout_s`` for the first autopilot HEARTBEAT (one whose autopilot is not
        MAV_AUTOPILOT_INVALID: not a GCS, gimbal or companion), then ``settle_s`` more for
        others. Several autopilots with different sysids are a :class:`LinkError`: the ids
        cannot be guessed on a shared link.
        """
        t0 = time.monotonic()
        if not self._vehicle_heard.wait(timeout_s):
            hint = (f"; {self.bad_signatures} frames failed the signature check"
                    if self.signing_key is not None and self.bad_signatures else "")
            raise MissionTimeout(str(self.connection), "sysid from heartbeat", f"an autopilot HEARTBEAT{hint}",
                                 0, time.monotonic() - t0)
        if settle_s > 0:
            time.sleep(settle_s)
        heard = sorted(self.vehicles_heard, key=self.vehicles_heard.get)
        sysids = sorted({s for s, _ in heard})
        if len(sysids) > 1:
            raise LinkError(f"{self.connection}: heartbeats of {len(sysids)} autopilots (sysid "
                            f"{', '.join(map(str, sysids))}): the sysid cannot be taken from the heartbeat "
                            "on a shared link; name each vehicle's sysid in the fleet file")
        return heard[0]

    def open(self) -> "Link":
        c = self.connection
        saved = self.signing_state.load() if self.signing_state is not None else None  # before the socket
        try:
            if c.transport is Transport.SERIAL:
                conn = mavutil.mavlink_connection(c.device, baud=c.baud, source_system=self.gcs_sysid,
                                                  source_component=self.gcs_compid, autoreconnect=True)
            else:
                conn = mavutil.mavlink_connection(c.pymavlink_device, source_system=self.gcs_sysid,
                                                  source_component=self.gcs_compid)
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {c}: {exc}") from None
        if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
            conn.close()
            raise LinkError("pymavlink was imported before MAVLINK20=1 was set: MAVLink 1 cannot "
                            "carry MISSION_ITEM_INT mission types or signing; import mavstealth.mavlink.link first")
        conn.mav.robust_parsing = True
        if self.signing_key is not None:
            conn.setup_signing(self.signing_key.secret, sign_outgoing=True, allow_unsigned_callback=None)
            conn.mav.check_signature = types.MethodType(check_signature_hash_first, conn.mav)
            streams, lease = saved
            signing = conn.mav.signing
            for stream, stamp in streams.items():
                signing.stream_timestamps[stream] = max(stamp, signing.stream_timestamps.get(stream, 0))
            signing.timestamp = max(signing.timestamp, lease)  # never below what was sent before
            self._signing_lease = 0  # renewed (and saved) before the first frame
        self.conn = conn
        if c.transport is not Transport.SERIAL and getattr(conn, "fd", None) is not None:
            _HUB.add(self)  # one thread reads every network link and sends their heartbeats
        else:
            for target in (self._read_loop, self._heartbeat_loop):
                t = threading.Thread(target=target, name=f"link {c} {target.__name__}", daemon=True)
                t.start()
                self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        _HUB.remove(self)
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self.conn is not None:
            try:
                if self.signing_state is not None and self._signing_lease:
                    with self._send_lock:
                        self._save_signing(self._signing_lease)
            finally:
                self.conn.close()
                self.conn = None

    def _save_signing(self, lease: int) -> None:
        """Save the received streams and ``lease`` (caller holds the send lock)."""
        signing = self.conn.mav.signing
        self.signing_state.save(dict(signing.stream_timestamps), max(lease, signing.timestamp))

    def _renew_signing_lease(self) -> None:
        """Before a frame is sent: the saved lease must lie above its timestamp (send lock held)."""
        signing = self.conn.mav.signing
        if signing.timestamp + 1 >= self._signing_lease:
            lease = signing.timestamp + 1 + SIGNING_LEASE_UNITS
            self._save_signing(lease)
            self._signing_lease = lease

    def __enter__(self) -> "Link":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, msg, vehicle: str = "") -> None:
        """Pack (sign) and send one message; thread-safe."""
        if self.conn is None:
            raise LinkError(f"{self.connection}: link is not open")
        with self._send_lock:
            if self.signing_state is not None:
                self._renew_signing_lease()
            self.conn.mav.send(msg)
            self.frames_sent += 1
            raw = bytes(msg.get_msgbuf()) if self.frame_sink is not None else b""
        if self.frame_sink is not None:
            if not vehicle:
                vehicle = self._names_by_sysid.get(getattr(msg, "target_system", -1), str(self.connection))
            self.frame_sink(FrameRecord(time.time_ns(), Direction.SENT, vehicle, msg.get_type(),
                                        msg.get_msgId(), self.gcs_sysid, self.gcs_compid, raw,
                                        msg.to_dict()))

    def _send_heartbeat(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        try:
            self.send(hb, str(self.connection))
        except (OSError, LinkError):
            pass

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            self._send_heartbeat()
            self._stop.wait(self.heartbeat_period_s)

    def _read_loop(self) -> None:
        conn = self.conn
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            if msg is not None:
                self._dispatch(msg)

    def _drain(self) -> None:
        """Every message the connection has buffered (the hub calls this when readable)."""
        conn = self.conn
        if isinstance(conn, mavutil.mavudp):
            self._drain_udp(conn)
            return
        while conn is not None and not self._stop.is_set():
            try:
                msg = conn.recv_msg()
            except (OSError, ValueError):
                return
            if msg is None:
                return
            self._dispatch(msg)

    def _drain_udp(self, conn) -> None:
        """UDP: every datagram waiting, each parsed whole (:func:`~mavstealth.mavlink.datagram.parse_datagram`)
        and dispatched.

        What ``mavudp.recv_msg`` does minus ``post_message`` (pymavlink's per-sysid message cache
        and loss counters, which nothing here reads): the same parser, signature check and
        ``BAD_DATA`` frames, without one ``recv_msg`` call and one cache update per message.
        """
        while not self._stop.is_set():
            try:
                data = conn.recv()
            except (OSError, ValueError):
                return
            if not data:
                return
            if conn.first_byte:
                conn.auto_mavlink_version(data)
            try:
                msgs = parse_datagram(conn.mav, data)
            except (OSError, ValueError):
                return
            for msg in msgs:
                self._dispatch(msg)

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.bad_signatures += 1
            else:
                self.bad_frames += 1
            return
        now = time.monotonic()
        self.frames_received += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and msg.type != MAV_TYPE_GCS and msg.autopilot != MAV_AUTOPILOT_INVALID:
            if src not in self.vehicles_heard:
                self.vehicles_heard[src] = now
                self._vehicle_heard.set()
        ch = self._channels.get(src) or self._channels.get((src[0], 0))
        if self.frame_sink is not None:
            name = ch.name if ch is not None else f"sysid {src[0]}"
            self.frame_sink(FrameRecord(time.time_ns(), Direction.RECEIVED, name, kind,
                                        msg.get_msgId(), src[0], src[1], bytes(msg.get_msgbuf()),
                                        msg.to_dict()))
        if ch is None:
            if src != (self.gcs_sysid, self.gcs_compid):
                self.unrouted_sources.add(src)
            return
        ch._deliver(msg, now)


class _Hub:
    """One daemon thread for every open network :class:`Link`: a selector over their sockets
    (replies are handled as they arrive, see :meth:`VehicleChannel._deliver`) and their
    heartbeats. 31 links thus cost one thread instead of 62, and no GIL convoy."""

    def __init__(self):
        self._lock = threading.Lock()
        self._pending: list[tuple[str, Link, threading.Event]] = []
        self._links: dict[Link, float] = {}  # link -> next heartbeat time
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)

    def _request(self, op: str, link: Link) -> None:
        done = threading.Event()
        with self._lock:
            self._pending.append((op, link, done))
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._loop, name="mavstealth link hub", daemon=True)
                self._thread.start()
        os.write(self._wake_w, b"x")
        done.wait(5.0)

    def add(self, link: Link) -> None:
        self._request("add", link)

    def remove(self, link: Link) -> None:
        with self._lock:
            known = link in self._links or any(p[1] is link for p in self._pending)
        if known:
            self._request("remove", link)

    def _loop(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        while True:
            with self._lock:
                pending, self._pending = self._pending, []
            for op, link, done in pending:
                if op == "add":
                    if link.conn is not None:
                        sel.register(link.conn.fd, selectors.EVENT_READ, link)
                        self._links[link] = time.monotonic()
                elif link in self._links:
                    sel.unregister(link.conn.fd)
                    del self._links[link]
                done.set()
            now = time.monotonic()
            for link, due in list(self._links.items()):
                if now >= due:
                    link._send_heartbeat()
                    self._links[link] = now + link.heartbeat_period_s
            timeout = max(0.0, min(self._links.values(), default=now + 1.0) - time.monotonic())
            for key, _ in sel.select(min(timeout, 1.0)):
                if key.data is None:
                    try:
                        os.read(self._wake_r, 4096)
                    except BlockingIOError:
                        pass
                elif key.data in self._links:
                    try:
                        key.data._drain()
                    except Exception:  # a bug in one link's handling must not stop the others
                        key.data.bad_frames += 1


_HUB = _Hub()
