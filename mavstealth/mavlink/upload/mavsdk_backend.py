"""The MAVSDK backend of ``mavstealth upload``: MAVSDK 4.x ``MissionRawAsync``, in parallel.

One ``Mavsdk`` instance holds every connection whose system ids do not collide (vehicles are
told apart by system id, which MAVSDK checks itself; several behind one router work the same
way), one coroutine per vehicle: wait for the
vehicle, ``upload_mission``, ``download_mission``, compare with :mod:`mavstealth.mavlink.verify`; with
``start``: ``ActionAsync.arm`` on all (refusals retried for up to ``ready_timeout_s``, the
vehicle's STATUSTEXTs reported), then ``start_mission`` on all together; a vehicle that armed
before its EKF was ready may refuse the mission mode, and is then armed and started again until
the timeout (late, so not synchronized: noted). ArduPilot's NO_SPACE right
after boot (MAVSDK: TOO_MANY_MISSION_ITEMS) is retried after a second.

MAVSDK does its own timeouts and retries (0.5 s x 5 per message) and reports neither the count
of retries nor frames, so ``retries`` is ``None`` and ``frame_sink`` is not served; the Python
binding exposes no MAVLink 2 signing, so a signing key is refused with a clear error.
"""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

from mavstealth.model.errors import LinkError
from mavstealth.model.mission_item import MissionItem
from mavstealth.mavlink.upload.types import Phase, UploadReport, VehicleResult
from mavstealth.mavlink.verify import VerifyMode, compare


def _to_mavsdk(item: MissionItem, raw):
    return raw.MissionItem(item.seq, int(item.frame), int(item.command), item.current, item.autocontinue,
                           item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
                           int(item.mission_type))


def _from_mavsdk(it) -> MissionItem:
    return MissionItem(seq=it.seq, command=it.command, frame=it.frame, current=it.current,
                       autocontinue=it.autocontinue, param1=it.param1, param2=it.param2,
                       param3=it.param3, param4=it.param4, x=it.x, y=it.y, z=it.z,
                       mission_type=it.mission_type)


# MissionRawResult values worth another attempt (a disturbed link, not a bad mission).
_TRANSIENT = {"TIMEOUT", "BUSY", "PROTOCOL_ERROR", "TRANSFER_CANCELLED", "ERROR", "INVALID_SEQUENCE"}


def upload_fleet_mavsdk(pairs, options, progress=None):
    """Same contract as :func:`mavstealth.mavlink.upload.upload_fleet` (pairs of mission, fleet entry)."""

    if options.signing_key is not None:
        raise LinkError("the mavsdk backend cannot sign: MAVSDK's Python binding exposes no MAVLink 2 "
                        "signing; use --backend pymavlink with --signing-key")
    t0 = time.monotonic()
    results, spread = asyncio.run(_main(pairs, options, progress, t0))
    return UploadReport("mavsdk", tuple(results), time.monotonic() - t0, options.start, spread)


async def _main(pairs, options, progress, t0):
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.logging import LogLevel, log_subscribe

    # Keep MAVSDK's warnings and errors on stderr; its debug/info lines would bury the progress.
    log_subscribe(lambda level, message, file, line: level < LogLevel.WARN)

    loop = asyncio.get_running_loop()
    # MAVSDK's blocking calls run in the default executor: make it wide enough for all vehicles.
    executor = ThreadPoolExecutor(max_workers=max(8, 2 * len(pairs) + 4))
    loop.set_default_executor(executor)
    # One Mavsdk instance for every connection whose system ids do not collide (usually all):
    # 31 instances side by side made the native library corrupt its heap at process exit.
    groups: list[dict] = []  # {"sysids": set, "conns": list, "mavsdk": Mavsdk}
    group_of: dict = {}
    for _, entry in pairs:
        if entry.connection in group_of:
            continue
        ids = {e.sysid for _, e in pairs if e.connection == entry.connection}
        k = next((k for k, g in enumerate(groups) if not g["sysids"] & ids), None)
        if k is None:
            groups.append({"sysids": set(), "conns": [], "mavsdk": None})
            k = len(groups) - 1
        groups[k]["sysids"] |= ids
        groups[k]["conns"].append(entry.connection)
        group_of[entry.connection] = k
    try:
        for group in groups:
            config = Configuration.create_manual(options.gcs_sysid, options.gcs_compid, True)
            group["mavsdk"] = Mavsdk(config)
            for conn in group["conns"]:
                await group["mavsdk"].add_any_connection(conn.mavsdk_url)
        if progress is not None:
            for mission, _ in pairs:
                progress(mission.name, Phase.HEARTBEAT, 0, len(mission.items))
        found = await asyncio.gather(*[_discover(g["mavsdk"], g["sysids"], options.heartbeat_timeout_s)
                                       for g in groups])
        start_gate = asyncio.Event() if options.start else None
        armed: list = []
        tasks = [_vehicle(found[group_of[e.connection]].get(e.sysid), m, e, options, progress, t0,
                          start_gate, armed, len(pairs)) for m, e in pairs]
        outcomes = await asyncio.gather(*tasks)
    finally:
        for group in groups:
            if group["mavsdk"] is not None:
                group["mavsdk"].destroy()
        executor.shutdown(wait=False)
    results = [r for r, _ in outcomes]
    times = [t for _, t in outcomes if t is not None]
    spread = (max(times) - min(times)) if options.start and len(times) == len(pairs) else None
    return results, spread


async def _discover(mavsdk, wanted: set[int], timeout_s: float) -> dict:
    """The connected systems with the wanted ids (one poller per instance: MAVSDK's binding
    crashed at exit when 31 coroutines polled ``get_systems`` from executor threads at once)."""
    found: dict = {}
    seen: list = []  # keep every wrapper alive until the instance is destroyed
    deadline = time.monotonic() + timeout_s
    while wanted - found.keys() and time.monotonic() < deadline:
        systems = await mavsdk.get_systems()
        seen.extend(systems)
        for system in systems:
            sysid = await system.get_system_id()
            if sysid in wanted and sysid not in found and await system.is_connected():
                found[sysid] = system
        if wanted - found.keys():
            await asyncio.sleep(0.05)
    return found


REFUSAL_TEXT_WAIT_S = 0.5
NO_SPACE_RETRY_S = 1.0  # ArduPilot answers NO_SPACE (MAVSDK: TOO_MANY_MISSION_ITEMS) for ~2 s after boot
ARM_RETRY_S = 1.0


async def _arm_when_ready(system, action, options, notes: list[str], deadline_s: float) -> None:
    """Arm, retrying refusals (a vehicle not yet ready: home, EKF, pre-arm) until ``deadline_s``;
    the last refusal names the vehicle's STATUSTEXTs. MAVSDK's ``health`` is not waited for: on
    ArduCopter SITL it stayed "not armable" for a minute after the vehicle armed and flew."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    telemetry = TelemetryAsync(system)
    texts: list[tuple[float, str]] = []

    async def collect():
        from mavsdk.asyncio.plugins.telemetry import StatusTextType

        quiet = {StatusTextType.DEBUG, StatusTextType.INFO, StatusTextType.NOTICE}
        async for st in telemetry.subscribe_status_text():
            if st.type not in quiet or st.text.startswith(("PreArm", "Arm")):
                texts.append((time.monotonic(), st.text))

    collector = asyncio.create_task(collect())
    try:
        refusals = 0
        reasons: list[str] = []
        while True:
            t_try = time.monotonic()
            try:
                await action.arm()
                if refusals:
                    notes.append(f"armed after {refusals} refusal(s)" + (f" ({'; '.join(reasons)})" if reasons else ""))
                return
            except Exception as exc:
                refusals += 1
                await asyncio.sleep(REFUSAL_TEXT_WAIT_S)
                said = list(dict.fromkeys(t for ts, t in texts if ts >= t_try - 0.1))
                reasons = said or reasons
                if time.monotonic() + ARM_RETRY_S > deadline_s:
                    tail = f"; the vehicle says: {'; '.join(reasons)}" if reasons else ""
                    raise LinkError(f"{exc} after {refusals} attempt(s) within the ready timeout of "
                                    f"{options.ready_timeout_s:g} s{tail}") from None
                await asyncio.sleep(ARM_RETRY_S)
    finally:
        collector.cancel()


async def _fence(system, mission, options, notes: list[str], report) -> dict | None:
    """The mission's geofence through MAVSDK's geofence plugin (``upload_geofence``, then
    ``download_geofence`` compared vertex by vertex at deg*1e7). None when done or no fence;
    else the result's error fields. No rollback (MAVSDK backend)."""
    fence = mission.fence
    if fence is None or not options.fence:
        return None
    from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, GeofenceError, Point, Polygon

    plugin = GeofenceAsync(system)
    report(Phase.FENCE, 0, len(fence.vertices_e7))
    polygon = Polygon([Point(lat * 1e-7, lon * 1e-7) for lat, lon in fence.vertices_e7], FenceType.INCLUSION)
    try:
        await plugin.upload_geofence(GeofenceData([polygon], []))
        if options.verify:
            back = await plugin.download_geofence()
    except GeofenceError as exc:
        return {"error": f"{mission.name}: MAVSDK geofence: {exc.result.name}", "error_type": "GeofenceError"}
    if options.verify:
        got = [[(round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7)) for p in poly.points]
               for poly in back.polygons]
        if got != [list(fence.vertices_e7)]:
            return {"error": f"{mission.name}: geofence read back differs ({[len(g) for g in got]} vertices "
                             f"against {len(fence.vertices_e7)}, or moved)", "error_type": "MissionMismatch"}
    notes.append(f"geofence uploaded ({len(fence.vertices_e7)} vertices, ceiling {fence.alt_max_m:g} m)"
                 + (" and read back equal" if options.verify else "") + " through MAVSDK's geofence plugin")
    return None


async def _vehicle(system, mission, entry, options, progress, t0, start_gate, armed, n_total):
    from mavsdk.asyncio.autopilot import Autopilot as SdkAutopilot
    from mavsdk.asyncio.plugins import mission_raw as raw
    from mavsdk.asyncio.plugins.action import ActionAsync

    name = mission.name
    items = mission.items
    notes: list[str] = ["retries are not reported by MAVSDK"]
    base = dict(vehicle=name, sysid=entry.sysid, compid=entry.compid, connection=str(entry.connection),
                items=len(items), retries=None)

    def report(phase, done=0, total=0):
        if progress is not None:
            progress(name, phase, done, total)

    def finish(**kw):
        res = VehicleResult(**base, seconds=time.monotonic() - t0, notes=tuple(notes), **kw)
        report(Phase.DONE if res.ok else Phase.FAILED, len(items) if res.ok else 0, len(items))
        return res

    if system is None:
        if start_gate is not None:
            start_gate.set()
        return finish(error=f"{name}: MAVSDK found no autopilot with sysid {entry.sysid} on "
                            f"{entry.connection.mavsdk_url} within {options.heartbeat_timeout_s:g} s",
                      error_type="MissionTimeout"), None
    ap = await system.autopilot_type()
    autopilot = {SdkAutopilot.ARDUPILOT: "ardupilot", SdkAutopilot.PX4: "px4"}.get(ap, str(ap))
    mode = options.verify_mode or (VerifyMode.ARDUPILOT if ap == SdkAutopilot.ARDUPILOT else VerifyMode.EXACT)
    base.update(autopilot=autopilot, verify_mode=mode.value if options.verify else "")
    plugin = raw.MissionRawAsync(system)
    sdk_items = [_to_mavsdk(it, raw) for it in items]
    attempts = 0
    error = None
    for attempts in range(1, options.attempts + 1):
        try:
            report(Phase.UPLOAD, 0, len(items))
            await plugin.upload_mission(sdk_items)
            report(Phase.UPLOAD, len(items), len(items))
            error = None
            break
        except raw.MissionRawError as exc:
            error = exc
            no_space = exc.result.name == "TOO_MANY_MISSION_ITEMS" and ap == SdkAutopilot.ARDUPILOT
            if exc.result.name not in _TRANSIENT and not no_space:
                break
            notes.append(f"attempt {attempts}: upload {exc.result.name}")
            if no_space:
                await asyncio.sleep(NO_SPACE_RETRY_S)
    if error is not None:
        if start_gate is not None:
            start_gate.set()
        return finish(attempts=attempts, error=f"{name}: MAVSDK upload_mission failed: {error.result.name}",
                      error_type="MissionRawError"), None
    verified = None
    if options.verify:
        down = None
        for _ in range(options.attempts):
            try:
                report(Phase.VERIFY, 0, len(items))
                down = await plugin.download_mission()
                break
            except raw.MissionRawError as exc:
                error = exc
                notes.append(f"download {exc.result.name}")
        if down is None:
            if start_gate is not None:
                start_gate.set()
            return finish(attempts=attempts, uploaded=True, verified=False,
                          error=f"{name}: MAVSDK download_mission failed: {error.result.name}",
                          error_type="MissionRawError"), None
        mismatches = compare(items, [_from_mavsdk(it) for it in down], mode)
        if mismatches:
            if start_gate is not None:
                start_gate.set()
            return finish(attempts=attempts, uploaded=True, verified=False,
                          error=f"{name}: read-back differs in {len(mismatches)} place(s)",
                          error_type="MissionMismatch",
                          mismatches=tuple(str(m) for m in mismatches)), None
        verified = True
    fence_error = await _fence(system, mission, options, notes, report)
    if fence_error is not None:
        if start_gate is not None:
            start_gate.set()
        return finish(attempts=attempts, uploaded=True, verified=False, **fence_error), None
    if mission.fence is not None and options.fence:
        base["fence_items"] = len(mission.fence.vertices_e7)
    if start_gate is None:
        return finish(attempts=attempts, uploaded=True, verified=verified), None
    try:
        report(Phase.ARM)
        action = ActionAsync(system)
        deadline_s = time.monotonic() + options.ready_timeout_s
        await _arm_when_ready(system, action, options, notes, deadline_s)
    except Exception as exc:  # ActionError carries the result
        start_gate.set()
        return finish(attempts=attempts, uploaded=True, verified=verified, started=False,
                      error=f"{name}: arm failed: {exc}", error_type=type(exc).__name__), None
    armed.append(name)
    if len(armed) == n_total:
        start_gate.set()
    await start_gate.wait()
    if len(armed) != n_total:
        return finish(attempts=attempts, uploaded=True, verified=verified, started=False,
                      error="not started: another vehicle failed", error_type="StartAborted"), None
    report(Phase.START)
    refused = 0
    while True:
        try:
            await plugin.start_mission()
            break
        except raw.MissionRawError as exc:
            refused += 1
            if time.monotonic() + ARM_RETRY_S > deadline_s:
                return finish(attempts=attempts, uploaded=True, verified=verified, started=False,
                              error=f"{name}: start_mission failed: {exc.result.name}"
                              + (f" ({refused} attempts)" if refused > 1 else ""),
                              error_type="MissionRawError"), None
        await asyncio.sleep(ARM_RETRY_S)
        try:
            await _arm_when_ready(system, action, options, notes, deadline_s)
        except Exception as exc:
            return finish(attempts=attempts, uploaded=True, verified=verified, started=False,
                          error=f"{name}: arm failed: {exc}", error_type=type(exc).__name__), None
    if refused:
        notes.append(f"start_mission refused {refused} time(s) (vehicle not ready): started late, "
                     "not synchronized with the others")
    return finish(attempts=attempts, uploaded=True, verified=verified, started=True), time.monotonic()
