"""Formation synthesis: UAV offsets (and phase bits) that null the swarm RCS toward threat sectors.

The paper's section 4.1 (eq. 13-14) sets the wanted pattern to zero inside each threat sector
and fits the swarm's pattern to it by moving the UAVs. Here the objective is the mean of
``|AF|^2 / N`` (relative to incoherent) over sample directions of the sectors, weighted by solid
angle; minimizing it is the paper's eq. (14) with ``Sd = 0`` up to the normalization of ``S``.

Two methods (:class:`~mavstealth.model.scenario.FormationMethod`):

* ``LBFGS`` (default): multistart projected L-BFGS (:func:`lbfgs_box`) on the logarithm of the
  sector mean, with the analytic gradient of ``|AF|^2`` (vectorized over UAVs x directions), the
  box as simple bounds, and the minimum 3D separation as a smooth penalty tightened by
  continuation, then checked hard and repaired. Starts are compact lattices
  (:func:`compact_formation`): small formations have few lobes to null in a sector. With
  ``phase_bits`` the bits are improved by greedy single-bit flips; ``zenith`` aligns the main
  lobe to the zenith (:func:`align_zenith`); ``warm_start`` runs a short descent from a
  neighbouring cell's formation.
* ``GA``: the paper's genetic algorithm (real-coded, tournament selection, blend crossover,
  Gaussian mutation, elitism; bits as binary genes), kept as the baseline.

The minimum separation is a hard constraint: a result always satisfies it, or
:class:`~mavstealth.model.errors.SynthesisError` is raised. Offsets stay in the box centred on the
swarm reference point. Everything here is numpy/scipy and plain data (picklable for a process
pool); ``progress`` callbacks are the only way out.

Modules: :mod:`.spec` (sectors, the formation spec), :mod:`.objective` (the sector objective
and its analytic gradient), :mod:`.placement` (initial formations, separation repair, zenith
alignment), :mod:`.synthesis` (multistart L-BFGS, :class:`SynthesisRequest`, :func:`synthesize`, :func:`search_formation`),
:mod:`.ga` (the paper's GA) and :mod:`.evaluation` (sector samples, peak search, sector bounds,
:func:`evaluate`).
"""

from mavstealth.physics.formation.evaluation import (
    REQUIRED_TOLERANCE_LOSS_DB,
    PEAK_REFINE_STARTS,
    FormationResult,
    SectorBounds,
    evaluate,
    peak_search,
    sector_bounds,
    sector_bounds_many,
    sector_directions,
    sector_samples,
)
from mavstealth.physics.formation.objective import Objective
from mavstealth.physics.formation.placement import align_zenith, compact_formation, random_formation, repair_separation
from mavstealth.physics.formation.spec import FormationSpec, Sector
from mavstealth.physics.formation.synthesis import (
    FoundFormation,
    SynthesisRequest,
    lbfgs_box,
    search_formation,
    synthesize,
)

__all__ = [
    "FormationResult",
    "FormationSpec",
    "FoundFormation",
    "Objective",
    "PEAK_REFINE_STARTS",
    "REQUIRED_TOLERANCE_LOSS_DB",
    "Sector",
    "SectorBounds",
    "SynthesisRequest",
    "align_zenith",
    "compact_formation",
    "evaluate",
    "lbfgs_box",
    "peak_search",
    "random_formation",
    "repair_separation",
    "search_formation",
    "sector_bounds",
    "sector_bounds_many",
    "sector_directions",
    "sector_samples",
    "synthesize",
]
