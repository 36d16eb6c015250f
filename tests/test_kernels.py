"""The shared kernels (array factor, pairwise separation) and the request/option dataclasses,
each against an independent brute-force reference or the keyword form it replaces."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mavstealth.physics import scattering
from mavstealth.physics.separation import closest_pairs, min_separation_m

LAM = 0.299792458


def _brute_closest(points):
    best = (math.inf, -1, -1)
    for i, j in itertools.combinations(range(len(points)), 2):
        d = math.dist(points[i], points[j])
        if d < best[0]:
            best = (d, i, j)
    return best


@pytest.mark.parametrize("batch, n, chunk", [((), 2, 10), ((), 9, 10), ((7,), 5, 3), ((3, 4), 6, 1), ((50,), 31, 10**6)])
def test_closest_pairs_equal_brute_force(batch, n, chunk):
    pts = np.random.default_rng(n).normal(size=batch + (n, 3)) * 4.0
    d, i, j = closest_pairs(pts, chunk_pairs=chunk)
    assert np.shape(d) == batch and np.shape(i) == batch
    for idx in np.ndindex(*batch):
        want = _brute_closest(pts[idx].tolist())
        assert float(np.asarray(d)[idx]) == pytest.approx(want[0], rel=1e-15, abs=0)
        assert (int(np.asarray(i)[idx]), int(np.asarray(j)[idx])) == want[1:]
    np.testing.assert_array_equal(min_separation_m(pts), d)


@pytest.mark.parametrize("shape", [(1, 3), (0, 3), (4, 1, 3)])
def test_closest_pairs_of_fewer_than_two_points(shape):
    d, i, j = closest_pairs(np.zeros(shape))
    assert np.all(np.isinf(d)) and np.all(np.asarray(i) == -1) and np.all(np.asarray(j) == -1)


def test_scattering_min_separation_is_the_kernel():
    pts = np.random.default_rng(1).normal(size=(6, 10, 3))
    np.testing.assert_array_equal(scattering.min_separation_m(pts), min_separation_m(pts))


def _case(n=12, m=40, seed=0):
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-5, 5, size=(n, 3))
    dirs = scattering.directions(rng.uniform(0, 2 * np.pi, m), rng.uniform(-1, 1, m))
    bits = (rng.random(n) < 0.5).astype(np.int8)
    return offsets, dirs, bits


@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-9), (np.float32, 2e-3)])
def test_array_factor_parts_equal_the_complex_form(dtype, rtol):
    offsets, dirs, bits = _case()
    k2 = 4 * np.pi / LAM
    af = scattering.array_factor(offsets, dirs, LAM, bits)
    signs = 1.0 - 2.0 * bits
    phase = (offsets @ (k2 * dirs).T).astype(dtype)  # (N, M)
    re, im, c, s = scattering.array_factor_parts(phase, signs)
    assert re.dtype == np.float64 and c.dtype == dtype
    scale = len(offsets)
    np.testing.assert_allclose(re, af.real, rtol=0, atol=rtol * scale)
    np.testing.assert_allclose(im, af.imag, rtol=0, atol=rtol * scale)
    # the UAV axis last gives the same sums
    re_t, im_t, _, _ = scattering.array_factor_parts(phase.T, signs, uav_axis=-1)
    np.testing.assert_allclose(re_t, re, rtol=0, atol=1e-12 * scale if dtype == np.float64 else 1e-4 * scale)
    np.testing.assert_allclose(im_t, im, rtol=0, atol=1e-12 * scale if dtype == np.float64 else 1e-4 * scale)
    # a batch of formations with their own signs
    batch = np.stack([phase, 0.5 * phase])
    sb = np.stack([signs, -signs])
    re_b, im_b, _, _ = scattering.array_factor_parts(batch, sb)
    np.testing.assert_allclose(re_b[0], re, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(im_b[1], -scattering.array_factor_parts(0.5 * phase, signs)[1], rtol=1e-6, atol=1e-6)


def test_array_factor_along_is_one_column_of_the_full_pattern():
    offsets, dirs, bits = _case(n=8, m=5)
    flown = offsets[None] + np.random.default_rng(2).normal(size=(5, 8, 3)) * 0.01  # one formation per direction
    got = scattering.array_factor_along(flown, dirs, LAM, bits)
    want = [scattering.array_factor(flown[k], dirs[k:k + 1], LAM, bits)[0] for k in range(5)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_synthesis_request_equals_the_keyword_form():
    from mavstealth.physics.formation import FormationSpec, Sector, SynthesisRequest, synthesize

    spec = FormationSpec(6, LAM, (5.0, 5.0, 2.0), 1.0, phase_bits=True)
    sectors = [Sector.from_deg(10, 30, 0, 1)]
    kw = dict(starts=2, iterations=12, objective="peak", peak_budget=2000)
    a = synthesize(spec, sectors, rng=np.random.default_rng(0), **kw)
    b = synthesize(spec, sectors, SynthesisRequest(**kw), rng=np.random.default_rng(0))
    c = synthesize(spec, sectors, SynthesisRequest(starts=5), rng=np.random.default_rng(0), **kw)  # keywords win
    for r in (b, c):
        np.testing.assert_array_equal(r.offsets_m, a.offsets_m)
        np.testing.assert_array_equal(r.phase_bits, a.phase_bits)
        assert r.sector_mean_rel_db == a.sector_mean_rel_db


def test_mission_options_equal_the_keyword_form():
    from mavstealth.io.scenario_file import read_scenario
    from mavstealth.missions.build import MissionOptions, build_missions
    from missions_support import SCENARIO_PATH, make_plan

    scenario = read_scenario(SCENARIO_PATH)
    plan = make_plan(scenario, "EDN", seed=1)
    a = build_missions(plan, scenario, autopilot="px4", sysid_base=7, settle_s=6.0)
    b = build_missions(plan, scenario, MissionOptions(autopilot="px4", sysid_base=7, settle_s=6.0))
    assert a.missions == b.missions
    assert a.min_separation_planned_m == b.min_separation_planned_m
