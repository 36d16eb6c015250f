"""What both upload backends share: the options, the per-vehicle result and the fleet report.

:func:`mavstealth.mavlink.upload.upload_fleet` takes :class:`UploadOptions` and returns an
:class:`UploadReport` (one :class:`VehicleResult` per vehicle, JSON-ready), whichever
:class:`Backend` does the work.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

from mavstealth.mavlink.fleet import Fleet, FleetEntry
from mavstealth.mavlink.link import SigningKey
from mavstealth.mavlink.protocol import ProtocolTiming
from mavstealth.mavlink.upload.start_gate import START_GUARD_S
from mavstealth.mavlink.verify import VerifyMode
from mavstealth.missions.timekeeping import GpsEpoch
from mavstealth.model.frame_record import FrameSink
from mavstealth.model.mission_item import Mission


class Backend(enum.Enum):
    PYMAVLINK = "pymavlink"
    MAVSDK = "mavsdk"


class ParamCheck(enum.Enum):
    """Whether the upload reads the vehicle's flight parameters and refuses what they cannot fly."""

    AUTO = "auto"  # ArduPilot vehicles: read and check; a vehicle answering none of them is noted
    OFF = "off"


class Phase(enum.Enum):
    WAITING = "waiting"
    HEARTBEAT = "heartbeat"
    PARAMS = "params"  # reading (and with set_params writing) the flight parameters
    UPLOAD = "upload"
    FENCE = "fence"  # the mission's geofence on MISSION_TYPE_FENCE (backup, upload, read-back)
    VERIFY = "verify"
    BACKUP = "backup"  # reading the vehicle's mission before the upload
    RESTORE = "restore"  # putting it back after a failed verify
    ARM = "arm"
    START = "start"
    RECORD = "record"  # after the start: the flight's telemetry into the frame log
    DONE = "done"
    FAILED = "failed"


ProgressCallback = Callable[[str, Phase, int, int], None]
"""``(vehicle, phase, done, total)``, called from worker threads."""


@dataclass(frozen=True)
class UploadOptions:
    """How :func:`mavstealth.mavlink.upload.upload_fleet` talks to the vehicles.

    Parameters
    ----------
    backend : Backend
    timing : ProtocolTiming
        Timeouts and retries of each exchange.
    heartbeat_timeout_s : float
        Wait this long for each vehicle's first HEARTBEAT (required before any upload).
    attempts : int
        Whole-transfer attempts per vehicle after a timeout or a transient MISSION_ACK
        (ERROR, INVALID_SEQUENCE, OPERATION_CANCELLED).
    verify : bool
        Read the mission back and compare it.
    verify_mode : VerifyMode, optional
        ``None``: ARDUPILOT for vehicles whose heartbeat says ArduPilot, EXACT otherwise.
    start : bool
        Arm and start all vehicles together once every one verified.
    ready_timeout_s : float
        With ``start``: how long each vehicle may take to become ready to arm (its SYS_STATUS
        pre-arm health: ArduPilot's home, EKF and sensor checks) and to accept ARM; a refused
        ARM is retried until then, and the vehicle's STATUSTEXT reasons are reported.
    restore_on_failure : bool
        With ``verify`` (pymavlink backend): read the vehicle's mission before the upload and,
        when the read-back of ours fails or differs (forged or lost items), upload that
        previous mission again and read it back; :attr:`VehicleResult.restored` says how
        that went. One more download per vehicle.
    param_check : ParamCheck
        ``AUTO`` (pymavlink backend): before the upload, read the flight parameters the missions
        depend on (:data:`~mavstealth.missions.autopilot_params.READ_PARAMS`) from every
        ArduPilot vehicle and refuse a mission its limits cannot fly
        (:func:`~mavstealth.missions.autopilot_params.check_limits`: the parameter, its value
        and what the mission needs). A vehicle that answers none of them is refused
        (fail closed: ``error_type`` ``ParamsNotRead``, nothing uploaded); ``OFF`` skips the read.
    set_params : tuple of (name, value), optional
        Write these (PARAM_SET) before the check and verify them by read-back (pymavlink
        backend, ArduPilot vehicles); e.g. :func:`~mavstealth.missions.autopilot_params.mission_params`.
    record_s : float
        With ``start`` and a ``frame_sink`` (pymavlink backend): after the start keep the links
        open this long (or until every started vehicle disarmed again, landed), with each
        vehicle's GLOBAL_POSITION_INT asked for at ``record_hz`` (SET_MESSAGE_INTERVAL), so
        the flight's telemetry goes into the frame log (``mavstealth check --flown``).
    record_hz : float
    start_epoch : GpsEpoch, optional
        With ``start`` (pymavlink backend): the vehicles' time-keeping scripts take their epoch
        from GPS time by this rule; ``MISSION_START`` then waits (< one period) until this host's
        clock, as GPS time, puts every vehicle's ``AUTO + lead_s`` in the middle quarter of the
        period (:func:`~mavstealth.missions.timekeeping.start_aim_wait_ms`; the host clock must be
        NTP-synchronized), where the scripts' start gate expects it: a script seeing it outside
        the middle half refuses the start (disarms). Vehicles without the script ignore it.
    start_guard_s : float
        With ``start``: MISSION_START waits until every vehicle has been armed for its arming
        delay plus this long, on its own clock (:mod:`~mavstealth.mavlink.upload.start_gate`).
    arm_delay_s : tuple of (vehicle name, seconds)
        Test hook: hold these vehicles' ARM back this long after the others' (a late ARM, as
        after a refusal); the start gate must still start the fleet together.
    start_clock_unix_ms : callable, optional
        With ``start_epoch``: the fleet's GPS clock as UNIX ms, read instead of this host's
        clock by that hold (a SITL fleet's clock runs at its speed-up:
        ``sim.sitl.clock.FleetClock.gps_unix_ms``). Default: the host clock.
    fence : bool
        After the mission verified, upload each mission's geofence (``Mission.fence``) on
        MISSION_TYPE_FENCE and read it back (pymavlink: with rollback of the previous fence and
        mission when it differs; MAVSDK: its geofence plugin). A mission without a fence uploads none.
    signing_key : SigningKey, optional
    frame_sink : callable, optional
        Receives every frame sent/received (pymavlink backend).
    gcs_sysid, gcs_compid : int
    """

    backend: Backend = Backend.PYMAVLINK
    timing: ProtocolTiming = ProtocolTiming()
    heartbeat_timeout_s: float = 5.0
    attempts: int = 3
    verify: bool = True
    verify_mode: VerifyMode | None = None
    start: bool = False
    ready_timeout_s: float = 60.0
    restore_on_failure: bool = True
    param_check: ParamCheck = ParamCheck.AUTO
    set_params: tuple[tuple[str, float], ...] = ()
    record_s: float = 0.0
    record_hz: float = 10.0
    start_epoch: GpsEpoch | None = None
    start_guard_s: float = START_GUARD_S
    arm_delay_s: tuple[tuple[str, float], ...] = ()
    start_clock_unix_ms: Callable[[], int] | None = None
    fence: bool = True
    signing_key: SigningKey | None = None
    frame_sink: FrameSink | None = None
    gcs_sysid: int = 255
    gcs_compid: int = 190

    def __post_init__(self):
        if self.attempts < 1:
            raise ValueError(f"attempts = {self.attempts}: must be >= 1")
        if not self.heartbeat_timeout_s > 0:
            raise ValueError(f"heartbeat_timeout_s = {self.heartbeat_timeout_s}: must be > 0")
        if not (self.record_s >= 0 and self.record_hz > 0):
            raise ValueError(f"record_s = {self.record_s}, record_hz = {self.record_hz}: must be >= 0 and > 0")
        if not self.ready_timeout_s >= 0:
            raise ValueError(f"ready_timeout_s = {self.ready_timeout_s}: must be >= 0")
        if not 0 <= self.start_guard_s <= 10:
            raise ValueError(f"start_guard_s = {self.start_guard_s}: must be in [0, 10] s")
        for name, delay_s in self.arm_delay_s:
            if not 0 <= delay_s <= 600:
                raise ValueError(f"arm_delay_s[{name!r}] = {delay_s}: must be in [0, 600] s")
        if self.start_clock_unix_ms is not None and not callable(self.start_clock_unix_ms):
            raise ValueError(f"start_clock_unix_ms = {self.start_clock_unix_ms!r}: must be a function returning UNIX ms")


@dataclass(frozen=True)
class VehicleResult:
    """What happened to one vehicle. ``retries`` counts resent messages over all attempts."""

    vehicle: str
    sysid: int
    compid: int
    connection: str
    items: int
    uploaded: bool = False
    verified: bool | None = None  # None: not checked
    started: bool | None = None  # None: not asked to
    retries: int | None = 0  # None: the backend does not tell (MAVSDK)
    attempts: int = 0
    seconds: float = 0.0
    autopilot: str = ""
    verify_mode: str = ""
    error: str | None = None
    error_type: str | None = None
    ack_code: int | None = None
    ack_name: str | None = None
    mismatches: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    restored: bool | None = None  # after a failed verify: the previous mission put back (None: not tried)
    params: tuple[tuple[str, float], ...] = ()  # the flight parameters read before the upload
    params_set: bool | None = None  # with set_params: written and read back equal (None: not asked)
    arming_delay_s: float | None = None  # with start: the arming delay the start gate waited for
    stood_down: str | None = None  # a fleet not started: "disarmed", "landing" (LAND accepted), or what failed
    fence_items: int | None = None  # geofence vertices uploaded (and read back equal with a verify); None: none

    @property
    def ok(self) -> bool:
        return (self.error is None and self.uploaded and self.verified is not False
                and self.started is not False)


@dataclass(frozen=True)
class UploadReport:
    backend: str
    results: tuple[VehicleResult, ...]
    seconds: float
    start_requested: bool = False
    start_spread_s: float | None = None
    brought_down: tuple[str, ...] = ()  # vehicles that had started and were sent LAND when the fleet could not start
    gate_wait_s: float | None = None  # host seconds from the last accepted ARM to MISSION_START

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.results)

    @property
    def failed(self) -> tuple[VehicleResult, ...]:
        return tuple(r for r in self.results if not r.ok)

    def to_dict(self) -> dict:
        return {
            "format": "mavstealth-upload-result",
            "version": 1,
            "backend": self.backend,
            "ok": self.ok,
            "seconds": round(self.seconds, 3),
            "vehicles_ok": sum(r.ok for r in self.results),
            "vehicles_failed": len(self.failed),
            "retries": sum(r.retries or 0 for r in self.results),
            "start_requested": self.start_requested,
            "start_spread_s": self.start_spread_s,
            "brought_down": list(self.brought_down),
            "gate_wait_s": None if self.gate_wait_s is None else round(self.gate_wait_s, 3),
            "vehicles": [{**asdict(r), "ok": r.ok, "seconds": round(r.seconds, 3),
                          "mismatches": list(r.mismatches), "notes": list(r.notes),
                          "params": dict(r.params)}
                         for r in self.results],
        }


def pair_missions(missions: Sequence[Mission], fleet: Fleet) -> list[tuple[Mission, FleetEntry]]:
    """Each mission with its fleet entry (a clear error when one is missing)."""
    return [(m, fleet.entry(m)) for m in missions]
