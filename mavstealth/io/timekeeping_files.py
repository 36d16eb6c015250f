"""The onboard time-keeping script: an ArduPilot Lua script with the UAV's track table inside.

:func:`lua_script` writes one self-contained script per UAV from its
:class:`~mavstealth.missions.timekeeping.TimekeepingTable`. It goes into the vehicle's
``scripts/`` directory (SITL: the instance's working directory, ``sim.sitl.harness``; a real
autopilot: ``APM/scripts/`` on its SD card, uploaded with MAVFTP, e.g. MAVProxy's ``ftp put``)
and needs ``SCR_ENABLE 1`` and a reboot.

What the script does (ArduCopter, Lua bindings of ``libraries/AP_Scripting/docs/docs.lua``):

- the epoch of the shared clock is, by default, the vehicle's first switch to AUTO (the
  synchronized start, ``MISSION_START`` to every vehicle at once), read from ``micros()`` at
  1 kHz: each script sees AUTO 1-140 ms late and the start reaches the vehicles 0.3-8.8 ms
  apart, which is 15-2000 mm at 15 m/s. With ``gps_epoch``
  (:class:`~mavstealth.missions.timekeeping.GpsEpoch`) it is a GPS time instead, the same on
  every vehicle: when the script sees AUTO it reads GPS time (the last fix's
  ``gps:time_week_ms`` plus ``millis()`` since its ``gps:last_message_time_ms``: GPS time and
  the boot clock differ by a constant, so this is exact to the ms, and a receiver's lag is the
  same for the whole fleet), takes the next whole ``period_s`` boundary at least ``lead_s``
  ahead (:func:`~mavstealth.missions.timekeeping.gps_epoch`, the same rule in integers) and
  sets its clock so that the schedule reads ``GpsEpoch.schedule_ms`` there; logged as ``MSTE``
  (GPS week, epoch ms of week, its boot ms, lead s, GPS ms of week when AUTO was seen). Why
  derived rather than given by the ground station (``SCR_USERn``): nothing has to be written
  to the vehicles seconds before the start, a float32 parameter cannot hold ms of week, and
  the rule needs no link; its one hazard, vehicles on either side of a boundary, is excluded
  by ``lead_s`` >> the start spread plus the AUTO lateness and by the ground side sending
  ``MISSION_START`` clear of a boundary (:func:`~mavstealth.missions.timekeeping.start_wait_ms`).
  Without a 3D fix the script falls back to the AUTO epoch and says so (STATUSTEXT);
- the start gate (with the GPS epoch, by default): the vehicle seen in AUTO on its pad switches
  to GUIDED, holds the throttle channel off zero (ArduCopter's auto-disarm counts a landed wait
  at zero throttle) and switches back to AUTO at the epoch E, schedule time 0: the fleet takes
  off at one GPS instant whatever the spread of MISSION_START's arrival (``MSTK`` event 6). A
  vehicle whose AUTO + lead falls outside the middle half of the period, where the ground side
  aims it (:func:`~mavstealth.missions.timekeeping.start_aim_wait_ms`), refuses: its start is
  skewed by more than a quarter period and it could take another epoch than the fleet; it
  disarms on the pad (LAND if refused) and says so (``MSTK`` event 7);
- when AUTO starts the settle leg of a held segment (current nav index = entry seq) it
  switches to GUIDED and sends, at 100 Hz, position and velocity targets
  (``vehicle:set_target_posvel_NED``) on the straight schedule from the entry waypoint to the
  exit waypoint (both read from the vehicle's own mission: ``mission:get_item``, converted with
  ``Location:get_vector_from_origin_NEU_cm`` as AUTO does), plus a quintic blend from the
  vehicle's state at the take-over to the schedule (along-track error and its rate to zero,
  smooth in acceleration), ending ``entry_margin_s`` before the entry when its acceleration
  stays within 1.25 ``accel_max_m_s2`` (else later, within ``accel_max_m_s2``); with the fleet's
  blend (``fleet_blend_s``, by default with the start gate) a UAV taking over near the start of
  one common window of the shared clock blends on that window instead, with the quintic of the
  window's family that matches its own state at its take-over (so the fleet's relative errors
  decay on one clock; blends each from its own take-over instant undershot the plan's gap of a
  pair by 0.4 m on SITL, docs/sitl.md);
- at the exit time it switches back to AUTO and sets the current item to the one after the
  exit; a mode change by anyone else ends the time-keeping, and so does GUIDED commanded again
  while in GUIDED (``mavstealth abort``'s brake: no mode change, only the mode's reason,
  ``vehicle:get_control_mode_reason()``, differs from the one the script's own GUIDED left);
- every event is logged to the dataflash as ``MSTK`` (cell, event 0 epoch / 1 take-over /
  2 entry / 3 exit / 4 abort / 5 escape / 6 start (the start gate's switch back to AUTO) / 7 start
  refused, schedule time s, along-track error m (at the exit: phi s; at a refusal: the start's phase
  in the epoch period, s), blend time s)
  and sent to the ground station as ``NAMED_VALUE_FLOAT`` named ``MSTK<event>`` with the cell as
  its value, stamped with the vehicle's ``time_boot_ms`` (so a run log knows the held windows);
- the abort bound (``escape``, from the missions' margins and abort plan): in a held segment,
  a UAV more than ``bound_s`` behind its schedule, or whose GPS fix drops below 3D or whose EKF
  reports unhealthy, leaves by its planned escape (late for ``LATE_HOLD_S`` = 0.5 s; for the first
  ``SETTLE_S`` = 10 s after the entry the bound is widened by the UAV's own lag at the entry:
  the blend brings the whole fleet in alike, 0.5-0.9 m behind on SITL, and the schedule takes that
  out in the first seconds; a GPS or EKF fault at once). If the EKF failsafe then switches the
  vehicle to AltHold without a position, the script holds the throttle channel at mid-stick
  (an RC override, renewed every 100 ms) while AltHold lasts: AltHold's climb rate is the
  throttle stick, which rests at the bottom on an unflown transmitter (SITL: a 2.5 m/s descent): it keeps the schedule's velocity while it
  moves by the segment's ``lateral_m`` and climbs to its own layer ``layer_m`` (above everything
  the formation flies), then switches to RTL, which at that height flies level to its launch
  pad and lands there (``MSTK`` event 5, a STATUSTEXT); without ``escape`` the bound is off;
- the GPS reference: the script keeps the EKF's position of the last ~0.6 s and, at every new
  GPS fix, compares the fix with the EKF's position at the fix's sample time (its
  ``last_message_time_ms`` less ``GPS1_DELAY_MS``). The difference along the velocity, divided
  by the speed, is the EKF's time offset ``phi`` (s; low-pass filtered with ``gps_gain`` per
  fix, above ``gps_min_speed_m_s``), and the targets are the schedule of ``tau - phi``. The
  EKF fuses each fix at its own 12.5 ms prediction step, not at the fix's time stamp: a
  constant offset of 0-13 ms per boot that differs between vehicles (0.2 m at 15 m/s), plus
  its wander (1-5 cm over seconds). Logged as ``MSTG`` (phi s, raw offset s, speed m/s, fixes).

Lua in ArduPilot has 32-bit integers and floats: the shared clock is kept as integer
milliseconds plus microseconds since the epoch, advanced by the (wrapping) differences of
``micros()`` between calls, so it runs for 2^31 ms (24.8 days), not the 2147 s of 32-bit
microseconds; the table's times are integer ms + us, turned into seconds only as differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavstealth.missions.timekeeping import GpsEpoch, TimekeepingTable

SCRIPT_NAME = "mavstealth_timekeeping.lua"


@dataclass(frozen=True)
class EscapeSpec:
    """One UAV's onboard abort bound and escape: ``bound_s`` behind the schedule, ``layer_m``
    above home, climb and level-move speeds (m/s), the level move per held cell (east, north m)."""

    bound_s: float
    layer_m: float
    climb_m_s: float
    lateral_m_s: float
    lateral_m: dict

    def __post_init__(self):
        for name in ("bound_s", "layer_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"escape {name} = {v!r}: must be finite and >= 0")
        for name in ("climb_m_s", "lateral_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"escape {name} = {v!r}: must be finite and > 0")


def escape_spec(abort_plan, uav: int, cells_of_windows=None) -> EscapeSpec:
    """UAV ``uav``'s :class:`EscapeSpec` from an abort plan (``mavstealth.model.abort_plan``):
    its bound (the smallest of its lag/skew margins), its layer and its level move in each held
    cell's window (windows labelled ``cell K held``)."""
    lateral = {}
    for w in abort_plan.windows:
        if w.kind == "held" and w.label.startswith("cell ") and w.label.endswith(" held"):
            lateral[int(w.label.split()[1])] = (float(w.lateral_m[uav, 0]), float(w.lateral_m[uav, 1]))
    bound = abort_plan.bound_s[uav] if abort_plan.bound_s else 0.0
    return EscapeSpec(float(bound), float(abort_plan.layers_m[uav]), abort_plan.climb_speed_m_s,
                      abort_plan.lateral_speed_m_s, lateral)
MAX_TIME_MS = 2**31 - 1
MAX_TIME_US = MAX_TIME_MS * 1000  # the script's clock: 32-bit milliseconds + microseconds

_TEMPLATE = r"""-- mavstealth time-keeping for {name} (sysid {sysid}): generated, do not edit.
-- Plays the held segments back against the shared clock (see mavstealth/io/timekeeping_files.py).
local TRACKS = {{
  -- cell, entry seq, exit seq, resume seq, entry ms, entry us, exit ms, exit us (from the epoch: the switch to AUTO)
{rows}
}}
local MODE_AUTO, MODE_GUIDED = 3, 4
local RATE_MS = {rate_ms}
local BLEND_MIN_S, ACCEL_MAX = {blend_min_s}, {accel_max}
local ENTRY_MARGIN_S = {entry_margin_s}
-- the fleet's blend (0: off): one window on the shared clock for every UAV, from FLEET_BLEND_S +
-- ENTRY_MARGIN_S before the entry to ENTRY_MARGIN_S before it; each UAV's blend is the member of
-- that window's quintic family that matches its own state at its take-over (see timekeeping_files.py)
local FLEET_BLEND_S, FLEET_R_MIN, FLEET_R_MAX = {fleet_blend_s}, -0.3, 0.5
local GPS_GAIN, GPS_MIN_SPEED = {gps_gain}, {gps_min_speed}
local HIST_N = 64
-- the epoch: 0 the switch to AUTO; 1 GPS time, the next whole EPOCH_N_MS boundary at least
-- EPOCH_M_MS after the switch, standing for schedule time EPOCH_T_MS (see timekeeping_files.py)
local EPOCH_GPS, EPOCH_N_MS, EPOCH_M_MS, EPOCH_T_MS = {epoch_gps}, {epoch_n_ms}, {epoch_m_ms}, {epoch_t_ms}
-- the start gate (with the GPS epoch): the vehicle seen in AUTO on the ground waits in GUIDED until
-- the epoch E (schedule time 0) and takes off in AUTO there, so every vehicle of the fleet starts at
-- one GPS instant whatever the spread of MISSION_START's arrival (see timekeeping_files.py)
-- and refuses (disarms on its pad) when its AUTO + lead fell outside the middle half of the period,
-- where the ground side aims it (start_aim_wait_ms): its start is then skewed against the fleet's by
-- more than a quarter period, and it could have taken another epoch than the others
local START_GATE = {start_gate}
local gating = false
local start_phase_ms = nil
local MODE_LAND = 9
local MS_PER_WEEK = 604800000
-- the abort bound (s behind the schedule; 0: off) and the planned escape: climb to LAYER_M above
-- home after a level move per cell (east, north m), then RTL (see timekeeping_files.py)
local BOUND_S, LAYER_M, CLIMB_M_S, LATERAL_M_S = {bound_s}, {layer_m}, {climb_m_s}, {lateral_m_s}
local ESCAPE = {{
{escape_rows}
}}
local MODE_RTL, MODE_ALT_HOLD = 6, 2
local escaping, esc_p0, esc_v, esc_lat, esc_t, esc_dz = false, nil, nil, nil, 0.0, 0.0
-- AltHold without a position (the EKF failsafe, FS_EKF_ACTION 2): the throttle stick sets the climb
-- rate, and an unflown transmitter rests at the bottom (SITL: 1000 us), a full-rate descent through
-- the layers below; the script holds the throttle channel at mid-stick (zero climb) while it lasts
local THR_CH = math.floor(param:get("RCMAP_THROTTLE") or 3)
local THR_MID = math.floor(((param:get("RC" .. THR_CH .. "_MIN") or 1000) + (param:get("RC" .. THR_CH .. "_MAX") or 2000)) / 2)
local holding = false
-- the mode's reason when this script set GUIDED: a ground station's GUIDED while already in GUIDED
-- (``mavstealth abort``) changes no mode, only the reason, and must end the script's targets
local own_reason = nil
local HOLD_MS = 100

local epoch = false
local k = 1
local active = false
local p_in, d_unit, speed, dur_s = nil, nil, 0.0, 0.0
local tau0, blend_s, e0, e1 = 0.0, 0.0, nil, nil
local entered = false
-- the lag bound: the blend brings every UAV of the fleet in alike (0.5-0.9 m behind at the entry
-- on SITL) and the schedule takes it out in the first seconds, crossing zero on the way, which is
-- no lag against the neighbours; so for SETTLE_S after the entry a UAV may be late by the bound
-- plus its own lag at the entry, and from then on by the bound alone. A UAV late by more for
-- LATE_HOLD_S leaves (a GPS or EKF fault at once). (No bound at all before SETTLE_S let a UAV held
-- back by a head wind fall 33 m behind, past its neighbour, before it left: docs/sitl.md.)
local SETTLE_S, LATE_HOLD_S = 10.0, 0.5
local late_since = nil
local entry_lag = nil
-- the shared clock: ms and us since the epoch, advanced by micros() differences (no 32-bit wrap)
local last_m, clk_ms, clk_us = nil, 0, 0
-- the GPS reference: the EKF position history and its time offset phi (s) against the GPS fixes
local hist_ms, hist_us, hist_x, hist_y = {{}}, {{}}, {{}}, {{}}
local hist_k, hist_len = 0, 0
local last_fix, phi, n_fix = nil, 0.0, 0
local delay_us = math.floor((param:get("GPS1_DELAY_MS") or param:get("GPS_DELAY_MS") or 0) * 1000 + 0.5)

local function log(cell, ev, tau, err, bl)
  logger:write("MSTK", "Cell,Ev,Tau,Err,Blend", "bBfff", cell, ev, tau, err, bl)
  -- the same event to the ground station: NAMED_VALUE_FLOAT "MSTK<ev>" = cell, at its time_boot_ms
  gcs:send_named_float("MSTK" .. ev, cell)
end

local function vec(x, y, z)
  local v = Vector3f()
  v:x(x) v:y(y) v:z(z)
  return v
end

local function item_ned_m(seq)
  local it = mission:get_item(seq)
  if it == nil then return nil end
  local loc = Location()
  loc:lat(it:x())
  loc:lng(it:y())
  loc:alt(math.floor(it:z() * 100.0 + 0.5))
  loc:relative_alt(true)
  local neu = loc:get_vector_from_origin_NEU_cm()
  if neu == nil then return nil end
  return vec(neu:x() * 0.01, neu:y() * 0.01, -neu:z() * 0.01)
end

local function micros32()  -- micros() as a uint32 (wrapping) userdata
  local m = micros()
  if m.split then
    local _, lo = m:split()
    m = lo
  end
  return m
end

local function tick()  -- advance the shared clock; returns the raw micros()
  local m = micros32()
  if last_m ~= nil then
    clk_us = clk_us + (m - last_m):toint()
    if clk_us >= 1000 then
      local q = clk_us // 1000
      clk_ms, clk_us = clk_ms + q, clk_us - q * 1000
    end
  end
  last_m = m
  return m
end

local function since(ms, us)  -- seconds of the shared clock since (ms, us)
  return (clk_ms - ms) * 1e-3 + (clk_us - us) * 1e-6
end

local function now_tau(t)
  return since(t[5], t[6])
end

local function gps_reference(m)
  -- the EKF position of now into the history; at each new GPS fix, the EKF's position error
  -- along its velocity at the fix's sample time (its fix time less GPS1_DELAY_MS), as a
  -- time offset phi, low-pass filtered with GPS_GAIN per fix
  local pos, v = ahrs:get_relative_position_NED_origin(), ahrs:get_velocity_NED()
  if pos == nil or v == nil then return end
  hist_k = hist_k % HIST_N + 1
  hist_ms[hist_k], hist_us[hist_k], hist_x[hist_k], hist_y[hist_k] = clk_ms, clk_us, pos:x(), pos:y()
  hist_len = math.min(hist_len + 1, HIST_N)
  if GPS_GAIN <= 0.0 then return end
  local g = gps:primary_sensor()
  local fix = gps:last_message_time_ms(g)
  if last_fix ~= nil and fix == last_fix then return end
  local first = last_fix == nil
  last_fix = fix
  if first or gps:status(g) < 3 then return end
  -- the fix's sample time on the shared clock, as an offset (us) back from now
  local back_us = (m - fix * 1000):toint() + delay_us
  local loc = gps:location(g)
  local sp2 = v:x() * v:x() + v:y() * v:y()
  if loc == nil or sp2 < GPS_MIN_SPEED * GPS_MIN_SPEED or back_us < 0 then return end
  local ne = loc:get_vector_from_origin_NEU_cm()
  if ne == nil then return end
  -- the two history samples around the sample time
  local j, newer = hist_k, nil
  for _ = 1, hist_len do
    local age = (clk_ms - hist_ms[j]) * 1000 + (clk_us - hist_us[j])
    if age >= back_us then
      if newer == nil then return end
      local age_n = (clk_ms - hist_ms[newer]) * 1000 + (clk_us - hist_us[newer])
      local f = (age - back_us) / math.max(1, age - age_n)
      local x = hist_x[j] + f * (hist_x[newer] - hist_x[j])
      local y = hist_y[j] + f * (hist_y[newer] - hist_y[j])
      local along = ((ne:x() * 0.01 - x) * v:x() + (ne:y() * 0.01 - y) * v:y()) / sp2
      phi = phi + GPS_GAIN * (along - phi)
      n_fix = n_fix + 1
      logger:write("MSTG", "Phi,Raw,Spd,N", "fffI", phi, along, math.sqrt(sp2), n_fix)
      return
    end
    newer = j
    j = (j - 2) % HIST_N + 1
  end
end

local function schedule(tau)
  local pos = p_in + d_unit:scale(speed * tau)
  local vel = d_unit:scale(speed)
  local r = (tau - tau0) / blend_s
  if r < 1.0 then
    local r2, r3 = r * r, r * r * r
    local h0 = 1.0 - 10.0 * r3 + 15.0 * r3 * r - 6.0 * r3 * r2
    local h1 = blend_s * (r - 6.0 * r3 + 8.0 * r3 * r - 3.0 * r3 * r2)
    local g0 = (-30.0 * r2 + 60.0 * r3 - 30.0 * r3 * r) / blend_s
    local g1 = 1.0 - 18.0 * r2 + 32.0 * r3 - 15.0 * r3 * r
    pos = pos + e0:scale(h0) + e1:scale(h1)
    vel = vel + e0:scale(g0) + e1:scale(g1)
  end
  return pos, vel
end

local function peak_accel(ea, ra, bl)  -- the blend's largest along-track acceleration (m/s^2)
  local peak = 0.0
  for i = 0, 20 do
    local r = i / 20.0
    local r2 = r * r
    local a = ea * (-60.0 * r + 180.0 * r2 - 120.0 * r2 * r) / (bl * bl) + ra * (-36.0 * r + 96.0 * r2 - 60.0 * r2 * r) / bl
    peak = math.max(peak, math.abs(a))
  end
  return peak
end

local function take_over(t)
  local a, b = item_ned_m(t[2]), item_ned_m(t[3])
  local pos, v = ahrs:get_relative_position_NED_origin(), ahrs:get_velocity_NED()
  if a == nil or b == nil or pos == nil or v == nil then return false end
  local d = b - a
  local len = d:length()
  dur_s = (t[7] - t[5]) * 1e-3 + (t[8] - t[6]) * 1e-6
  if len < 1.0 or dur_s <= 0.0 then return false end
  p_in, d_unit, speed = a, d:scale(1.0 / len), len / dur_s
  tau0 = now_tau(t) - phi
  local sp, sv = p_in + d_unit:scale(speed * tau0), d_unit:scale(speed)
  e0, e1 = pos - sp, v - sv
  local ea, ra = e0:dot(d_unit), e1:dot(d_unit)
  -- blend time: ahead and slower, the speed rises monotonically onto the schedule when
  -- blend = 2 ea / -ra (peak acceleration 1.5 -ra / blend); else within the acceleration limit
  local bl
  if ea > 0.0 and ra < 0.0 then
    bl = math.max(BLEND_MIN_S, 2.0 * ea / -ra, 1.5 * -ra / ACCEL_MAX)
  else
    bl = math.max(BLEND_MIN_S, math.sqrt(6.0 * math.abs(ea) / ACCEL_MAX), 2.0 * math.abs(ra) / ACCEL_MAX)
  end
  -- on the schedule ENTRY_MARGIN_S before the entry, if the acceleration allows it
  local to_entry = -tau0 - ENTRY_MARGIN_S
  if bl > to_entry and to_entry >= BLEND_MIN_S and peak_accel(ea, ra, to_entry) <= 1.25 * ACCEL_MAX then
    bl = to_entry
  end
  blend_s = bl
  local tau_take = tau0
  if FLEET_BLEND_S > 0.0 then
    -- the fleet's window: e(tau) = f0 h0(r) + f1 h1(r), r = (tau - tf) / FLEET_BLEND_S, with f0, f1
    -- solving e(tau0) = e0, e'(tau0) = e1 (every UAV's relative error then decays on one clock)
    local tf = -ENTRY_MARGIN_S - FLEET_BLEND_S
    local r = (tau0 - tf) / FLEET_BLEND_S
    if r > FLEET_R_MIN and r < FLEET_R_MAX then
      local b = FLEET_BLEND_S
      local r2, r3 = r * r, r * r * r
      local h0 = 1.0 - 10.0 * r3 + 15.0 * r3 * r - 6.0 * r3 * r2
      local h1 = b * (r - 6.0 * r3 + 8.0 * r3 * r - 3.0 * r3 * r2)
      local g0 = (-30.0 * r2 + 60.0 * r3 - 30.0 * r3 * r) / b
      local g1 = 1.0 - 18.0 * r2 + 32.0 * r3 - 15.0 * r3 * r
      local det = h0 * g1 - h1 * g0
      if det > 0.1 then
        local f0 = (e0:scale(g1) - e1:scale(h1)):scale(1.0 / det)
        local f1 = (e1:scale(h0) - e0:scale(g0)):scale(1.0 / det)
        if peak_accel(f0:dot(d_unit), f1:dot(d_unit), b) <= 1.25 * ACCEL_MAX then
          tau0, e0, e1, blend_s = tf, f0, f1, b
        end
      end
    end
  end
  if not vehicle:set_mode(MODE_GUIDED) then return false end
  own_reason = vehicle:get_control_mode_reason()
  log(t[1], 1, tau_take, ea, blend_s)
  return true
end

local function hand_back(t, tau)
  active = false
  vehicle:set_mode(MODE_AUTO)
  mission:set_current_cmd(t[4])
  log(t[1], 3, tau, phi, 0.0)
  k = k + 1
end

local function gps_epoch()
  -- the GPS epoch: GPS time now = the last fix's time of week + millis() since its arrival
  -- (GPS time and millis() are one clock apart by a constant per boot); the epoch boundary E,
  -- its boot time in ms, and the shared clock set so that it reads EPOCH_T_MS at E.
  -- Returns false (no 3D fix, no GPS week) to fall back to the AUTO epoch.
  local g = gps:primary_sensor()
  local week = gps:time_week(g)
  if gps:status(g) < 3 or week == nil or week == 0 then return false end
  local m = micros32()
  local lmt = gps:last_message_time_ms(g)
  local tow = gps:time_week_ms(g):toint()
  local now_ms = tow + (millis() - lmt):toint()
  local e = ((now_ms + EPOCH_M_MS + EPOCH_N_MS - 1) // EPOCH_N_MS) * EPOCH_N_MS
  start_phase_ms = (now_ms + EPOCH_M_MS) % EPOCH_N_MS
  local boot_e = lmt + (e - tow)  -- the epoch's boot time (ms, uint32)
  local rel_us = (m - boot_e * 1000):toint() + EPOCH_T_MS * 1000  -- schedule time now (us)
  local q = rel_us // 1000
  last_m, clk_ms, clk_us = m, q, rel_us - q * 1000
  local ew, ems = week, e
  if ems >= MS_PER_WEEK then ew, ems = week + 1, ems - MS_PER_WEEK end
  logger:write("MSTE", "Wk,EMs,BMs,Lead,Now", "HIIfI", ew, ems, boot_e:toint(), (e - now_ms) * 1e-3, now_ms)
  return true
end

local function degraded()
  local g = gps:primary_sensor()
  return gps:status(g) < 3 or not ahrs:healthy()
end

local function hold_height()
  -- in AltHold from the EKF failsafe: the throttle at mid-stick while the mode lasts (overrides
  -- time out after RC_OVERRIDE_TIME, 3 s by default: renewed every HOLD_MS)
  if vehicle:get_mode() ~= MODE_ALT_HOLD then
    holding = false
    rc:get_channel(THR_CH):set_override(0)  -- 0: back to the radio
    gcs:send_text(4, "mavstealth: AltHold left, throttle back to the radio")
    return false
  end
  rc:get_channel(THR_CH):set_override(THR_MID)
  return true
end

local function start_holding()
  holding = true
  gcs:send_text(2, "mavstealth: AltHold without a position: holding the height (throttle at mid-stick)")
  hold_height()
end

local function start_escape(t, tau, err)
  -- leave by the planned escape: keep the schedule's velocity, move level, climb to the layer
  local pos = ahrs:get_relative_position_NED_origin()
  local home = ahrs:get_relative_position_NED_home()
  if pos == nil or home == nil then return end
  escaping, esc_p0, esc_v, esc_t = true, pos, d_unit:scale(speed), 0.0
  local lat = ESCAPE[t[1]] or {{0.0, 0.0}}
  esc_lat = vec(lat[2], lat[1], 0.0)  -- NED: north, east
  esc_dz = math.max(LAYER_M + home:z(), 0.0)  -- metres to climb (home:z() is minus the height)
  active = false
  log(t[1], 5, tau, err, 0.0)
  gcs:send_text(2, "mavstealth: past the abort bound, leaving by the planned escape")
end

local function escape_step()
  esc_t = esc_t + RATE_MS * 1e-3
  local t_lat = esc_lat:length() / LATERAL_M_S
  local f = 1.0
  if t_lat > 0.0 then f = math.min(esc_t / t_lat, 1.0) end
  local up = math.min(math.max(esc_t - t_lat, 0.0) * CLIMB_M_S, esc_dz)
  local pos = esc_p0 + esc_v:scale(esc_t) + esc_lat:scale(f) + vec(0.0, 0.0, -up)
  local vel = esc_v:copy()
  if f < 1.0 then vel = vel + esc_lat:scale(1.0 / t_lat) end
  if up < esc_dz and esc_t > t_lat then vel = vel + vec(0.0, 0.0, -CLIMB_M_S) end
  if up >= esc_dz then
    escaping = false
    vehicle:set_mode(MODE_RTL)  -- at its layer: RTL keeps the height, flies to the pad, lands
    return
  end
  vehicle:set_target_posvel_NED(pos, vel)
end

local function taken_over(mode)
  -- another mode, or GUIDED commanded again by someone else (its reason changed)
  return mode ~= MODE_GUIDED or vehicle:get_control_mode_reason() ~= own_reason
end

local function update()
  local mode = vehicle:get_mode()
  if holding then
    if hold_height() then return update, HOLD_MS end
    return
  end
  if escaping then
    if taken_over(mode) then  -- taken over by someone else: the escape is theirs now
      escaping = false
      if mode == MODE_ALT_HOLD and degraded() then  -- the EKF failsafe: keep the height reached
        start_holding()
        return update, HOLD_MS
      end
      gcs:send_text(4, "mavstealth: escape ended by a mode change")
      return
    end
    escape_step()
    if escaping then return update, RATE_MS end
    return
  end
  if gating then
    tick()
    if mode ~= MODE_GUIDED then  -- someone else's mode change: the gate is theirs
      gating = false
      rc:get_channel(THR_CH):set_override(0)
      gcs:send_text(4, "mavstealth: start gate ended by a mode change")
    elseif since(0, 0) >= 0.0 then  -- the epoch: take off, the whole fleet at this GPS instant
      gating = false
      rc:get_channel(THR_CH):set_override(0)
      if not vehicle:set_mode(MODE_AUTO) then
        gcs:send_text(2, "mavstealth: start gate: AUTO refused, the vehicle stays on the ground")
        return
      end
      log(-1, 6, since(0, 0), 0.0, 0.0)
      return update, 1
    else
      -- the throttle stick off zero while waiting on the pad: ArduCopter's auto-disarm
      -- (DISARM_DELAY, landed with the throttle at zero) would otherwise count the wait; GUIDED
      -- does not fly the stick (an RC override, renewed: RC_OVERRIDE_TIME)
      rc:get_channel(THR_CH):set_override(THR_MID)
      return update, 1
    end
  end
  if not epoch then
    if mode ~= MODE_AUTO then return update, 1 end
    epoch = true
    local gps_ok = EPOCH_GPS == 1 and gps_epoch()
    if not gps_ok then
      if EPOCH_GPS == 1 then gcs:send_text(4, "mavstealth: no GPS time, epoch at the AUTO switch") end
      last_m, clk_ms, clk_us = micros32(), 0, 0
    end
    tick()
    log(-1, 0, since(0, 0), 0.0, 0.0)  -- the schedule time at this record (0: the AUTO epoch)
    gcs:send_text(6, "mavstealth: time-keeping armed, " .. #TRACKS .. " held segments")
    if gps_ok and START_GATE == 1 and (start_phase_ms < EPOCH_N_MS // 4 or start_phase_ms > 3 * EPOCH_N_MS // 4) then
      -- a skewed start: refuse it, on the pad (the others may have taken another epoch)
      log(-1, 7, since(0, 0), start_phase_ms * 1e-3, 0.0)
      if not arming:disarm() then vehicle:set_mode(MODE_LAND) end
      gcs:send_text(2, string.format("mavstealth: start refused: AUTO + lead at %d ms of the %d ms period, "
                                     .. "outside %d..%d: skewed against the fleet", start_phase_ms, EPOCH_N_MS,
                                     EPOCH_N_MS // 4, 3 * EPOCH_N_MS // 4))
      return
    end
    if gps_ok and START_GATE == 1 and since(0, 0) < 0.0 then
      -- on the ground in AUTO (the take-off not begun): wait for the epoch in GUIDED
      if vehicle:set_mode(MODE_GUIDED) then
        gating = true
        return update, 1
      end
      gcs:send_text(4, "mavstealth: start gate: GUIDED refused, starting at once")
    end
  end
  gps_reference(tick())
  local t = TRACKS[k]
  if t == nil then return end  -- every held segment done: the script ends
  if not active then
    if mode ~= MODE_AUTO then return update, RATE_MS end
    local nav = mission:get_current_nav_index()
    if nav > t[2] then
      log(t[1], 4, 0.0, 0.0, 0.0)
      k = k + 1
    elseif nav == t[2] and take_over(t) then
      active, entered, late_since, entry_lag = true, false, nil, nil
    end
    return update, RATE_MS
  end
  local tau = now_tau(t)
  if taken_over(mode) then
    log(t[1], 4, tau, 0.0, 0.0)
    if mode == MODE_ALT_HOLD and degraded() then
      start_holding()
      return update, HOLD_MS
    end
    gcs:send_text(4, "mavstealth: time-keeping ended by a mode change")
    return
  end
  if tau >= dur_s then
    hand_back(t, tau)
    return update, RATE_MS
  end
  if BOUND_S > 0.0 and tau >= 0.0 then
    local now = ahrs:get_relative_position_NED_origin()
    local err = now and (now - p_in):dot(d_unit) - speed * (tau - phi) or 0.0
    if entry_lag == nil then entry_lag = math.max(-err, 0.0) end
    local allowed = BOUND_S * speed
    if tau < SETTLE_S then allowed = allowed + entry_lag end
    if -err > allowed then
      late_since = late_since or tau
    else
      late_since = nil
    end
    if degraded() or (late_since and tau - late_since >= LATE_HOLD_S) then
      start_escape(t, tau, err)
      return update, RATE_MS
    end
  end
  if tau >= 0.0 and not entered then
    entered = true
    local pos = ahrs:get_relative_position_NED_origin()
    log(t[1], 2, tau, pos and (pos - p_in):dot(d_unit) - speed * tau or 0.0, blend_s)
  end
  -- the schedule of the moment the EKF's position stands for: its GPS-referenced time offset
  local pos, vel = schedule(tau - phi)
  vehicle:set_target_posvel_NED(pos, vel)
  return update, RATE_MS
end

return update, 1
"""


def lua_script(table: TimekeepingTable, *, rate_hz: float = 100.0, blend_min_s: float = 4.0,
               accel_max_m_s2: float = 1.5, gps_gain: float = 0.3, gps_min_speed_m_s: float = 3.0,
               entry_margin_s: float = 1.0, gps_epoch: GpsEpoch | None = None, escape=None,
               start_gate: bool | None = None, fleet_blend_s: float | None = None) -> str:
    """The Lua script (text) that keeps ``table``'s UAV on its schedule.

    Parameters
    ----------
    table : TimekeepingTable
    rate_hz : float
        Rate of the position/velocity targets (Hz).
    blend_min_s : float
        Shortest blend from the take-over state onto the schedule (s).
    accel_max_m_s2 : float
        Along-track acceleration the blend may ask for (m/s^2); a blend shortened to end
        ``entry_margin_s`` before the entry may ask for 1.25 times this.
    entry_margin_s : float
        The blend ends this long before the scheduled entry when the acceleration allows (s).
    gps_gain : float
        Gain per GPS fix of the low-pass filter on the EKF's GPS-referenced time offset, in
        [0, 1]; 0 turns the GPS reference off (the targets are then the EKF's schedule).
    gps_min_speed_m_s : float
        Horizontal speed below which a fix does not update the offset (m/s).
    gps_epoch : GpsEpoch, optional
        Take the epoch from GPS time (:class:`~mavstealth.missions.timekeeping.GpsEpoch`: the
        next whole ``period_s`` GPS boundary at least ``lead_s`` after the switch to AUTO); the
        script falls back to the switch (with a STATUSTEXT) when it has no 3D fix. ``None``
        (default): the epoch is the switch to AUTO, as before.
    escape : EscapeSpec, optional
        The abort bound and the planned escape of this UAV (:func:`escape_spec`); None: no bound.
    start_gate : bool, optional
        With ``gps_epoch`` (the default then): the vehicle that the script sees switched to AUTO
        waits in GUIDED, armed on its pad, until the epoch and switches back to AUTO there, which
        is then schedule time 0; the fleet takes off at one GPS instant (1 ms: the script's rate
        before the epoch) whatever the spread of MISSION_START's arrival. Without a GPS fix the
        script starts at once on the AUTO epoch. ``False``: the AUTO switch is the start and the
        epoch stands for ``GpsEpoch.schedule_ms`` (the expected lead).
    fleet_blend_s : float, optional
        The fleet's blend window (s, ending ``entry_margin_s`` before the entry; 0: off): every
        UAV whose take-over falls in its first half (from 0.3 of it before) blends on that one
        window of the shared clock, with the quintic that matches its own state at its take-over,
        so that the fleet's relative errors decay together instead of each from its own instant;
        outside it, or past the acceleration limit, the UAV's own blend. Default: 19 s with the
        start gate (the flyable scenario's take-overs on SITL, 18.8-19.9 s before the entry), else off.
    """
    gate = gps_epoch is not None if start_gate is None else bool(start_gate)
    fleet_s = (19.0 if gate else 0.0) if fleet_blend_s is None else float(fleet_blend_s)
    if not (math.isfinite(fleet_s) and 0.0 <= fleet_s <= 600.0):
        raise ValueError(f"fleet_blend_s {fleet_blend_s!r}: must be 0 (off) or a blend time in (0, 600] s")
    if gate and gps_epoch is None:
        raise ValueError("start_gate needs gps_epoch (it waits for the GPS epoch)")
    if not 0.0 <= gps_gain <= 1.0:
        raise ValueError(f"gps_gain {gps_gain!r}: must be in [0, 1]")
    if not gps_min_speed_m_s > 0.0:
        raise ValueError(f"gps_min_speed_m_s {gps_min_speed_m_s!r}: must be > 0")
    rows = []
    for t in table.tracks:
        t_in, t_out = round(t.t_entry_s * 1e6), round(t.t_exit_s * 1e6)
        if t_out > MAX_TIME_US:
            raise ValueError(f"{table.name} cell {t.cell}: exit at {t.t_exit_s:.1f} s from the start is beyond "
                             f"the script's 32-bit millisecond clock ({MAX_TIME_MS * 1e-3:.0f} s)")
        rows.append(f"  {{{t.cell}, {t.entry_seq}, {t.exit_seq}, {t.resume_seq}, "
                    f"{t_in // 1000}, {t_in % 1000}, {t_out // 1000}, {t_out % 1000}}},")
    esc = escape if escape is not None else EscapeSpec(0.0, 0.0, 1.0, 1.0, {})
    escape_rows = ",\n".join(f"  [{cell}] = {{{e:.3f}, {n:.3f}}}" for cell, (e, n) in sorted(esc.lateral_m.items()))
    return _TEMPLATE.format(name=table.name, sysid=table.sysid, rows="\n".join(rows),
                            bound_s=f"{esc.bound_s:.4f}", layer_m=f"{esc.layer_m:.3f}", climb_m_s=f"{esc.climb_m_s:g}",
                            lateral_m_s=f"{esc.lateral_m_s:g}", escape_rows=escape_rows,
                            rate_ms=max(1, round(1000.0 / rate_hz)), blend_min_s=f"{blend_min_s:g}",
                            accel_max=f"{accel_max_m_s2:g}", entry_margin_s=f"{entry_margin_s:g}", gps_gain=f"{gps_gain:g}",
                            gps_min_speed=f"{gps_min_speed_m_s:g}", epoch_gps=int(gps_epoch is not None),
                            epoch_n_ms=1000 * (gps_epoch.period_s if gps_epoch else 1),
                            epoch_m_ms=1000 * (gps_epoch.lead_s if gps_epoch else 0),
                            epoch_t_ms=(0 if gate else gps_epoch.schedule_ms) if gps_epoch else 0,
                            start_gate=int(gate), fleet_blend_s=f"{fleet_s:g}")
