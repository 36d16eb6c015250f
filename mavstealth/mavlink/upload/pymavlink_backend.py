"""Upload every UAV's mission to its vehicle at once, prove it by read-back, optionally start.

:func:`upload_fleet_pymavlink` opens one :class:`~mavstealth.mavlink.link.Link` per distinct connection, runs one
worker thread per vehicle (heartbeat, download of the previous mission, upload, download,
compare, and after a failed compare the previous mission uploaded again; then, with ``start``,
arm and a MISSION_START sent to all vehicles together) and returns an :class:`UploadReport`: one
:class:`VehicleResult` per vehicle, JSON-ready (:mod:`mavstealth.mavlink.upload.types`).
:func:`mavstealth.mavlink.upload.upload_fleet` dispatches here or, with
``backend=Backend.MAVSDK``, to MAVSDK's ``MissionRawAsync``
(:mod:`mavstealth.mavlink.upload.mavsdk_backend`).

Synchronized start: the missions begin with the first leg after take-off at a common time
only if every vehicle's motors run from the same moment. Every vehicle first waits until it
is ready to arm (its SYS_STATUS pre-arm health bit: ArduPilot's home, EKF and sensor checks;
right after boot that takes ArduCopter 30-40 s), up to ``ready_timeout_s``, and none arms before
all are ready. Each vehicle's arming delay is read (``ARMING_DELAY_SEC`` by PARAM_REQUEST_READ;
ArduCopter's built-in 2 s when the parameter does not exist, 0 for other autopilots). All
vehicles are then armed (an ArduPilot vehicle in GUIDED, where it may arm); a refused ARM is
retried until the timeout and its STATUSTEXT reasons ("PreArm: ...", "Arm: ...") are reported.
The start gate (:mod:`.start_gate`) then asks every vehicle for SYSTEM_TIME every 0.1 s and waits
until each has been armed for its arming delay plus ``start_guard_s`` on its own clock; a
vehicle whose heartbeat says it disarmed itself is armed again and the whole fleet waits again.
Just before the start a fresh HEARTBEAT is asked of every vehicle and must still say armed.
A barrier then releases every worker at once and each sends MISSION_START (which switches to
the mission mode: ArduCopter AUTO, PX4 AUTO.MISSION); the spread of the COMMAND_ACK times is
reported as ``start_spread_s``. A fleet in which any vehicle failed is not started at all: a
partial swarm cannot hold a formation. If the gate does not open within the ready timeout
(plus the largest arming delay, the guard and 2 s), or a vehicle refuses MISSION_START, the
armed vehicles are disarmed and those that accepted MISSION_START are sent LAND (ArduPilot:
mode LAND; others MAV_CMD_NAV_LAND); ``UploadReport.brought_down`` names them and every
result's ``stood_down`` says what was done.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from typing import Sequence

from mavstealth.model.errors import LinkError, MissionMismatch, MissionRejected, MissionTimeout
from mavstealth.mavlink.fleet import FleetEntry
from mavstealth.mavlink.link import HeartbeatInfo, Link, VehicleChannel
from mavstealth.model.mission_item import Mission
from mavstealth.mavlink.protocol import NO_SPACE, TRANSIENT_RESULTS, MissionClear, MissionDownload, MissionUpload
from mavstealth.mavlink.params import same_value
from mavstealth.mavlink.protocol import mavlink
from mavstealth.mavlink.upload.start_gate import (ARDUCOPTER_ARMING_DELAY_S, ARMING_DELAY_PARAM, ArmState,
                                                  GateAction, arming_delay_s, gate_verdict)
from mavstealth.mavlink.upload.types import (Backend, ParamCheck, Phase, ProgressCallback, UploadOptions,
                                             UploadReport, VehicleResult)
from mavstealth.missions.autopilot_params import READ_PARAMS, SAFETY_READ_PARAMS, check_limits, check_safety, mission_limits
from mavstealth.missions.endurance import vehicle_usable_s
from mavstealth.missions.timekeeping import gps_time_from_unix_ms, start_aim_wait_ms
from mavstealth.mavlink.verify import VerifyMode, compare, compare_fence
from mavstealth.model.mission_item import MissionType

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
ARDUCOPTER_GUIDED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
MAV_SEVERITY_WARNING = 4
READY_POLL_S = 0.2
REFUSAL_TEXT_WAIT_S = 0.5  # the STATUSTEXT reasons of a refused ARM follow its COMMAND_ACK
ARM_RETRY_S = 1.0
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GLOBAL_POSITION_INT_ID = 33
RECORD_POLL_S = 0.25
AUTO_SYSID_SETTLE_S = 1.2  # sysid = "auto": listen one heartbeat period more for a second autopilot
MAV_CMD_NAV_LAND = 21
MAV_CMD_REQUEST_MESSAGE = 512
ARDUCOPTER_LAND = 9
HEARTBEAT_ID = 0
SYSTEM_TIME_ID = 2
GATE_POLL_S = 0.1  # the start gate asks every vehicle for SYSTEM_TIME this often
CLOCK_WAIT_S = 1.0  # no time_boot_ms this long after the ARM: the gate times that vehicle on our clock
RECHECK_WAIT_S = 0.5  # just before MISSION_START: wait this long at most for the fresh heartbeats
GATE_SLACK_S = 2.0  # the gate's deadline: the ready timeout + the arming delay + guard + this
RECORD_MIN_S = 5.0  # a vehicle still disarmed this long after the start is not "landed again"


# ---------------------------------------------------------------------------------------------


@dataclass
class _Work:
    mission: Mission
    entry: FleetEntry
    channel: VehicleChannel | None = None
    heartbeat: HeartbeatInfo | None = None
    result: VehicleResult | None = None
    retries: int = 0
    attempts: int = 0
    notes: list[str] = field(default_factory=list)
    t0: float = 0.0
    start_ack_s: float | None = None
    params: tuple = ()
    params_set: bool | None = None
    arming_delay_s: float = 0.0
    armed_host_s: float | None = None  # our monotonic time just after the accepted ARM
    armed_boot_ms: int | None = None  # the vehicle's clock just after it (start_gate)
    host_clock: bool = False  # the vehicle sends no time_boot_ms: the gate times it on ours
    rearms: int = 0
    start_accepted: bool = False
    start_refusal: Exception | None = None
    stood_down: str | None = None
    fence_items: int | None = None  # the geofence's vertices, uploaded (and verified with a verify)
    link: Link | None = None  # with sysid = "auto": the channel is made once the heartbeat says the ids


def _report(progress, vehicle, phase, done=0, total=0):
    if progress is not None:
        progress(vehicle, phase, done, total)


def _verify_mode(options: UploadOptions, hb: HeartbeatInfo | None) -> VerifyMode:
    if options.verify_mode is not None:
        return options.verify_mode
    return VerifyMode.ARDUPILOT if hb is not None and hb.is_ardupilot else VerifyMode.EXACT


def _autopilot_name(hb: HeartbeatInfo | None) -> str:
    if hb is None:
        return ""
    return "ardupilot" if hb.is_ardupilot else "px4" if hb.is_px4 else f"autopilot {hb.autopilot}"


def _finish(w: _Work, **kw) -> VehicleResult:
    hb = w.heartbeat
    base = VehicleResult(vehicle=w.mission.name, sysid=w.entry.sysid, compid=w.entry.compid,
                         connection=str(w.entry.connection), items=len(w.mission.items),
                         retries=w.retries, attempts=w.attempts,
                         seconds=time.monotonic() - w.t0, autopilot=_autopilot_name(hb),
                         notes=tuple(w.notes), params=w.params, params_set=w.params_set, fence_items=w.fence_items)
    return replace(base, **kw)


def _error_fields(exc: Exception) -> dict:
    out = {"error": str(exc), "error_type": type(exc).__name__}
    if isinstance(exc, MissionRejected):
        out.update(ack_code=exc.code, ack_name=exc.code_name)
    if isinstance(exc, MissionMismatch):
        out.update(mismatches=tuple(exc.mismatches))
    return out


def _transfer_vehicle(w: _Work, options: UploadOptions, progress) -> VehicleResult:
    """Heartbeat, upload (with attempts), read-back and compare, for one vehicle."""
    name = w.mission.name
    timing = options.timing
    items = w.mission.items
    _report(progress, name, Phase.HEARTBEAT, 0, len(items))
    if w.channel is None:  # sysid = "auto": the ids of the one autopilot on the connection
        try:
            sysid, compid = w.link.vehicle_ids(options.heartbeat_timeout_s, AUTO_SYSID_SETTLE_S)
        except LinkError as exc:
            return _finish(w, **_error_fields(exc))
        w.entry = replace(w.entry, sysid=sysid, compid=compid)
        w.channel = w.link.channel(sysid, compid, name)
        w.notes.append(f"sysid {sysid} (compid {compid}) from the heartbeat on {w.entry.connection}")
    ch = w.channel
    try:
        w.heartbeat = ch.wait_heartbeat(options.heartbeat_timeout_s)
    except LinkError as exc:
        return _finish(w, **_error_fields(exc))
    hb = w.heartbeat
    mode = _verify_mode(options, hb)
    no_space_until = (ch.first_heartbeat_s + timing.no_space_window_s) if hb.is_ardupilot else None

    def on_progress(t):
        done, total = t.progress
        _report(progress, name, Phase.UPLOAD if isinstance(t, MissionUpload) else Phase.VERIFY,
                done, total)

    if progress is None:  # no per-reply callback at all (it runs in the link's reader thread)
        on_progress = None

    refused = _flight_params(w, options, progress)
    if refused is not None:
        return _finish(w, **refused)
    previous = _backup(w, options, progress)
    for attempt in range(1, options.attempts + 1):
        w.attempts = attempt
        up = MissionUpload(items, ch.ids, name, timing, no_space_until)
        _report(progress, name, Phase.UPLOAD, 0, len(items))
        failure: LinkError | None = None
        try:
            ch.run(up, on_progress)
        except (MissionTimeout, MissionRejected) as exc:
            failure = exc
        finally:
            w.retries += up.retries
            if up.no_space_retries:
                w.notes.append(f"NO_SPACE after boot retried {up.no_space_retries} times")
            if up.float_requests and attempt == 1:
                w.notes.append("vehicle requests with MISSION_REQUEST (answered with MISSION_ITEM_INT)")
        ack_lost = isinstance(failure, MissionTimeout) and failure.all_items_sent
        if failure is not None and hb.is_ardupilot and up.highest_requested >= 0 and not ack_lost:
            w.notes.append(f"attempt {attempt}: ArduPilot uploads are not atomic (ardupilot#138): after "
                           f"{up.highest_requested + 1} requested items the vehicle may hold a mix of "
                           "old and new items until an upload completes")
        if failure is not None and not ack_lost:
            transient = isinstance(failure, MissionTimeout) or failure.code in TRANSIENT_RESULTS
            if transient and attempt < options.attempts:
                w.notes.append(f"attempt {attempt}: {failure}")
                continue
            fields = _error_fields(failure)
            said = [t for ts, _sev, t in list(ch.statustexts)  # ArduPilot: "Only 650 items are supported"
                    if ts >= w.t0 and t.startswith("Only ") and "items" in t]
            if getattr(failure, "code", None) == NO_SPACE and said:
                fields["error"] += f"; the vehicle says: {said[-1]}"
                stores = [int(w) for w in said[-1].split() if w.isdigit()]
                if stores:  # the vehicle's own storage: the build's item budget (missions.build max_items)
                    fields["error"] += (f" (build the missions for it: `mavstealth missions PLAN_DIR --max-items "
                                        f"{stores[0]}`)")
            return _finish(w, verify_mode=mode.value, **fields)
        if ack_lost:
            w.notes.append(f"attempt {attempt}: every item sent but the final MISSION_ACK never "
                           "came; the read-back decides")
        if not options.verify:
            if not ack_lost:
                failed = _fence(w, options, mode, None, no_space_until, progress)
                return _finish(w, uploaded=True, **(failed or {}))
            if attempt < options.attempts:
                continue
            return _finish(w, **_error_fields(failure))
        verdict = _read_back(w, options, mode, on_progress)
        if verdict is True:
            failed = _fence(w, options, mode, previous, no_space_until, progress)
            if failed is not None:
                return _finish(w, uploaded=True, verified=False, verify_mode=mode.value, **failed)
            return _finish(w, uploaded=True, verified=True, verify_mode=mode.value)
        if not ack_lost:  # accepted, yet the read-back failed or differs: report, do not retry
            restored = _restore(w, options, mode, previous, no_space_until, progress)
            return _finish(w, uploaded=True, verified=False, verify_mode=mode.value,
                           **restored, **_error_fields(verdict))
        if attempt == options.attempts:
            restored = _restore(w, options, mode, previous, no_space_until, progress)
            return _finish(w, verified=False, verify_mode=mode.value, **restored, **_error_fields(verdict))
        w.notes.append(f"attempt {attempt}: read-back after the lost ACK: {verdict}")
    raise AssertionError("unreachable: the attempt loop returns")


def _flight_params(w: _Work, options: UploadOptions, progress) -> dict | None:
    """Read (with ``set_params``: write, then read back) the flight parameters of an ArduPilot
    vehicle and check them against its mission. None to go on; else the result's error fields."""
    if options.param_check is ParamCheck.OFF and not options.set_params:
        return None
    if not w.heartbeat.is_ardupilot:
        if options.set_params:
            w.notes.append("--set-params: not an ArduPilot vehicle, nothing written")
        return None
    ch, timing, name = w.channel, options.timing, w.mission.name
    _report(progress, name, Phase.PARAMS)
    try:
        if options.set_params:
            wanted = dict(options.set_params)
            sent = ch.set_params(wanted, timing.ack_timeout_s, timing.retries)
            w.retries += sent.retries
            back = ch.read_params(tuple(wanted), timing.ack_timeout_s, timing.retries)
            w.retries += back.retries
            wrong = [f"{k} = {v:g} read back as {back.values[k]:g}" if k in back.values else f"{k} = {v:g} not read back"
                     for k, v in wanted.items() if not (k in back.values and same_value(v, back.values[k]))]
            if wrong:
                w.params_set = False
                return {"error": f"{name}: PARAM_SET not verified: {'; '.join(wrong)}",
                        "error_type": "ParamsNotSet"}
            w.params_set = True
            w.notes.append("set " + ", ".join(f"{k} = {v:g}" for k, v in wanted.items()) + " (read back equal)")
        if options.param_check is ParamCheck.OFF:
            return None
        read = ch.read_params(READ_PARAMS + SAFETY_READ_PARAMS, timing.ack_timeout_s, 1)
        w.retries += read.retries
    except LinkError as exc:
        if options.set_params and w.params_set is None:
            w.params_set = False
        return _error_fields(exc)
    w.params = tuple((k, read.values[k]) for k in READ_PARAMS + SAFETY_READ_PARAMS if k in read.values)
    if not read.values:  # fail closed: a vehicle whose limits cannot be read is not flown unchecked
        return {"error": f"{name}: flight parameters not read: no answer to PARAM_REQUEST_READ of "
                         f"{', '.join(READ_PARAMS)} (nothing uploaded; --param-check off uploads unchecked)",
                "error_type": "ParamsNotRead"}
    refusals = check_limits(name, read.values, mission_limits([w.mission])) + check_safety(name, read.values, w.mission)
    if options.start:
        refusals += _endurance_refusals(name, w.mission, read.values.get("BATT_CAPACITY"))
    if refusals:
        return {"error": "; ".join(refusals), "error_type": "VehicleLimits"}
    return None


def _fence(w: _Work, options: UploadOptions, mode: VerifyMode, previous_mission, no_space_until, progress) -> dict | None:
    """Upload the mission's geofence on MISSION_TYPE_FENCE, read it back and compare it
    (:func:`~mavstealth.mavlink.verify.compare_fence`). None when done (or no fence); else the
    result's error fields, after the vehicle's previous fence and mission were put back."""
    fence = w.mission.fence
    if fence is None or not options.fence:
        return None
    ch, name, timing = w.channel, w.mission.name, options.timing
    items = fence.items()
    _report(progress, name, Phase.FENCE, 0, len(items))
    previous = None
    if options.verify and options.restore_on_failure:
        down = MissionDownload(ch.ids, name, timing, MissionType.FENCE)
        try:
            ch.run(down)
            previous = down.items
        except LinkError as exc:
            w.notes.append(f"previous fence not read ({exc}): it could not be restored after a failed verify")
        finally:
            w.retries += down.retries
    failure: Exception | None = None
    for _attempt in range(options.attempts):
        up = MissionUpload(items, ch.ids, name, timing, no_space_until)
        try:
            ch.run(up)
            failure = None
        except (MissionTimeout, MissionRejected) as exc:
            failure = exc
        finally:
            w.retries += up.retries
        if failure is None or not (isinstance(failure, MissionTimeout) or failure.code in TRANSIENT_RESULTS):
            break
    if failure is None and options.verify:
        down = MissionDownload(ch.ids, name, timing, MissionType.FENCE)
        try:
            ch.run(down)
            mismatches = compare_fence(items, down.items)
            if mismatches:
                failure = MissionMismatch(name, [f"fence {m}" for m in mismatches])
        except LinkError as exc:
            failure = exc
        finally:
            w.retries += down.retries
    if failure is None:
        w.fence_items = len(items)
        w.notes.append(f"geofence uploaded ({len(items)} vertices, ceiling {fence.alt_max_m:g} m)"
                       + (" and read back equal" if options.verify else ""))
        return None
    fields = _error_fields(failure)
    fields["error"] = f"{name}: geofence: {failure}"
    if previous is not None:
        _restore_fence(w, options, previous, no_space_until)
        fields.update(_restore(w, options, mode, previous_mission, no_space_until, progress))
    return fields


def _restore_fence(w: _Work, options: UploadOptions, previous, no_space_until) -> None:
    """Put the vehicle's previous fence back (clear it when it had none) and read it back; noted."""
    ch, name = w.channel, w.mission.name
    try:
        for transfer in ((MissionUpload(previous, ch.ids, name, options.timing, no_space_until) if previous
                          else MissionClear(ch.ids, name, options.timing, MissionType.FENCE)),
                         MissionDownload(ch.ids, name, options.timing, MissionType.FENCE)):
            try:
                ch.run(transfer)
            finally:
                w.retries += transfer.retries
    except LinkError as exc:
        w.notes.append(f"previous fence NOT restored: {exc}")
        return
    same = not compare_fence(previous, transfer.items)
    w.notes.append(f"previous fence ({len(previous)} items) " + ("restored (read back equal)" if same else
                                                                 "NOT restored: its read-back differs"))


def _endurance_refusals(name: str, mission: Mission, batt_capacity_mah: float | None) -> list[str]:
    """With a start: the mission's take-off-to-landing time against the battery, the vehicle's own
    ``BATT_CAPACITY`` where it has one (:func:`~mavstealth.missions.endurance.vehicle_usable_s`)."""
    e = mission.metadata.get("endurance") or {}
    if "flight_s" not in e:
        return []
    usable, where = vehicle_usable_s(e, batt_capacity_mah)
    if usable is None or float(e["flight_s"]) <= usable:
        return []
    return [f"{name}: the mission flies {float(e['flight_s']) / 60:.1f} min from take-off to landing, the battery "
            f"gives {usable / 60:.1f} min ({where})"]


def _backup(w: _Work, options: UploadOptions, progress):
    """The vehicle's mission before ours, to restore after a failed verify (None: not wanted,
    or not read; then nothing can be restored, which a note says)."""
    if not (options.verify and options.restore_on_failure):
        return None
    _report(progress, w.mission.name, Phase.BACKUP)
    down = MissionDownload(w.channel.ids, w.mission.name, options.timing, w.mission.items[0].mission_type)
    try:
        w.channel.run(down)
    except LinkError as exc:
        w.notes.append(f"previous mission not read ({exc}): it could not be restored after a failed verify")
        return None
    finally:
        w.retries += down.retries
    return down.items


def _restore(w: _Work, options: UploadOptions, mode: VerifyMode, previous, no_space_until, progress) -> dict:
    """After a failed verify: upload ``previous`` again (clear the mission when it was empty)
    and read it back. Returns the result field ``restored`` (nothing when there is no backup)
    and notes what happened."""
    if previous is None:
        return {}
    ch, name = w.channel, w.mission.name
    what = f"previous mission ({len(previous)} items)" if previous else "previous mission (empty)"
    _report(progress, name, Phase.RESTORE, 0, len(previous))
    mission_type = w.mission.items[0].mission_type
    try:
        for transfer in ((MissionUpload(previous, ch.ids, name, options.timing, no_space_until) if previous
                          else MissionClear(ch.ids, name, options.timing, mission_type)),
                         MissionDownload(ch.ids, name, options.timing, mission_type)):
            try:
                ch.run(transfer)
            finally:
                w.retries += transfer.retries
    except LinkError as exc:
        w.notes.append(f"{what} NOT restored after the failed verify: {exc}")
        return {"restored": False}
    mismatches = compare(previous, transfer.items, mode)
    if mismatches:
        w.notes.append(f"{what} NOT restored after the failed verify: its read-back differs "
                       f"({len(mismatches)} mismatch(es), first: {mismatches[0]})")
        return {"restored": False}
    w.notes.append(f"{what} restored after the failed verify (read back equal)")
    return {"restored": True}


def _read_back(w: _Work, options: UploadOptions, mode: VerifyMode, on_progress):
    """True, a MissionMismatch, or the LinkError that stopped every download attempt."""
    last: Exception | None = None
    for _ in range(options.attempts):
        down = MissionDownload(w.channel.ids, w.mission.name, options.timing,
                               w.mission.items[0].mission_type)
        try:
            w.channel.run(down, on_progress)
        except LinkError as exc:
            w.retries += down.retries
            last = exc
            continue
        w.retries += down.retries
        mismatches = compare(w.mission.items, down.items, mode)
        if mismatches:
            return MissionMismatch(w.mission.name, [str(m) for m in mismatches])
        return True
    return last


def _prearm_ok(ch: VehicleChannel) -> bool | None:
    """The vehicle's pre-arm health from its latest SYS_STATUS; None when it reports none."""
    status = ch.sys_status
    if status is None or not status.onboard_control_sensors_present & MAV_SYS_STATUS_PREARM_CHECK:
        return None
    return bool(status.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)


def _wait_ready(ch: VehicleChannel, deadline_s: float) -> bool | None:
    """Wait until the vehicle reports its pre-arm checks passed, or the deadline.

    True when ready, False at the deadline, None at once for a vehicle that reports no
    pre-arm state (then ARM itself is the test).
    """
    while True:
        ok = _prearm_ok(ch)
        if ok is not False:
            return ok
        if time.monotonic() >= deadline_s:
            return False
        time.sleep(READY_POLL_S)


def _vehicle_reasons(ch: VehicleChannel, since_s: float) -> list[str]:
    """The vehicle's warnings since ``since_s`` (pre-arm and arming failures), each once."""
    out: list[str] = []
    for t, severity, text in list(ch.statustexts):
        if t >= since_s and (severity <= MAV_SEVERITY_WARNING or text.startswith(("PreArm", "Arm"))):
            if text not in out:
                out.append(text)
    return out


def _arm(w: _Work, options: UploadOptions, deadline_s: float) -> float:
    """GUIDED (ArduPilot) and ARM, retried while the vehicle refuses, until the deadline.

    Returns the time of the accepted ARM. Raises the last refusal as a LinkError naming the
    vehicle's STATUSTEXT reasons; a command without any answer is not retried.
    """
    ch, timing = w.channel, options.timing
    ardupilot = w.heartbeat is not None and w.heartbeat.is_ardupilot
    reasons: list[str] = []
    refusals = 0
    while True:
        t_try = time.monotonic()
        try:
            if ardupilot:
                ch.command(MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_GUIDED),
                           timing.ack_timeout_s, timing.retries, "DO_SET_MODE GUIDED")
            arm = ch.command(MAV_CMD_COMPONENT_ARM_DISARM, (1,), timing.ack_timeout_s, timing.retries, "ARM")
            w.retries += arm.retries
            if refusals:
                w.notes.append(f"armed after {refusals} refusal(s)" + (f" ({'; '.join(reasons)})" if reasons else ""))
            return time.monotonic()
        except MissionTimeout:
            raise
        except LinkError as exc:
            refusals += 1
            time.sleep(REFUSAL_TEXT_WAIT_S)
            reasons = _vehicle_reasons(ch, t_try - 0.1) or reasons
            if time.monotonic() + ARM_RETRY_S > deadline_s:
                said = f"; the vehicle says: {'; '.join(reasons)}" if reasons else ""
                raise LinkError(f"{exc} after {refusals} attempt(s) within the ready timeout of "
                                f"{options.ready_timeout_s:g} s{said}") from None
            time.sleep(ARM_RETRY_S)


START_GUARD_MS = 300  # host clock vs GPS time + start spread + the scripts' lateness in seeing AUTO


def _clear_of_gps_boundary(epoch, clock_unix_ms=None):
    """With a GPS epoch: the barrier action that delays MISSION_START (< one period) until this
    host's clock, read as GPS time, puts every vehicle's AUTO + lead in the middle quarter of the
    period (:func:`~mavstealth.missions.timekeeping.start_aim_wait_ms`): clear of a boundary by
    3/8 of it, where the time-keeping's start gate expects it (it refuses outside the middle half).

    ``clock_unix_ms``: the fleet's GPS clock instead of the host's (a SITL fleet's runs at its
    speed-up), re-read in steps of at most 20 ms wall until the boundary is clear."""
    if epoch is None:
        return None
    if clock_unix_ms is None:
        def wait() -> None:
            _week, ms = gps_time_from_unix_ms(time.time_ns() // 1_000_000)
            time.sleep(start_aim_wait_ms(ms, epoch) * 1e-3)
        return wait

    def wait_fleet() -> None:
        deadline = time.monotonic() + epoch.period_s  # one period of GPS time at x1, less when faster
        while time.monotonic() < deadline:
            _week, ms = gps_time_from_unix_ms(int(clock_unix_ms()))
            left_ms = start_aim_wait_ms(ms, epoch)
            if left_ms == 0:
                return
            time.sleep(min(left_ms * 1e-3, 0.02))
    return wait_fleet


def upload_fleet_pymavlink(pairs: Sequence[tuple[Mission, FleetEntry]], options: UploadOptions,
                           progress: ProgressCallback | None = None) -> UploadReport:
    """Same contract as :func:`mavstealth.mavlink.upload.upload_fleet` (pairs of mission, fleet entry)."""
    t0 = time.monotonic()
    works = [_Work(m, e, t0=t0) for m, e in pairs]
    links: dict = {}
    try:
        for w in works:
            link = links.get(w.entry.connection)
            if link is None:
                link = Link(w.entry.connection, gcs_sysid=options.gcs_sysid, gcs_compid=options.gcs_compid,
                            signing_key=options.signing_key, frame_sink=options.frame_sink)
                try:
                    link.open()
                except LinkError as exc:
                    w.result = _finish(w, **_error_fields(exc))
                    continue
                links[w.entry.connection] = link
            if w.entry.sysid_auto:
                w.link = link
            else:
                w.channel = link.channel(w.entry.sysid, w.entry.compid, w.mission.name)
        todo = [w for w in works if w.result is None]

        def worker(w: _Work):
            try:
                w.result = _transfer_vehicle(w, options, progress)
            except Exception as exc:  # a bug or an OS error must not hang the other vehicles
                w.result = _finish(w, **_error_fields(exc))
            _report(progress, w.mission.name, Phase.DONE if w.result.ok else Phase.FAILED,
                    len(w.mission.items) if w.result.ok else 0, len(w.mission.items))

        _run_threads(todo, worker)
        spread, brought_down, gate_wait_s = None, (), None
        if options.start:
            spread, brought_down, gate_wait_s = _start_all(works, todo, options, progress)
            if options.record_s > 0 and all(w.result.started for w in works):
                _record(todo, options, progress)
    finally:
        for link in links.values():
            link.close()
    return UploadReport(Backend.PYMAVLINK.value, tuple(w.result for w in works),
                        time.monotonic() - t0, options.start, spread, brought_down, gate_wait_s)


def _prepare_start(w: _Work, options: UploadOptions, ready: threading.Barrier, deadline_s: float,
                   progress) -> None:
    """Read the vehicle's arming delay, wait for readiness (all vehicles), then ARM.

    Sets ``w.armed_host_s``; on failure ``w.result`` names the error (and the fleet is not started).
    """
    ch, name, timing = w.channel, w.mission.name, options.timing
    _report(progress, name, Phase.ARM)
    ardupilot = w.heartbeat is not None and w.heartbeat.is_ardupilot
    try:
        read = ch.read_params((ARMING_DELAY_PARAM,), timing.ack_timeout_s, 0)
        w.retries += read.retries
        value = read.values.get(ARMING_DELAY_PARAM)
    except LinkError:
        value = None
    try:
        w.arming_delay_s, how = arming_delay_s(value, ardupilot)
    except ValueError as exc:
        w.arming_delay_s, how = ARDUCOPTER_ARMING_DELAY_S, f"{exc}; {ARDUCOPTER_ARMING_DELAY_S:g} s assumed"
    w.notes.append(f"start gate: {how}")
    if _wait_ready(ch, deadline_s) is False:
        w.notes.append(f"pre-arm checks still failing after {options.ready_timeout_s:g} s")
    try:
        ready.wait()
    except threading.BrokenBarrierError:
        pass
    hold_s = dict(options.arm_delay_s).get(name, 0.0)
    if hold_s > 0:
        w.notes.append(f"ARM held back {hold_s:g} s (arm_delay_s)")
        time.sleep(hold_s)
    try:
        w.armed_host_s = _arm(w, options, deadline_s)
    except LinkError as exc:
        w.result = replace(w.result, started=False, notes=tuple(w.notes), **_error_fields(exc))


def _request_message(ch: VehicleChannel, msg_id: int) -> None:
    """REQUEST_MESSAGE, not waited for (its COMMAND_ACK is ignored; the message itself is the answer)."""
    ch.send(mavlink.MAVLink_command_long_message(ch.sysid, ch.compid, MAV_CMD_REQUEST_MESSAGE, 0,
                                                 msg_id, 0, 0, 0, 0, 0, 0))


def _disarmed_since_arm(w: _Work) -> bool:
    hb = w.channel.heartbeat
    return hb is not None and hb.time_s > w.armed_host_s and not hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED


def _arm_state(w: _Work, now_s: float) -> ArmState:
    """The vehicle at the gate, on its own clock; without any ``time_boot_ms`` from it for
    CLOCK_WAIT_S after the ARM, on this host's (noted)."""
    ch = w.channel
    if w.armed_boot_ms is None:
        w.armed_boot_ms = ch.boot_ms_after(w.armed_host_s)
    now_ms = ch.boot_ms_now()
    if w.armed_boot_ms is None and now_s - w.armed_host_s > CLOCK_WAIT_S and now_ms is None:
        if not w.host_clock:
            w.host_clock = True
            w.notes.append("start gate: the vehicle sends no time_boot_ms (SYSTEM_TIME): its arming delay "
                           "is timed on this host's clock")
    if w.host_clock:
        return ArmState(w.arming_delay_s, int(w.armed_host_s * 1e3), int(now_s * 1e3), _disarmed_since_arm(w))
    return ArmState(w.arming_delay_s, w.armed_boot_ms, now_ms, _disarmed_since_arm(w))


def _recheck_armed(todo) -> list[_Work]:
    """Just before MISSION_START: a fresh HEARTBEAT from every vehicle (asked for; the latest
    one where none comes within RECHECK_WAIT_S); returns those it shows disarmed."""
    t0 = time.monotonic()
    for w in todo:
        _request_message(w.channel, HEARTBEAT_ID)
    while time.monotonic() - t0 < RECHECK_WAIT_S:
        if all(w.channel.heartbeat is not None and w.channel.heartbeat.time_s > t0 for w in todo):
            break
        time.sleep(0.01)
    return [w for w in todo if _disarmed_since_arm(w)]


def _gate(todo, options: UploadOptions, deadline_s: float) -> str | None:
    """Wait until every vehicle has been armed for its arming delay plus the guard, on its own
    clock, re-arming any that disarmed itself (the fleet then waits again). Returns None when
    the fleet may start now, else why it cannot."""
    while True:
        for w in todo:
            _request_message(w.channel, SYSTEM_TIME_ID)
        time.sleep(GATE_POLL_S)
        now = time.monotonic()
        verdict = gate_verdict([_arm_state(w, now) for w in todo], options.start_guard_s)
        if verdict.action is GateAction.START:
            epoch_wait = _clear_of_gps_boundary(options.start_epoch, options.start_clock_unix_ms)
            if epoch_wait is not None:
                epoch_wait()
            if not _recheck_armed(todo):
                return None
            continue  # the next verdict re-arms it
        if verdict.action is GateAction.REARM:
            for k in verdict.rearm:
                w = todo[k]
                w.rearms += 1
                w.notes.append("disarmed itself at the start gate: armed again, and the fleet waits again")
                try:
                    w.armed_host_s = _arm(w, options, max(deadline_s, time.monotonic() + options.timing.ack_timeout_s))
                except LinkError as exc:
                    w.result = replace(w.result, **_error_fields(exc))
                    return f"{w.mission.name} could not be armed again"
                w.armed_boot_ms = None
            continue
        if now > deadline_s:
            late = [w.mission.name for w, s in zip(todo, (_arm_state(w, now) for w in todo))
                    if s.armed_for_s is None or s.armed_for_s < s.arming_delay_s + options.start_guard_s]
            return (f"the start gate did not open within the ready timeout of {options.ready_timeout_s:g} s "
                    f"(not armed long enough: {', '.join(late) or 'none'})")


def _send_start(w: _Work, options: UploadOptions, barrier: threading.Barrier, progress) -> None:
    ch, timing = w.channel, options.timing
    try:
        barrier.wait()
    except threading.BrokenBarrierError:
        return
    _report(progress, w.mission.name, Phase.START)
    try:
        start = ch.command(MAV_CMD_MISSION_START, (0, 0), timing.ack_timeout_s, timing.retries, "MISSION_START")
    except LinkError as exc:
        w.start_refusal = exc
        w.result = replace(w.result, **_error_fields(exc))
        return
    w.start_ack_s = time.monotonic()
    w.retries += start.retries
    w.start_accepted = True


def _refusal(w: _Work) -> Exception | None:
    return w.start_refusal


def _stand_down(todo, options: UploadOptions, why: str, progress=None) -> None:
    """The fleet cannot start: a vehicle that accepted MISSION_START is sent LAND (ArduPilot:
    mode LAND; others MAV_CMD_NAV_LAND here), one that is armed is disarmed; none stays started."""
    timing = options.timing

    def one(w: _Work) -> None:
        ch = w.channel
        hb = ch.heartbeat
        armed = w.armed_host_s is not None or (hb is not None and hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        try:
            if w.start_accepted:
                if w.heartbeat is not None and w.heartbeat.is_ardupilot:
                    ch.command(MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_LAND),
                               timing.ack_timeout_s, timing.retries, "DO_SET_MODE LAND")
                else:
                    ch.command(MAV_CMD_NAV_LAND, (0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")),
                               timing.ack_timeout_s, timing.retries, "NAV_LAND")
                w.stood_down = "landing"
            elif armed:
                ch.command(MAV_CMD_COMPONENT_ARM_DISARM, (0,), timing.ack_timeout_s, timing.retries, "DISARM")
                w.stood_down = "disarmed"
        except LinkError as exc:
            w.stood_down = f"{'LAND' if w.start_accepted else 'disarm'} failed: {exc}"

    _run_threads(todo, one)
    for w in todo:
        error = {} if w.result.error is not None else {
            "error": (f"started, then brought down (LAND): {why}" if w.start_accepted else f"not started: {why}"),
            "error_type": "StartAborted"}
        w.result = replace(w.result, started=False, notes=tuple(w.notes), stood_down=w.stood_down, **error)
        _report(progress, w.mission.name, Phase.FAILED)


def _start_all(works, todo, options, progress) -> tuple[float | None, tuple[str, ...], float | None]:
    """Arm every vehicle, wait at the start gate, MISSION_START all together (or stand all down).

    Returns (start spread s, the vehicles brought down, host seconds from the last ARM to the start)."""
    if not all(w.result.ok for w in works):
        bad = ", ".join(w.mission.name for w in works if not w.result.ok)
        for w in works:
            w.result = replace(w.result, started=False)
            if w.result.error is None:
                w.result = replace(w.result, error=f"not started: {bad} failed", error_type="StartAborted")
        return None, (), None
    deadline_s = time.monotonic() + options.ready_timeout_s
    ready = threading.Barrier(len(todo))
    _run_threads(todo, lambda w: _prepare_start(w, options, ready, deadline_s, progress))
    failed = [w.mission.name for w in todo if w.result.error is not None]
    if failed:
        _stand_down(todo, options, f"{', '.join(failed)} failed to arm", progress)
        return None, (), None
    gate_deadline_s = deadline_s + max(w.arming_delay_s for w in todo) + options.start_guard_s + GATE_SLACK_S
    while True:
        why = _gate(todo, options, gate_deadline_s)
        gate_wait_s = time.monotonic() - max(w.armed_host_s for w in todo)
        if why is not None:
            _stand_down(todo, options, why, progress)
            return None, (), None
        barrier = threading.Barrier(len(todo))
        _run_threads(todo, lambda w: _send_start(w, options, barrier, progress))
        refused = [w.mission.name for w in todo if not w.start_accepted]
        if (len(refused) == len(todo) and time.monotonic() + ARM_RETRY_S < gate_deadline_s
                and all(not isinstance(_refusal(w), MissionTimeout) for w in todo)):
            # none started (ArduCopter refuses AUTO until its EKF is ready): safe to try again
            for w in todo:
                w.notes.append(f"MISSION_START refused by every vehicle ({w.result.error}): the fleet waits "
                               "at the gate and tries again")
                w.result = replace(w.result, error=None, error_type=None)
            time.sleep(ARM_RETRY_S)
            continue
        break
    if refused:
        _stand_down(todo, options, f"{', '.join(refused)} refused MISSION_START", progress)
        return None, tuple(w.mission.name for w in todo if w.start_accepted), gate_wait_s
    for w in todo:
        w.result = replace(w.result, started=True, retries=w.retries, seconds=time.monotonic() - w.t0,
                           notes=tuple(w.notes), arming_delay_s=w.arming_delay_s)
        _report(progress, w.mission.name, Phase.DONE)
    times = [w.start_ack_s for w in todo]
    return max(times) - min(times), (), gate_wait_s


def _record(works, options: UploadOptions, progress) -> None:
    """Keep the links open after the start: the flight's frames go to the frame sink (see
    ``UploadOptions.record_s``). Ends at ``record_s`` or once every vehicle disarmed again."""
    interval_us = 1e6 / options.record_hz
    for w in works:
        _report(progress, w.mission.name, Phase.RECORD)
        try:
            w.channel.command(MAV_CMD_SET_MESSAGE_INTERVAL, (GLOBAL_POSITION_INT_ID, interval_us),
                              options.timing.ack_timeout_s, options.timing.retries, "SET_MESSAGE_INTERVAL")
        except LinkError as exc:
            w.notes.append(f"record: GLOBAL_POSITION_INT at {options.record_hz:g} Hz not set ({exc})")
    t0 = time.monotonic()
    end = t0 + options.record_s
    while time.monotonic() < end:
        time.sleep(RECORD_POLL_S)
        beats = [w.channel.heartbeat for w in works]
        if time.monotonic() - t0 > RECORD_MIN_S and all(
                hb is not None and hb.time_s > t0 and not hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED for hb in beats):
            break
    seconds = time.monotonic() - t0
    for w in works:
        w.notes.append(f"recorded {seconds:.1f} s of telemetry after the start")
        w.result = replace(w.result, notes=tuple(w.notes))
        _report(progress, w.mission.name, Phase.DONE)


def _run_threads(works, fn) -> None:
    threads = [threading.Thread(target=fn, args=(w,), name=f"upload {w.mission.name}", daemon=True)
               for w in works]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
