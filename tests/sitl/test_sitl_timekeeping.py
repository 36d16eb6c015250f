"""The onboard time-keeping on ArduCopter SITL: two vehicles through the first held segment.

uav-01 and uav-02 of the shipped main job, cut after cell 0 (``through_cells``), each with its
Lua script (``mavstealth.io.timekeeping_files``) in its instance's ``scripts/``; truth from the
``SIM2`` log at 400 Hz, clocks aligned at each script's epoch (a shared clock). Skipped unless
``$MAVSTEALTH_ARDUCOPTER_SITL`` names the binary. Two instances at speedup 10, about 1.5 min;
the GPS-epoch flight (``GpsEpoch``) about 1 min more.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from sim.sitl.harness import ENV_BINARY

pytestmark = [
    pytest.mark.slow,
    pytest.mark.sitl,
    pytest.mark.skipif(not os.environ.get(ENV_BINARY), reason=f"{ENV_BINARY} is not set (no ArduCopter SITL)"),
]

BENCH = Path(__file__).resolve().parents[1] / "bench"
SPEEDUP = 10.0
# measured (tests/bench/bench_timekeeping.py, x10, SITL GPS/EKF parameters of the harness, the
# script's GPS reference on), clocks aligned at each script's epoch: cell 0 mean 0.013 m, p95
# 0.028 m, 96 % of the samples within 30 mm (without the GPS reference 0.02-0.22 m mean, without
# the time-keeping 0.5-0.7 m, 0 %). On a loaded CI machine the Lua thread is starved (an earlier
# full-suite run measured mean 0.20 m), so the bounds sit well above the unloaded figure and far
# below the error without the time-keeping: they prove that the schedule is kept on the GPS
# reference, the bench measures lambda/10.
MAX_MEAN_M = 0.10
MAX_P95_M = 0.25
MIN_WITHIN_30MM = 0.2
MAX_PHI_S = 0.2  # the EKF's GPS-referenced time offset: tens of ms (SITL stamps fixes 17 ms early)


@pytest.fixture(scope="module")
def missions(shipped_missions):
    from sim.sitl.harness import through_cells

    return [through_cells(m, 1) for m in shipped_missions[:2]]


def test_two_vehicles_hold_the_formation_on_the_shared_schedule_in_a_held_segment(missions, tmp_path):
    sys.path.insert(0, str(BENCH))
    import bench_timekeeping as bench

    vehicles, logs, wall, current, done_seq, _spread, texts = bench.fly(missions, tmp_path, SPEEDUP, 1, True, 240.0)
    assert min(current) >= done_seq, (current, done_seq, texts)
    rows, tracks = bench.analyse(missions, vehicles, logs, 1, True, "epoch")
    (k, r), = rows
    assert r is not None, [t["mstk"] for t in tracks]
    events = [[e for _s, _c, e, *_ in t["mstk"]] for t in tracks]
    assert all(ev[:4] == [bench.EV_EPOCH, bench.EV_TAKEOVER, bench.EV_ENTRY, bench.EV_EXIT] for ev in events), events
    (p,) = r["per_uav"]
    assert p["n"] > 1000
    assert all(f is not None and abs(f) < MAX_PHI_S for f in r["phi"]), r["phi"]  # the GPS reference ran
    figures = {a: b for a, b in p.items() if a != "mags"}
    assert p["mean"] <= MAX_MEAN_M and p["p95"] <= MAX_P95_M and p["within"] >= MIN_WITHIN_30MM, figures


def test_two_vehicles_take_their_epoch_from_gps_time(missions, tmp_path):
    """With ``GpsEpoch`` each script starts its schedule at a whole 2 s GPS boundary >= 1 s after
    it saw AUTO, at the GPS time its fixes give, and the formation holds on that schedule.

    SITL's GPS time is ``start_time_UTC`` (the host's wall clock in whole seconds at launch, or
    ``--start-time``) plus the instance's own simulated time since launch (``SIM_GPS.cpp``,
    ``simulation_timeval``), rounded to 200 ms per fix: two instances launched one after the
    other have GPS clocks seconds apart that drift with their pacing, so their epochs cannot be
    compared with each other across instances. What is tested: each script's epoch is the rule
    (:func:`~mavstealth.missions.timekeeping.gps_epoch` of the GPS time it read), it sits on
    the vehicle's GPS clock (the fixes' time of week less their arrival) within 1 ms, and the
    schedule's t = 0 is that epoch less its schedule time.
    """
    sys.path.insert(0, str(BENCH))
    import bench_timekeeping as bench

    from mavstealth.missions.timekeeping import GpsEpoch, gps_epoch

    rule = GpsEpoch()
    vehicles, logs, wall, current, done_seq, _spread, texts = bench.fly(missions, tmp_path, SPEEDUP, 1, True, 240.0,
                                                                        gps_epoch=rule)
    assert min(current) >= done_seq, (current, done_seq, texts)
    rows, tracks = bench.analyse(missions, vehicles, logs, 1, True, "epoch")
    for tr in tracks:
        (e,) = tr["mste"]
        assert e["ems"] % (1000 * rule.period_s) == 0
        assert (e["week"], e["ems"]) == gps_epoch(e["week"], e["now_ms"], rule)  # no week roll-over in a test
        assert rule.lead_s <= e["lead_s"] <= rule.lead_s + rule.period_s
        (gps_minus_boot,) = tr["gps_minus_boot_ms"]  # one GPS clock per boot
        assert abs(e["ems"] - e["boot_ms"] - gps_minus_boot) <= 1, (e, gps_minus_boot)
        t0_boot_s = tr["auto_s"]  # aligned at the schedule's t = 0
        print(f"{tr['mste']} GPS - boot {gps_minus_boot} ms, schedule t=0 at boot {t0_boot_s:.4f} s")
        assert abs(t0_boot_s - (e["boot_ms"] - rule.schedule_ms) * 1e-3) <= 2e-3
    (k, r), = rows
    assert r is not None, [t["mstk"] for t in tracks]
    (p,) = r["per_uav"]
    figures = {a: b for a, b in p.items() if a != "mags"}
    print(figures)
    assert p["n"] > 1000 and p["mean"] <= MAX_MEAN_M and p["p95"] <= MAX_P95_M, figures
