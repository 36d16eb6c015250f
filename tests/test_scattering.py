"""Swarm scattering (eq. 1-5) and the positioning-error model (docs/design.md section 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.physics import scattering

LAM = 0.299792458  # 1 GHz
K2 = 4 * math.pi / LAM  # two-way wavenumber


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit vectors over the whole sphere (an independent sampler)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def random_dirs(rng, m=500):
    v = rng.normal(size=(m, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_directions_are_enu_unit_vectors():
    table = [  # az deg, el deg, expected vector
        (0, 0, (1, 0, 0)),
        (90, 0, (0, 1, 0)),
        (180, 0, (-1, 0, 0)),
        (0, 90, (0, 0, 1)),
        (45, 30, (math.cos(math.radians(30)) / math.sqrt(2), math.cos(math.radians(30)) / math.sqrt(2), 0.5)),
    ]
    for az, el, want in table:
        got = scattering.directions(math.radians(az), math.radians(el))
        np.testing.assert_allclose(got, want, atol=1e-12)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_single_uav_has_its_own_rcs_everywhere(seed):
    rng = np.random.default_rng(seed)
    offset = rng.uniform(-50, 50, size=(1, 3))
    bits = rng.integers(0, 2, size=1)
    rcs = scattering.swarm_rcs_m2(offset, random_dirs(rng), LAM, 0.05, bits)
    np.testing.assert_allclose(rcs, 0.05, rtol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 7, 31])
def test_colocated_in_phase_uavs_give_n_squared(n):
    rng = np.random.default_rng(n)
    dirs = random_dirs(rng)
    offsets = np.tile(rng.uniform(-5, 5, size=3), (n, 1))
    rcs = scattering.swarm_rcs_m2(offsets, dirs, LAM, 0.05)
    np.testing.assert_allclose(rcs, n * n * 0.05, rtol=1e-12)
    # and with all phase bits set (a common phase of pi) nothing changes
    np.testing.assert_allclose(scattering.power_pattern(offsets, dirs, LAM, np.ones(n)), n * n, rtol=1e-12)


@pytest.mark.parametrize("az_deg, el_deg", [(0, 0), (18, 0), (65, 0.5), (200, 30), (10, 89)])
def test_quarter_wavelength_los_offset_nulls_that_direction(az_deg, el_deg):
    r = scattering.directions(math.radians(az_deg), math.radians(el_deg))
    offsets = np.array([[1.0, -2.0, 0.5], [1.0, -2.0, 0.5] + LAM / 4 * r])  # two-way phase pi
    assert scattering.power_pattern(offsets, r[None, :], LAM)[0] == pytest.approx(0.0, abs=1e-20)
    # the same pair with opposite phase bits is in phase again: 4 = N^2
    assert scattering.power_pattern(offsets, r[None, :], LAM, [0, 1])[0] == pytest.approx(4.0, rel=1e-12)
    # a lambda/2 offset is a full two-way turn: in phase
    offsets[1] = offsets[0] + LAM / 2 * r
    assert scattering.power_pattern(offsets, r[None, :], LAM)[0] == pytest.approx(4.0, rel=1e-12)


def test_array_factor_matches_an_explicit_sum():
    rng = np.random.default_rng(3)
    offsets = rng.uniform(-15, 15, size=(9, 3))
    bits = rng.integers(0, 2, size=9)
    dirs = random_dirs(rng, 40)
    want = np.array([sum(np.exp(1j * math.pi * c) * np.exp(1j * K2 * (b @ r)) for b, c in zip(offsets, bits))
                     for r in dirs])
    np.testing.assert_allclose(scattering.array_factor(offsets, dirs, LAM, bits), want, rtol=1e-10, atol=1e-10)
    # a batch of formations gives the same rows
    batch = np.stack([offsets, offsets[::-1]])
    af = scattering.array_factor(batch, dirs, LAM, np.stack([bits, bits[::-1]]))
    np.testing.assert_allclose(af[0], want, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(af[1], want, rtol=1e-10, atol=1e-10)


def test_sphere_mean_of_a_random_sparse_formation_is_close_to_n():
    """Mean over the sphere: N + sum_{n != m} sinc(2k d_nm), exactly; about N when sparse."""
    rng = np.random.default_rng(7)
    n = 10
    offsets = rng.uniform(-3, 3, size=(n, 3))
    dirs = fibonacci_sphere(300_000)
    mean = scattering.power_pattern(offsets, dirs, LAM).mean()
    d = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    x = K2 * d[~np.eye(n, dtype=bool)]
    exact = n + float(np.sum(np.sin(x) / x))
    assert mean == pytest.approx(exact, rel=0.01)
    assert exact == pytest.approx(n, rel=0.03)
    # normalizations: relative to incoherent is |AF|^2 / N, the paper's S divides by the peak
    assert scattering.relative_to_incoherent(mean, n) == pytest.approx(mean / n)
    assert scattering.normalized_pattern(mean, n * n) == pytest.approx(mean / n**2)


def test_min_separation():
    offsets = np.array([[0, 0, 0], [3, 0, 0], [0, 4, 0], [3, 4, 12]], dtype=float)
    assert scattering.min_separation_m(offsets) == pytest.approx(3.0)
    assert np.allclose(scattering.min_separation_m(np.stack([offsets, 2 * offsets])), [3.0, 6.0])


# ---- positioning error --------------------------------------------------------------------------


def test_ball_tolerance_gives_los_std_a_over_sqrt5_monte_carlo():
    rng = np.random.default_rng(11)
    a = 0.03
    v = rng.normal(size=(400_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pts = v * a * rng.random(400_000)[:, None] ** (1 / 3)  # uniform in the ball
    assert pts[:, 0].std() == pytest.approx(float(scattering.los_std_from_tolerance(a)), rel=0.01)
    assert float(scattering.tolerance_from_los_std(scattering.los_std_from_tolerance(a))) == pytest.approx(a)


@pytest.mark.parametrize("rel_ideal", [0.0, 0.01, 0.1, 1.0, 5.0])
def test_expected_power_limits(rel_ideal):
    n = 31
    ideal = rel_ideal * n
    assert scattering.expected_power(ideal, n, 0.0, LAM) == pytest.approx(ideal, abs=1e-12)
    assert scattering.expected_power(ideal, n, 10.0, LAM) == pytest.approx(n, rel=1e-12)  # incoherent
    # monotone towards N between the limits
    s = np.linspace(0, 0.05, 30)
    e = scattering.expected_power(ideal, n, s, LAM)
    assert np.all(np.diff(e) * np.sign(n - ideal) >= -1e-12)


def test_expected_power_figures_of_design_md():
    """A perfect null under a lambda/10 ball caps at -5.7 dB; 30 mm per axis near -1 dB; 4 mm keeps -15 dB."""
    table = [  # LOS std (m), expected |AF|^2/N of a perfect null (dB), tolerance dB
        (float(scattering.los_std_from_tolerance(LAM / 10)), -5.7, 0.05),
        (0.030, -1.0, 0.1),
        (LAM / 70, -15.0, 0.1),
    ]
    for los, want_db, tol in table:
        rel = scattering.expected_power(0.0, 31, los, LAM) / 31
        assert 10 * math.log10(rel) == pytest.approx(want_db, abs=tol)


def test_expected_power_against_monte_carlo():
    """Gaussian LOS errors of std s: the mean of |AF|^2 over trials matches the closed form."""
    rng = np.random.default_rng(5)
    n = 31
    offsets = rng.uniform(-10, 10, size=(n, 3))
    r = scattering.directions(0.3, 0.01)
    s = 0.012
    trials = 20_000
    err = rng.normal(scale=s, size=(trials, n, 1)) * r  # errors along the line of sight
    power = scattering.power_pattern(offsets[None] + err, r[None, :], LAM)[:, 0]
    ideal = scattering.power_pattern(offsets, r[None, :], LAM)[0]
    want = scattering.expected_power(ideal, n, s, LAM)
    assert power.mean() == pytest.approx(want, rel=0.03)


@pytest.mark.parametrize("rel_db", [-20.0, -12.0, -6.0, -2.0])
def test_los_std_for_loss_round_trips(rel_db):
    rel = 10 ** (rel_db / 10)
    s = float(scattering.los_std_for_loss(rel, LAM, 1.0))
    got = scattering.expected_power(rel * 31, 31, s, LAM) / 31
    assert 10 * math.log10(got) == pytest.approx(rel_db + 1.0, abs=1e-9)


def test_los_std_for_loss_is_infinite_near_incoherent():
    assert math.isinf(float(scattering.los_std_for_loss(10 ** (-0.5 / 10), LAM, 1.0)))
