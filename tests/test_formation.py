"""Formation synthesis (section 4.1, eq. 13-14): constraints, figures, both methods, warm starts."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.physics import formation as fm
from mavstealth.physics.formation import evaluation as fm_evaluation
from mavstealth.physics.formation import synthesis as fm_synthesis
from mavstealth.physics import scattering
from mavstealth.cli.main import main as cli_main
from mavstealth.model.errors import ScenarioError, SynthesisError
from mavstealth.physics.formation import FormationSpec, Sector, SynthesisRequest, evaluate, synthesize
from mavstealth.io.scenario_file import read_scenario
from mavstealth.model.scenario import FormationMethod
from paths import SHIPPED_SCENARIO

LAM = 0.299792458
# A small problem that runs in a fraction of a second: 10 UAVs in a 6 x 6 x 3 m box, 1 m apart.
SMALL = FormationSpec(uav_count=10, wavelength_m=LAM, box_m=(6.0, 6.0, 3.0), min_separation_m=1.0,
                      phase_bits=False, tolerance_m=LAM / 10)
SMALL_SECTORS = (Sector.from_deg(0, 20, 0, 1), Sector.from_deg(63, 67, 0, 1))
SHIPPED = str(SHIPPED_SCENARIO)  # absolute: the tests run from any directory


def small_result(**kw):
    args = dict(starts=3, iterations=80, rng=np.random.default_rng(1))
    args.update(kw)
    return synthesize(SMALL, SMALL_SECTORS, **args)


@pytest.fixture(scope="module")
def lbfgs_small():
    return small_result()


@pytest.fixture(scope="module")
def ga_small():
    return small_result(method=FormationMethod.GA, generations=40, population=16)


# ---- inputs --------------------------------------------------------------------------------------


@pytest.mark.parametrize("args, match", [
    ((0.5, 0.1, 0, 0), "az_max_rad"),
    ((0, 7.0, 0, 0), "at most 2 pi"),
    ((0, 1, 0.2, 0.1), "el_max_rad"),
    ((0, 1, 0, 2.0), r"\[-pi/2, pi/2\]"),
    ((0, float("nan"), 0, 0), "finite"),
    (("a", 1, 0, 0), "must be a number"),
])
def test_bad_sectors_raise(args, match):
    with pytest.raises(SynthesisError, match=match):
        Sector(*args)


@pytest.mark.parametrize("kw, match", [
    (dict(uav_count=0), "uav_count"),
    (dict(wavelength_m=-1.0), "wavelength_m"),
    (dict(box_m=(1.0, 2.0)), "box_m"),
    (dict(box_m=(1.0, -2.0, 1.0)), "box_m"),
    (dict(min_separation_m=-1.0), "min_separation_m"),
    (dict(tolerance_m=float("inf")), "tolerance_m"),
    (dict(wavelength_m="0.3"), "wavelength_m"),
    (dict(box_m=None), "box_m"),
])
def test_bad_specs_raise(kw, match):
    base = dict(uav_count=5, wavelength_m=LAM, box_m=(5.0, 5.0, 5.0), min_separation_m=1.0,
                phase_bits=False, tolerance_m=0.03)
    base.update(kw)
    with pytest.raises(SynthesisError, match=match):
        FormationSpec(**base)


@pytest.mark.parametrize("kw, match", [
    (dict(starts=0), "starts"),
    (dict(iterations=0), "iterations"),
    (dict(population=2, method=FormationMethod.GA), "population"),
    (dict(objective="median"), "objective"),
    (dict(warm_start=np.zeros((3, 3))), "warm_start"),
    (dict(warm_bits=np.full(10, 2)), "warm_bits"),
    (dict(rng=1), "rng"),
])
def test_bad_synthesis_arguments_raise(kw, match):
    args = dict(starts=1, iterations=5, rng=np.random.default_rng(0))
    args.update(kw)
    with pytest.raises(SynthesisError, match=match):
        synthesize(SMALL, SMALL_SECTORS, **args)
    with pytest.raises(SynthesisError, match="at least one"):
        synthesize(SMALL, (), starts=1, iterations=5, rng=np.random.default_rng(0))


def test_a_box_too_small_for_the_swarm_raises():
    spec = FormationSpec(31, LAM, (3.0, 3.0, 0.0), 3.0, False, 0.03)
    with pytest.raises(SynthesisError, match="cannot hold 31 UAVs"):
        synthesize(spec, SMALL_SECTORS, starts=1, iterations=5, rng=np.random.default_rng(0))


def test_spec_from_the_shipped_scenario():
    spec = FormationSpec.from_swarm(read_scenario(SHIPPED).swarm)
    # synthesized at the planning separation: 3 m plus the 0.2 m planning buffer
    assert (spec.uav_count, spec.box_m, spec.min_separation_m) == (31, (30.0, 30.0, 10.0), 3.2)
    assert spec.wavelength_m == pytest.approx(LAM)
    assert spec.tolerance_m == pytest.approx(LAM / 10)


# ---- sampling ------------------------------------------------------------------------------------


def test_sector_sampling_density_of_the_paper_case():
    """Documented: 0.067 deg azimuth step and 4 elevation rows over 0-1 deg at oversample 1.5."""
    sectors = (Sector.from_deg(0, 20, 0, 1), Sector.from_deg(63, 67, 0, 1))
    dirs, w, idx = fm.sector_samples(sectors, LAM, (30, 30, 10), 1.5)
    k2d = 4 * math.pi / LAM * math.hypot(30, 30)
    step_deg = math.degrees(math.pi / (1.5 * k2d))
    assert step_deg == pytest.approx(0.0675, abs=0.0005)
    assert int(np.sum(idx == 0)) == math.ceil(20 / step_deg) * 4 == 297 * 4
    assert int(np.sum(idx == 1)) == math.ceil(4 / step_deg) * 4 == 60 * 4
    el = np.degrees(np.arcsin(dirs[:, 2]))
    assert len(np.unique(np.round(el, 9))) == 4 and el.min() > 0 and el.max() < 1
    for i in range(2):
        assert w[idx == i].sum() == pytest.approx(1.0)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    np.testing.assert_array_equal(fm.sector_directions(sectors, LAM, (30, 30, 10), 1.5), dirs)


def test_a_zero_span_sector_is_one_cut():
    dirs, _w, _i = fm.sector_samples([Sector.from_deg(10, 10, 0, 0)], LAM, (30, 30, 10))
    assert dirs.shape == (1, 3)
    dirs, _w, _i = fm.sector_samples([Sector.from_deg(0, 20, 0, 0)], LAM, (30, 30, 10))
    assert np.allclose(dirs[:, 2], 0.0)


def test_azimuth_wraps_through_east():
    s = Sector.from_deg(350, 370, 0, 0)
    dirs, _w, _i = fm.sector_samples([s], LAM, (10, 10, 2))
    az = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0]))
    assert np.all((az > 349.9 - 360) & (az < 10.1))


# ---- evaluate ------------------------------------------------------------------------------------


def test_sector_bounds_of_many_formations_at_once_are_each_ones_own():
    """The batched ascent (the cost map's chunks) gives every formation exactly its own figures:
    mixed formations, a repeated one, zero spans in azimuth, elevation or both, no phase bits."""
    rng = np.random.default_rng(1)
    sectors = [Sector.from_deg(0, 20, 0, 1), Sector.from_deg(40, 44, 0, 1), Sector.from_deg(100, 100, 0, 5),
               Sector.from_deg(200, 230, 3, 3), Sector.from_deg(300, 300, 2, 2)]
    forms = [(fm.random_formation(SMALL, rng, 1.0), rng.integers(0, 2, size=10)) for _ in range(2)]
    forms.append((fm.random_formation(SMALL, rng, 0.5), None))
    items = [(b, bits, sectors[i:]) for i, (b, bits) in enumerate(forms)] + [(forms[0][0], forms[0][1], sectors)]
    for batch in (items, items[:1] + items[-1:]):  # mixed, and one formation twice (its own path)
        many = fm.sector_bounds_many(batch, LAM, SMALL.box_m)
        for got, (b, bits, secs) in zip(many, batch):
            one = fm.sector_bounds(b, LAM, bits, secs, SMALL.box_m)
            for name in ("peak_rel", "peak_az_rad", "peak_el_rad", "mean_rel"):
                assert np.array_equal(getattr(got, name), getattr(one, name)), name
            assert got.overall_mean_rel == one.overall_mean_rel
    assert fm.sector_bounds_many([], LAM, SMALL.box_m) == []


def test_search_formation_is_synthesize_without_its_figures():
    args = dict(starts=2, iterations=20)
    found = fm.search_formation(SMALL, SMALL_SECTORS, rng=np.random.default_rng(4), **args)
    res = synthesize(SMALL, SMALL_SECTORS, rng=np.random.default_rng(4), **args)
    assert np.array_equal(found.offsets_m, res.offsets_m) and np.array_equal(found.phase_bits, res.phase_bits)
    again = evaluate(SMALL, found.offsets_m, found.phase_bits, SMALL_SECTORS, oversample=2.0 * fm_evaluation.DEFAULT_OVERSAMPLE,
                     peak_budget=SynthesisRequest().peak_budget)
    assert again.per_sector_peak_rel_db == res.per_sector_peak_rel_db
    assert again.sector_mean_rel_db == res.sector_mean_rel_db


def test_evaluate_agrees_with_power_pattern():
    rng = np.random.default_rng(2)
    b = fm.random_formation(SMALL, rng, 1.0)
    bits = rng.integers(0, 2, size=10)
    res = evaluate(SMALL, b, bits, SMALL_SECTORS, oversample=3.0)
    # the grid follows the formation's own extent where it is smaller than the box (sector_bounds)
    dirs, w, idx = fm.sector_samples(SMALL_SECTORS, LAM, np.minimum(SMALL.box_m, np.ptp(b, axis=0)), 3.0)
    rel = scattering.power_pattern(b, dirs, LAM, bits) / 10
    # two sectors weighted by solid angle: 20 deg and 4 deg wide, same elevation span
    means = [float(w[idx == i] @ rel[idx == i]) for i in range(2)]
    want = (20 * means[0] + 4 * means[1]) / 24
    # the grid runs on float32 phases reduced to [-pi, pi] (evaluation._cos_sin): each term's
    # phase is off by about half a float32 spacing at pi (~1.2e-7 rad), |AF|^2 by ~2 n x that /
    # |AF|; the sector means here (|AF|^2/N ~ 1) stay within 2 n pi eps32 relatively
    tol_db = 10 / math.log(10) * 2 * 10 * math.pi * float(np.finfo(np.float32).eps)
    assert res.sector_mean_rel_db == pytest.approx(10 * math.log10(want), abs=tol_db)
    for i in range(2):
        assert res.per_sector_mean_rel_db[i] == pytest.approx(10 * math.log10(means[i]), abs=tol_db)
        # the peak is refined from the grid's best local maxima (tests/test_formation_bound.py): never below them
        assert res.per_sector_peak_rel_db[i] >= 10 * math.log10(rel[idx == i].max()) - tol_db
    assert res.min_separation_m == pytest.approx(float(scattering.min_separation_m(b)))
    peak = 10 * 10 ** (res.peak_rel_db / 10)
    assert res.sector_mean_S == pytest.approx(want * 10 / peak, rel=tol_db * math.log(10) / 10)
    # the found peak is real (it is |AF|^2 in the direction reported)
    r = scattering.directions(*res.peak_direction)
    assert scattering.power_pattern(b, r[None], LAM, bits)[0] == pytest.approx(peak, rel=1e-9)


def test_expected_and_required_tolerance_against_closed_form():
    rng = np.random.default_rng(4)
    b = fm.random_formation(SMALL, rng, 1.0)
    res = evaluate(SMALL, b, None, SMALL_SECTORS)
    rel = 10 ** (res.sector_mean_rel_db / 10)
    s_phi = 4 * math.pi / LAM * (LAM / 10) / math.sqrt(5)  # ball of radius lambda/10 -> LOS std a/sqrt5
    q = math.exp(-s_phi**2)
    assert res.expected_rel_db == pytest.approx(10 * math.log10(q * rel + 1 - q), abs=1e-9)
    if math.isinf(res.required_tolerance_m):
        assert rel > 10 ** (-0.1)
    else:
        s_req = 4 * math.pi / LAM * res.required_tolerance_m / math.sqrt(5)
        q_req = math.exp(-s_req**2)
        assert 10 * math.log10(q_req * rel + 1 - q_req) == pytest.approx(res.sector_mean_rel_db + 1.0, abs=1e-9)


def test_peak_search_matches_a_dense_grid():
    rng = np.random.default_rng(9)
    for _ in range(3):
        b = rng.uniform(-0.6, 0.6, size=(6, 3))
        bits = rng.integers(0, 2, size=6)
        peak, az, el = fm.peak_search(b, LAM, bits)
        a, e = fm_evaluation._hemisphere_grid(400_000)
        dense = scattering.power_pattern(b, scattering.directions(a, e), LAM, bits).max()
        assert peak >= dense * (1 - 1e-4)
        assert peak <= 36 + 1e-9


def test_evaluate_rejects_bad_shapes():
    with pytest.raises(SynthesisError, match="shape"):
        evaluate(SMALL, np.zeros((3, 3)), None, SMALL_SECTORS)
    with pytest.raises(SynthesisError, match="phase_bits"):
        evaluate(SMALL, np.zeros((10, 3)), np.full(10, 3), SMALL_SECTORS)


# ---- synthesis -----------------------------------------------------------------------------------


def assert_valid(spec, res):
    b = res.offsets_m
    assert b.shape == (spec.uav_count, 3)
    assert float(scattering.min_separation_m(b)) >= spec.min_separation_m
    assert res.min_separation_m >= spec.min_separation_m
    assert np.all(np.abs(b) <= spec.half_box_m + 1e-12)
    assert set(np.unique(res.phase_bits)) <= {0, 1}


@pytest.mark.parametrize("which", ["lbfgs_small", "ga_small"])
def test_both_methods_respect_the_constraints_and_beat_random(which, request):
    res = request.getfixturevalue(which)
    assert_valid(SMALL, res)
    rng = np.random.default_rng(123)
    random_db = [evaluate(SMALL, fm.random_formation(SMALL, rng, 1.0), None, SMALL_SECTORS).sector_mean_rel_db
                 for _ in range(10)]
    assert np.mean(random_db) > -1.5  # a random formation sits near 0 dB
    assert res.sector_mean_rel_db < min(random_db) - 3.0
    assert res.method == which.split("_")[0]
    assert res.evaluations > 0 and res.seconds > 0


def test_lbfgs_clearly_suppresses_the_small_case(lbfgs_small):
    assert lbfgs_small.sector_mean_rel_db < -10.0
    assert lbfgs_small.peak_rel_db < 10 * math.log10(10) - 0.5  # no zenith alignment asked for


def test_zenith_alignment_makes_the_peak_n_squared():
    res = small_result(zenith=True)
    assert_valid(SMALL, res)
    assert res.sector_mean_rel_db < -10.0
    # the maximum N^2 points straight up, so S = |AF|^2 / N^2 exactly
    assert res.peak_rel_db == pytest.approx(10 * math.log10(10), abs=1e-6)
    assert math.degrees(res.peak_direction[1]) == pytest.approx(90.0, abs=0.01)
    assert res.sector_mean_S == pytest.approx(res.sector_mean_rel / 10, rel=1e-6)
    # a sector near the zenith, or a box thinner than lambda/2, switches it off
    assert fm_synthesis._zenith_allowed(SMALL, SMALL_SECTORS)
    assert not fm_synthesis._zenith_allowed(SMALL, [Sector.from_deg(0, 30, 80, 85)])
    flat = FormationSpec(10, LAM, (6.0, 6.0, 0.1), 1.0, False, 0.03)
    assert not fm_synthesis._zenith_allowed(flat, SMALL_SECTORS)
    high = synthesize(SMALL, [Sector.from_deg(0, 30, 80, 85)], starts=1, iterations=20, zenith=True,
                      rng=np.random.default_rng(0))
    assert_valid(SMALL, high)
    assert high.sector_mean_rel_db < -3.0


def test_figures_come_from_evaluate(lbfgs_small):
    again = evaluate(SMALL, lbfgs_small.offsets_m, lbfgs_small.phase_bits, SMALL_SECTORS)
    for name in ("sector_mean_rel_db", "sector_mean_S", "peak_rel_db", "expected_rel_db", "min_separation_m"):
        assert getattr(again, name) == pytest.approx(getattr(lbfgs_small, name), rel=1e-9, abs=1e-9)


def test_same_seed_same_formation():
    a = small_result(starts=2, iterations=30)
    b = small_result(starts=2, iterations=30)
    np.testing.assert_array_equal(a.offsets_m, b.offsets_m)


def test_warm_start_is_never_worse_than_its_start(lbfgs_small):
    for shift_deg in (1.0, 4.0):
        moved = tuple(Sector(s.az_min_rad + math.radians(shift_deg), s.az_max_rad + math.radians(shift_deg),
                             s.el_min_rad, s.el_max_rad) for s in SMALL_SECTORS)
        start = evaluate(SMALL, lbfgs_small.offsets_m, lbfgs_small.phase_bits, moved)
        for iterations in (1, 5, 30):
            res = synthesize(SMALL, moved, starts=1, iterations=iterations, rng=np.random.default_rng(0),
                             warm_start=lbfgs_small.offsets_m, warm_bits=lbfgs_small.phase_bits)
            assert_valid(SMALL, res)
            assert res.sector_mean_rel_db <= start.sector_mean_rel_db + 1e-4


def test_warm_start_that_violates_the_separation_is_repaired():
    start = np.zeros((10, 3))
    start[:, 0] = np.linspace(-2.5, 2.5, 10)  # 0.56 m apart, inside the box
    res = synthesize(SMALL, SMALL_SECTORS, starts=1, iterations=10, rng=np.random.default_rng(0), warm_start=start)
    assert_valid(SMALL, res)


def test_phase_bits_are_optimized_when_enabled():
    spec = FormationSpec(10, LAM, (6.0, 6.0, 3.0), 1.0, True, LAM / 10)
    res = synthesize(spec, SMALL_SECTORS, starts=2, iterations=60, rng=np.random.default_rng(3))
    assert_valid(spec, res)
    assert res.sector_mean_rel_db < -8.0
    ga = synthesize(spec, SMALL_SECTORS, method=FormationMethod.GA, generations=20, population=12,
                    rng=np.random.default_rng(3))
    assert_valid(spec, ga)


def test_peak_objective_lowers_the_worst_sample():
    mean = small_result(starts=2, iterations=60, zenith=False)
    peak = small_result(starts=2, iterations=60, zenith=False, objective="peak")
    assert_valid(SMALL, peak)
    assert max(peak.per_sector_peak_rel_db) < max(mean.per_sector_peak_rel_db) + 1.0


@given(st.floats(0, 340), st.floats(1, 20), st.floats(0, 10), st.integers(0, 1000))
@settings(max_examples=8, deadline=None)
def test_any_sector_gives_a_valid_formation(az0, width, el, seed):
    sector = Sector.from_deg(az0, az0 + width, 0, el)
    res = synthesize(SMALL, [sector], starts=1, iterations=15, rng=np.random.default_rng(seed))
    assert_valid(SMALL, res)


def test_repair_separation_and_align_zenith():
    rng = np.random.default_rng(8)
    b = rng.uniform(-0.5, 0.5, size=(10, 3))
    fixed = fm.repair_separation(b, SMALL)
    assert float(scattering.min_separation_m(fixed)) >= 1.0
    aligned = fm.align_zenith(fm.random_formation(SMALL, rng), np.zeros(10), LAM, SMALL.box_m)
    zen = scattering.power_pattern(aligned, np.array([[0.0, 0.0, 1.0]]), LAM)[0]
    assert zen == pytest.approx(100.0, rel=1e-9)
    bits = rng.integers(0, 2, size=10)
    orig = fm.random_formation(SMALL, rng)
    aligned = fm.align_zenith(orig, bits, LAM, SMALL.box_m)
    assert np.all(np.abs(aligned[:, 2] - orig[:, 2]) <= LAM / 4 + 1e-12)
    assert scattering.power_pattern(aligned, np.array([[0.0, 0.0, 1.0]]), LAM, bits)[0] == pytest.approx(100.0)
    frozen = fm.repair_separation(aligned + [0, 0, 0], SMALL, frozen_z=True)
    np.testing.assert_array_equal(frozen[:, 2], aligned[:, 2])


def test_synthesize_is_process_pool_friendly(lbfgs_small):
    again = pickle.loads(pickle.dumps(lbfgs_small))
    np.testing.assert_array_equal(again.offsets_m, lbfgs_small.offsets_m)
    assert pickle.loads(pickle.dumps(synthesize)) is synthesize
    assert pickle.loads(pickle.dumps((SMALL, SMALL_SECTORS))) == (SMALL, SMALL_SECTORS)
    json.dumps(lbfgs_small.to_dict())


# ---- CLI -----------------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_writes_json_and_png(tmp_path, capsys):
    out = tmp_path / "f"
    rc = cli_main(["formation", SHIPPED, "--sector", "0:20", "--sector", "63:67:0:1", "--starts", "1",
                   "--iterations", "20", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "formation.json").read_text())
    assert doc["format"] == "mavstealth-formation" and doc["version"] == 1
    b = np.array(doc["result"]["offsets_m"])
    assert b.shape == (31, 3) and float(scattering.min_separation_m(b)) >= 3.0
    assert doc["sectors_deg"][0] == {"az_min": 0.0, "az_max": 20.0, "el_min": 0.0, "el_max": 1.0}
    assert (out / "pattern.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "sector mean" in capsys.readouterr().out


@pytest.mark.parametrize("text, match", [
    ("20:10", "AZMAX"),
    ("1:2:3", "AZMIN:AZMAX"),
    ("a:b", "AZMIN:AZMAX"),
    ("0:20:0:95", r"\[-90, 90\]"),
    ("0:20:5:1", "ELMAX"),
    ("0:400", "at most 360"),
])
def test_cli_rejects_bad_sectors(text, match, capsys):
    from mavstealth.cli.commands.formation import parse_sector

    with pytest.raises(ScenarioError, match=match):
        parse_sector(text)
    assert cli_main(["formation", SHIPPED, "--sector", text]) == 2
    assert "--sector" in capsys.readouterr().err
