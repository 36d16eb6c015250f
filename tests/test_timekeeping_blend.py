"""The time-keeping script's blends and start gate run in a real Lua interpreter (lupa) against
stand-ins of the ArduPilot bindings it calls: the fleet's blend (one window on the shared clock)
against each UAV's own (issue 19: the settle-leg close pass of the flyable scenario on SITL,
docs/sitl.md), and the start gate (take-off at the GPS epoch; a skewed start refused).

Two UAVs fly toward their held segments along north, 3.4 m apart in the plan; they reach the
settle leg at 3.8 m/s, ahead of their schedules (10 m/s) by the take-overs measured on SITL
(tau -19.87 s 118.75 m ahead, tau -18.96 s 109.52 m ahead). Before its take-over each one flies
straight on at 3.8 m/s (AUTO); after it, the vehicle is where the script's target says (a perfect
follower), so the gap between the two targets is the blends' own.
"""

from __future__ import annotations

import pytest

from mavstealth.io.timekeeping_files import lua_script
from mavstealth.missions.timekeeping import HeldTrack, NavigatorDelays, TimekeepingTable

lupa = pytest.importorskip("lupa")

SPEED_M_S = 10.0
DUR_S = 20.0
ENTRY_S = 100.0  # the held segment's entry on the shared clock (s from the epoch)
ENTRY_SEQ, EXIT_SEQ = 10, 11

# stand-ins of the bindings: uint32 micros(), Vector3f, Location, the mission's two items (north,
# east in cm), the vehicle's mode and state, the targets it receives
BINDINGS = r"""
U32 = {}
U32.__index = U32
local function u32(v) return setmetatable({v = v % 4294967296}, U32) end
U32.__sub = function(a, b) return u32((type(a) == "table" and a.v or a) - (type(b) == "table" and b.v or b)) end
U32.__add = function(a, b) return u32((type(a) == "table" and a.v or a) + (type(b) == "table" and b.v or b)) end
U32.__mul = function(a, b) return u32((type(a) == "table" and a.v or a) * (type(b) == "table" and b.v or b)) end
function U32:toint() local v = self.v; if v >= 2147483648 then v = v - 4294967296 end; return math.floor(v) end
NOW_US = 0
function micros() return u32(NOW_US) end
function millis() return u32(NOW_US // 1000) end
V3 = {}
V3.__index = V3
function Vector3f() return setmetatable({_x = 0.0, _y = 0.0, _z = 0.0}, V3) end
local function mk(x, y, z) local v = Vector3f(); v._x, v._y, v._z = x, y, z; return v end
function V3:x(v) if v then self._x = v end; return self._x end
function V3:y(v) if v then self._y = v end; return self._y end
function V3:z(v) if v then self._z = v end; return self._z end
V3.__add = function(a, b) return mk(a._x + b._x, a._y + b._y, a._z + b._z) end
V3.__sub = function(a, b) return mk(a._x - b._x, a._y - b._y, a._z - b._z) end
function V3:scale(s) return mk(self._x * s, self._y * s, self._z * s) end
function V3:dot(b) return self._x * b._x + self._y * b._y + self._z * b._z end
function V3:length() return math.sqrt(self:dot(self)) end
L = {}
L.__index = L
function Location() return setmetatable({a = 0, b = 0, c = 0}, L) end
function L:lat(v) self.a = v end
function L:lng(v) self.b = v end
function L:alt(v) self.c = v end
function L:relative_alt(_) end
function L:get_vector_from_origin_NEU_cm() return mk(self.a, self.b, self.c) end
ITEMS = {}
local function item(x, y, z) return {x = function() return x end, y = function() return y end, z = function() return z end} end
function set_track(entry_north_m, east_m, len_m)
  ITEMS[ENTRY_SEQ] = item(entry_north_m * 100, east_m * 100, 60.0)
  ITEMS[EXIT_SEQ] = item((entry_north_m + len_m) * 100, east_m * 100, 60.0)
end
mission = {get_item = function(_, seq) return ITEMS[seq] end,
           get_current_nav_index = function() return NAV end, set_current_cmd = function() end}
MODE, NAV = 3, 1
-- a mode set by the script has ArduCopter's reason SCRIPTING (ModeReason 20)
vehicle = {get_mode = function() return MODE end, set_mode = function(_, m) MODE = m; REASON = 20; return true end,
           get_control_mode_reason = function() return REASON end,
           set_target_posvel_NED = function(_, p, v) TARGET = {p:x(), p:y(), v:x()} end}
POS, VEL = mk(0, 0, -60), mk(0, 0, 0)
ahrs = {get_relative_position_NED_origin = function() return POS end, get_velocity_NED = function() return VEL end,
        healthy = function() return true end}
param = {get = function() return nil end}
logger = {write = function() end}
gcs = {send_named_float = function() end, send_text = function() end}
-- GPS time of week (ms) = TOW0 + millis(); a fix every 200 ms
TOW0 = 0
gps = {primary_sensor = function() return 0 end, status = function() return 3 end,
       time_week = function() return 2449 end,
       last_message_time_ms = function() return u32((NOW_US // 1000) // 200 * 200) end,
       time_week_ms = function() return u32(TOW0 + (NOW_US // 1000) // 200 * 200) end}
DISARMED = false
arming = {disarm = function() DISARMED = true; return true end}
OVERRIDE = nil
rc = {get_channel = function(_, ch) return {set_override = function(_, v) OVERRIDE = {ch, v} end} end}
"""


def _table() -> TimekeepingTable:
    track = HeldTrack(cell=0, entry_seq=ENTRY_SEQ, exit_seq=EXIT_SEQ, resume_seq=EXIT_SEQ + 1,
                      t_entry_s=ENTRY_S, t_exit_s=ENTRY_S + DUR_S)
    return TimekeepingTable(name="uav", sysid=1, tracks=(track,), delays=NavigatorDelays())


def _fly(entry_north_m: float, take_over_tau_s: float, ahead_m: float, fleet_blend_s: float, taus):
    """One UAV: its along-track position (m north) at each schedule time of ``taus``."""
    rt = lupa.LuaRuntime()
    rt.execute(f"ENTRY_SEQ, EXIT_SEQ = {ENTRY_SEQ}, {EXIT_SEQ}")
    rt.execute(BINDINGS)
    g = rt.globals()
    g.set_track(entry_north_m, 0.0, SPEED_M_S * DUR_S)
    script = lua_script(_table(), gps_gain=0.0, fleet_blend_s=fleet_blend_s)
    update = rt.execute(script.replace("return update, 1\n", "return update\n"))
    v_auto = 3.8
    # at the take-over the vehicle is ahead_m in front of its schedule, flying at v_auto
    s_take = entry_north_m + SPEED_M_S * take_over_tau_s + ahead_m
    out = []
    taken = False
    g.NOW_US = 0
    update()  # the epoch: the switch to AUTO at micros() 0, so that schedule time = micros() time
    for tau in taus:
        g.NOW_US = int(round((ENTRY_S + tau) * 1e6))
        if not taken:
            north = s_take + v_auto * (tau - take_over_tau_s)
            g.POS = rt.eval(f"function() local v = Vector3f(); v:x({north}); v:z(-60); return v end")()
            g.VEL = rt.eval(f"function() local v = Vector3f(); v:x({v_auto}); return v end")()
            if tau >= take_over_tau_s:
                g.NAV = ENTRY_SEQ
        update()
        if not taken and g.MODE == 4:
            taken = True
            update()  # the take-over's call sets no target: the first one at the same instant
        if taken:
            out.append(g.TARGET[1])
        else:
            out.append(s_take + v_auto * (tau - take_over_tau_s))
    return out


def _gap(fleet_blend_s):
    taus = [-22.0 + 0.01 * k for k in range(2101)]  # to the scheduled entry minus 1 s
    # uav-03 ahead along the track by the plan's 3.4 m, taking over first (as on SITL)
    ahead = _fly(3.4, -19.87, 118.75, fleet_blend_s, taus)
    behind = _fly(0.0, -18.96, 109.52, fleet_blend_s, taus)
    return [a - b for a, b in zip(ahead, behind)]


def test_own_blends_close_the_gap_below_the_plan_before_it_settles():
    gap = _gap(0.0)  # each UAV's own blend from its own take-over
    assert gap[0] > 6.9  # the settle leg's spacing (3.4 m + 3.59 m of different leads)
    assert min(gap) < 3.4 - 0.3, min(gap)  # the undershoot: 0.42 m below the plan's gap
    assert abs(gap[-1] - 3.4) < 0.05


def test_fleet_blend_closes_the_gap_monotonically_onto_the_plan():
    gap = _gap(19.0)
    assert gap[0] > 6.9
    # on one window of the shared clock the relative error decays without undershoot: never
    # below the plan's 3.4 m (to the float spacing of positions of ~100 m: 1e-9 m is far above it)
    assert min(gap) >= 3.4 - 1e-9, min(gap)
    assert abs(gap[-1] - 3.4) < 0.05
    steps = [b - a for a, b in zip(gap, gap[1:])]
    assert max(steps) <= 1e-9, max(steps)  # it only closes, from the take-overs on


def _gate(phase_ms: int, period_s: int = 6):
    """One UAV seen in AUTO when its AUTO + lead is at ``phase_ms`` of the epoch period: its mode,
    throttle override and disarm at each ms from then to 1 ms past its epoch; None where the
    script has ended."""
    from mavstealth.missions.timekeeping import GpsEpoch

    epoch = GpsEpoch(period_s=period_s, lead_s=1)
    rt = lupa.LuaRuntime()
    rt.execute(f"ENTRY_SEQ, EXIT_SEQ = {ENTRY_SEQ}, {EXIT_SEQ}")
    rt.execute(BINDINGS)
    g = rt.globals()
    g.set_track(0.0, 0.0, SPEED_M_S * DUR_S)
    n = 1000 * period_s
    start_ms = 10_000  # millis() at the AUTO switch, on a fix (the script reads GPS time from it)
    g.TOW0 = 123 * n + phase_ms - 1000 - start_ms  # so that (tow + lead) % n == phase_ms at the switch
    g.NOW_US = 1000 * start_ms
    script = lua_script(_table(), gps_gain=0.0, gps_epoch=epoch)
    update = rt.execute(script.replace("return update, 1\n", "return update\n"))
    states = []
    wait_ms = 1000 + (n - phase_ms)  # lead, then to the boundary
    for k in range(wait_ms + 2):
        g.NOW_US = 1000 * (start_ms + k)
        if update is None:
            states.append(None)
            continue
        update = update()
        ov = g.OVERRIDE
        states.append((g.MODE, None if ov is None else ov[2], g.DISARMED))
    return states, wait_ms


def test_start_gate_takes_off_at_the_epoch():
    states, wait_ms = _gate(3000)  # the ground's aim: the middle of the 6 s period
    assert states[0] == (4, None, False)  # GUIDED at once
    # from the next call the throttle off zero (mid-stick of RC3 1000..2000) while it waits
    assert all(st == (4, 1500, False) for st in states[1:wait_ms]), states[wait_ms - 1]
    # at the epoch (the first update at or after it): AUTO, the throttle back to the radio
    assert states[wait_ms] == (3, 0, False), states[wait_ms - 2:wait_ms + 2]


@pytest.mark.parametrize("phase_ms", [1499, 4501, 200, 5900])
def test_start_gate_refuses_a_skewed_start(phase_ms):
    states, _ = _gate(phase_ms)  # outside the middle half (1500..4500 ms of 6000)
    assert states[0] == (3, None, True)  # disarmed on the pad, never sent to GUIDED
    assert all(st is None for st in states[1:])  # and the script has ended


@pytest.mark.parametrize("phase_ms", [1500, 4500])
def test_start_gate_accepts_the_edges_of_the_middle_half(phase_ms):
    states, wait_ms = _gate(phase_ms)
    assert states[0][0] == 4 and not states[0][2]
    assert states[wait_ms][0] == 3
