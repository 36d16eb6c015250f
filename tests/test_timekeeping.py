"""The time-keeping table (missions.timekeeping) and its onboard Lua script (io.timekeeping_files)."""

from __future__ import annotations

import re

import pytest

from mavstealth.io.timekeeping_files import MAX_TIME_US, lua_script
from mavstealth.missions.build import build_missions
from mavstealth.missions.timekeeping import (MS_PER_WEEK, GpsEpoch, HeldTrack, NavigatorDelays, TimekeepingError,
                                            gps_epoch, start_wait_ms, track_table)
from mavstealth.model.mission_item import Autopilot

from missions_support import make_plan


@pytest.fixture(scope="module")
def missions(shipped_scenario):
    plan = make_plan(shipped_scenario, "EDNE", seed=9)
    return build_missions(plan, shipped_scenario, autopilot=Autopilot.ARDUPILOT).missions


def test_one_track_per_held_segment_same_times_for_every_uav(missions):
    tables = [track_table(m) for m in missions]
    for m, t in zip(missions, tables):
        assert [tr.cell for tr in t.tracks] == [s.cell for s in m.segments]
        for tr, seg in zip(t.tracks, m.segments):
            assert (tr.entry_seq, tr.exit_seq) == (seg.entry_seq, seg.exit_seq)
            assert tr.resume_seq == seg.exit_seq + 1  # the exit's next DO_CHANGE_SPEED
            assert tr.t_exit_s - tr.t_entry_s == pytest.approx(seg.t_exit_s - seg.t_entry_s, abs=1e-9)
    for t in tables[1:]:  # a schedule shared by the fleet
        assert [(a.t_entry_s, a.t_exit_s) for a in t.tracks] == [(b.t_entry_s, b.t_exit_s) for b in tables[0].tracks]


@pytest.mark.parametrize("start_s, per_change_s, per_waypoint_s", [(0.0, 0.0, 0.0), (45.5, 8.0, 3.2), (10.0, 1.0, 0.0)])
def test_delays_add_per_segment_per_change_and_per_waypoint(missions, start_s, per_change_s, per_waypoint_s):
    m = missions[0]
    t = track_table(m, NavigatorDelays(start_s, per_change_s, per_waypoint_s))
    seqs = m.metadata["waypoint_seqs"]
    t0 = -m.metadata["arrival_s"][0]
    delay = start_s
    for k, (tr, seg) in enumerate(zip(t.tracks, m.segments)):
        if k:
            between = seqs.index(seg.entry_seq) - 1 - seqs.index(m.segments[k - 1].exit_seq)
            delay += per_change_s + per_waypoint_s * between
        assert tr.t_entry_s == pytest.approx(t0 + seg.t_entry_s + delay, abs=1e-9)


def test_cells_limits_the_table(missions):
    assert len(track_table(missions[0], cells=1).tracks) == 1


def test_bad_inputs_are_named():
    with pytest.raises(TimekeepingError, match="start_s"):
        NavigatorDelays(start_s=float("nan"))
    with pytest.raises(TimekeepingError, match="must increase"):
        HeldTrack(cell=0, entry_seq=5, exit_seq=5, resume_seq=6, t_entry_s=1.0, t_exit_s=2.0)
    with pytest.raises(TimekeepingError, match="entry < exit"):
        HeldTrack(cell=0, entry_seq=5, exit_seq=7, resume_seq=8, t_entry_s=3.0, t_exit_s=2.0)


def test_lua_script_carries_the_table_in_integer_milliseconds_and_microseconds(missions):
    table = track_table(missions[1])
    text = lua_script(table)
    rows = re.findall(r"^  \{(-?\d+), (\d+), (\d+), (\d+), (\d+), (\d+), (\d+), (\d+)\},$", text, re.M)
    assert len(rows) == len(table.tracks)
    for row, tr in zip(rows, table.tracks):
        cell, entry, exit_, resume, in_ms, in_us, out_ms, out_us = map(int, row)
        assert (cell, entry, exit_, resume) == (tr.cell, tr.entry_seq, tr.exit_seq, tr.resume_seq)
        assert 0 <= in_us < 1000 and 0 <= out_us < 1000
        assert abs(in_ms * 1000 + in_us - tr.t_entry_s * 1e6) <= 0.5
        assert abs(out_ms * 1000 + out_us - tr.t_exit_s * 1e6) <= 0.5
    assert f"sysid {table.sysid}" in text and "set_target_posvel_NED" in text
    assert text.count("{") - text.count("}") == 0 and text.count("(") == text.count(")")
    assert "local RATE_MS = 10" in text and "local RATE_MS = 20" in lua_script(table, rate_hz=50)


def test_lua_script_gps_reference_gain_is_stated_and_checked(missions):
    table = track_table(missions[0])
    assert "local GPS_GAIN, GPS_MIN_SPEED = 0.3, 3" in lua_script(table)
    assert "local GPS_GAIN, GPS_MIN_SPEED = 0, 5" in lua_script(table, gps_gain=0.0, gps_min_speed_m_s=5.0)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="gps_gain"):
            lua_script(table, gps_gain=bad)
    with pytest.raises(ValueError, match="gps_min_speed_m_s"):
        lua_script(table, gps_min_speed_m_s=0.0)


def test_lua_script_clock_runs_beyond_the_32_bit_microsecond_range(missions):
    """The script's clock is 32-bit ms + us: a held segment an hour after the start is fine."""
    import dataclasses

    table = track_table(missions[0])
    tr = table.tracks[0]
    hour = dataclasses.replace(table, tracks=(dataclasses.replace(tr, t_entry_s=3600.25, t_exit_s=3900.0005),))
    text = lua_script(hour)
    assert "3600250, 0, 3900000, 500}," in text
    assert MAX_TIME_US >= (2**31 - 1) * 1000


def test_lua_script_refuses_times_beyond_its_clock(missions):
    import dataclasses

    table = track_table(missions[0])
    late = dataclasses.replace(table, tracks=(dataclasses.replace(table.tracks[0], t_exit_s=MAX_TIME_US * 1e-6 + 1),))
    with pytest.raises(ValueError, match="32-bit millisecond clock"):
        lua_script(late)


def test_through_cells_cuts_after_the_last_cell_and_keeps_a_valid_mission(missions):
    from sim.sitl.harness import SitlError, through_cells

    m = missions[0]
    cut = through_cells(m, 2)
    last = m.segments[1].exit_seq + 1
    assert cut.items[:last + 1] == m.items[:last + 1] and len(cut.items) == last + 2
    assert int(cut.items[-1].command) == 20  # NAV_RETURN_TO_LAUNCH
    assert cut.segments == m.segments[:2]
    seqs = cut.metadata["waypoint_seqs"]
    assert max(seqs) <= last and len(cut.leg_times_s) == len(seqs) - 1
    assert track_table(cut).tracks == track_table(m, cells=2).tracks
    with pytest.raises(SitlError, match="cells 0"):
        through_cells(m, 0)


# --- the GPS epoch -------------------------------------------------------------------------

@pytest.mark.parametrize("ms, expected", [
    (283_684_800, (2449, 283_686_000)),   # + 1 s = ...5800 -> the next even second
    (283_685_000, (2449, 283_686_000)),   # + 1 s lands on a boundary: that boundary
    (283_685_001, (2449, 283_688_000)),
    (0, (2449, 2000)),
    (MS_PER_WEEK - 1001, (2450, 0)),      # the week rolls over
    (MS_PER_WEEK - 1, (2450, 2000)),
])
def test_gps_epoch_is_the_next_whole_period_at_least_the_lead_after_auto(ms, expected):
    assert gps_epoch(2449, ms) == expected
    week, e = gps_epoch(2449, ms)
    lead = (week - 2449) * MS_PER_WEEK + e - ms
    assert isinstance(e, int) and e % 2000 == 0 and 1000 <= lead < 3000


def test_gps_epoch_other_period_and_lead_and_its_schedule_time():
    rule = GpsEpoch(period_s=5, lead_s=3)
    assert gps_epoch(10, 7_000, rule) == (10, 10_000)
    assert gps_epoch(10, 7_001, rule) == (10, 15_000)
    assert rule.schedule_ms == 5500 and GpsEpoch().schedule_ms == 2000
    for bad in (0, 61, 1.5):
        with pytest.raises(TimekeepingError):
            GpsEpoch(period_s=bad)
    with pytest.raises(TimekeepingError):
        gps_epoch(2449, MS_PER_WEEK)


@pytest.mark.parametrize("ms", range(0, 4000, 10))
def test_start_wait_keeps_every_vehicle_inside_one_period(ms):
    spread = 150
    wait = start_wait_ms(ms, spread)
    assert 0 <= wait < 2000
    first, last = gps_epoch(2449, ms + wait), gps_epoch(2449, ms + wait + spread)
    assert first == last  # no vehicle of the spread picks another boundary
    if wait == 0:
        return
    assert start_wait_ms(ms + wait, spread) == 0


def test_script_epoch_logic_is_in_the_text_and_off_by_default(missions):
    table = track_table(missions[0])
    default = lua_script(table)
    assert "local EPOCH_GPS, EPOCH_N_MS, EPOCH_M_MS, EPOCH_T_MS = 0, 1000, 0, 0" in default
    text = lua_script(table, gps_epoch=GpsEpoch(period_s=4, lead_s=2), start_gate=False)
    assert "local EPOCH_GPS, EPOCH_N_MS, EPOCH_M_MS, EPOCH_T_MS = 1, 4000, 2000, 4000" in text
    for needle in ("gps:time_week(g)", "gps:time_week_ms(g)", "gps:last_message_time_ms(g)",
                   "((now_ms + EPOCH_M_MS + EPOCH_N_MS - 1) // EPOCH_N_MS) * EPOCH_N_MS",
                   'logger:write("MSTE"', "epoch at the AUTO switch"):
        assert needle in text, needle
    assert text.replace("1, 4000, 2000, 4000", "0, 1000, 0, 0") == default


def test_gps_time_from_unix_ms_exact():
    from mavstealth.missions.timekeeping import gps_time_from_unix_ms

    assert gps_time_from_unix_ms(315_964_800_000, leap_s=0) == (0, 0)
    # 2017-01-01T00:00:00Z: GPS week 1930, 0 d 00:00:18 of ... (Sunday 2017-01-01): 18 s of week 1930
    assert gps_time_from_unix_ms(1_483_228_800_000) == (1930, 18_000)
    assert gps_time_from_unix_ms(1_483_228_800_123) == (1930, 18_123)
    with pytest.raises(TimekeepingError):
        gps_time_from_unix_ms(0)


def test_mission_start_waits_until_clear_of_a_gps_boundary(monkeypatch):
    """The upload's barrier action (pymavlink backend): no epoch, no action; with one, it sleeps
    until this host's clock as GPS time keeps AUTO + lead at least the guard from a boundary."""
    from mavstealth.mavlink.upload import pymavlink_backend as pb
    from mavstealth.missions.timekeeping import GPS_UNIX_OFFSET_MS, GPS_LEAP_S

    assert pb._clear_of_gps_boundary(None) is None
    slept = []
    monkeypatch.setattr(pb.time, "sleep", lambda s: slept.append(s))
    action = pb._clear_of_gps_boundary(GpsEpoch())
    for ms in (0, 990, 1000 - pb.START_GUARD_MS + 1, 2_000_000 - 1):
        now_ns = (GPS_UNIX_OFFSET_MS - 1000 * GPS_LEAP_S + 2449 * MS_PER_WEEK + ms) * 1_000_000
        monkeypatch.setattr(pb.time, "time_ns", lambda now_ns=now_ns: now_ns)
        slept.clear()
        action()
        (s,) = slept
        phase = (ms + round(s * 1e3) + 1000) % 2000
        assert pb.START_GUARD_MS <= phase <= 2000 - 2 * pb.START_GUARD_MS, (ms, s)


@pytest.mark.parametrize("start_ms", [0, 990, 1000 - 300 + 1, 1_999_999, 1_700])
def test_mission_start_hold_reads_a_fleet_clock_that_runs_at_its_speedup(monkeypatch, start_ms):
    """With a fleet clock (a SITL fleet's GPS time at x5), the hold re-reads that clock while it
    waits and returns as soon as AUTO + lead is clear of a boundary on it, not on the host's."""
    from mavstealth.mavlink.upload import pymavlink_backend as pb
    from mavstealth.missions.timekeeping import GPS_UNIX_OFFSET_MS, GPS_LEAP_S

    speedup = 5.0
    wall = [0.0]
    monkeypatch.setattr(pb.time, "sleep", lambda s: wall.__setitem__(0, wall[0] + s))
    monkeypatch.setattr(pb.time, "monotonic", lambda: wall[0])
    base = GPS_UNIX_OFFSET_MS - 1000 * GPS_LEAP_S + 2449 * MS_PER_WEEK + start_ms
    fleet_ms = lambda: int(base + 1000 * speedup * wall[0])  # noqa: E731
    pb._clear_of_gps_boundary(GpsEpoch(), fleet_ms)()
    phase = (fleet_ms() - base + start_ms + 1000) % 2000
    assert pb.START_GUARD_MS <= phase <= 2000 - 2 * pb.START_GUARD_MS, (start_ms, wall[0])
    assert wall[0] <= 2.0 / speedup + 0.02  # at most one period of the fleet's clock, plus one step


def test_start_gate_is_on_with_the_gps_epoch_and_its_epoch_is_schedule_time_zero(missions):
    """With the GPS epoch the script gates the start by default: the epoch is then the fleet's
    take-off (schedule time 0), not the expected lead after the AUTO switch; without GPS epoch
    there is no gate, and a gate without it is refused."""
    table = track_table(missions[0])
    gated = lua_script(table, gps_epoch=GpsEpoch(period_s=10, lead_s=1))
    assert "local EPOCH_GPS, EPOCH_N_MS, EPOCH_M_MS, EPOCH_T_MS = 1, 10000, 1000, 0" in gated
    assert "local START_GATE = 1" in gated and "local START_GATE = 0" in lua_script(table)
    assert "local START_GATE = 0" in lua_script(table, gps_epoch=GpsEpoch(), start_gate=False)
    for needle in ("vehicle:set_mode(MODE_GUIDED)", "vehicle:set_mode(MODE_AUTO)", "arming:disarm()",
                   "start_phase_ms = (now_ms + EPOCH_M_MS) % EPOCH_N_MS",
                   "rc:get_channel(THR_CH):set_override(THR_MID)"):
        assert needle in gated, needle
    with pytest.raises(ValueError, match="start_gate needs gps_epoch"):
        lua_script(table, start_gate=True)


@pytest.mark.parametrize("period_s, lead_s", [(2, 1), (10, 1), (5, 3)])
def test_start_aim_puts_auto_plus_lead_in_the_middle_quarter(period_s, lead_s):
    """The ground side's aim (exact integers, every ms phase of the period): after the wait, AUTO +
    lead is in the middle quarter of the period; a vehicle skewed by less than period/8 from it is
    inside the gate's middle half (accepted) and takes the same boundary as the ground aimed at."""
    from mavstealth.missions.timekeeping import start_aim_wait_ms

    epoch = GpsEpoch(period_s=period_s, lead_s=lead_s)
    n = 1000 * period_s
    base = 2 * 604_800_000 // 7  # an arbitrary ms of week, far from the roll-over
    for ms in range(base, base + n):
        wait = start_aim_wait_ms(ms, epoch)
        assert 0 <= wait < n
        phase = (ms + wait + 1000 * lead_s) % n
        assert n // 2 - n // 8 <= phase <= n // 2 + n // 8, (ms, wait)
        assert start_aim_wait_ms(ms + wait, epoch) == 0
        for skew in (-(n // 8), n // 8):
            assert n // 4 <= phase + skew <= 3 * n // 4
            assert gps_epoch(2449, ms + wait + skew, epoch) == gps_epoch(2449, ms + wait, epoch)
