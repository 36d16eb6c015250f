"""The sector objective of the synthesis (the paper's eq. 14 with ``Sd = 0``) and its analytic gradient."""

from __future__ import annotations

import math

import numpy as np

from mavstealth.physics import scattering
from mavstealth.physics.formation.spec import FormationSpec

_SEP_TARGET_MARGIN = 1.003  # the penalty aims a little beyond d_min, so the hard check rarely repairs


class Objective:
    """Names of the objectives :func:`synthesize` accepts (plain strings, picklable)."""

    MEAN = "mean"  # solid-angle mean of |AF|^2/N over all sectors (the paper's eq. 14, Sd = 0)
    PEAK = "peak"  # smooth maximum (p-norm, p = 8) of |AF|^2/N over the sector samples

    ALL = (MEAN, PEAK)


class _Problem:
    """Sector objective ``log(sum_m w_m |AF_m|^2 / N)`` (or a p-norm) with its analytic gradient.

    ``AF_m = sum_n s_n exp(j phi_nm)``, ``phi_nm = 2k b_n . r_m`` (eq. 1-3, two-way),
    ``s_n = (-1)^C_n`` (eq. 5). With ``A_m = Ar + j Ai``:
    ``d|A_m|^2 / d phi_nm = 2 s_n (Ai_m cos phi_nm - Ar_m sin phi_nm)`` and
    ``d phi_nm / d b_n = 2k r_m``.
    """

    def __init__(self, spec: FormationSpec, dirs: np.ndarray, weights: np.ndarray, objective: str,
                 p_norm: float = 8.0):
        self.spec = spec
        self.n = spec.uav_count
        self.kdirs = (4.0 * math.pi / spec.wavelength_m) * dirs  # (M, 3)
        self.kdirs_t = np.ascontiguousarray(self.kdirs.T)
        # The trigonometry runs in float32 (numpy's SIMD float32 sin/cos are ~8x faster): phases
        # of up to ~1e3 rad keep an absolute error ~1e-4 rad, far below any null that matters.
        self.kdirs32 = self.kdirs.astype(np.float32)
        self.kdirs_t32 = np.ascontiguousarray(self.kdirs32.T)
        self.w = weights
        self.w32 = weights.astype(np.float32)
        self.objective = objective
        self.p = p_norm
        self.evaluations = 0
        self.d_min = spec.min_separation_m
        iu = np.triu_indices(self.n, 1)
        self.iu = iu

    def power(self, offsets: np.ndarray, signs: np.ndarray) -> np.ndarray:
        ar, ai, _, _ = scattering.array_factor_parts(self._phase(offsets), signs)
        return ar * ar + ai * ai

    def value(self, offsets: np.ndarray, signs: np.ndarray) -> float:
        """Objective value without penalty (log of the weighted mean or p-norm of |AF|^2/N)."""
        p = self.power(offsets, signs) / self.n
        self.evaluations += 1
        if self.objective == Objective.MEAN:
            return math.log(max(float(self.w @ p), 1e-300))
        return math.log(max(float(self.w @ p**self.p), 1e-300)) / self.p

    def _phase(self, offsets: np.ndarray) -> np.ndarray:
        return offsets.astype(np.float32) @ self.kdirs_t32  # (N, M), eq. (3) two-way

    def value_grad(self, offsets: np.ndarray, signs: np.ndarray):
        ar, ai, c, s = scattering.array_factor_parts(self._phase(offsets), signs)
        p = (ar * ar + ai * ai) / self.n
        self.evaluations += 1
        if self.objective == Objective.MEAN:
            mean = max(float(self.w @ p), 1e-300)
            f = math.log(mean)
            g_m = self.w / (mean * self.n)  # d f / d |A_m|^2
        else:
            pp = p ** (self.p - 1.0)
            tot = max(float(self.w @ (pp * p)), 1e-300)
            f = math.log(tot) / self.p
            g_m = self.w * pp / (tot * self.n)
        gi = (g_m * ai).astype(np.float32)
        gr = (g_m * ar).astype(np.float32)
        dphi = c * gi - s * gr  # (N, M): d f / d phi_nm / (2 s_n)
        grad = (2.0 * signs)[:, None] * (dphi @ self.kdirs32).astype(float)  # (N, 3)
        return f, grad

    def penalty(self, offsets: np.ndarray, target_m: float):
        """Smooth separation penalty ``sum (1 - d^2/t^2)_+^2`` over pairs, and its gradient."""
        if target_m <= 0 or self.n < 2:
            return 0.0, np.zeros_like(offsets)
        sq = np.einsum("nc,nc->n", offsets, offsets)
        d2 = sq[:, None] + sq[None, :] - 2.0 * np.einsum("nc,mc->nm", offsets, offsets)
        viol = np.maximum(0.0, 1.0 - d2 / target_m**2)
        np.fill_diagonal(viol, 0.0)
        if not viol.any():
            return 0.0, np.zeros_like(offsets)
        pen = 0.5 * float(np.einsum("nm,nm->", viol, viol))  # each pair counted twice
        coef = (-4.0 / target_m**2) * viol  # d pen / d b_n = sum_m coef_nm (b_n - b_m)
        grad = coef.sum(axis=1)[:, None] * offsets - np.einsum("nm,mc->nc", coef, offsets)
        return pen, grad
