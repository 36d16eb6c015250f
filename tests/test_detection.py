"""Detection models against exact references (scipy's ncx2, numerical integration)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from mavstealth.physics import detection as d
from mavstealth.model.scenario import AlbersheimLowSnr, DetectionModel, Radar

RADAR = Radar("R", 0.0, 0.0, 10.0, 24470.0, 34.0, 10e6, 290.0, 3.0, 6.0, 1e-6, 1)
WAVELENGTH_M = 299_792_458.0 / 1e9


def exact_snr_db(pd, pfa, pulses=1):
    return brentq(lambda x: float(d.pd_marcum(10 ** (x / 10), pfa, pulses)) - pd, -20, 40, xtol=1e-10)


# docs/design.md section 3: SNR dB -> (Albersheim Pd, exact Pd), Pfa = 1e-6, N = 1.
DESIGN_TABLE = [
    (0, 0.0232, 0.00012),
    (5, 0.0439, 0.0046),
    (8, 0.107, 0.056),
    (10, 0.269, 0.248),
    (12, 0.686, 0.679),
    (13, 0.884, 0.874),
    (15, 0.9963, 0.9972),
]


@pytest.mark.parametrize("snr_db, pd_alb, pd_exact", DESIGN_TABLE)
def test_design_figures(snr_db, pd_alb, pd_exact):
    snr = 10 ** (snr_db / 10)
    assert float(d.pd_albersheim_raw(snr, 1e-6)) == pytest.approx(pd_alb, rel=0.01, abs=5e-5)
    assert float(d.pd_marcum(snr, 1e-6)) == pytest.approx(pd_exact, rel=0.01, abs=5e-6)


def marcum_q1_series(a, b, terms=400):
    """Marcum's Q1 from its Bessel series (independent of scipy's ncx2)."""
    from scipy.special import ive

    x = a * b
    scale = math.exp(-((a - b) ** 2) / 2)  # exp(-(a^2+b^2)/2) I_k(ab) = ive(k, ab) * scale
    if a < b:
        return scale * sum((a / b) ** k * ive(k, x) for k in range(terms))
    return 1.0 - scale * sum((b / a) ** k * ive(k, x) for k in range(1, terms))


@pytest.mark.parametrize("snr", [0.01, 0.5, 2.0, 5.0, 10.0, 30.0, 100.0])
def test_marcum_is_q1_at_n1(snr):
    a, b = math.sqrt(2 * snr), math.sqrt(-2 * math.log(1e-6))
    assert float(d.pd_marcum(snr, 1e-6)) == pytest.approx(marcum_q1_series(a, b), rel=1e-7, abs=1e-12)


@pytest.mark.parametrize("pfa", [1e-7, 1e-6, 1e-5, 1e-4])
@pytest.mark.parametrize("pd", [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
def test_albersheim_within_0p2_db_of_exact(pd, pfa):
    """Albersheim's claimed 0.2 dB holds for Pd >= 0.3 at N = 1 (see the next test below that)."""
    assert abs(float(d.albersheim_snr_db(pd, pfa)) - exact_snr_db(pd, pfa)) < 0.2


def test_albersheim_low_pd_error_is_documented():
    # Measured: at Pd = 0.1 the approximation is 0.9 dB optimistic (Pfa 1e-6) and 4.1 dB at
    # Pfa 1e-3; README "Physics notes" says so. The test pins the size of the slip.
    err = float(d.albersheim_snr_db(0.1, 1e-6)) - exact_snr_db(0.1, 1e-6)
    assert -1.0 < err < -0.8


@pytest.mark.parametrize("pulses", [1, 4, 16, 100])
@pytest.mark.parametrize("pd", [0.1, 0.5, 0.9])
def test_albersheim_inverse_round_trips(pd, pulses):
    snr = 10 ** (float(d.albersheim_snr_db(pd, 1e-6, pulses)) / 10)
    assert float(d.pd_albersheim_raw(snr, 1e-6, pulses)) == pytest.approx(pd, rel=1e-9)


def test_albersheim_floor_and_handover():
    floor = d.albersheim_floor(1e-6)
    assert floor == pytest.approx(0.0173, abs=1e-4)
    tiny = 1e-9
    assert float(d.pd_albersheim_raw(tiny, 1e-6)) == pytest.approx(floor, rel=1e-3)
    # Default hand-over: no Pd without a target.
    assert float(d.pd_albersheim(tiny, 1e-6)) < 1e-5
    assert float(d.pd_albersheim(tiny, 1e-6, low_snr=AlbersheimLowSnr.RAW)) == pytest.approx(floor, rel=1e-3)
    snrs = 10 ** (np.linspace(-10, 20, 301) / 10)
    assert np.all(np.diff(d.pd_albersheim(snrs, 1e-6)) >= 0)


def test_validity_flag():
    assert bool(d.albersheim_valid(0.5, 1e-6, 1))
    assert not bool(d.albersheim_valid(0.05, 1e-6, 1))
    assert not bool(d.albersheim_valid(0.5, 1e-2, 1))
    assert not bool(d.albersheim_valid(0.5, 1e-6, 9000))
    np.testing.assert_array_equal(d.albersheim_valid(np.array([0.1, 0.9, 0.95]), 1e-6), [True, True, False])


@pytest.mark.parametrize("pulses", [1, 2, 5])
@pytest.mark.parametrize("snr", [0.3, 3.0, 30.0])
def test_swerling1_matches_integral_over_rayleigh_rcs(snr, pulses):
    # Swerling 1: exponential RCS, constant over the N pulses: average the exact Marcum Pd.
    ref = quad(lambda x: float(d.pd_marcum(snr * x, 1e-6, pulses)) * math.exp(-x), 0, np.inf, limit=200)[0]
    assert float(d.pd_swerling1(snr, 1e-6, pulses)) == pytest.approx(ref, rel=1e-6, abs=1e-9)


def test_integration_helps():
    snr = 10 ** (5 / 10)
    assert d.pd_marcum(snr, 1e-6, 10) > d.pd_marcum(snr, 1e-6, 1)


def test_radar_equation_by_hand():
    gain = 10 ** 3.4
    expected = (24470.0 * gain**2 * WAVELENGTH_M**2 * 1.55) / (
        (4 * math.pi) ** 3 * 1.380649e-23 * 290.0 * 10e6 * 10 ** 0.3 * 10 ** 0.6 * 40e3**4
    )
    assert float(d.snr(RADAR, WAVELENGTH_M, 40e3, 1.55)) == pytest.approx(expected, rel=1e-12)
    # Vectorized over ranges and RCS; R^-4 law.
    s = d.snr(RADAR, WAVELENGTH_M, np.array([[10e3], [20e3]]), np.array([1.0, 2.0]))
    assert s.shape == (2, 2)
    assert s[0, 0] / s[1, 0] == pytest.approx(16.0)
    assert s[0, 1] / s[0, 0] == pytest.approx(2.0)


def test_shipped_radar_power_rule():
    # The shipped scenario's radars see the incoherent 31-UAV swarm with Pd = 0.5 at ~40 km.
    r = d.range_for_pd(RADAR, WAVELENGTH_M, 31 * 0.05, 0.5)
    assert r == pytest.approx(40e3, rel=1e-3)


def test_combine():
    assert float(d.combine([0.5, 0.5])) == pytest.approx(0.75)
    p = np.array([[0.1, 0.0], [0.2, 1.0]])
    np.testing.assert_allclose(d.combine(p, axis=0), [1 - 0.9 * 0.8, 1.0], atol=1e-12)
    assert float(d.combine([0.0, 0.0, 0.0])) == 0.0


def test_pd_model_dispatch_and_inputs_unchanged():
    snr = np.array([1.0, 10.0, 30.0])
    before = snr.copy()
    for model in DetectionModel:
        out = d.pd_model(snr, 1e-6, 1, model)
        assert out.shape == snr.shape and np.all((out >= 0) & (out <= 1))
    np.testing.assert_array_equal(snr, before)
