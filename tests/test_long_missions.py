"""Missions longer than the autopilot stores: built within the item budget, and flown.

The generated long plan (``long_missions_support``) needs 710 items per UAV built one speed
command per leg, over the 650 that ArduCopter 4.8 SITL stores. Within the budget, no UAV's
``DO_CHANGE_SPEED`` is repeated where the speed in force keeps its arrivals within
``speed_merge_m`` of the plan, and a change in which no UAV moves is one leg. The timing is
replayed here from the items alone (pymap3d on the decoded waypoints, the speed in force as the
autopilot keeps it), not with the build's arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from mavstealth.missions.build import MAX_ITEMS_DEFAULT, SPEED_MERGE_M, build_missions
from mavstealth.model.errors import MissionError
from mavstealth.model.mission_item import MavCmd

from long_missions_support import long_plan, long_scenario

LINEAR = {"change_path": "linear"}  # one build per try: seconds, not minutes (balanced changes loop over steps)


@pytest.fixture(scope="module")
def scenario():
    return long_scenario()


@pytest.fixture(scope="module")
def plan(scenario):
    return long_plan(scenario)


@pytest.fixture(scope="module")
def unmerged(plan, scenario):
    return build_missions(plan, scenario, merge_speeds=False, max_items=None, **LINEAR)


@pytest.fixture(scope="module")
def within_budget(plan, scenario):
    return build_missions(plan, scenario, **LINEAR)  # merge_speeds None: only because it does not fit


def _arrivals_s(mission, home_alt_m: float):
    """Arrival time at every waypoint of ``metadata.waypoint_seqs`` replayed from the items: each leg
    at the speed in force (the last DO_CHANGE_SPEED before its waypoint), each hold its p1."""
    items = mission.items
    seqs = mission.metadata["waypoint_seqs"]
    t = [-float(items[seqs[0]].param1)]  # t = 0: end of the take-off hover
    speed, speeds = math.nan, []
    for a, b in zip(seqs[:-1], seqs[1:]):
        for it in items[a + 1:b]:
            if it.command == MavCmd.DO_CHANGE_SPEED:
                speed = float(it.param2)
        pa, pb = items[a], items[b]
        # ArduPilot keeps whole centimetres of altitude, truncated
        ha, hb = (home_alt_m + math.trunc(p.z * 100.0) / 100.0 for p in (pa, pb))
        e, n, _u = pymap3d.geodetic2enu(pb.x / 1e7, pb.y / 1e7, hb, pa.x / 1e7, pa.y / 1e7, ha)
        t.append(t[-1] + float(items[a].param1) + math.hypot(e, n) / speed)
        speeds.append(speed)
    return np.array(t), np.array(speeds)


def test_the_plan_does_not_fit_unmerged_and_fits_within_the_budget(unmerged, within_budget):
    assert min(unmerged.item_counts) > MAX_ITEMS_DEFAULT  # the case: SITL would answer NO_SPACE
    assert unmerged.speed_merge_m is None and unmerged.speed_items_left_out == 0
    assert max(within_budget.item_counts) <= MAX_ITEMS_DEFAULT
    assert within_budget.speed_merge_m == SPEED_MERGE_M
    assert within_budget.speed_items_left_out > 0
    # the flight is the same: same duration, same cells, same held windows
    assert within_budget.duration_s == pytest.approx(unmerged.duration_s, abs=1e-9 * unmerged.duration_s)
    for a, b in zip(unmerged.missions, within_budget.missions):
        assert [(s.cell, s.slot) for s in a.segments] == [(s.cell, s.slot) for s in b.segments]
        for sa, sb in zip(a.segments, b.segments):
            assert sb.t_entry_s == pytest.approx(sa.t_entry_s, abs=1e-9 * unmerged.duration_s)
            assert sb.t_exit_s == pytest.approx(sa.t_exit_s, abs=1e-9 * unmerged.duration_s)


def test_every_arrival_within_the_bound_replayed_from_the_items(within_budget, scenario):
    """The largest along-track arrival error (speed x time error) at any waypoint of any UAV is at
    most ``speed_merge_m``; float32 speeds and the replay's own rounding add < 1 um on 100 s legs."""
    worst = 0.0
    for m in within_budget.missions:
        t, v = _arrivals_s(m, m.home_alt_m)
        planned = np.array(m.metadata["arrival_s"])
        along_m = np.abs(t[1:] - planned[1:]) * v
        worst = max(worst, float(along_m.max()))
    assert worst <= SPEED_MERGE_M + 1e-6, worst
    assert worst >= 0.2 * SPEED_MERGE_M  # the bound is used, not met by accident (the check could fail)
    assert worst == pytest.approx(within_budget.speed_merge_worst_m, abs=1e-6)


def test_unmerged_arrivals_are_exact_replayed_from_the_items(unmerged):
    """The same replay on the missions built one command per leg: on time to float32 speeds (half an
    ulp of a speed, 2^-24 relative, on legs up to 1.1 km: < 0.1 mm along the track), so the replay
    tells the two apart."""
    for m in unmerged.missions[:1]:
        t, v = _arrivals_s(m, m.home_alt_m)
        assert float((np.abs(t[1:] - np.array(m.metadata["arrival_s"])[1:]) * v).max()) <= 1100.0 * 2.0 ** -24 * 2


def test_speed_commands_kept_where_the_autopilot_resets_the_speed(within_budget):
    """After every held segment's exit the time-keeping hands back to AUTO (which restarts at WP_SPD):
    the next item is a DO_CHANGE_SPEED; so is the first timed leg's."""
    for m in within_budget.missions:
        seqs = m.metadata["waypoint_seqs"]
        assert m.items[seqs[0] + 1].command == MavCmd.DO_CHANGE_SPEED
        for s in m.segments:
            assert m.items[s.exit_seq + 1].command == MavCmd.DO_CHANGE_SPEED, (m.name, s.cell)
        assert len(m.items) == len({it.seq for it in m.items}) and [it.seq for it in m.items] == list(range(len(m.items)))


def test_the_bound_is_in_the_precision_budget(plan, scenario, within_budget):
    """With the requirement lowered to what the unmerged missions need, merging does not fit: refused,
    naming the merged speed commands."""
    tight = within_budget.encoding_error_rel_m + within_budget.tracking_error_m
    build_missions(plan, scenario, merge_speeds=False, max_items=None, allow_precision_m=tight + 1e-4, **LINEAR)
    with pytest.raises(MissionError, match="merged speed commands"):
        build_missions(plan, scenario, allow_precision_m=tight + 1e-4, **LINEAR)


def test_refused_when_even_merged_does_not_fit(plan, scenario, within_budget):
    n = max(within_budget.item_counts) - 1
    with pytest.raises(MissionError) as info:
        build_missions(plan, scenario, max_items=n, **LINEAR)
    msg = str(info.value)
    assert f"max_items = {n}" in msg and "merged" in msg and "speed_merge_m" in msg


@pytest.mark.slow
def test_long_missions_fly_in_the_sim(plan, scenario, within_budget):
    """Take-off to landing in the built-in sim: every waypoint on time, lambda/10 and separation held."""
    from sim.core import checks

    check, result = checks.run_check(plan, scenario, within_budget.missions, rate_hz=50.0)
    assert check.completed
    assert check.formation_ok, [v for v in check.violations if v.kind != "separation"][:3]
    assert check.separation_ok, [v for v in check.violations if v.kind == "separation"][:3]
    assert check.min_separation_m >= scenario.swarm.min_separation_m
    assert len(check.cells) == len(plan.cells)
    assert not [e for e in result.events if e.kind.value == "waiting"]
    assert check.max_error_m <= scenario.swarm.tolerance_m


@pytest.mark.parametrize("command", ["missions", "plan", "run"])
def test_max_items_option_is_validated(cli, tmp_path, command, shipped_scenario_path):
    first = tmp_path if command == "missions" else shipped_scenario_path
    extra = () if command == "missions" else ("--out", tmp_path / "out")
    r = cli(command, first, *extra, "--max-items", "1")
    assert r.returncode == 2 and "--max-items" in r.stderr, r.stderr
