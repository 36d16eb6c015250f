"""The paper's genetic algorithm (section 4.1), kept as the baseline of the synthesis."""

from __future__ import annotations

import numpy as np

from mavstealth.physics import scattering
from mavstealth.physics.formation.objective import _SEP_TARGET_MARGIN, Objective, _Problem
from mavstealth.physics.formation.placement import random_formation, repair_separation
from mavstealth.physics.formation.spec import FormationSpec, ProgressFn, _min_sep


def _ga(prob: _Problem, spec: FormationSpec, rng: np.random.Generator, generations: int, population: int,
        warm_start: np.ndarray | None, progress: ProgressFn | None):
    """Real-coded GA on offsets (+ binary genes for the bits): the paper's baseline (section 4.1).

    Fitness = objective + separation penalty (weight 30); tournament selection of size 3,
    blend crossover (BLX-0.3) of positions, uniform crossover of bits, Gaussian mutation of
    2 % of the genes with a step shrinking from 10 % to 1 % of the box, two elites kept.
    The best individual is repaired to the hard separation at the end.
    """
    n = prob.n
    h = spec.half_box_m
    lo, hi = -h, h
    span = np.maximum(2 * h, 1e-12)
    target = prob.d_min * _SEP_TARGET_MARGIN
    pop = np.stack([random_formation(spec, rng, s) for s in np.geomspace(0.35, 1.0, population)])
    if warm_start is not None:
        pop[0] = np.clip(warm_start, lo, hi)
    bits = np.zeros((population, n), dtype=bool)
    if spec.phase_bits:
        bits[1:] = rng.random((population - 1, n)) < 0.5

    def fitness(p, bt):
        phase = p.astype(np.float32) @ prob.kdirs_t32  # (P, N, M), float32 as in _Problem
        ar, ai, _, _ = scattering.array_factor_parts(phase, 1.0 - 2.0 * bt)
        pw = (ar * ar + ai * ai) / n
        prob.evaluations += p.shape[0]
        if prob.objective == Objective.MEAN:
            f = np.log(np.maximum(pw @ prob.w, 1e-300))
        else:
            f = np.log(np.maximum((pw**prob.p) @ prob.w, 1e-300)) / prob.p
        if target > 0:
            diff = p[:, :, None, :] - p[:, None, :, :]
            d2 = (diff * diff).sum(axis=-1)
            viol = np.maximum(0.0, 1.0 - d2 / target**2)
            viol[:, np.arange(n), np.arange(n)] = 0.0
            f = f + 30.0 * 0.5 * (viol * viol).sum(axis=(1, 2))
        return f

    fit = fitness(pop, bits)
    elites = 2
    for g in range(generations):
        sigma = span * (0.10 * (0.1 ** (g / max(generations - 1, 1))))
        order = np.argsort(fit)
        new = np.empty_like(pop)
        new_bits = np.empty_like(bits)
        new[:elites] = pop[order[:elites]]
        new_bits[:elites] = bits[order[:elites]]
        m = population - elites
        t1 = rng.integers(0, population, size=(m, 3))
        t2 = rng.integers(0, population, size=(m, 3))
        p1 = t1[np.arange(m), np.argmin(fit[t1], axis=1)]
        p2 = t2[np.arange(m), np.argmin(fit[t2], axis=1)]
        alpha = rng.uniform(-0.3, 1.3, size=(m, n, 1))
        child = pop[p1] + alpha * (pop[p2] - pop[p1])
        mask = rng.random((m, n, 3)) < 0.02
        child = child + mask * rng.normal(size=(m, n, 3)) * sigma
        new[elites:] = np.clip(child, lo, hi)
        if spec.phase_bits:
            pick = rng.random((m, n)) < 0.5
            cb = np.where(pick, bits[p1], bits[p2])
            cb ^= rng.random((m, n)) < 0.02
            new_bits[elites:] = cb
        else:
            new_bits[elites:] = False
        pop, bits = new, new_bits
        fit = fitness(pop, bits)
        if progress:
            progress(g + 1, generations)
    best = int(np.argmin(fit))
    b = pop[best]
    if _min_sep(b) < spec.min_separation_m:
        b = repair_separation(b, spec)
    return b, 1.0 - 2.0 * bits[best].astype(float)
