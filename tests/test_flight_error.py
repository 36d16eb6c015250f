"""The Pd under the measured flight error (issue 21 part 6): the Monte Carlo's error model, its
kernel against the closed form of the expected RCS, and its path figures on a planned case.

The sim flying the same error (``sim.core.disturbance.SensorConfig``) is checked against the
Monte Carlo by ``tests/bench/bench_flight_error.py`` (two 40-90 s flights of the shipped plan).
"""

import math

import numpy as np
import pytest
from scipy import stats

from mavstealth.physics import flight_error as fe
from mavstealth.planning.planner import plan_scenario
from test_planner import FAST, small_scenario


def test_the_model_gives_the_measured_pairwise_p95():
    """Two UAVs' independent Gaussian errors of the model's per-axis std: the length of their
    difference has the stated p95 (Maxwell: sqrt of chi2 with 3 degrees of freedom)."""
    assert fe.MAXWELL_P95 == pytest.approx(math.sqrt(stats.chi2.ppf(0.95, 3)), rel=1e-15)
    model = fe.FlightErrorModel(pair_p95_m=0.020)
    rng = np.random.default_rng(3)
    a, b = (rng.normal(0.0, model.axis_std_m, size=(400_000, 3)) for _ in range(2))
    p95 = np.percentile(np.linalg.norm(a - b, axis=1), 95)
    assert p95 == pytest.approx(0.020, rel=0.01)  # 400k samples: the p95's standard error ~0.2 %
    with pytest.raises(ValueError, match="correlation_s = 0: must be a finite number > 0"):
        fe.FlightErrorModel(correlation_s=0)


def test_the_kernel_averages_to_the_expected_rcs():
    """Over Gaussian errors of LOS std s, E|AF|^2/N = q |AF_0|^2/N + (1 - q), q = exp(-(4 pi s / lambda)^2)."""
    rng = np.random.default_rng(5)
    n, lam = 16, 0.3
    offsets = rng.uniform(-5, 5, size=(n, 3))
    bits = rng.integers(0, 2, size=n)
    d = np.array([0.6, 0.8, 0.0])
    sigma = 0.01
    rel0 = abs(np.sum((1 - 2 * bits) * np.exp(1j * 4 * np.pi / lam * offsets @ d))) ** 2 / n
    errs = rng.normal(0.0, sigma, size=(200_000, n, 3))
    rel = fe.relative_power(offsets, bits, d, errs, lam)
    q = math.exp(-(4 * math.pi * sigma / lam) ** 2)
    mean = q * rel0 + (1 - q)
    # the sample mean of an (about) exponential variable of mean `mean`: standard error mean / sqrt(200k)
    assert rel.mean() == pytest.approx(mean, rel=5 / math.sqrt(200_000))  # 5 standard errors
    assert fe.relative_power(offsets, bits, d, np.zeros((1, n, 3)), lam)[0] == pytest.approx(rel0, rel=1e-12)


@pytest.fixture(scope="module")
def planned():
    s, _ = small_scenario()
    return s, plan_scenario(s, settings=FAST).stealth


def test_no_error_gives_the_plans_ideal_figure(planned):
    s, plan = planned
    r = fe.path_pd_under_error(s, plan.cells, fe.FlightErrorModel(pair_p95_m=0.0, encoding=False),
                               rng=np.random.default_rng(0), draws=4)
    assert r.path_max_median == pytest.approx(r.path_max_no_error, rel=1e-9)
    assert r.cumulative_median == pytest.approx(r.cumulative_no_error, rel=1e-9)
    # the worst direction on the 64 x 5 grid: at most the plan's bound over the sector, and near it
    ideal = max(c.pd_stealth for c in plan.cells if not c.fallback)
    assert r.path_max_no_error <= ideal * (1 + 1e-6)
    assert r.path_max_no_error >= 0.5 * ideal


def test_the_flight_error_raises_the_path_max_above_the_expected_rcs(planned):
    """The max over ~100 scans of a fluctuating RCS exceeds the Pd of its mean, and the cumulative
    over the scans exceeds any single one; seeded: the same figures twice."""
    s, plan = planned
    model = fe.FlightErrorModel()
    a, b = (fe.path_pd_under_error(s, plan.cells, model, rng=np.random.default_rng(7)) for _ in range(2))
    assert a.to_dict() == b.to_dict()
    assert a.scans == sum(max(1, round(t / fe.DEFAULT_SCAN_S)) for t in fe.dwell_s(
        np.array([c.center_m for c in plan.cells]), s.swarm.cruise_speed_m_s))
    assert a.path_max_p95 >= a.path_max_median >= a.path_max_no_error * 0.99
    assert a.path_max_median >= a.path_max_expected_rcs
    assert a.cumulative_median >= a.path_max_median
    # on the cells a radar sees short of saturation (Pd 1 whatever the error), strictly
    cells = [c for c in plan.cells if 0 < c.pd_stealth_expected < 0.5]
    assert len(cells) >= 2
    r = fe.path_pd_under_error(s, cells, model, rng=np.random.default_rng(7))
    assert r.path_max_median > 1.5 * r.path_max_expected_rcs
    assert "path max median" in a.text() and "20 mm" in a.text()
