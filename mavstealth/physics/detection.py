"""Radar equation and detection probability (the paper's eq. 6-12, corrected).

All functions broadcast over numpy arrays and never modify their inputs.

Models
------
* ``marcum`` (default): exact non-fluctuating target (Swerling 0) with ``N`` pulses integrated
  non-coherently, ``Pd = Q_N(sqrt(2 N SNR), sqrt(2 T))`` where the threshold ``T`` solves
  ``Pfa = P[chi2_{2N} > 2T]``. For ``N = 1`` this is Marcum's ``Q1(sqrt(2 SNR), sqrt(-2 ln Pfa))``.
* ``swerling1``: exact slowly fluctuating target; for ``N = 1``, ``Pd = Pfa^(1/(1+SNR))``.
* ``albersheim``: the paper's eq. (7) and its closed-form inverse for any ``N``. The paper's
  eq. (10) puts the linear SNR where the dB value belongs; this module uses the dB value.
  Below its validity region the formula tends to ``1/(1+exp(A/(0.12A+1.7)))`` (about 0.017 at
  ``Pfa = 1e-6``) instead of 0; :func:`pd_albersheim` can hand over to the exact model there.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import special, stats

from mavstealth.model.scenario import AlbersheimLowSnr, DetectionModel, Radar

BOLTZMANN_J_K = 1.380649e-23

# Albersheim's validity region (Albersheim 1981; Richards, Fundamentals of Radar Signal Processing).
ALBERSHEIM_PD_RANGE = (0.1, 0.9)
ALBERSHEIM_PFA_RANGE = (1e-7, 1e-3)
ALBERSHEIM_N_RANGE = (1, 8096)


def db(x):
    """10 log10 of a power ratio."""
    return 10.0 * np.log10(x)


def radar_constant(radar: Radar, wavelength_m: float) -> float:
    """``P_t G^2 lambda^2 / ((4 pi)^3 k T_e B F L)`` in m^2 (eq. 6 without ``sigma / R^4``).

    ``T_e`` is a noise temperature in kelvin (the paper says "Fahrenheit"); ``F`` and ``L`` are
    the linear noise figure and losses.
    """
    gain = 10.0 ** (radar.gain_db / 10.0)
    nf = 10.0 ** (radar.noise_figure_db / 10.0)
    loss = 10.0 ** (radar.losses_db / 10.0)
    num = radar.tx_power_w * gain**2 * wavelength_m**2
    den = (4.0 * math.pi) ** 3 * BOLTZMANN_J_K * radar.noise_temp_k * radar.bandwidth_hz * nf * loss
    return num / den


def snr(radar: Radar, wavelength_m: float, range_m, rcs_m2):
    """Single-pulse SNR (linear) of eq. (6) for ranges ``range_m`` and RCS ``rcs_m2`` (broadcast)."""
    range_m = np.asarray(range_m, dtype=float)
    rcs_m2 = np.asarray(rcs_m2, dtype=float)
    return radar_constant(radar, wavelength_m) * rcs_m2 / range_m**4


def snr_db(radar: Radar, wavelength_m: float, range_m, rcs_m2):
    return db(snr(radar, wavelength_m, range_m, rcs_m2))


def range_for_snr(radar: Radar, wavelength_m: float, snr_linear: float, rcs_m2: float) -> float:
    """Range (m) at which eq. (6) gives ``snr_linear`` for ``rcs_m2``."""
    return (radar_constant(radar, wavelength_m) * rcs_m2 / snr_linear) ** 0.25


# ---- exact models ------------------------------------------------------------------------------


def _threshold(pfa, pulses):
    """Normalized detection threshold T with P[chi2_{2N}/2 > T] = Pfa (square-law detector)."""
    return stats.gamma.isf(pfa, pulses)


def pd_marcum(snr_linear, pfa, pulses=1):
    """Exact Pd of a non-fluctuating target, ``N`` pulses integrated non-coherently.

    ``Pd = P[ncx2(2N, 2 N SNR) > 2T]``; for ``N = 1`` Marcum's ``Q1(sqrt(2 SNR), sqrt(-2 ln Pfa))``.
    """
    snr_linear = np.asarray(snr_linear, dtype=float)
    t = _threshold(pfa, pulses)
    pd = stats.ncx2.sf(2.0 * t, 2 * pulses, 2.0 * pulses * np.minimum(snr_linear, 1e6))
    # scipy's ncx2 returns nan for huge noncentrality; Pd is 1 to machine precision there.
    return np.where(snr_linear >= 1e4, 1.0, pd)


def pd_swerling1(snr_linear, pfa, pulses=1):
    """Exact Pd of a Swerling 1 target (one Rayleigh amplitude per scan, ``N`` pulses).

    ``N = 1``: ``Pfa^(1/(1+SNR))``. General ``N`` (Meyer & Mayer; Richards eq. 6.xx):
    ``Pd = 1 - P(N-1, T) + (1 + 1/(N SNR))^(N-1) P(N-1, T/(1+1/(N SNR))) exp(-T/(1+N SNR))``
    with ``P`` the regularized lower incomplete gamma function.
    """
    snr_linear = np.asarray(snr_linear, dtype=float)
    t = _threshold(pfa, pulses)
    if pulses == 1:
        return np.power(pfa, 1.0 / (1.0 + snr_linear))
    n = pulses
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        x = n * snr_linear
        ratio = 1.0 + 1.0 / x
        term = ratio ** (n - 1) * special.gammainc(n - 1, t / ratio) * np.exp(-t / (1.0 + x))
        pd = 1.0 - special.gammainc(n - 1, t) + term
    pd = np.where(snr_linear <= 0, pfa, pd)
    return np.clip(pd, 0.0, 1.0)


# ---- Albersheim (eq. 7) ---------------------------------------------------------------------------


def albersheim_snr_db(pd, pfa, pulses=1):
    """Eq. (7): single-pulse SNR (dB) needed for ``pd`` at ``pfa`` with ``N`` pulses integrated."""
    pd = np.asarray(pd, dtype=float)
    a = np.log(0.62 / pfa)
    b = np.log(pd / (1.0 - pd))
    return -5.0 * np.log10(pulses) + (6.2 + 4.54 / np.sqrt(pulses + 0.44)) * np.log10(a + 0.12 * a * b + 1.7 * b)


def pd_albersheim_raw(snr_linear, pfa, pulses=1):
    """Closed-form inverse of eq. (7): Pd from the single-pulse SNR, any ``N``.

    ``B = (10^((SNR_dB + 5 log10 N) / (6.2 + 4.54/sqrt(N+0.44))) - A) / (0.12 A + 1.7)``,
    ``Pd = 1 / (1 + e^-B)`` (eq. 11). Outside the validity region this is the formula's value,
    floor included: it is what the paper computes.
    """
    snr_linear = np.asarray(snr_linear, dtype=float)
    a = math.log(0.62 / pfa)
    with np.errstate(divide="ignore"):
        snr_dB = 10.0 * np.log10(snr_linear)
    z = (snr_dB + 5.0 * math.log10(pulses)) / (6.2 + 4.54 / math.sqrt(pulses + 0.44))
    b = (10.0**z - a) / (0.12 * a + 1.7)
    return special.expit(b)


def albersheim_floor(pfa) -> float:
    """The limit of the Albersheim inverse as SNR -> 0 (a Pd with no target at all)."""
    a = math.log(0.62 / pfa)
    return float(special.expit(-a / (0.12 * a + 1.7)))


def albersheim_valid(pd, pfa, pulses=1):
    """Validity flag of Albersheim's approximation for each ``pd`` (broadcast)."""
    pd = np.asarray(pd, dtype=float)
    lo, hi = ALBERSHEIM_PD_RANGE
    ok_pfa = ALBERSHEIM_PFA_RANGE[0] <= pfa <= ALBERSHEIM_PFA_RANGE[1]
    ok_n = ALBERSHEIM_N_RANGE[0] <= pulses <= ALBERSHEIM_N_RANGE[1]
    return (pd >= lo) & (pd <= hi) & ok_pfa & ok_n


def pd_albersheim(snr_linear, pfa, pulses=1, low_snr: AlbersheimLowSnr = AlbersheimLowSnr.EXACT):
    """Albersheim's Pd; below ``Pd = 0.1`` either the exact Marcum value (default) or the raw formula.

    The hand-over happens where the raw formula falls below 0.1. Albersheim overestimates Pd
    there (at N = 1, Pfa = 1e-6 it is 0.9 dB optimistic at Pd = 0.1), so the curve jumps from
    0.1 down to the exact value (about 0.05) across the hand-over; it stays monotone in SNR.
    """
    pd = pd_albersheim_raw(snr_linear, pfa, pulses)
    if low_snr is AlbersheimLowSnr.RAW:
        return pd
    low = pd < ALBERSHEIM_PD_RANGE[0]
    if np.any(low):
        exact = pd_marcum(snr_linear, pfa, pulses)
        pd = np.where(low, np.minimum(exact, ALBERSHEIM_PD_RANGE[0]), pd)
    return pd


def pd_model(
    snr_linear,
    pfa,
    pulses=1,
    model: DetectionModel = DetectionModel.MARCUM,
    low_snr: AlbersheimLowSnr = AlbersheimLowSnr.EXACT,
):
    """Pd of the chosen model."""
    if model is DetectionModel.MARCUM:
        return pd_marcum(snr_linear, pfa, pulses)
    if model is DetectionModel.SWERLING1:
        return pd_swerling1(snr_linear, pfa, pulses)
    if model is DetectionModel.ALBERSHEIM:
        return pd_albersheim(snr_linear, pfa, pulses, low_snr)
    raise ValueError(f"unknown detection model {model!r}")


def pd_radar(radar: Radar, wavelength_m: float, range_m, rcs_m2, model=DetectionModel.MARCUM,
             low_snr=AlbersheimLowSnr.EXACT):
    """Pd of one radar against RCS ``rcs_m2`` at ``range_m`` (broadcast)."""
    return pd_model(snr(radar, wavelength_m, range_m, rcs_m2), radar.pfa, radar.pulses, model, low_snr)


def combine(pd_per_radar: npt.ArrayLike, axis: int | None = 0) -> np.ndarray:
    """Probability that at least one radar detects: ``1 - prod_r (1 - P_r)``."""
    pd = np.asarray(pd_per_radar, dtype=float)
    return -np.expm1(np.sum(np.log1p(-np.clip(pd, 0.0, 1.0 - 1e-16)), axis=axis))


def range_for_pd(radar: Radar, wavelength_m: float, rcs_m2: float, pd: float,
                 model=DetectionModel.MARCUM, low_snr=AlbersheimLowSnr.EXACT) -> float:
    """Range (m) at which the radar detects ``rcs_m2`` with probability ``pd`` (bisection in log R)."""
    from scipy.optimize import brentq

    def f(log_r):
        return float(pd_radar(radar, wavelength_m, math.exp(log_r), rcs_m2, model, low_snr)) - pd

    lo, hi = math.log(1.0), math.log(1e8)
    if f(lo) < 0 or f(hi) > 0:
        raise ValueError(f"Pd = {pd} is not reached between 1 m and 100000 km")
    return math.exp(brentq(f, lo, hi, xtol=1e-10))
