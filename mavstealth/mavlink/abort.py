"""The swarm abort over MAVLink: stop every vehicle now, then fly the abort plan's missions.

1. **Formation brake** (:func:`brake_fleet`, the default): every vehicle's ``GLOBAL_POSITION_INT``
   (position, velocity, ``time_boot_ms``), all of them carried to one instant of the vehicles'
   clock; GUIDED (4) to every vehicle, each followed at once by its first target; then
   ``SET_POSITION_TARGET_GLOBAL_INT`` position + velocity + acceleration targets streamed to
   every vehicle at ``rate_hz`` along one common deceleration profile
   (:class:`mavstealth.physics.formation_brake.FormationBrake`, the profile the sim's sweep flies),
   timed on the vehicles' clock (their ``time_boot_ms`` carried forward at its measured rate). A
   vehicle that receives a burst late flies the previous target's parabola meanwhile, which is
   the same profile, so the stream's jitter moves no vehicle against the others. A vehicle that
   refuses GUIDED gets BRAKE, then LOITER (braking on its own). **Hold** (:func:`hold_fleet`,
   ``--hold brake|loiter``): ArduCopter BRAKE (17) or LOITER (5) to every vehicle at once, each
   stopping on its own.
2. **Where**: each vehicle's ``GLOBAL_POSITION_INT`` (asked for with ``MAV_CMD_REQUEST_MESSAGE``).
3. **Missions**: :func:`mavstealth.missions.escape.swarm_abort_missions` from those positions
   (the climb to the layers by altitude rank in one synchronized leg, level flight to the pads,
   the planned descent order), uploaded, verified and started on every vehicle together
   (:func:`mavstealth.mavlink.upload.upload_fleet`, the same transfer as ``upload --start``).
"""

from __future__ import annotations

import math
import threading
import time

from dataclasses import dataclass, field

import numpy as np

from mavstealth.mavlink.fleet import Fleet
from mavstealth.mavlink.link import Link
from mavstealth.model.errors import LinkError, MissionTimeout
from mavstealth.physics.formation_brake import FormationBrake, SynchronizedClimb

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MODE_FLAG_CUSTOM = 1
ARDUCOPTER_BRAKE, ARDUCOPTER_LOITER, ARDUCOPTER_GUIDED = 17, 5, 4
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
TARGET_IGNORE_YAW = 0b110000000000  # type_mask: position, velocity and acceleration used; yaw, yaw rate not
BRAKE_RATE_HZ = 20.0  # the formation brake's targets, per vehicle second (ArduCopter drops their
# acceleration, so between two targets its own target runs on at constant velocity: at SITL x10 a
# 20 Hz wall stream was 2 Hz of vehicle time and the vehicles flew 5-7 m behind the profile)
BRAKE_RATE_MAX_HZ = 50.0  # per wall second at most (a sped-up sim or SITL: the host's share)
BRAKE_SETTLE_S = 1.0  # vehicle seconds the stop targets are still sent after the profile's end
CLOCK_CARRY_S = 0.3  # wall seconds a vehicle's latest clock stamp is carried forward at most
CLOCK_SPAN_S = 0.3  # wall seconds of clock history (at most 1 s waited for) before the rate is measured
GLOBAL_POSITION_INT_ID = 33
# ArduCopter GUIDED takes SET_POSITION_TARGET_GLOBAL_INT position + velocity only (its handler calls
# set_pos_vel: the acceleration is dropped) and shapes its own path to them within WP_ACC (m/s^2;
# WPNAV_ACCEL cm/s^2 before 4.8): a brake asked for at or above that limit is flown late, by how
# late each vehicle's target arrives (on SITL at x10, 3 m/s^2 against 2.5: 14-16 m past the
# profile, two vehicles 3.4 m apart closed to 1.6 m). The flown deceleration is kept to this share
# of the lowest limit the vehicles report, the rest left to their position loops.
GUIDED_ACCEL_SHARE = 0.8
WP_ACC_PARAMS = (("WP_ACC", 1.0), ("WPNAV_ACCEL", 0.01))  # name, m/s^2 per unit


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
    results: dict[str, HoldResult] = {}
    links, channels = _open_channels(fleet, names, results, gcs_sysid, gcs_compid, signing_key)
    try:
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


def _open_channels(fleet: Fleet, names, results: dict, gcs_sysid: int, gcs_compid: int, signing_key):
    """One link per connection of ``fleet``, one channel per vehicle; a link that does not open
    is that vehicle's error in ``results``."""
    links: dict = {}
    channels = []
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
    return links, channels


def _fresh_positions(channels, timeout_s: float, retries: int) -> dict:
    """Every channel's first GLOBAL_POSITION_INT received after now (REQUEST_MESSAGE to all,
    resent every ``timeout_s``): name -> (receive time, message); the silent ones left out."""
    from pymavlink.dialects.v20 import all as mavlink

    t0 = time.monotonic()
    got: dict = {}
    for attempt in range(retries + 1):
        for name, ch in channels:
            if name not in got:
                ch.send(mavlink.MAVLink_command_long_message(ch.ids.target_system, ch.ids.target_component,
                                                             MAV_CMD_REQUEST_MESSAGE, attempt, GLOBAL_POSITION_INT_ID,
                                                             0, 0, 0, 0, 0, 0))
        until = time.monotonic() + timeout_s
        while time.monotonic() < until and len(got) < len(channels):
            for name, ch in channels:
                if name not in got and ch.position is not None and ch.position[0] > t0:
                    got[name] = ch.position
            time.sleep(0.002)
        if len(got) == len(channels):
            break
    return got


def clock_span_s(channels) -> float:
    """Wall seconds of the vehicles' clock history (all channels pooled)."""
    hist = [t for _n, ch in channels for t, _ms in list(ch.clock)]
    return max(hist) - min(hist) if hist else 0.0


def clock_rate(channels, min_span_s: float = 0.2) -> float:
    """Vehicle seconds per wall second (the sim's time factor, SITL's speed-up), the median over
    the vehicles of their ``time_boot_ms`` against our receive times; 1 without the history."""
    rates = []
    for _name, ch in channels:
        hist = list(ch.clock)
        if len(hist) >= 2 and hist[-1][0] - hist[0][0] >= min_span_s:
            rates.append((hist[-1][1] - hist[0][1]) * 1e-3 / (hist[-1][0] - hist[0][0]))
    rates = [r for r in rates if r > 0]
    if rates:
        return float(np.median(rates))
    pooled = np.array([(t, ms * 1e-3) for _n, ch in channels for t, ms in list(ch.clock)])  # one fleet clock
    if len(pooled) >= 3 and np.ptp(pooled[:, 0]) >= min_span_s:
        slope = float(np.polyfit(pooled[:, 0] - pooled[0, 0], pooled[:, 1], 1)[0])
        if slope > 0:
            return slope
    return 1.0


@dataclass
class BrakeStart:
    """Where the formation brake starts: the vehicles' state carried to one instant ``boot0_s`` of
    their clock, in the local ENU frame at ``origin`` (lat, lon, 0 m above home)."""

    names: list
    origin: tuple[float, float]
    boot0_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray


def brake_start(samples: dict, names, boot_now_s: float | None = None) -> BrakeStart:
    """:class:`BrakeStart` from GLOBAL_POSITION_INT samples (name -> (receive time, message)): each
    vehicle's position moved on by its velocity to the latest ``time_boot_ms`` of them all (one
    clock for the fleet: the sim's, SITL's with ``--shared-clock``), or to ``boot_now_s`` (the
    fleet's clock when the brake starts) when that is later: the profile must begin where the
    vehicles are when its first target goes out, not where they were sampled (they fly on
    meanwhile; on SITL at x10 the wait for the clock's rate alone was 3 vehicle seconds)."""
    import pymap3d

    names = [n for n in names if n in samples]
    msgs = [samples[n][1] for n in names]
    lat = np.array([m.lat for m in msgs]) * 1e-7
    lon = np.array([m.lon for m in msgs]) * 1e-7
    alt = np.array([m.relative_alt for m in msgs]) * 1e-3
    boot = np.array([m.time_boot_ms for m in msgs]) * 1e-3
    v = np.array([[m.vy, m.vx, -m.vz] for m in msgs], dtype=float) * 1e-2  # ENU from NED cm/s
    lat0, lon0 = float(lat.mean()), float(lon.mean())
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, 0.0)
    boot0 = float(boot.max()) if boot_now_s is None else max(float(boot.max()), float(boot_now_s))
    p = np.stack([e, n, u], axis=-1) + v * (boot0 - boot)[:, None]
    return BrakeStart(names, (lat0, lon0), boot0, p, v)


def target_messages(start: BrakeStart, channels: dict, p, v, a) -> list:
    """SET_POSITION_TARGET_GLOBAL_INT of every vehicle of ``start`` from local ENU (N, 3) targets."""
    import pymap3d
    from pymavlink.dialects.v20 import all as mavlink

    lat, lon, h = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], *start.origin, 0.0)
    out = []
    for k, name in enumerate(start.names):
        ch = channels[name]
        out.append((name, mavlink.MAVLink_set_position_target_global_int_message(
            0, ch.ids.target_system, ch.ids.target_component, FRAME_GLOBAL_RELATIVE_ALT_INT, TARGET_IGNORE_YAW,
            int(round(float(lat[k]) * 1e7)), int(round(float(lon[k]) * 1e7)), float(h[k]),
            float(v[k, 1]), float(v[k, 0]), float(-v[k, 2]), float(a[k, 1]), float(a[k, 0]), float(-a[k, 2]),
            0.0, 0.0)))
    return out


def guided_accel_limit_m_s2(channels, timeout_s: float) -> float | None:
    """The lowest horizontal acceleration limit (m/s^2, ``WP_ACC_PARAMS``) of the vehicles of
    ``channels``, read in parallel (one PARAM_REQUEST_READ round trip; ``timeout_s`` at most, no
    retry: the fleet is still flying); None when none answered."""
    found: dict = {}

    def read(name, ch):
        try:
            got = ch.read_params([n for n, _k in WP_ACC_PARAMS], timeout_s, 0).values
        except LinkError:
            return
        except Exception:  # noqa: BLE001 - a vehicle's bad answer must not stop the abort
            return
        for pname, scale in WP_ACC_PARAMS:
            if pname in got and math.isfinite(float(got[pname])) and float(got[pname]) > 0:
                found[name] = float(got[pname]) * scale
                return

    threads = [threading.Thread(target=read, args=(n, ch), daemon=True) for n, ch in channels]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout_s + 0.5)
    return min(found.values()) if found else None


def brake_fleet(fleet: Fleet, names, *, accel_m_s2: float, plan=None, timeout_s: float = 1.0, retries: int = 5,
                rate_hz: float = BRAKE_RATE_HZ, settle_s: float = BRAKE_SETTLE_S, gcs_sysid: int = 255,
                gcs_compid: int = 190, signing_key=None) -> list[HoldResult]:
    """Step 1 (the formation brake, module docstring) and step 2 on every vehicle of ``fleet``.

    With the abort ``plan`` (:class:`mavstealth.model.abort_plan.AbortPlan`) the climb to the layers
    (by altitude rank at the stop) is streamed the same way after the brake
    (:class:`mavstealth.physics.formation_brake.SynchronizedClimb`): the vehicles hold on their
    layers, and the abort missions' first leg is already flown (their start skew then only
    shifts level flights on separate layers and descents over separate pads)."""
    import pymap3d

    if not (math.isfinite(accel_m_s2) and accel_m_s2 > 0):
        raise ValueError(f"accel_m_s2 = {accel_m_s2!r}: must be a finite number > 0")
    results: dict[str, HoldResult] = {}
    links, channel_list = _open_channels(fleet, names, results, gcs_sysid, gcs_compid, signing_key)
    channels = dict(channel_list)
    try:
        t_wait = time.monotonic() + 1.0  # a clock history to measure the vehicles' rate from, first:
        while time.monotonic() < t_wait and clock_span_s(channel_list) < CLOCK_SPAN_S:  # then the
            time.sleep(0.01)  # samples are fresh when the brake starts
        rate = clock_rate(channel_list)
        limit = guided_accel_limit_m_s2(channel_list, min(timeout_s, 0.5))
        if limit is not None and GUIDED_ACCEL_SHARE * limit < accel_m_s2:
            for n, _ch in channel_list:
                results.setdefault(n, HoldResult(n)).notes.append(
                    f"brake at {GUIDED_ACCEL_SHARE * limit:.2f} m/s^2 ({GUIDED_ACCEL_SHARE:g} of WP_ACC "
                    f"{limit:.2f}), not the plan's {accel_m_s2:.2f}")
            accel_m_s2 = GUIDED_ACCEL_SHARE * limit
        samples = _fresh_positions(channel_list, timeout_s, retries)
        if not samples:  # nothing to brake together: every vehicle on its own
            for link in links.values():
                link.close()
            links = {}
            return hold_fleet(fleet, names, hold="BRAKE", timeout_s=timeout_s, retries=retries,
                              gcs_sysid=gcs_sysid, gcs_compid=gcs_compid, signing_key=signing_key)
        for name, _ch in channel_list:
            if name not in samples:
                results[name] = HoldResult(name, error="no GLOBAL_POSITION_INT: not braked")
        start = brake_start(samples, [n for n, _ in channel_list])

        def vehicle_now_s() -> float:
            """The fleet's clock now: its latest stamps carried on at ``rate`` for at most
            ``CLOCK_CARRY_S`` of wall (a starved sim or link slows the vehicles' clock as well:
            the estimate waits rather than running ahead of them)."""
            now = time.monotonic()
            est = [ch.clock[-1][1] * 1e-3 + rate * min(now - ch.clock[-1][0], CLOCK_CARRY_S) for n, ch in channel_list
                   if n in samples and ch.clock]
            return float(np.median(est)) if est else start.boot0_s

        def send_targets(profile, tau):
            p, v, a = (x[0] for x in profile.state([tau]))
            for name, msg in target_messages(start, channels, p, v, a):
                if results.get(name) is None or results[name].mode in ("", "GUIDED"):
                    channels[name].send(msg)

        def stream(profile, t0_s, t_end_s, what):
            """Targets of ``profile`` ``rate_hz`` per vehicle second (``BRAKE_RATE_MAX_HZ`` per wall
            second at most), on the vehicles' clock from ``t0_s``; at
            most twice the profile's wall time plus ``2 timeout_s`` (a vehicles' clock that stops,
            a silent link, would hold ``tau`` still for ever): then its end state once, noted."""
            period = 1.0 / min(rate_hz * max(rate, 1.0), BRAKE_RATE_MAX_HZ)
            next_s = time.monotonic()
            deadline_s = next_s + 2.0 * (t_end_s + settle_s) / rate + 2.0 * timeout_s
            tau = 0.0
            while tau < t_end_s + settle_s:
                next_s += period
                time.sleep(max(0.0, next_s - time.monotonic()))
                if time.monotonic() > deadline_s:
                    send_targets(profile, t_end_s)
                    for n in start.names:
                        results[n].notes.append(f"{what}: the vehicles' clock stalled at {tau:.1f} of "
                                                f"{t_end_s:.1f} s; sent its end state")
                    return
                tau = max(0.0, vehicle_now_s() - t0_s)
                send_targets(profile, tau)

        # the profile from the fleet's clock now; GUIDED and the first target back to back
        start = brake_start(samples, start.names, vehicle_now_s())
        brake = FormationBrake(start.p_m, start.v_m_s, accel_m_s2)
        first = dict(target_messages(start, channels, *(x[0] for x in brake.state([0.0]))))
        for name in start.names:
            ch = channels[name]
            ch.send(_set_mode_msg(ch, ARDUCOPTER_GUIDED))
            ch.send(first[name])
        modes = [("GUIDED", ARDUCOPTER_GUIDED), ("BRAKE", ARDUCOPTER_BRAKE), ("LOITER", ARDUCOPTER_LOITER)]
        threads = []
        for name, ch in channel_list:
            results.setdefault(name, HoldResult(name))
            if name not in samples:
                modes_here = modes[1:]
                ch.send(_set_mode_msg(ch, ARDUCOPTER_BRAKE))
            else:
                modes_here = modes

            def confirm(ch=ch, name=name, modes_here=modes_here):
                out = results[name]
                for mode, number in modes_here:
                    try:
                        ch.command(MAV_CMD_DO_SET_MODE, (MODE_FLAG_CUSTOM, number), timeout_s, retries,
                                   f"DO_SET_MODE {mode}")
                        out.mode = mode
                        return
                    except LinkError as exc:
                        out.notes.append(f"{mode} refused: {exc}")
                    except Exception as exc:  # one vehicle's bug must not leave the others flying
                        out.notes.append(f"{mode}: {type(exc).__name__}: {exc}")
                out.error = "; ".join(out.notes) or "no mode accepted"

            t = threading.Thread(target=confirm, name=f"abort {name}", daemon=True)
            t.start()
            threads.append(t)
        stream(brake, start.boot0_s, brake.t_stop_s, "brake")
        for t in threads:
            t.join()
        guided = [k for k, n in enumerate(start.names) if results[n].mode == "GUIDED"]
        if plan is not None and len(guided) == len(start.names) == plan.uav_count:
            stop = brake.state([brake.t_stop_s])[0][0]
            _lat, _lon, alt = pymap3d.enu2geodetic(stop[:, 0], stop[:, 1], stop[:, 2], *start.origin, 0.0)
            layer = np.asarray(plan.layers_m)[plan.layer_ranks(alt)]
            climb = SynchronizedClimb(stop, layer - np.asarray(alt), plan.climb_speed_m_s)
            stream(climb, vehicle_now_s(), climb.duration_s, "climb")
            for n in start.names:
                results[n].notes.append(f"climbed to its layer in {climb.duration_s:.1f} s")
        t_end = time.monotonic()
        for name, ch in channel_list:
            out = results[name]
            if not out.mode:
                continue
            got = ch.position
            deadline = t_end + 2.0 * timeout_s
            while (got is None or got[0] <= t_end) and time.monotonic() < deadline:  # the stream's next one
                time.sleep(0.01)
                got = ch.position
            if got is not None and got[0] > t_end:
                m = got[1]
                out.position = (m.lat * 1e-7, m.lon * 1e-7, m.relative_alt * 1e-3)
                continue
            try:
                out.position = ch.run(PositionRead(ch.ids, name, timeout_s, retries)).position
            except LinkError as exc:
                out.error = f"position: {exc}"
    finally:
        for link in links.values():
            link.close()
    return [results[n] for n in names]
