"""The MAVSDK backend of ``mavstealth upload``: MAVSDK 4.x ``MissionRawAsync``, in parallel.

One ``Mavsdk`` instance holds every connection whose system ids do not collide (vehicles are
told apart by system id, which MAVSDK checks itself; several behind one router work the same
way), one coroutine per vehicle: wait for the
vehicle, ``upload_mission``, ``download_mission``, compare with :mod:`mavstealth.mavlink.verify`; with
``start``: ``ParamAsync.get_param_float("ARMING_DELAY_SEC")``, the SYS_STATUS pre-arm bit
(``mavlink_direct``), GUIDED for ArduPilot, ``ActionAsync.arm`` on all
(refusals retried for up to ``ready_timeout_s``, the vehicle's STATUSTEXTs reported), then the
start gate of :mod:`.start_gate`, as in the pymavlink backend: each vehicle's clock from the
SYSTEM_TIME it is asked for (``mavlink_direct``: REQUEST_MESSAGE out, SYSTEM_TIME in), its
ARMED state from ``telemetry.armed()``; a vehicle that disarmed itself is armed again and the
fleet waits again; then ``start_mission`` on all together (refused by all: back to the gate,
retried). If the gate does not open in time, or some vehicles refuse ``start_mission`` while
others accept it, none is left started: the armed are disarmed
(``action.disarm``), the started sent ``action.land`` and named in ``brought_down``. One limit
against the pymavlink backend: MAVSDK exposes no way to ask for a fresh HEARTBEAT just before
the start, so the armed re-check is the latest ``telemetry.armed()`` (at most one heartbeat
period old). ArduPilot's NO_SPACE right after boot (MAVSDK: TOO_MANY_MISSION_ITEMS) is retried
after a second.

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
from mavstealth.mavlink.upload.start_gate import (ARDUCOPTER_ARMING_DELAY_S, ARMING_DELAY_PARAM, ArmState,
                                                  GateAction, arming_delay_s, gate_verdict)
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
    results, spread, brought_down, gate_wait_s = asyncio.run(_main(pairs, options, progress, t0))
    return UploadReport("mavsdk", tuple(results), time.monotonic() - t0, options.start, spread, brought_down,
                        gate_wait_s)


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
        start = _SdkStart([m.name for m, _ in pairs], options) if options.start else None
        tasks = [_vehicle(found[group_of[e.connection]].get(e.sysid), m, e, options, progress, t0, start)
                 for m, e in pairs]
        outcomes = await asyncio.gather(*tasks)
    finally:
        for group in groups:
            if group["mavsdk"] is not None:
                group["mavsdk"].destroy()
        executor.shutdown(wait=False)
    results = [r for r, _ in outcomes]
    times = [t for _, t in outcomes if t is not None]
    spread = (max(times) - min(times)) if options.start and len(times) == len(pairs) else None
    return results, spread, (start.brought_down if start else ()), (start.gate_wait_s if start else None)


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


GATE_POLL_S = 0.1
CLOCK_WAIT_S = 1.0
GATE_SLACK_S = 2.0
MAV_CMD_REQUEST_MESSAGE = 512
SYSTEM_TIME_ID = 2
SYS_STATUS_ID = 1
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
ARDUCOPTER_GUIDED = 4


class _SdkVehicle:
    """One vehicle at the MAVSDK start gate: its clock from SYSTEM_TIME (``mavlink_direct``) and
    its ARMED state from ``telemetry.armed()``, each with our monotonic receive time."""

    def __init__(self, name, system, entry, action, notes, arming_delay_s):
        self.name, self.system, self.entry, self.action, self.notes = name, system, entry, action, notes
        self.arming_delay_s = arming_delay_s
        self.armed_host_s: float | None = None
        self.armed_boot_ms: int | None = None
        self.host_clock = False
        self.clock: list[tuple[float, int]] = []
        self.prearm: bool | None = None  # SYS_STATUS pre-arm health (None: not reported)
        self.armed: list[tuple[float, bool]] = []
        self.start_ok: bool | None = None
        self.stood_down: str | None = None
        self._tasks: list = []

    async def listen(self) -> None:
        import json

        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self.direct = MavlinkDirectAsync(self.system)

        async def clock():
            async for msg in self.direct.subscribe_message("SYSTEM_TIME"):
                if msg.system_id == self.entry.sysid:
                    self.clock.append((time.monotonic(), int(json.loads(msg.fields_json)["time_boot_ms"])))

        async def armed():
            async for value in TelemetryAsync(self.system).subscribe_armed():
                self.armed.append((time.monotonic(), bool(value)))

        async def status():
            async for msg in self.direct.subscribe_message("SYS_STATUS"):
                if msg.system_id == self.entry.sysid:
                    f = json.loads(msg.fields_json)
                    if int(f.get("onboard_control_sensors_present", 0)) & MAV_SYS_STATUS_PREARM_CHECK:
                        self.prearm = bool(int(f.get("onboard_control_sensors_health", 0)) & MAV_SYS_STATUS_PREARM_CHECK)

        self._tasks = [asyncio.create_task(clock()), asyncio.create_task(armed()), asyncio.create_task(status())]

    async def wait_ready(self, deadline_s: float, gcs) -> bool | None:
        """Until SYS_STATUS says the pre-arm checks pass (ArduPilot: home, EKF, sensors), as the
        pymavlink backend waits: ArduCopter accepts an ARM a little earlier than it accepts AUTO.
        None for a vehicle that reports no pre-arm state within 2 s (SYS_STATUS is asked for)."""
        t0 = time.monotonic()
        while True:
            await self.request_clock(gcs, SYS_STATUS_ID)
            if self.prearm or (self.prearm is None and time.monotonic() - t0 > 2.0):
                return self.prearm
            if time.monotonic() >= deadline_s:
                return False
            await asyncio.sleep(0.2)

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()

    async def request_clock(self, gcs, msg_id: int = 2) -> None:
        await self.command(gcs, MAV_CMD_REQUEST_MESSAGE, msg_id)

    async def command(self, gcs, command: int, p1: float = 0, p2: float = 0) -> None:
        """A COMMAND_LONG through ``mavlink_direct``, not waited for."""
        import json

        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

        fields = {"target_system": self.entry.sysid, "target_component": self.entry.compid,
                  "command": command, "confirmation": 0, "param1": p1,
                  "param2": p2, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0}
        try:
            await self.direct.send_message(MavlinkMessage("COMMAND_LONG", gcs[0], gcs[1], self.entry.sysid,
                                                          self.entry.compid, json.dumps(fields)))
        except Exception:  # the clock then stays unread: the host clock is the fallback
            pass

    def disarmed_since_arm(self) -> bool:
        after = [a for t, a in self.armed if t > self.armed_host_s]
        return bool(after) and not after[-1]

    def state(self, now_s: float) -> ArmState:
        if self.armed_boot_ms is None:
            self.armed_boot_ms = next((ms for t, ms in self.clock if t > self.armed_host_s), None)
        now_ms = self.clock[-1][1] if self.clock else None
        if self.armed_boot_ms is None and now_ms is None and now_s - self.armed_host_s > CLOCK_WAIT_S:
            if not self.host_clock:
                self.host_clock = True
                self.notes.append("start gate: no SYSTEM_TIME from the vehicle: its arming delay is timed "
                                  "on this host's clock")
        if self.host_clock:
            return ArmState(self.arming_delay_s, int(self.armed_host_s * 1e3), int(now_s * 1e3),
                            self.disarmed_since_arm())
        return ArmState(self.arming_delay_s, self.armed_boot_ms, now_ms, self.disarmed_since_arm())


async def _read_arming_delay(system, ardupilot: bool) -> tuple[float, str]:
    """ARMING_DELAY_SEC by MAVSDK's param plugin, asked of ArduPilot vehicles only.

    MAVSDK retries a name the vehicle does not answer (PX4 stays silent) for seconds, and a call
    still pending when the instance is destroyed never returns (it held ``asyncio.run``'s
    executor shutdown forever), so the call is awaited to its end and never cut short; PX4 and
    other autopilots are not asked (no arming delay: :func:`.start_gate.arming_delay_s`)."""
    from mavsdk.asyncio.plugins.param import ParamAsync

    value = None
    if ardupilot:
        try:
            value = await ParamAsync(system).get_param_float(ARMING_DELAY_PARAM)
        except Exception:
            value = None
    try:
        return arming_delay_s(value, ardupilot)
    except ValueError as exc:
        return ARDUCOPTER_ARMING_DELAY_S, f"{exc}; {ARDUCOPTER_ARMING_DELAY_S:g} s assumed"


async def _sdk_gate(gates, options, deadline_s: float) -> str | None:
    """The start gate over MAVSDK (see :mod:`.start_gate`): None when the fleet may start now."""
    gcs = (options.gcs_sysid, options.gcs_compid)
    while True:
        await asyncio.gather(*[g.request_clock(gcs) for g in gates])
        await asyncio.sleep(GATE_POLL_S)
        now = time.monotonic()
        verdict = gate_verdict([g.state(now) for g in gates], options.start_guard_s)
        if verdict.action is GateAction.START:
            return None  # telemetry.armed() follows every HEARTBEAT: no fresher state to ask for
        if verdict.action is GateAction.REARM:
            for k in verdict.rearm:
                g = gates[k]
                g.notes.append("disarmed itself at the start gate: armed again, and the fleet waits again")
                try:
                    await g.action.arm()
                except Exception as exc:
                    return f"{g.name} could not be armed again: {exc}"
                g.armed_host_s, g.armed_boot_ms = time.monotonic(), None
            continue
        if now > deadline_s:
            late = [g.name for g in gates if (s := g.state(now)).armed_for_s is None
                    or s.armed_for_s < s.arming_delay_s + options.start_guard_s]
            return (f"the start gate did not open within the ready timeout of {options.ready_timeout_s:g} s "
                    f"(not armed long enough: {', '.join(late) or 'none'})")


async def _stand_down_one(g) -> None:
    try:
        if g.start_ok:
            await g.action.land()
            g.stood_down = "landing"
        elif g.armed_host_s is not None:
            await g.action.disarm()
            g.stood_down = "disarmed"
    except Exception as exc:
        g.stood_down = f"{'LAND' if g.start_ok else 'disarm'} failed: {exc}"


class _SdkStart:
    """The fleet's start over MAVSDK: every vehicle arrives armed (or failed); the last one to
    arrive runs the gate, the starts and, if the fleet cannot start, the stand-down."""

    def __init__(self, names, options):
        self.names, self.n_total, self.options = list(names), len(names), options
        self.gates: list[_SdkVehicle] = []
        self.failed: list[str] = []
        self.done = asyncio.Event()
        self.why: str | None = None
        self.start_times: dict[str, float] = {}
        self.brought_down: tuple[str, ...] = ()
        self.gate_wait_s: float | None = None
        self.deadline_s = 0.0
        self._task = None

    @property
    def aborted(self) -> bool:
        return bool(self.failed)

    def fail(self, name: str) -> None:
        self.failed.append(name)
        self._maybe_run()

    async def arrive(self, gate: _SdkVehicle, deadline_s: float) -> None:
        self.gates.append(gate)
        self.deadline_s = max(self.deadline_s, deadline_s)
        self._maybe_run()
        await self.done.wait()

    def _maybe_run(self) -> None:
        if self._task is None and len(self.gates) + len(self.failed) == self.n_total:
            self._task = asyncio.get_running_loop().create_task(self._run())

    async def _start_one(self, g: _SdkVehicle) -> None:
        from mavsdk.asyncio.plugins import mission_raw as raw

        try:
            await raw.MissionRawAsync(g.system).start_mission()
        except Exception as exc:
            g.start_ok = False
            g.notes.append(f"start_mission refused: {exc}")
            return
        g.start_ok = True
        self.start_times[g.name] = time.monotonic()

    async def _run(self) -> None:
        try:
            if self.failed:
                self.why = f"{', '.join(self.failed)} failed"
            else:
                margin = max(g.arming_delay_s for g in self.gates) + self.options.start_guard_s + GATE_SLACK_S
                deadline_s = self.deadline_s + margin
                while True:
                    self.why = await _sdk_gate(self.gates, self.options, deadline_s)
                    if self.why is not None:
                        break
                    self.gate_wait_s = time.monotonic() - max(g.armed_host_s for g in self.gates)
                    await asyncio.gather(*[self._start_one(g) for g in self.gates])
                    refused = [g.name for g in self.gates if not g.start_ok]
                    if not refused:
                        break
                    if len(refused) == len(self.gates) and time.monotonic() + ARM_RETRY_S < deadline_s:
                        # none started (ArduCopter refuses AUTO until its EKF is ready): safe to try again
                        for g in self.gates:
                            g.start_ok = None
                            g.notes.append("start_mission refused by every vehicle: the fleet waits at the gate "
                                           "and tries again")
                        await asyncio.sleep(ARM_RETRY_S)
                        continue
                    self.why = f"{', '.join(refused)} refused MISSION_START"
                    self.brought_down = tuple(n for n in self.names if any(g.name == n and g.start_ok
                                                                            for g in self.gates))
                    break
            if self.why is not None:
                await asyncio.gather(*[_stand_down_one(g) for g in self.gates])
        finally:
            for g in self.gates:
                g.close()
            self.done.set()


async def _vehicle(system, mission, entry, options, progress, t0, start):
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
        if start is not None:
            start.fail(name)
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
        if start is not None:
            start.fail(name)
        hint = ""
        if error.result.name == "TOO_MANY_MISSION_ITEMS":  # MAVSDK does not pass on how many the vehicle stores
            hint = (f" ({len(items)} items, more than the vehicle stores: build the missions within its storage, "
                    f"`mavstealth missions PLAN_DIR --max-items N`; ArduCopter 4.8 SITL stores 650, and the pymavlink "
                    f"backend quotes the vehicle's own figure)")
        return finish(attempts=attempts, error=f"{name}: MAVSDK upload_mission failed: {error.result.name}{hint}",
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
            if start is not None:
                start.fail(name)
            return finish(attempts=attempts, uploaded=True, verified=False,
                          error=f"{name}: MAVSDK download_mission failed: {error.result.name}",
                          error_type="MissionRawError"), None
        mismatches = compare(items, [_from_mavsdk(it) for it in down], mode)
        if mismatches:
            if start is not None:
                start.fail(name)
            return finish(attempts=attempts, uploaded=True, verified=False,
                          error=f"{name}: read-back differs in {len(mismatches)} place(s)",
                          error_type="MissionMismatch",
                          mismatches=tuple(str(m) for m in mismatches)), None
        verified = True
    fence_error = await _fence(system, mission, options, notes, report)
    if fence_error is not None:
        if start is not None:
            start.fail(name)
        return finish(attempts=attempts, uploaded=True, verified=False, **fence_error), None
    if mission.fence is not None and options.fence:
        base["fence_items"] = len(mission.fence.vertices_e7)
    if start is None:
        return finish(attempts=attempts, uploaded=True, verified=verified), None
    done = dict(attempts=attempts, uploaded=True, verified=verified)
    if start.aborted:
        start.fail(name)
        return finish(**done, started=False, error=f"not started: {', '.join(start.failed[:-1])} failed",
                      error_type="StartAborted"), None
    report(Phase.ARM)
    action = ActionAsync(system)
    deadline_s = time.monotonic() + options.ready_timeout_s
    delay_s, how = await _read_arming_delay(system, ap == SdkAutopilot.ARDUPILOT)
    notes.append(f"start gate: {how}")
    gate = _SdkVehicle(name, system, entry, action, notes, delay_s)
    await gate.listen()
    gcs = (options.gcs_sysid, options.gcs_compid)
    if await gate.wait_ready(deadline_s, gcs) is False:
        notes.append(f"pre-arm checks still failing after {options.ready_timeout_s:g} s")
    if ap == SdkAutopilot.ARDUPILOT:  # GUIDED, where ArduCopter may arm and stays ready for AUTO (as pymavlink)
        await gate.command(gcs, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_GUIDED)
        await asyncio.sleep(0.2)
    hold_s = dict(options.arm_delay_s).get(name, 0.0)
    try:
        if hold_s > 0:
            notes.append(f"ARM held back {hold_s:g} s (arm_delay_s)")
            await asyncio.sleep(hold_s)
        await _arm_when_ready(system, action, options, notes, deadline_s)
    except Exception as exc:  # ActionError carries the result
        gate.close()
        start.fail(name)
        return finish(**done, started=False, error=f"{name}: arm failed: {exc}", error_type=type(exc).__name__), None
    gate.armed_host_s = time.monotonic()
    await start.arrive(gate, deadline_s)
    report(Phase.START)
    if start.why is None:
        return finish(**done, started=True, arming_delay_s=delay_s), start.start_times[name]
    if gate.start_ok:
        error = f"started, then brought down (LAND): {start.why}"
    elif gate.start_ok is False:
        error = f"{name}: start_mission refused; not started: {start.why}"
    else:
        error = f"not started: {start.why}"
    return finish(**done, started=False, error=error, error_type="StartAborted", stood_down=gate.stood_down,
                  arming_delay_s=delay_s), None
