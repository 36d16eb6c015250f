"""The contingency planning's fast paths against their straightforward forms, on the shipped job.

- The abort plan (:func:`mavstealth.missions.escape.plan_abort`: every UAV still without an exit
  at once, ring by ring) is exactly the one UAV at a time, every other UAV taken out by index,
  of the reference below (the code before the vectorisation, kept here), on every window of the
  shipped job's 31 UAVs.
- The skew's one-UAV-per-column positions (``PlannedTrack.uav_positions_m``) are exactly the
  diagonal of the all-UAV interpolation.
- The component-wise separation kernels equal numpy's ``(..., 3)`` forms (``einsum``,
  ``linalg.norm``) to the float spacing of the distances, and a brute-force sampling.
"""

from __future__ import annotations

import numpy as np
import pytest

from mavstealth.missions import escape
from mavstealth.missions.planned_track import planned_track


@pytest.fixture(scope="module")
def track(shipped_missions, shipped_scenario):
    o = shipped_scenario.origin
    return planned_track(shipped_missions, (o.lat_deg, o.lon_deg, o.alt_m))


def _reference_exits(track, scenario):
    """plan_abort's windows before the vectorisation: one UAV and one ring of candidates a call."""
    from mavstealth.missions.separation import still_approaches

    def clearance(configs_m, i, lateral_m, climb_above_m):
        s, n = configs_m.shape[:2]
        others = np.delete(np.arange(n), i)
        top = configs_m[:, others, 2].max(axis=1)
        start = np.broadcast_to(configs_m[:, None, i], (s, len(lateral_m), 3))
        level = start + lateral_m[None]
        climbed = level.copy()
        climbed[..., 2] = np.maximum(level[..., 2], top[:, None] + climb_above_m)
        j = configs_m[:, None, others]
        legs = [still_approaches(a[:, :, None], b[:, :, None], j).min(axis=(0, 2))
                for a, b in ((start, level), (level, climbed))]
        return np.minimum(*legs)

    sw = scenario.swarm
    spacing = sw.min_separation_m + escape.LAYER_MARGIN_M
    cands = escape._candidates()
    dirs = escape.LATERAL_DIRECTIONS
    rings = [(0, 1)] + [(1 + dirs * s, 1 + dirs * (s + 1)) for s in range(len(escape.LATERAL_STEPS_M))]
    out = []
    for w in track.windows:
        configs = escape._window_configs(track, w.t0_s, w.t1_s, w.kind)
        rows = []
        for i in range(track.uav_count):
            parts = []
            for r0, r1 in rings:
                parts.append(clearance(configs, i, cands[r0:r1], spacing))
                ok = np.flatnonzero(parts[-1] >= sw.min_separation_m + sw.separation_margin_m)
                if ok.size:
                    break
            cl = np.concatenate(parts)
            k = r0 + int(ok[0]) if ok.size else int(np.argmax(cl))
            rows.append((cands[k, :2], cl[k], not ok.size))
        out.append(rows)
    return out


@pytest.mark.slow
def test_abort_plan_is_the_one_uav_at_a_time_reference_exactly(track, shipped_scenario):
    n = track.uav_count
    plan = escape.plan_abort(track, shipped_scenario, list(range(1, n + 1)), np.zeros((n, 2)))
    want = _reference_exits(track, shipped_scenario)
    assert len(plan.windows) == len(want) == len(track.windows) and n == 31
    blocked = 0
    for w, rows in zip(plan.windows, want):
        assert np.array_equal(w.lateral_m, np.array([r[0] for r in rows])), w.label
        assert np.array_equal(w.clearance_m, np.array([r[1] for r in rows])), w.label
        assert np.array_equal(w.blocked, np.array([r[2] for r in rows])), w.label
        blocked += int(np.sum(w.blocked))
    assert 0 < blocked < n * len(want)  # both branches (an exit found, none found) are exercised


def test_uav_positions_are_the_diagonal_of_the_all_uav_positions(shipped_scenario):
    from missions_support import make_plan

    from mavstealth.missions.build import build_missions

    o = shipped_scenario.origin
    missions = build_missions(make_plan(shipped_scenario, "ED"), shipped_scenario).missions
    track = planned_track(missions, (o.lat_deg, o.lon_deg, o.alt_m))
    rng = np.random.default_rng(4)
    uavs = rng.permutation(track.uav_count)[:7]
    t = rng.uniform(track.t_s[0] - 5.0, track.t_s[-1] + 5.0, size=(50, 7))  # clamped past both ends too
    t[:3] = track.t_s[rng.integers(0, len(track.t_s), size=(3, 7))]  # on breakpoints (holds: equal times)
    got = track.uav_positions_m(t, uavs)
    want = track.positions_m(t)[:, np.arange(7), uavs, :]
    assert got.shape == (50, 7, 3) and np.array_equal(got, want)


def test_still_approaches_equal_the_vector_form_and_a_sampling():
    from mavstealth.missions.separation import still_approaches

    rng = np.random.default_rng(5)
    a = rng.normal(size=(2000, 3)) * 20
    b = a + rng.normal(size=(2000, 3)) * 5
    b[::9] = a[::9]  # no move
    c = rng.normal(size=(2000, 3)) * 20
    got = still_approaches(a, b, c)
    r0, dr = a - c, (b - c) - (a - c)
    dd = np.einsum("...j,...j->...", dr, dr)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip(np.where(dd > 0, -np.einsum("...j,...j->...", r0, dr) / dd, 0.0), 0.0, 1.0)
    want = np.linalg.norm(r0 + s[:, None] * dr, axis=-1)
    assert np.all(np.abs(got - want) <= 4 * np.spacing(want))
    f = np.linspace(0.0, 1.0, 2001)[:, None, None]
    sampled = np.linalg.norm(a[None] + f * (b - a)[None] - c[None], axis=-1).min(axis=0)
    assert np.all(got <= sampled + 4 * np.spacing(sampled))  # the exact minimum is below every sample
    assert np.all(sampled - got <= 0.5 * np.linalg.norm(b - a, axis=-1) / 2000 + 1e-12)  # and within half a step


def test_cross_distances_equal_the_vector_form():
    from mavstealth.physics.separation import cross_distances_m

    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(30, 4, 3)) * 50, rng.normal(size=(30, 31, 3)) * 50
    diff = a[:, :, None, :] - b[:, None, :, :]
    want = np.sqrt(np.einsum("...k,...k->...", diff, diff))
    got = cross_distances_m(a, b)
    assert got.shape == (30, 4, 31) and np.all(np.abs(got - want) <= 2 * np.spacing(want))
