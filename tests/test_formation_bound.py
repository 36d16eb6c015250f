"""Every reported RCS figure is a bound over the sector, not the optimizer's samples (issue 11, item 3).

The reference is a brute-force grid of 0.005 deg over each sector box, edges included: a
reported peak (``formation.sector_bounds``, ``formation.evaluate``, the cell cost of
``cell_figures.sector_figures`` and the plan's cells) is never more than 0.1 dB under it. The hard
case is a formation synthesized on coarse samples: its nulls sit on them, its lobes between.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavstealth.physics import formation as fm
from mavstealth.physics.formation import evaluation as fm_evaluation
from mavstealth.physics import scattering
from mavstealth.physics.formation import FormationSpec, Sector, SynthesisRequest
from mavstealth.physics import cell_figures
from mavstealth.planning import cost_map
from mavstealth.planning.cost_map import CellStatus, SynthesisSettings

BRUTE_STEP_DEG = 0.005
MARGIN_DB = 0.1
LAM_1GHZ = 0.299792458


def brute_peak_rel(offsets_m, phase_bits, wavelength_m, sector: Sector) -> float:
    """max |AF|^2 / N on a 0.005 deg grid over the closed sector box."""
    step = math.radians(BRUTE_STEP_DEG)
    az = np.linspace(sector.az_min_rad, sector.az_max_rad,
                     max(1, math.ceil((sector.az_max_rad - sector.az_min_rad) / step)) + 1)
    el = np.linspace(sector.el_min_rad, sector.el_max_rad,
                     max(1, math.ceil((sector.el_max_rad - sector.el_min_rad) / step)) + 1)
    azg, elg = np.meshgrid(az, el, indexing="ij")
    dirs = scattering.directions(azg, elg).reshape(-1, 3)
    best = max(float(scattering.power_pattern(offsets_m, dirs[i:i + 20000], wavelength_m, phase_bits).max())
               for i in range(0, dirs.shape[0], 20000))
    return best / np.asarray(offsets_m).shape[0]


def under_db(reported_rel: float, brute_rel: float) -> float:
    """How far the reported figure lies under the brute-force one, dB (negative: above)."""
    return 10 * math.log10(brute_rel / reported_rel)


# (name, spec, sectors): grazing spans like a cell's (a few deg in azimuth, hundredths of a degree
# in elevation under the horizon), the paper's Fig. 5 sectors, and a 3 GHz swarm (3x finer lobes).
SHIPPED_SPEC = FormationSpec(uav_count=31, wavelength_m=LAM_1GHZ, box_m=(30.0, 30.0, 10.0), min_separation_m=3.2,
                             phase_bits=False, tolerance_m=LAM_1GHZ / 10)
CASES = [
    ("cell spans 1 GHz", SHIPPED_SPEC, (Sector.from_deg(40, 47, -0.35, -0.28), Sector.from_deg(200, 203.5, -0.2, -0.17))),
    ("fig5 sectors", SHIPPED_SPEC, (Sector.from_deg(0, 20, 0, 1), Sector.from_deg(63, 67, 0, 1))),
    ("cell spans 3 GHz", FormationSpec(uav_count=16, wavelength_m=LAM_1GHZ / 3, box_m=(20.0, 20.0, 6.0),
                                       min_separation_m=2.0, phase_bits=True, tolerance_m=LAM_1GHZ / 30),
     (Sector.from_deg(120, 124, -0.3, -0.25), Sector.from_deg(300, 302, -0.12, -0.1))),
    # a wide elevation span: the long lobes of a flat formation (formations() adds one)
    ("wide elevation 1 GHz", SHIPPED_SPEC, (Sector.from_deg(261, 266, 0.0, 7.5),)),
]


def formations(spec, sectors, seed):
    """Synthesized on the cost map's own samples (oversample 1) and at the default, plus a random
    one and a flat one (its grid in elevation is the coarsest: sector_bounds' EXTENT_FLOOR)."""
    rng = np.random.default_rng(seed)
    out = []
    for oversample in (SynthesisSettings().oversample, fm_evaluation.DEFAULT_OVERSAMPLE):
        req = SynthesisRequest(starts=1, iterations=60, objective=fm.Objective.PEAK, oversample=oversample, peak_budget=64)
        res = fm.synthesize(spec, sectors, req, rng=rng)
        out.append((res.offsets_m, res.phase_bits))
    out.append((fm.random_formation(spec, rng, 0.5), np.zeros(spec.uav_count, dtype=np.int8)))
    flat = fm.random_formation(spec, rng, 1.0)
    flat[:, 2] = 0.0
    out.append((flat, np.zeros(spec.uav_count, dtype=np.int8)))
    return out


@pytest.fixture(scope="module", params=range(len(CASES)), ids=[c[0] for c in CASES])
def case(request):
    name, spec, sectors = CASES[request.param]
    forms = formations(spec, sectors, request.param)
    brute = [[brute_peak_rel(b, bits, spec.wavelength_m, s) for s in sectors] for b, bits in forms]
    return spec, sectors, forms, brute


@pytest.mark.slow
def test_sector_bounds_are_never_under_the_brute_force_grid(case):
    spec, sectors, forms, brute = case
    for (b, bits), want in zip(forms, brute):
        got = fm.sector_bounds(b, spec.wavelength_m, bits, sectors, spec.box_m)
        for k, s in enumerate(sectors):
            assert under_db(got.peak_rel[k], want[k]) <= MARGIN_DB
            # the bound is a value of the pattern at a direction inside the closed box
            az, el = got.peak_az_rad[k], got.peak_el_rad[k]
            assert s.az_min_rad - 1e-12 <= az <= s.az_max_rad + 1e-12
            assert s.el_min_rad - 1e-12 <= el <= s.el_max_rad + 1e-12
            p = scattering.power_pattern(b, scattering.directions(az, el)[None], spec.wavelength_m, bits)[0]
            assert p / spec.uav_count == pytest.approx(got.peak_rel[k], rel=1e-9)


def test_the_optimizers_own_samples_were_not_a_bound(case):
    """Why the refinement exists: on the samples alone the synthesized formations look better."""
    spec, sectors, forms, brute = case
    worst = 0.0
    for (b, bits), want in zip(forms[:1], brute[:1]):
        dirs, _w, idx = fm.sector_samples(sectors, spec.wavelength_m, spec.box_m, SynthesisSettings().oversample)
        rel = scattering.power_pattern(b, dirs, spec.wavelength_m, bits) / spec.uav_count
        worst = max(worst, max(under_db(rel[idx == k].max(), want[k]) for k in range(len(sectors))))
    assert worst > MARGIN_DB


def test_evaluate_and_the_cell_cost_report_the_bound(case):
    spec, sectors, forms, brute = case
    for (b, bits), want in zip(forms, brute):
        res = fm.evaluate(spec, b, bits, sectors)
        peak_db, _mean, _overall, _exp, _req = cell_figures.sector_figures(spec, b, bits, sectors)
        for k in range(len(sectors)):
            assert under_db(10 ** (res.per_sector_peak_rel_db[k] / 10), want[k]) <= MARGIN_DB
            assert under_db(10 ** (peak_db[k] / 10), want[k]) <= MARGIN_DB
        # the peak over the sphere is at least every sector's
        assert res.peak_rel_db >= max(res.per_sector_peak_rel_db) - 1e-9


@pytest.mark.slow
def test_the_planned_cells_report_the_bound():
    """End to end: the cell map's worst direction per radar on a small planned scenario."""
    from test_planner import FAST, small_scenario
    from mavstealth.planning.planner import plan_scenario

    s, _ = small_scenario()
    o = plan_scenario(s, settings=FAST)
    cm, th = o.cell_map, o.threat
    lam = s.swarm.wavelength_m
    synthesized = np.isin(cm.status, (CellStatus.SYNTHESIZED, CellStatus.REUSED))
    path = o.searches["stealth"].flown_path
    checked = 0
    for c in path[synthesized[path]]:
        for r in np.flatnonzero(th.visible[c]):
            s_cr = cost_map.sector_of(th, int(c), int(r))
            if not np.isfinite(cm.peak_rel_db[c, r]) or s_cr.el_max_rad - s_cr.el_min_rad > math.radians(0.5):
                continue  # the brute-force grid of a close radar's wide span takes too long for a unit test
            want = brute_peak_rel(cm.offsets_m[c], cm.phase_bits[c], lam, cost_map.sector_of(th, int(c), int(r)))
            assert under_db(10 ** (cm.peak_rel_db[c, r] / 10), want) <= MARGIN_DB, (int(c), int(r))
            checked += 1
    assert checked >= 4
