"""Monostatic scattering of a swarm treated as a sparse 3D array (the paper's eq. 1-5).

``AF(r) = sum_n exp(j pi C_n) exp(j 2k b_n . r)``, ``k = 2 pi / lambda``, ``C_n in {0, 1}``;
``sigma_swarm(r) = sigma_e |AF(r)|^2`` (RCS is power: the paper writes the sum itself).

Directions use the local ENU frame: azimuth ``phi`` in the horizontal plane from +x (east)
counter-clockwise, elevation ``e`` above the horizon (the paper's ``theta = 90 deg - e``).
Since ``|AF(-r)| = |AF(r)|``, it does not matter whether ``r`` points to or from the radar.

Two normalizations, not to be mixed up:

* relative to incoherent, ``|AF|^2 / N`` (N UAVs of constant RCS summed in power), reported in dB;
* the paper's pattern ``S = |AF|^2 / max_r |AF|^2`` (Fig. 5/6).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mavstealth.physics import separation as _separation


def directions(az_rad, el_rad):
    """Unit vectors (..., 3) for azimuths and elevations (broadcast)."""
    az = np.asarray(az_rad, dtype=float)
    el = np.asarray(el_rad, dtype=float)
    az, el = np.broadcast_arrays(az, el)
    ce = np.cos(el)
    return np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=-1)


def array_factor(offsets_m, dirs, wavelength_m, phase_bits=None):
    """Complex monostatic array factor.

    Parameters
    ----------
    offsets_m : (..., N, 3) array
        UAV offsets from the formation reference, metres; leading axes are a batch of formations.
    dirs : (M, 3) array
        Unit direction vectors.
    wavelength_m : float
    phase_bits : (..., N) array of {0, 1}, optional
        The paper's ``C_n`` (eq. 5); ``None`` means all zero.

    Returns
    -------
    (..., M) complex array
    """
    offsets_m = np.asarray(offsets_m, dtype=float)
    dirs = np.asarray(dirs, dtype=float)
    k2 = 4.0 * np.pi / wavelength_m  # two-way: 2k
    phase = k2 * np.einsum("...nc,mc->...nm", offsets_m, dirs)  # eq. (3), doubled for monostatic
    terms = np.exp(1j * phase)
    if phase_bits is not None:
        sign = 1.0 - 2.0 * np.asarray(phase_bits, dtype=float)  # exp(j pi C_n), eq. (5)
        terms = terms * sign[..., :, None]
    return terms.sum(axis=-2)


def array_factor_along(offsets_m, dirs, wavelength_m, phase_bits=None):
    """Complex array factor of each formation toward its own direction.

    Parameters
    ----------
    offsets_m : (..., N, 3) array
        UAV offsets, metres (e.g. one flown formation per time step).
    dirs : (..., 3) array
        One unit direction per formation (broadcast against the leading axes of ``offsets_m``).
    wavelength_m : float
    phase_bits : (N,) or (..., N) array of {0, 1}, optional

    Returns
    -------
    (...) complex array
    """
    offsets_m = np.asarray(offsets_m, dtype=float)
    dirs = np.asarray(dirs, dtype=float)
    k2 = 4.0 * np.pi / wavelength_m
    terms = np.exp(1j * (k2 * np.einsum("...nc,...c->...n", offsets_m, dirs)))  # eq. (3), two-way
    if phase_bits is not None:
        terms = terms * (1.0 - 2.0 * np.asarray(phase_bits, dtype=float))  # eq. (5)
    return terms.sum(axis=-1)


def array_factor_sets(offsets_m, dirs, wavelength_m, phase_bits_sets):
    """Complex array factor of formations toward their own directions, under several phase-bit sets.

    Parameters
    ----------
    offsets_m : (..., N, 3) array
        UAV offsets, metres (e.g. one moving formation per time sample).
    dirs : (..., M, 3) array
        Unit directions per formation (e.g. toward each radar at that sample).
    wavelength_m : float
    phase_bits_sets : (B, N) array of {0, 1}
        The phase bits ``C_n`` (eq. 5) of each of B sets (e.g. the two ends of a change).

    Returns
    -------
    (B, ..., M) complex array
    """
    k2 = 4.0 * np.pi / wavelength_m
    terms = np.exp(1j * k2 * np.einsum("...nx,...mx->...nm", np.asarray(offsets_m, dtype=float),
                                       np.asarray(dirs, dtype=float)))  # eq. (3), two-way
    signs = 1.0 - 2.0 * np.atleast_2d(np.asarray(phase_bits_sets, dtype=float))  # eq. (5)
    return np.einsum("bn,...nm->b...m", signs, terms)


def array_factor_parts(phase, signs, uav_axis: int = -2):
    """Real and imaginary parts of ``AF = sum_n s_n exp(j phi_n)`` from given two-way phases.

    The real-arithmetic form of :func:`array_factor` that gradients need (``d|AF|^2/d phi_n =
    2 s_n (Im AF cos phi_n - Re AF sin phi_n)``). It runs in the dtype of ``phase``: float32
    phases make the optimizer's sin/cos ~8x faster (SIMD) at an absolute error ~1e-4 rad for
    phases up to ~1e3 rad; figures that are reported use :func:`array_factor` (float64).

    Parameters
    ----------
    phase : (..., N, M) array (``uav_axis = -2``) or (K, N) array (``uav_axis = -1``)
        ``phi_n = 2k b_n . r + pi C_n``-free phases (eq. 3, two-way), radians.
    signs : (N,) or (..., N) array
        ``s_n = (-1)^C_n`` (eq. 5).
    uav_axis : {-2, -1}
        Axis of ``phase`` over the UAVs.

    Returns
    -------
    re, im : float64 arrays of ``phase``'s shape without the UAV axis
    cos, sin : arrays like ``phase`` (``cos phi``, ``sin phi``)
    """
    c, s = np.cos(phase), np.sin(phase)
    sg = np.asarray(signs).astype(c.dtype)
    if uav_axis == -1:
        re, im = c @ sg, s @ sg
    elif sg.ndim == 1:
        re, im = sg @ c, sg @ s
    else:
        re, im = np.einsum("...n,...nm->...m", sg, c), np.einsum("...n,...nm->...m", sg, s)
    return re.astype(float), im.astype(float), c, s


def power_pattern(offsets_m, dirs, wavelength_m, phase_bits=None):
    """``|AF|^2`` (..., M): the swarm RCS in units of one UAV's RCS ``sigma_e``."""
    af = array_factor(offsets_m, dirs, wavelength_m, phase_bits)
    return af.real**2 + af.imag**2


def swarm_rcs_m2(offsets_m, dirs, wavelength_m, uav_rcs_m2, phase_bits=None):
    """Eq. (4) with ``|.|^2``: ``sigma_e |AF|^2`` in m^2."""
    return uav_rcs_m2 * power_pattern(offsets_m, dirs, wavelength_m, phase_bits)


def relative_to_incoherent(power, uav_count):
    """``|AF|^2 / N``: 1 is the incoherent swarm (every UAV a constant RCS, summed in power)."""
    return np.asarray(power, dtype=float) / uav_count


def normalized_pattern(power, peak_power):
    """The paper's ``S = |AF|^2 / max |AF|^2``."""
    return np.asarray(power, dtype=float) / peak_power


def peak_power(offsets_m, wavelength_m, phase_bits=None, n_az=360, n_el=181):
    """Maximum of ``|AF|^2`` over the sphere (sampled; a lower bound of the true peak).

    With all phase bits equal the peak is ``N^2`` at broadside-equivalent directions only for
    special geometries; for a sparse formation it must be searched. A grid of ``n_az x n_el``
    directions over the full sphere is used (half the sphere suffices: ``|AF(-r)| = |AF(r)|``).
    """
    az = np.linspace(0.0, 2.0 * np.pi, n_az, endpoint=False)
    el = np.linspace(0.0, np.pi / 2.0, (n_el + 1) // 2)
    dirs = directions(*np.meshgrid(az, el, indexing="ij")).reshape(-1, 3)
    return power_pattern(offsets_m, dirs, wavelength_m, phase_bits).max(axis=-1)


# ---- positioning error (docs/design.md section 3) ------------------------------------------------------


def los_std_from_tolerance(tolerance_m: npt.ArrayLike) -> np.ndarray:
    """Line-of-sight std of an error uniform in a ball of radius ``tolerance_m``: ``a / sqrt(5)``.

    A point uniform in a ball of radius ``a`` has per-axis variance ``a^2 / 5``; the paper's
    "positioning accuracy below lambda/10" is read as that ball.
    """
    return np.asarray(tolerance_m, dtype=float) / np.sqrt(5.0)


def tolerance_from_los_std(los_std_m: npt.ArrayLike) -> np.ndarray:
    return np.asarray(los_std_m, dtype=float) * np.sqrt(5.0)


def expected_power(power_ideal: npt.ArrayLike, uav_count: float, los_std_m: npt.ArrayLike,
                   wavelength_m: float) -> np.ndarray:
    """Expected ``|AF|^2`` under independent Gaussian LOS errors of std ``los_std_m``.

    ``E|AF|^2 = exp(-s_phi^2) |AF_0|^2 + N (1 - exp(-s_phi^2))``, ``s_phi = 2 k s`` (two-way).
    The second term is the floor no formation can beat.
    """
    s_phi = 4.0 * np.pi / wavelength_m * np.asarray(los_std_m, dtype=float)
    q = np.exp(-(s_phi**2))
    return q * np.asarray(power_ideal, dtype=float) + uav_count * (1.0 - q)


def los_std_for_loss(rel_ideal: npt.ArrayLike, wavelength_m: float, loss_db: float = 1.0) -> np.ndarray:
    """Largest LOS std (m) that keeps the expected suppression within ``loss_db`` of ``rel_ideal``.

    ``rel_ideal`` is ``|AF_0|^2 / N`` (linear). Solves
    ``exp(-x) rel + 1 - exp(-x) = rel 10^(loss/10)`` for ``x = s_phi^2``; where the planned
    value is already within ``loss_db`` of incoherent, any error is tolerated (returns inf).
    """
    rel = np.asarray(rel_ideal, dtype=float)
    target = rel * 10.0 ** (loss_db / 10.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (1.0 - target) / (1.0 - rel)
        x = -np.log(q)
        s = np.sqrt(x) * wavelength_m / (4.0 * np.pi)
    return np.where(target >= 1.0, np.inf, s)


def min_separation_m(offsets_m):
    """Smallest 3D distance between two UAVs of each formation (..., N, 3) -> (...).

    Kept for existing callers: the kernel is :func:`mavstealth.physics.separation.min_separation_m`.
    """
    return _separation.min_separation_m(offsets_m)
