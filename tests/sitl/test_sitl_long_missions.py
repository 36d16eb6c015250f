"""A plan longer than ArduCopter stores, on ArduCopter SITL: refused unmerged, flown within the budget.

The generated long plan (``long_missions_support``: 84 cells of 1 km, 3 UAVs) built one speed
command per leg needs over 650 items, and the vehicle says so (``MAV_MISSION_NO_SPACE``, "Only
650 items are supported"); built within the item budget it uploads, reads back item for item,
and flies its first cells in order. Two instances at speedup 10 (instance numbers from 80, the
first free ones), each stopped by its PID when the fleet closes. About 40-50 s.
"""

from __future__ import annotations

import os
import time

import pytest

from sim.sitl.harness import ENV_BINARY

from long_missions_support import long_plan, long_scenario

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

SPEEDUP = 10.0
UAVS = 2
CELLS_FLOWN = 2  # watch until the exit of this many held segments
FLY_WALL_S = 40.0  # at most, after the start (about 250 s of sim time to the second exit)


def _reported(mission, seq: int) -> int:
    """The seq ArduCopter reports in MISSION_ITEM_REACHED once waypoint ``seq`` is reached: it reports
    every completed command and the message holds the latest, so a DO_CHANGE_SPEED right after the
    waypoint (started and done at once) is reported instead (seen here: 3, 6, 8 ... for waypoints
    2, 5, 7 ... each followed by one; a merged waypoint, followed by the next waypoint, is itself)."""
    from mavstealth.model.mission_item import MavCmd

    nxt = mission.items[seq + 1] if seq + 1 < len(mission.items) else None
    return seq + 1 if nxt is not None and nxt.command == MavCmd.DO_CHANGE_SPEED else seq


@pytest.fixture(scope="module")
def builds():
    from mavstealth.missions.build import build_missions

    scenario = long_scenario()
    plan = long_plan(scenario)
    unmerged = build_missions(plan, scenario, merge_speeds=False, max_items=None, change_path="linear")
    within = build_missions(plan, scenario, change_path="linear")
    return unmerged.missions[:UAVS], within.missions[:UAVS]


def test_long_missions_refused_unmerged_then_uploaded_and_flown(builds, tmp_path):
    from pymavlink import mavutil

    from mavstealth.mavlink.fleet import Fleet
    from mavstealth.mavlink.upload import UploadOptions, upload_fleet
    from sim.sitl.harness import SitlFleet, free_first_instance, vehicles_for_missions
    from sim.sitl.params import mission_params

    unmerged, within = builds
    assert min(len(m.items) for m in unmerged) > 650 >= max(len(m.items) for m in within)
    t0 = time.monotonic()
    vehicles = vehicles_for_missions(within, free_first_instance(UAVS, 80))
    with SitlFleet(vehicles, tmp_path, speedup=SPEEDUP, params=mission_params(within)) as sitl:
        pattern = "tcp:127.0.0.1:{%d+10*i}" % sitl.vehicles[0].port
        refused = upload_fleet(unmerged, Fleet.from_pattern(pattern, unmerged), UploadOptions())
        for r in refused.results:  # the vehicle's own storage, named for the rebuild
            assert not r.verified and "Only 650 items" in r.error and "--max-items 650" in r.error, r.error
        report = upload_fleet(within, Fleet.from_pattern(pattern, within), UploadOptions(start=True))
        assert report.ok and all(r.verified and r.started for r in report.results), [r.error for r in report.results]
        conns = [mavutil.mavlink_connection(v.endpoint, source_system=254, retries=3) for v in sitl.vehicles]
        reached: list[list[int]] = [[] for _ in conns]
        last_exit = [m.segments[CELLS_FLOWN - 1].exit_seq for m in within]
        try:
            end = time.monotonic() + FLY_WALL_S
            while time.monotonic() < end and not all(r and r[-1] >= e for r, e in zip(reached, last_exit)):
                for k, c in enumerate(conns):
                    while (msg := c.recv_match(type="MISSION_ITEM_REACHED", blocking=False)):
                        if not reached[k] or reached[k][-1] != msg.seq:
                            reached[k].append(msg.seq)
                time.sleep(0.05)
        finally:
            for c in conns:
                c.close()
        for sp in sitl.running:
            assert sp.process.poll() is None
    for k, m in enumerate(within):
        assert reached[k] == sorted(reached[k]), (m.name, reached[k])
        for s in m.segments[:CELLS_FLOWN]:  # every held segment's entry and exit, in order
            assert _reported(m, s.entry_seq) in reached[k] and _reported(m, s.exit_seq) in reached[k], (
                m.name, s, str(reached[k]))
    print(f"long missions on SITL: {[len(m.items) for m in within]} items uploaded (unmerged "
          f"{[len(m.items) for m in unmerged]} refused), {CELLS_FLOWN} cells flown, {time.monotonic() - t0:.1f} s wall")
