"""One simulated vehicle as a MAVLink 2 endpoint on a UDP socket.

The vehicle binds ``host:port`` (loopback by default); a ground station sends to that port
and the vehicle answers every address it has heard a valid frame from (signed, where signing
is required; an address that sent nothing valid gets nothing) and, optionally, a configured GCS
address it pushes to from the start. It speaks MAVLink 2 through pymavlink
(dialect ardupilotmega, which includes common):

- HEARTBEAT (quadrotor, ArduPilot or PX4 flavour, base/custom mode showing armed and the
  mission mode), EXTENDED_SYS_STATE, GLOBAL_POSITION_INT, MISSION_CURRENT at configurable
  rates (``SET_MESSAGE_INTERVAL`` changes them, clamped to [:data:`MIN_STREAM_RATE_HZ`,
  :data:`MAX_STREAM_RATE_HZ`]), MISSION_ITEM_REACHED when an item is reached;
- the mission protocol of :mod:`sim.mavlink.mission_server` (atomic uploads);
- COMMAND_LONG / COMMAND_INT: ARM_DISARM (400), DO_SET_MODE (176), MISSION_START (300),
  DO_SET_MISSION_CURRENT (224), REQUEST_MESSAGE (512), SET_MESSAGE_INTERVAL (511),
  REQUEST_AUTOPILOT_CAPABILITIES (520), each answered with COMMAND_ACK; the SET_MODE message;
- optional required signing (:mod:`mavstealth.mavlink.signing`): unsigned, wrongly signed, replayed and stale
  frames are dropped before they reach any handler, and the vehicle signs what it sends.

Every frame sent or accepted can be handed to a :data:`mavstealth.model.frame_record.FrameSink`.
The flight itself is a :class:`Flight` (see :mod:`sim.mavlink.flight_link`); without one the vehicle
stands at its home position.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import enum  # noqa: E402
import errno  # noqa: E402
import math  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Protocol  # noqa: E402

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavstealth.mavlink.datagram import parse_datagram  # noqa: E402
from mavstealth.model.errors import LinkError, MissionError  # noqa: E402
from mavstealth.model.frame_record import Direction, FrameRecord, FrameSink  # noqa: E402
from mavstealth.model.mission_item import Autopilot, MissionItem  # noqa: E402

from sim.mavlink.mission_server import (  # noqa: E402
    CurrentSet, FenceCommitted, MissionCleared, MissionCommitted, MissionServer, MissionServerConfig, Send,
)
from mavstealth.mavlink.signing import SignatureCheck, SignatureVerifier, SigningState  # noqa: E402
from sim.core.params import VehicleParams  # noqa: E402
from sim.mavlink.param_server import ParamServer, vehicle_parameters  # noqa: E402
from mavstealth.model.geofence import Geofence  # noqa: E402


class FlightMode(enum.Enum):
    """The modes the sim vehicle implements. Anything else is refused."""

    MANUAL = "manual"  # ArduCopter STABILIZE, PX4 MANUAL
    HOLD = "hold"  # ArduCopter LOITER, PX4 AUTO.LOITER
    GUIDED = "guided"  # ArduCopter GUIDED: holds, and flies SET_POSITION_TARGET_GLOBAL_INT targets
    MISSION = "mission"  # ArduCopter AUTO, PX4 AUTO.MISSION
    LAND = "land"  # ArduCopter LAND, PX4 AUTO.LAND: down where it is, then disarmed (the mission is kept)


# ArduCopter custom_mode numbers
_ARDU_MODES = {FlightMode.MANUAL: 0, FlightMode.MISSION: 3, FlightMode.GUIDED: 4, FlightMode.HOLD: 5,
               FlightMode.LAND: 9}
# PX4 (main_mode, sub_mode): custom_mode = main << 16 | sub << 24
_PX4_MODES = {FlightMode.MANUAL: (1, 0), FlightMode.HOLD: (4, 3), FlightMode.MISSION: (4, 4),
              FlightMode.LAND: (4, 6)}

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT = {Autopilot.ARDUPILOT: 3, Autopilot.PX4: 12}
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2


class MavResult(enum.IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class MavCommand(enum.IntEnum):
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    DO_SET_MISSION_CURRENT = 224
    MISSION_START = 300
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


ARM_FORCE_MAGIC = 21196
# ArduCopter's arming behaviour, served (and obeyed) by the ArduPilot-flavoured vehicles unless
# the configured parameters say otherwise: the motors are held ARMING_DELAY_SEC after arming
# (ArduCopter/config.h: 2 s; the 4.8 SITL has it built in, not as a parameter), and an armed
# vehicle left on the ground disarms after DISARM_DELAY s (ArduCopter's default 10; the sim's 0,
# off, so a vehicle armed by hand stays armed).
ARDUPILOT_ARMING_PARAMS = {"ARMING_DELAY_SEC": 2.0, "DISARM_DELAY": 0.0}
_UNSET = -1e9  # stands for a NaN/inf command parameter
MSG_ID = {"HEARTBEAT": 0, "SYS_STATUS": 1, "SYSTEM_TIME": 2, "GLOBAL_POSITION_INT": 33, "MISSION_CURRENT": 42,
          "AUTOPILOT_VERSION": 148, "EXTENDED_SYS_STATE": 245, "HOME_POSITION": 242}
STREAMED = ("HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_CURRENT", "EXTENDED_SYS_STATE")
MIN_STREAM_RATE_HZ = 0.01  # SET_MESSAGE_INTERVAL and configured rates are clamped to this range
MAX_STREAM_RATE_HZ = 50.0  # (ArduPilot's fastest stream rate); 0 still switches a stream off
MAV_PROTOCOL_CAPABILITY = 4 | 8 | 8192  # MISSION_INT | COMMAND_INT | MAVLINK2
FLIGHT_SW_VERSION = {Autopilot.ARDUPILOT: (4, 5, 7), Autopilot.PX4: (1, 15, 0)}


@dataclass(frozen=True)
class FlightState:
    """What the flight model tells the endpoint after a step.

    ``lat_deg``/``lon_deg`` WGS84, ``alt_rel_m`` above home, ``vel_ned_m_s`` north/east/down.
    """

    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    current_seq: int = 0
    landed: bool = True
    finished: bool = False
    time_s: float | None = None  # the flight model's time of this state (s); None: the wall clock
    unix_s: float | None = None  # the same as UTC (the model's epoch + time_s), for SYSTEM_TIME


class FlightEvent(enum.Enum):
    REACHED = "reached"  # a mission item was reached (MISSION_ITEM_REACHED)
    LANDED = "landed"  # on the ground after a landing: the vehicle disarms
    COMPLETE = "complete"  # the last item is done


class Flight(Protocol):
    """The flight model behind an endpoint (:class:`sim.mavlink.flight_link.VehicleFlight`).

    The owner of the model advances time; the endpoint only says what to fly and reads back.
    """

    def load_mission(self, items: tuple[MissionItem, ...], autopilot: Autopilot) -> None: ...

    def set_current(self, seq: int) -> None: ...

    def set_running(self, running: bool) -> None:
        """Fly the mission (armed and in mission mode) or hold position."""

    def restart(self, first_seq: int | None) -> None:
        """MISSION_START: run from ``first_seq`` (None: the current item)."""

    def land_here(self) -> None:
        """LAND: descend where it is and land (a LANDED event follows)."""

    def pop_events(self) -> list[tuple[FlightEvent, int]]:
        """(event, seq) since the last call."""

    def current_seq(self) -> int: ...

    def state(self) -> FlightState: ...


@dataclass(frozen=True)
class VehicleConfig:
    """One endpoint.

    Parameters
    ----------
    system_id, component_id : int
        MAVLink ids of the vehicle (component 1 = autopilot).
    port : int
        UDP port the vehicle binds on ``host``; 0: a free port the OS picks (read it back from
        :attr:`MavlinkVehicle.address` once open).
    autopilot : Autopilot
        Flavour of the heartbeat, modes and AUTOPILOT_VERSION.
    gcs_address : (host, port) or None
        Also send everything here from the start (a GCS listening with ``udpin``).
    rates_hz : dict
        Stream rates (wall clock) per message name; 0 switches a stream off, else in
        [MIN_STREAM_RATE_HZ, MAX_STREAM_RATE_HZ] (0.01-50 Hz).
    signing_key : bytes or None
        32-byte key; when set, the vehicle signs what it sends and drops wrongly signed,
        replayed and stale frames; ``require_signing`` decides whether unsigned input is
        dropped too.
    signing_state : path or None
        File where the signing streams and clock survive a restart
        (:class:`~mavstealth.mavlink.signing.SigningState`): read at :meth:`MavlinkVehicle.open`,
        written before the frames that advanced a stream are obeyed and at close, so a frame
        captured before a restart is refused after it. None: kept in memory only.
    home_lat_deg, home_lon_deg, home_alt_m : float
        Home position (alt AMSL) used when no flight model is attached.
    parameters : dict
        ArduCopter parameter values by name, answered to PARAM_REQUEST_READ / PARAM_SET
        (:mod:`sim.mavlink.param_server`); empty: those of the sim core's default
        ``VehicleParams``.
    """

    system_id: int
    port: int
    host: str = "127.0.0.1"
    component_id: int = 1
    autopilot: Autopilot = Autopilot.ARDUPILOT
    gcs_address: tuple[str, int] | None = None
    rates_hz: dict = field(default_factory=lambda: {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 4.0,
                                                     "MISSION_CURRENT": 1.0, "EXTENDED_SYS_STATE": 1.0})
    signing_key: bytes | None = None
    require_signing: bool = True
    signing_link_id: int = 0
    signing_state: str | os.PathLike | None = None
    mission: MissionServerConfig = MissionServerConfig()
    home_lat_deg: float = 0.0
    home_lon_deg: float = 0.0
    home_alt_m: float = 0.0
    peer_timeout_s: float = 30.0
    name: str = ""
    parameters: dict = field(default_factory=dict)

    def __post_init__(self):
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id = {self.system_id}: must be in [1, 255]")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port = {self.port}: must be in [0, 65535] (0: any free port)")
        for name, hz in self.rates_hz.items():
            if name not in STREAMED:
                raise ValueError(f"rates_hz[{name!r}]: not a streamed message; allowed {STREAMED}")
            if not (hz == 0 or MIN_STREAM_RATE_HZ <= hz <= MAX_STREAM_RATE_HZ):
                raise ValueError(f"rates_hz[{name!r}] = {hz}: must be 0 (off) or in "
                                 f"[{MIN_STREAM_RATE_HZ:g}, {MAX_STREAM_RATE_HZ:g}] Hz")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key has {len(self.signing_key)} bytes: must be 32")

    @property
    def label(self) -> str:
        return self.name or f"sysid {self.system_id}"


@dataclass
class VehicleStats:
    frames_received: int = 0
    frames_sent: int = 0
    frames_rejected: int = 0
    bad_datagrams: int = 0
    handler_errors: int = 0
    state_errors: int = 0  # signing state not written: the frames it covered were dropped
    last_handler_error: str = ""


class MavlinkVehicle:
    """A simulated vehicle answering MAVLink on one UDP socket.

    The owner drives it: :meth:`open`, then :meth:`on_readable` when the socket is readable,
    :meth:`tick` periodically (streams and protocol timeouts, wall clock) and, after it
    advanced the flight model, :meth:`after_flight_step`; :meth:`close` at the end.
    ``sim.mavlink.serve`` does this for many vehicles in one thread.
    """

    def __init__(self, config: VehicleConfig, flight: Flight | None = None,
                 items: tuple[MissionItem, ...] = (), frame_sink: FrameSink | None = None):
        self.config = config
        self.flight = flight
        self.frame_sink = frame_sink
        home = (round(config.home_lat_deg * 1e7), round(config.home_lon_deg * 1e7), config.home_alt_m)
        self.missions = MissionServer(config.system_id, config.component_id, config.mission, items,
                                      boot_s=time.monotonic(), home=home)
        values = dict(config.parameters or vehicle_parameters(VehicleParams(), config.system_id))
        if config.autopilot is Autopilot.ARDUPILOT:  # ArduCopter's arming behaviour (see _in_arming_delay)
            for name, value in ARDUPILOT_ARMING_PARAMS.items():
                values.setdefault(name, value)
        self.params = ParamServer(config.system_id, config.component_id, values,
                                  param_errors=config.autopilot is Autopilot.ARDUPILOT)
        self.flight_errors: list[str] = []
        self.fence_breaches: list[tuple[float, str]] = []  # (flight time s or nan, what), see _check_fence
        self._fence_breached = False
        self.armed = False
        self._armed_clock_s: float | None = None  # the vehicle clock at the ARM (arming delay)
        self._idle_since_s: float | None = None  # armed on the ground, not flying (auto-disarm)
        self._held_start: tuple | None = None  # a start held back by the arming delay: ("run",) or ("restart", seq)
        self.mode = FlightMode.HOLD
        self.stats = VehicleStats()
        self.reached: list[int] = []
        self._mav = mavlink.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self.verifier: SignatureVerifier | None = None
        if config.signing_key is not None:
            state = SigningState(config.signing_state, config.signing_key) if config.signing_state else None
            self.verifier = SignatureVerifier(config.signing_key, state=state)
            self._mav.signing.secret_key = config.signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = config.signing_link_id
        self._intervals_s = {name: (1.0 / hz if hz > 0 else 0.0) for name, hz in config.rates_hz.items()}
        for name in STREAMED:
            self._intervals_s.setdefault(name, 0.0)
        self._next_due_s: dict[str, float] = {}
        self._peers: dict[tuple[str, int], float] = {}
        self._replan = False  # see on_readable
        self._sock: socket.socket | None = None
        self._boot_s = time.monotonic()
        if flight is not None:
            self._load_flight(tuple(items))

    # ------------------------------------------------------------------ socket
    def open(self) -> None:
        """Read the signing state (if any) and bind the UDP socket (non-blocking)."""
        if self.verifier is not None:
            self.verifier.load_state()
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, self.verifier.clock())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.config.host, self.config.port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"{self.config.label}: cannot bind udp {self.config.host}:{self.config.port} "
                            f"({exc.strerror})") from exc
        sock.setblocking(False)
        self._sock = sock
        self._boot_s = time.monotonic()
        self.missions.boot_s = self._boot_s

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            if self.verifier is not None:
                try:
                    self.verifier.save_state(self._mav.signing.timestamp, force=True)
                except LinkError as exc:
                    self.stats.state_errors += 1
                    self.stats.last_handler_error = str(exc)

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the vehicle listens on: the bound port while open (port 0 resolved)."""
        if self._sock is not None:
            return (self.config.host, self._sock.getsockname()[1])
        return (self.config.host, self.config.port)

    # ------------------------------------------------------------------ receive
    def on_readable(self, now_s: float) -> bool:
        """Drain the socket and handle every frame (``now_s``: ``time.monotonic()``).

        Returns whether :meth:`tick` must run again before the time it last returned: True
        unless every frame handled was a mid-transfer mission frame (an item or an item
        request) from a known peer, which moves no stream or protocol deadline earlier.
        """
        self._replan = False
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return self._replan
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # ICMP port unreachable from a peer that went away
                raise
            self.receive_datagram(data, addr, now_s)

    def receive_datagram(self, data: bytes, addr: tuple[str, int], now_s: float) -> None:
        """Handle one UDP datagram: whole frames only. A fresh parser per datagram (9 us), so a
        truncated or garbage datagram from one sender can never swallow the next one's frames."""
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parse_datagram(parser, data)
        except mavlink.MAVError:
            self.stats.bad_datagrams += 1
            return
        accepted = []
        authenticated = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_datagrams += 1
                continue
            raw = bytes(msg.get_msgbuf())
            if self.verifier is not None:
                verdict = self.verifier.check(raw, msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent())
                valid = verdict is SignatureCheck.OK or (
                    verdict is SignatureCheck.UNSIGNED and not self.config.require_signing)
                if not (valid or verdict is SignatureCheck.UNSIGNED_ALLOWED):
                    self.stats.frames_rejected += 1
                    continue
                authenticated = authenticated or valid
            else:
                authenticated = True
            accepted.append((msg, raw))
        if accepted and self.verifier is not None:
            try:  # the streams these frames advanced are on disk before any of them is obeyed
                self.verifier.save_state(self._mav.signing.timestamp)
            except LinkError as exc:
                self.stats.state_errors += 1
                self.stats.last_handler_error = str(exc)
                return
        if authenticated:
            # The vehicle sends only to addresses that sent a valid frame (signed, where signing
            # is required; RADIO_STATUS, accepted unsigned, does not count): an unauthenticated
            # sender gets nothing, so it cannot turn the vehicle's streams on anyone (issue 13).
            if addr not in self._peers:
                self._replan = True  # a new peer gets its streams (HEARTBEAT first) at once
            self._peers[addr] = now_s
        for msg, raw in accepted:
            self.stats.frames_received += 1
            if self.frame_sink is not None:
                self._record(Direction.RECEIVED, msg, raw)
            try:
                self.handle(msg, now_s, addr)
            except Exception as exc:  # one bad frame must not stop the other vehicles
                self.stats.handler_errors += 1
                self.stats.last_handler_error = f"{msg.get_type()}: {exc!r}"

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg, now_s: float, addr: tuple[str, int] | None = None) -> None:
        """Handle one accepted message (sent from ``addr``)."""
        name = msg.get_type()
        if name not in _MID_TRANSFER:
            self._replan = True
        if name.startswith("MISSION_"):
            self._apply(self.missions.handle(msg, now_s, address=addr))
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif name.startswith("PARAM_"):
            for reply, fields in self.params.handle(msg):
                self._send(reply, fields)
        elif name == "SET_POSITION_TARGET_GLOBAL_INT":
            self._on_position_target(msg)
        elif name == "SET_MODE":
            if msg.target_system == self.config.system_id:
                mode = self._mode_from_custom(msg.custom_mode)
                if mode is not None:
                    self._set_mode(mode)

    def _apply(self, outputs) -> None:
        for out in outputs:
            if isinstance(out, Send):
                # a transfer's reply goes to its client alone (another client with the same
                # ids must not see, and act on, requests and acks that are not its own)
                to = out.to.address if out.to is not None else None
                self._send(out.msg_name, out.fields, None if to is None else [to])
            elif isinstance(out, MissionCommitted):
                self.reached.clear()
                self._load_flight(out.items)
            elif isinstance(out, MissionCleared):
                self.reached.clear()
                self._load_flight(())
            elif isinstance(out, FenceCommitted):
                self._fence_breached = False
            elif isinstance(out, CurrentSet):
                self._set_current(out.seq, announce=False)

    def _load_flight(self, items: tuple[MissionItem, ...]) -> None:
        if self.flight is None:
            return
        try:
            self.flight.load_mission(items, self.config.autopilot)
        except MissionError as exc:  # the protocol's checks should have refused it
            self.flight_errors.append(str(exc))
            self.flight.load_mission((), self.config.autopilot)
            return
        self.missions.current_seq = self.flight.current_seq()
        self._sync_flight()

    def _sync_flight(self) -> None:
        if self.flight is None:
            return
        if self.mission_running and self._in_arming_delay():
            self._held_start = self._held_start or ("run",)
            return
        if not self.mission_running:
            self._held_start = None
        self.flight.set_running(self.mission_running)

    def _on_position_target(self, msg) -> None:
        """ArduCopter GUIDED: a SET_POSITION_TARGET_GLOBAL_INT with a position (frame 5 AMSL or 6
        above home), and the velocity and acceleration it carries (the bits of ``type_mask`` that
        ignore them: zero), flown from now. Ignored outside GUIDED, on the ground, or without a
        position (as ArduCopter ignores targets outside GUIDED)."""
        if msg.target_system != self.config.system_id or msg.target_component not in (0, self.config.component_id):
            return
        if self.mode is not FlightMode.GUIDED or not self.armed or self.flight is None:
            return
        guided = getattr(self.flight, "guided_target", None)
        mask = int(msg.type_mask)
        if guided is None or mask & 0b111 or msg.coordinate_frame not in (5, 6):
            return
        alt = float(msg.alt) - (self.config.home_alt_m if msg.coordinate_frame == 5 else 0.0)
        vel = (0.0, 0.0, 0.0) if mask & 0b111000 else (msg.vx, msg.vy, msg.vz)
        acc = (0.0, 0.0, 0.0) if mask & 0b111000000 else (msg.afx, msg.afy, msg.afz)
        values = (msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt, *vel, *acc)
        if all(math.isfinite(v) for v in values):
            guided(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt, vel, acc)

    # ------------------------------------------------------------------ arming (ArduCopter's)
    def _clock_s(self) -> float:
        """The vehicle's clock (the flight model's sim time; without one, wall time since boot)."""
        s = self._state() if self.flight is not None else None
        if s is not None and s.time_s is not None:
            return s.time_s
        return time.monotonic() - self._boot_s

    def _param(self, name: str) -> float:
        return self.params.values.get(name, 0.0)

    def _in_arming_delay(self) -> bool:
        """ArduCopter holds the motors for ARMING_DELAY_SEC after arming: a mission started
        before then begins only when it has passed."""
        delay_s = self._param("ARMING_DELAY_SEC")
        return (self.armed and delay_s > 0 and self._armed_clock_s is not None
                and self._clock_s() < self._armed_clock_s + delay_s)

    def _restart(self, seq: int | None) -> None:
        if self._in_arming_delay():
            self._held_start = ("restart", seq)
            return
        self._held_start = None
        self.flight.restart(seq)

    def _disarm(self) -> None:
        self.armed = False
        self._armed_clock_s = self._idle_since_s = None
        self._held_start = None
        self._sync_flight()

    def _arming_step(self) -> None:
        """Release a start the arming delay held; disarm after DISARM_DELAY armed on the ground
        without flying (ArduCopter's auto-disarm; 0 switches it off, the sim's default)."""
        if not self.armed or self.flight is None:
            return
        if self._held_start is not None and not self._in_arming_delay():
            held, self._held_start = self._held_start, None
            if self.mission_running:
                if held[0] == "restart":
                    self.flight.restart(held[1])
                else:
                    self.flight.set_running(True)
        flying = self.mission_running and self._held_start is None
        now_s = self._clock_s()
        if flying or not self._state().landed:
            self._idle_since_s = None
            return
        if self._idle_since_s is None:
            self._idle_since_s = now_s
        disarm_s = self._param("DISARM_DELAY")
        if disarm_s > 0 and now_s - self._idle_since_s >= disarm_s:
            self._disarm()

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg) -> None:
        if msg.target_system != self.config.system_id or msg.target_component not in (0, self.config.component_id):
            return
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        # NaN/inf mean "unset" in MAVLink: make them a value no parameter accepts.
        p = [v if math.isfinite(v) else _UNSET for v in p]
        result = self._command_result(cmd, p, msg)
        self.send("COMMAND_ACK", command=cmd, result=int(result), progress=0, result_param2=0,
                  target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent())
        if cmd == MavCommand.REQUEST_MESSAGE and result == MavResult.ACCEPTED:
            self._send_requested(int(p[0]))
        elif cmd == MavCommand.REQUEST_AUTOPILOT_CAPABILITIES and result == MavResult.ACCEPTED:
            self._send_requested(MSG_ID["AUTOPILOT_VERSION"])

    def _command_result(self, cmd: int, p: list, msg) -> MavResult:
        if cmd == MavCommand.COMPONENT_ARM_DISARM:
            if p[0] == 1:
                if not self.armed:  # ArduPilot accepts an ARM while armed, and keeps its arming time
                    self.armed = True
                    self._armed_clock_s = self._clock_s()
                    self._idle_since_s = self._armed_clock_s
                self._sync_flight()
                return MavResult.ACCEPTED
            if p[0] == 0:
                state = self._state()
                if not state.landed and int(p[1]) != ARM_FORCE_MAGIC:
                    return MavResult.DENIED
                self._disarm()
                return MavResult.ACCEPTED
            return MavResult.DENIED
        if cmd == MavCommand.NAV_LAND:  # land here (lat/lon NaN); landing elsewhere is not modelled
            self._set_mode(FlightMode.LAND)
            return MavResult.ACCEPTED
        if cmd == MavCommand.DO_SET_MODE:
            mode = self._mode_from_command(p)
            if mode is None:
                return MavResult.DENIED
            self._set_mode(mode)
            return MavResult.ACCEPTED
        if cmd == MavCommand.MISSION_START:
            if not self.missions.mission:
                return MavResult.DENIED
            first = int(p[0])
            if 0 < first < len(self.missions.mission):
                self._set_current(first)
            self.mode = FlightMode.MISSION
            if self.flight is not None and self.armed:
                self._restart(first if 0 < first < len(self.missions.mission) else None)
            return MavResult.ACCEPTED
        if cmd == MavCommand.DO_SET_MISSION_CURRENT:
            seq = int(p[0])
            if not 0 <= seq < len(self.missions.mission):
                return MavResult.DENIED
            self._set_current(seq)
            return MavResult.ACCEPTED
        if cmd == MavCommand.REQUEST_MESSAGE:
            return MavResult.ACCEPTED if int(p[0]) in MSG_ID.values() else MavResult.UNSUPPORTED
        if cmd == MavCommand.REQUEST_AUTOPILOT_CAPABILITIES:
            return MavResult.ACCEPTED
        if cmd == MavCommand.SET_MESSAGE_INTERVAL:
            names = {v: k for k, v in MSG_ID.items()}
            name = names.get(int(p[0]))
            if name not in STREAMED:
                return MavResult.UNSUPPORTED
            interval_us = p[1]
            if interval_us == -1:
                self._intervals_s[name] = 0.0
            elif interval_us == 0:
                self._intervals_s[name] = 1.0 / self.config.rates_hz.get(name, 1.0) if self.config.rates_hz.get(name) else 0.0
            elif interval_us > 0:  # clamped: 1 us would be a datagram flood (issue 13)
                self._intervals_s[name] = min(max(interval_us * 1e-6, 1.0 / MAX_STREAM_RATE_HZ),
                                              1.0 / MIN_STREAM_RATE_HZ)
            else:
                return MavResult.DENIED
            self._next_due_s.pop(name, None)
            return MavResult.ACCEPTED
        return MavResult.UNSUPPORTED

    def _set_current(self, seq: int, announce: bool = True) -> None:
        """Make ``seq`` the current item; a vehicle flying its mission goes there now."""
        self.missions.current_seq = seq
        if self.flight is not None:
            self.flight.set_current(seq)
            if self.mission_running:
                self._restart(seq)
        if announce:
            self._send_mission_current()

    def _set_mode(self, mode: FlightMode) -> None:
        self.mode = mode
        self._sync_flight()
        if mode is FlightMode.LAND and self.armed:
            if self.flight is None or self._state().landed:
                self._disarm()
            else:
                self.flight.land_here()

    def _mode_from_command(self, p) -> FlightMode | None:
        if not int(p[0]) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if self.config.autopilot is Autopilot.ARDUPILOT:
            return self._mode_from_custom(int(p[1]))
        main, sub = int(p[1]), int(p[2])
        for mode, (m, s) in _PX4_MODES.items():
            if (m, s) == (main, sub):
                return mode
        return None

    def _mode_from_custom(self, custom_mode: int) -> FlightMode | None:
        if self.config.autopilot is Autopilot.ARDUPILOT:
            for mode, number in _ARDU_MODES.items():
                if number == custom_mode:
                    return mode
            return None
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for mode, (m, s) in _PX4_MODES.items():
            if (m, s) == (main, sub):
                return mode
        return None

    def custom_mode(self) -> int:
        if self.config.autopilot is Autopilot.ARDUPILOT:
            return _ARDU_MODES[self.mode]
        main, sub = _PX4_MODES.get(self.mode, _PX4_MODES[FlightMode.HOLD])
        return (main << 16) | (sub << 24)

    # ------------------------------------------------------------------ flight
    @property
    def mission_running(self) -> bool:
        return self.armed and self.mode is FlightMode.MISSION and bool(self.missions.mission)

    def after_flight_step(self) -> None:
        """Report what the flight did since the last call (the owner advanced the model)."""
        if self.flight is None:
            return
        self._arming_step()
        for kind, seq in self.flight.pop_events():
            if kind is FlightEvent.REACHED:
                self.reached.append(seq)
                self.send("MISSION_ITEM_REACHED", seq=seq)
            elif kind is FlightEvent.LANDED:
                self._disarm()  # autopilots disarm after landing
                if self.mode is FlightMode.LAND:  # the flight flew the LAND: it gets the mission back
                    self._load_flight(tuple(self.missions.mission))
            elif kind is FlightEvent.COMPLETE:
                self._send_mission_current()
        seq = self.flight.current_seq()
        if seq != self.missions.current_seq:
            self.missions.current_seq = seq
            self._send_mission_current()
        self._check_fence()

    def _check_fence(self) -> None:
        """ArduCopter's fence, as its parameters say: with ``FENCE_ENABLE`` 1 and a stored inclusion
        polygon, a vehicle flying its mission outside the polygon (``FENCE_TYPE`` bit 4) or above
        ``FENCE_ALT_MAX`` (bit 1) breaches; ``FENCE_ACTION`` 0 only reports (STATUSTEXT), any
        other action stops the mission where the vehicle is (HOLD: ArduCopter's 4 "Brake or
        Land" brakes; the sim has no separate RTL or LAND mode, so 1-3 and 5 hold as well, and
        the breach record says which action was asked for)."""
        fence = self.missions.fence
        values = self.params.values
        if not fence or not self.mission_running or values.get("FENCE_ENABLE", 0.0) != 1.0 or self._fence_breached:
            return
        state = self.flight.state()
        kinds = int(values.get("FENCE_TYPE", 0.0))
        what = ""
        polygon = [it for it in fence if it.command == 5001]
        if kinds & 4 and len(polygon) >= 3:
            inside = Geofence.from_items(polygon, alt_max_m=1.0, alt_min_m=0.0).contains(state.lat_deg, state.lon_deg)
            if not inside:
                what = "polygon"
        if kinds & 1 and state.alt_rel_m > values.get("FENCE_ALT_MAX", float("inf")):
            what = what or f"ceiling {values['FENCE_ALT_MAX']:g} m"
        if not what:
            return
        self._fence_breached = True
        action = int(values.get("FENCE_ACTION", 0.0))
        self.fence_breaches.append((float("nan") if state.time_s is None else state.time_s,
                                    f"{what} breached, FENCE_ACTION {action}"))
        self.send("STATUSTEXT", severity=2, text=f"Fence Breach: {what}".encode()[:50])
        if action != 0:
            self._set_mode(FlightMode.HOLD)

    def _state(self) -> FlightState:
        if self.flight is not None:
            return self.flight.state()
        cfg = self.config
        return FlightState(cfg.home_lat_deg, cfg.home_lon_deg, 0.0, current_seq=self.missions.current_seq)

    # ------------------------------------------------------------------ periodic
    def tick(self, now_s: float) -> float:
        """Send due streams and run protocol timeouts; returns the next time something is due."""
        self._apply(self.missions.poll(now_s))
        for addr in [a for a, t in self._peers.items() if now_s - t > self.config.peer_timeout_s]:
            del self._peers[addr]
        next_s = now_s + 0.25 if self.missions.upload_in_progress else now_s + 1.0
        if not self._peers and self.config.gcs_address is None:
            return next_s
        for name in STREAMED:
            interval = self._intervals_s.get(name, 0.0)
            if interval <= 0:
                continue
            due = self._next_due_s.get(name, now_s)
            if now_s >= due:
                self._send_stream(name)
                due = max(due + interval, now_s + 0.2 * interval)
                self._next_due_s[name] = due
            next_s = min(next_s, due)
        return next_s

    def _send_stream(self, name: str) -> None:
        if name == "HEARTBEAT":
            self._send_heartbeat()
            s = self._state() if self.flight is not None else None
            if s is not None and s.time_s is not None and s.unix_s is not None:
                # the model's UTC against its boot clock (what GPS time gives a real autopilot)
                self.send("SYSTEM_TIME", time_unix_usec=int(round(s.unix_s * 1e6)),
                          time_boot_ms=int(round(s.time_s * 1000)) & 0xFFFFFFFF)
        elif name == "GLOBAL_POSITION_INT":
            self._send_position()
        elif name == "MISSION_CURRENT":
            self._send_mission_current()
        elif name == "EXTENDED_SYS_STATE":
            landed = self._state().landed
            self.send("EXTENDED_SYS_STATE", vtol_state=0,
                      landed_state=MAV_LANDED_STATE_ON_GROUND if landed else MAV_LANDED_STATE_IN_AIR)

    def _send_requested(self, msg_id: int) -> None:
        if msg_id == MSG_ID["AUTOPILOT_VERSION"]:
            major, minor, patch = FLIGHT_SW_VERSION[self.config.autopilot]
            version = (major << 24) | (minor << 16) | (patch << 8) | 255
            self.send("AUTOPILOT_VERSION", capabilities=MAV_PROTOCOL_CAPABILITY, flight_sw_version=version,
                      middleware_sw_version=0, os_sw_version=0, board_version=0,
                      flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
                      os_custom_version=[0] * 8, vendor_id=0, product_id=0,
                      uid=self.config.system_id, uid2=[0] * 18)
        elif msg_id == MSG_ID["HOME_POSITION"]:
            cfg = self.config
            self.send("HOME_POSITION", latitude=round(cfg.home_lat_deg * 1e7), longitude=round(cfg.home_lon_deg * 1e7),
                      altitude=round(cfg.home_alt_m * 1000), x=0.0, y=0.0, z=0.0, q=[1.0, 0.0, 0.0, 0.0],
                      approach_x=0.0, approach_y=0.0, approach_z=0.0, time_usec=self._boot_us())
        elif msg_id == MSG_ID["SYSTEM_TIME"]:
            s = self._state() if self.flight is not None else None
            unix_s = s.unix_s if s is not None and s.unix_s is not None else 0.0
            self.send("SYSTEM_TIME", time_unix_usec=int(round(unix_s * 1e6)),
                      time_boot_ms=int(round(self._clock_s() * 1000)) & 0xFFFFFFFF)
        elif msg_id == MSG_ID["SYS_STATUS"]:
            self.send("SYS_STATUS", onboard_control_sensors_present=0, onboard_control_sensors_enabled=0,
                      onboard_control_sensors_health=0, load=0, voltage_battery=16000, current_battery=-1,
                      battery_remaining=100, drop_rate_comm=0, errors_comm=0, errors_count1=0,
                      errors_count2=0, errors_count3=0, errors_count4=0)
        else:
            for name, mid in MSG_ID.items():
                if mid == msg_id and name in STREAMED:
                    self._send_stream(name)

    def _send_heartbeat(self) -> None:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (FlightMode.MISSION, FlightMode.HOLD):
            base |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode is FlightMode.GUIDED:
            base |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        self.send("HEARTBEAT", type=MAV_TYPE_QUADROTOR, autopilot=MAV_AUTOPILOT[self.config.autopilot],
                  base_mode=base, custom_mode=self.custom_mode(),
                  system_status=MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY, mavlink_version=3)

    def _send_position(self) -> None:
        s = self._state()
        vn, ve, vd = s.vel_ned_m_s
        # stamped with the time the state is valid at (the flight model's clock, as SITL's is its sim clock)
        boot_ms = self._boot_ms() if s.time_s is None else int(round(s.time_s * 1000)) & 0xFFFFFFFF
        self.send("GLOBAL_POSITION_INT", time_boot_ms=boot_ms, lat=round(s.lat_deg * 1e7),
                  lon=round(s.lon_deg * 1e7), alt=round((self.config.home_alt_m + s.alt_rel_m) * 1000),
                  relative_alt=round(s.alt_rel_m * 1000), vx=_clamp16(vn * 100), vy=_clamp16(ve * 100),
                  vz=_clamp16(vd * 100), hdg=round(s.heading_deg % 360 * 100) % 36000)

    def _send_mission_current(self) -> None:
        total = len(self.missions.mission)
        if total == 0:
            state = 1  # MISSION_STATE_NO_MISSION
        elif self._state().finished:
            state = 5  # COMPLETE
        elif self.mission_running:
            state = 3  # ACTIVE
        elif self.mode is FlightMode.MISSION:
            state = 4  # PAUSED
        else:
            state = 2  # NOT_STARTED
        self.send("MISSION_CURRENT", seq=self.missions.current_seq, total=total, mission_state=state,
                  mission_mode=1 if self.mode is FlightMode.MISSION else 2)

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_s) * 1000) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return int((time.monotonic() - self._boot_s) * 1e6)

    # ------------------------------------------------------------------ send
    def send(self, msg_name: str, **fields) -> None:
        """Encode ``msg_name`` with ``fields`` and send it to every known peer."""
        self._send(msg_name, fields)

    def _send(self, msg_name: str, fields, targets: list[tuple[str, int]] | None = None) -> None:
        """Send to ``targets`` (None: every known peer and the configured GCS address)."""
        msg = getattr(self._mav, msg_name.lower() + "_encode")(**fields)
        if self.verifier is not None:
            self._mav.signing.timestamp = max(self._mav.signing.timestamp + 1, self.verifier.clock())
        raw = msg.pack(self._mav)
        self.stats.frames_sent += 1
        if self.frame_sink is not None:
            self._record(Direction.SENT, msg, raw)
        if self._sock is None:
            return
        if targets is None:
            targets = list(self._peers)
            if self.config.gcs_address is not None and self.config.gcs_address not in self._peers:
                targets.append(self.config.gcs_address)
        for addr in targets:
            try:
                self._sock.sendto(raw, addr)
            except OSError:
                pass  # a peer that went away: UDP is best effort

    def _record(self, direction: Direction, msg, raw: bytes) -> None:
        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        header = msg.get_header()
        self.frame_sink(FrameRecord(time_ns=time.time_ns(), direction=direction, vehicle=self.config.label,
                                    msg_name=msg.get_type(), msg_id=msg.get_msgId(),
                                    src_system=header.srcSystem, src_component=header.srcComponent,
                                    raw=bytes(raw), fields=fields))


_MID_TRANSFER = frozenset({"MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST"})
"""Frames inside a transfer: they move its deadline later (or it has none), never a tick earlier."""


def _clamp16(v: float) -> int:
    return max(-32768, min(32767, round(v)))
