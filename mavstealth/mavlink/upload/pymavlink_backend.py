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
only if every vehicle gets MISSION_START at the same moment. Every vehicle first waits until it
is ready to arm (its SYS_STATUS pre-arm health bit: ArduPilot's home, EKF and sensor checks;
right after boot that takes ArduCopter 30-40 s), up to ``ready_timeout_s``, and none arms before
all are ready (an armed vehicle left on the ground disarms itself). All vehicles are then
armed (an ArduPilot vehicle in GUIDED, where it may arm); a refused ARM is retried until the
timeout and its STATUSTEXT reasons ("PreArm: ...", "Arm: ...") are reported. A barrier then
releases every worker at once and
each sends MISSION_START (which switches to the mission mode: ArduCopter AUTO, PX4
AUTO.MISSION); the spread of the COMMAND_ACK times is reported as ``start_spread_s``. A fleet in
which any vehicle failed is not started at all: a partial swarm cannot hold a formation.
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
from mavstealth.mavlink.upload.types import (Backend, ParamCheck, Phase, ProgressCallback, UploadOptions,
                                             UploadReport, VehicleResult)
from mavstealth.missions.autopilot_params import READ_PARAMS, check_limits, mission_limits
from mavstealth.missions.timekeeping import gps_time_from_unix_ms, start_wait_ms
from mavstealth.mavlink.verify import VerifyMode, compare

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
                         notes=tuple(w.notes), params=w.params, params_set=w.params_set)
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
            return _finish(w, verify_mode=mode.value, **fields)
        if ack_lost:
            w.notes.append(f"attempt {attempt}: every item sent but the final MISSION_ACK never "
                           "came; the read-back decides")
        if not options.verify:
            if not ack_lost:
                return _finish(w, uploaded=True)
            if attempt < options.attempts:
                continue
            return _finish(w, **_error_fields(failure))
        verdict = _read_back(w, options, mode, on_progress)
        if verdict is True:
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
        read = ch.read_params(READ_PARAMS, timing.ack_timeout_s, 1)
        w.retries += read.retries
    except LinkError as exc:
        if options.set_params and w.params_set is None:
            w.params_set = False
        return _error_fields(exc)
    w.params = tuple((k, read.values[k]) for k in READ_PARAMS if k in read.values)
    if not read.values:
        w.notes.append(f"flight parameters not checked: no answer to PARAM_REQUEST_READ of {', '.join(READ_PARAMS)}")
        return None
    refusals = check_limits(name, read.values, mission_limits([w.mission]))
    if refusals:
        return {"error": "; ".join(refusals), "error_type": "VehicleLimits"}
    return None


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
    host's clock, read as GPS time, keeps every vehicle's AUTO + lead clear of a boundary.

    ``clock_unix_ms``: the fleet's GPS clock instead of the host's (a SITL fleet's runs at its
    speed-up), re-read in steps of at most 20 ms wall until the boundary is clear."""
    if epoch is None:
        return None
    if clock_unix_ms is None:
        def wait() -> None:
            _week, ms = gps_time_from_unix_ms(time.time_ns() // 1_000_000)
            time.sleep(start_wait_ms(ms, START_GUARD_MS, epoch) * 1e-3)
        return wait

    def wait_fleet() -> None:
        deadline = time.monotonic() + epoch.period_s  # one period of GPS time at x1, less when faster
        while time.monotonic() < deadline:
            _week, ms = gps_time_from_unix_ms(int(clock_unix_ms()))
            left_ms = start_wait_ms(ms, START_GUARD_MS, epoch)
            if left_ms == 0:
                return
            time.sleep(min(left_ms * 1e-3, 0.02))
    return wait_fleet


def _start_vehicle(w: _Work, options: UploadOptions, ready: threading.Barrier,
                   barrier: threading.Barrier, progress) -> None:
    """Wait for readiness (all vehicles), arm, wait for every vehicle, then MISSION_START."""
    ch, name, timing = w.channel, w.mission.name, options.timing
    deadline_s = time.monotonic() + options.ready_timeout_s
    _report(progress, name, Phase.ARM)
    if _wait_ready(ch, deadline_s) is False:
        w.notes.append(f"pre-arm checks still failing after {options.ready_timeout_s:g} s")
    try:
        ready.wait()
    except threading.BrokenBarrierError:
        pass
    try:
        armed_s = _arm(w, options, deadline_s)
    except LinkError as exc:
        barrier.abort()
        w.result = replace(w.result, started=False, notes=tuple(w.notes), **_error_fields(exc))
        return
    try:
        barrier.wait()
    except threading.BrokenBarrierError:
        w.result = replace(w.result, started=False,
                           error="not started: another vehicle failed to arm", error_type="StartAborted")
        return
    try:
        hb = ch.heartbeat
        if hb is not None and hb.time_s > armed_s and not hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
            w.notes.append("disarmed itself while the others armed: armed again")
            _arm(w, options, time.monotonic() + timing.ack_timeout_s)
        _report(progress, name, Phase.START)
        start = ch.command(MAV_CMD_MISSION_START, (0, 0), timing.ack_timeout_s, timing.retries,
                           "MISSION_START")
        w.start_ack_s = time.monotonic()
        w.retries += start.retries
        w.result = replace(w.result, started=True, retries=w.retries,
                           seconds=time.monotonic() - w.t0, notes=tuple(w.notes))
    except LinkError as exc:
        w.result = replace(w.result, started=False, notes=tuple(w.notes), **_error_fields(exc))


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
        spread = None
        if options.start:
            spread = _start_all(works, todo, options, progress)
            if options.record_s > 0 and all(w.result.started for w in works):
                _record(todo, options, progress)
    finally:
        for link in links.values():
            link.close()
    return UploadReport(Backend.PYMAVLINK.value, tuple(w.result for w in works),
                        time.monotonic() - t0, options.start, spread)


def _start_all(works, todo, options, progress) -> float | None:
    if not all(w.result.ok for w in works):
        bad = ", ".join(w.mission.name for w in works if not w.result.ok)
        for w in works:
            w.result = replace(w.result, started=False)
            if w.result.error is None:
                w.result = replace(w.result, error=f"not started: {bad} failed", error_type="StartAborted")
        return None
    ready = threading.Barrier(len(todo))
    barrier = threading.Barrier(len(todo), action=_clear_of_gps_boundary(options.start_epoch, options.start_clock_unix_ms))
    _run_threads(todo, lambda w: _start_vehicle(w, options, ready, barrier, progress))
    for w in todo:
        _report(progress, w.mission.name, Phase.DONE if w.result.ok else Phase.FAILED)
    times = [w.start_ack_s for w in todo if w.start_ack_s is not None]
    return (max(times) - min(times)) if len(times) == len(todo) and times else None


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
