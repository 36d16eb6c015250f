"""The figures of a formation held in a cell: one evaluator for the planner and the missions.

The planner (``planning.cost_map``) prices every grid cell's formation with it, and the missions
(``missions.schedule``) price the candidate formations of a path cell with the same code, so a
cell flown with the planner's formation carries the plan's own figures:

* the sectors of a cell (:func:`cell_sectors`: one per radar and elevation band, over the
  radar's azimuth span, from the padded threat spans);
* per sector and radar the worst and mean ``|AF|^2/N`` over the sector (:func:`sector_figures`:
  the dense bounds of :func:`mavstealth.physics.formation.sector_bounds_many`), the overall mean
  and the total tolerance that keeps it within 1 dB;
* per radar the Pd (eq. 6 and the scenario's Pd model, :func:`held_pd`) of the worst direction
  at the cell's closest range, ideal and expected under the positioning error
  (``E|AF|^2 = q |AF_0|^2 + N (1 - q)``, :func:`mavstealth.physics.scattering.expected_power`);
* a path's max, mean and cumulative Pd (:func:`path_pd_figures`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
import numpy.typing as npt

from mavstealth.model.plan import PathPd
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection, formation, precision, scattering
from mavstealth.physics.formation import FormationSpec, Sector
from mavstealth.physics.threat import ThreatMap

#: Sector grid of the cell figures, times the Nyquist density (with peak refinement: within
#: 0.01 dB of 3x on the shipped map, 2.9x cheaper; ``planning.cost_map.SynthesisSettings``).
CELL_OVERSAMPLE = 2.0

#: :func:`sector_figures`: per radar peak and mean ``|AF|^2/N`` (dB), the overall sector mean (dB),
#: its expected value (dB) and the total tolerance (m) that keeps it within 1 dB.
CellFigures = tuple[tuple[float, ...], tuple[float, ...], float, float, float]


def radar_sectors(threat: ThreatMap, c: int, r: int) -> tuple[Sector, ...]:
    """The formation sectors the nulls toward radar ``r`` must cover from cell ``c``: one per
    elevation band (:meth:`ThreatMap.elevation_bands`: the direct span alone, or with ground
    reflection also the mixed and image directions), each over the radar's azimuth span."""
    az0, az1 = float(threat.az_min_rad[c, r]), float(threat.az_max_rad[c, r])
    return tuple(Sector(az0, az1, lo, hi) for lo, hi in threat.elevation_bands(c, r))


def cell_sectors(threat: ThreatMap, c: int, radars: Iterable[int]) -> tuple[tuple[Sector, ...], tuple[int, ...]]:
    """Every sector of ``radars`` seen from cell ``c``, in order, and how many belong to each radar."""
    per = [radar_sectors(threat, c, int(r)) for r in radars]
    return tuple(x for p in per for x in p), tuple(len(p) for p in per)


def per_radar(values_db: np.ndarray, groups: Sequence[int]) -> tuple[float, ...]:
    """The largest of each radar's consecutive sector figures (``groups`` sectors each)."""
    if not groups or all(g == 1 for g in groups):
        return tuple(float(v) for v in values_db)
    edges = np.cumsum((0,) + tuple(groups))
    return tuple(float(np.max(values_db[a:b])) for a, b in zip(edges[:-1], edges[1:]))


def sector_figures(spec: FormationSpec, offsets_m: npt.ArrayLike, phase_bits: npt.ArrayLike, sectors: Sequence[Sector],
                   oversample: float | None = None, *, refine: int = formation.PEAK_REFINE_STARTS,
                   los_std_m: float | None = None, groups: Sequence[int] = ()) -> CellFigures:
    """Per-sector peak and mean ``|AF|^2/N`` (dB), the overall sector mean (dB), its expected
    value under the positioning error (dB) and the total tolerance keeping it within 1 dB (m).
    With ``groups`` (sectors per radar, :func:`cell_sectors`) the peaks and means are per radar,
    the largest over its sectors.

    The peaks are bounds over each sector (:func:`mavstealth.physics.formation.sector_bounds`:
    a grid ``oversample`` times the Nyquist density, default :data:`CELL_OVERSAMPLE`,
    ``refine`` local maxima polished), the
    same figures as :func:`mavstealth.physics.formation.evaluate` without its search of the
    whole sphere (the cell cost needs the sectors only). ``los_std_m``: the LOS std the
    expected figure is taken under (None: the spec's tolerance ball alone).
    """
    return sector_figures_many(spec, [(offsets_m, phase_bits, sectors, groups)], oversample, refine=refine,
                               los_std_m=los_std_m)[0]


def sector_figures_many(spec: FormationSpec, items: Sequence[tuple[npt.ArrayLike, npt.ArrayLike, Sequence[Sector], Sequence[int]]],
                        oversample: float | None = None, *, refine: int = formation.PEAK_REFINE_STARTS,
                        los_std_m: float | None = None) -> list[CellFigures]:
    """:func:`sector_figures` of many ``(offsets_m, phase_bits, sectors, groups)`` at once (the
    same figures; one peak ascent for all, :func:`mavstealth.physics.formation.sector_bounds_many`)."""
    n = spec.uav_count
    oversample = CELL_OVERSAMPLE if oversample is None else oversample
    all_bounds = formation.sector_bounds_many([(b, bits, secs) for b, bits, secs, _ in items], spec.wavelength_m,
                                              spec.box_m, oversample=oversample, refine=refine)
    los = float(scattering.los_std_from_tolerance(spec.tolerance_m)) if los_std_m is None else float(los_std_m)

    def to_db(x: npt.ArrayLike) -> np.ndarray:
        return 10.0 * np.log10(np.maximum(x, 1e-30))

    out = []
    for bounds, (_, _, _, groups) in zip(all_bounds, items):
        overall = bounds.overall_mean_rel
        expected = float(expected_rel_los(overall, n, los, spec.wavelength_m))
        req_los = float(scattering.los_std_for_loss(overall, spec.wavelength_m, formation.REQUIRED_TOLERANCE_LOSS_DB))
        out.append((per_radar(to_db(bounds.peak_rel), groups), per_radar(to_db(bounds.mean_rel), groups),
                    float(to_db(overall)), float(to_db(expected)), float(scattering.tolerance_from_los_std(req_los))))
    return out


def pd_per_radar(scenario: Scenario, range_m: np.ndarray, rcs_m2: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Pd (C, R) of every radar against ``rcs_m2`` (C, R) at ``range_m`` (C, R); 0 where not visible."""
    lam = scenario.swarm.wavelength_m
    det = scenario.detection
    out = np.zeros(range_m.shape)
    for r, radar in enumerate(scenario.radars):
        v = visible[:, r]
        if v.any():
            out[v, r] = detection.pd_radar(radar, lam, range_m[v, r], rcs_m2[v, r], det.model, det.albersheim_low_snr)
    return out


def expected_rel(rel_ideal: npt.ArrayLike, uav_count: int, tolerance_m: float, wavelength_m: float) -> np.ndarray:
    """Expected ``|AF|^2/N`` under the positioning tolerance (LOS std = tolerance / sqrt 5)."""
    los = scattering.los_std_from_tolerance(tolerance_m)
    return expected_rel_los(rel_ideal, uav_count, los, wavelength_m)


def expected_rel_los(rel_ideal: npt.ArrayLike, uav_count: int, los_std_m: npt.ArrayLike, wavelength_m: float) -> np.ndarray:
    """Expected ``|AF|^2/N`` under independent LOS errors of std ``los_std_m`` (broadcast)."""
    return scattering.expected_power(np.asarray(rel_ideal) * uav_count, uav_count, los_std_m, wavelength_m) / uav_count


@dataclass(frozen=True)
class CellRows:
    """The :class:`~mavstealth.physics.threat.ThreatMap` fields a cell's Pd needs, for some cells
    (C, R): a ThreatMap itself, or these rows of one."""

    range_min_m: np.ndarray
    visible: np.ndarray
    el_min_rad: np.ndarray
    el_max_rad: np.ndarray

    @classmethod
    def of(cls, threat: ThreatMap | CellRows, cells: np.ndarray | list[int]) -> CellRows:
        """Rows ``cells`` (an index array) of ``threat``."""
        return cls(threat.range_min_m[cells], threat.visible[cells], threat.el_min_rad[cells], threat.el_max_rad[cells])


def held_pd(scenario: Scenario, threat: ThreatMap | CellRows, peak_db: npt.ArrayLike,
            los_std_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per radar Pd (C, R), ideal and expected, of formations with worst-case ``peak_db`` (C, R,
    dB rel. incoherent; nan taken as 0 dB) at the cells' closest range; and the expected
    ``|AF|^2/N`` (C, R) they are taken from (0 where a radar does not see the cell).

    ``threat``: a :class:`ThreatMap` or :class:`CellRows`. The expected figures are taken under the
    total positioning error at each radar's elevation
    (:func:`mavstealth.physics.precision.planning_los_std_m`), or under ``los_std_m`` when given.
    """
    sw = scenario.swarm
    sigma = sw.uav_count * sw.uav_rcs_m2
    rel = np.where(threat.visible, 10 ** (np.nan_to_num(peak_db, nan=0.0) / 10), 0.0)
    pd_i = pd_per_radar(scenario, threat.range_min_m, sigma * rel, threat.visible)
    if los_std_m is None:
        el = np.maximum(np.abs(np.nan_to_num(threat.el_min_rad)), np.abs(np.nan_to_num(threat.el_max_rad)))
        los: npt.ArrayLike = precision.planning_los_std_m(scenario, el)
    else:
        los = los_std_m
    rel_e = expected_rel_los(rel, sw.uav_count, los, sw.wavelength_m)
    pd_e = pd_per_radar(scenario, threat.range_min_m, sigma * rel_e, threat.visible)
    return pd_i, pd_e, rel_e


def path_pd_figures(pd_cells: npt.ArrayLike) -> PathPd:
    """Max, mean and cumulative ``1 - prod(1 - P_i)`` of the per-cell Pd along a path."""
    pd = np.asarray(pd_cells, dtype=float)
    return PathPd(float(pd.max()), float(pd.mean()), float(detection.combine(pd, axis=0)))
