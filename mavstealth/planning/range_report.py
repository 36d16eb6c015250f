"""How much detection range the formations take from each radar (issue 11, "what stealth honestly remains").

Each radar detects the plain swarm (incoherent, ``N sigma``) with probability ``pd`` out to
:func:`mavstealth.physics.detection.range_for_pd` in the scenario's Pd model. Flown as a
formation, the swarm presents ``sigma_rel N sigma`` toward the radar, ``sigma_rel`` its
``|AF|^2/N``. Every Pd model here is a function of the SNR alone, and the SNR of eq. (6) goes as
``sigma / R^4``: the same Pd is reached at ``R sigma_rel^(1/4)``. The formation's figure toward a
radar is the worst of the plan's cells that the radar sees (``PlannedCell.peak_db_per_radar``:
the peak over that radar's padded sector, ideal and under the total positioning error); cells it
does not see do not count, and a radar that sees none of them takes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavstealth.model.plan import Plan
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection


def range_ratio(rel_db):
    """Detection range of a target ``rel_db`` (dB) against the plain one at the same Pd: ``10^(rel_db / 40)``
    (eq. 6: SNR ~ sigma / R^4)."""
    return 10.0 ** (np.asarray(rel_db, dtype=float) / 40.0)


@dataclass(frozen=True)
class RadarRange:
    """One radar's detection range at ``pd``, plain and against the formations as the plan flies them.

    ``plain_range_m``: the incoherent swarm's (nan: ``pd`` is not reached); ``cells``: the plan's
    cells the radar sees; ``rel_db_*``: the formations' worst ``|AF|^2/N`` over them (dB),
    ``worst_cell_*`` where it is (-1 and nan: the radar sees no cell, or the plan did not record
    the per-radar figures, ``recorded`` False); ``range_*_m`` the formation's detection range.
    """

    radar: str
    pd: float
    plain_range_m: float
    cells: tuple[int, ...]
    recorded: bool
    rel_db_ideal: float
    rel_db_expected: float
    worst_cell_ideal: int
    worst_cell_expected: int

    @property
    def seen(self) -> bool:
        """Whether the radar sees the swarm in any cell of the path."""
        return bool(self.cells)

    @property
    def range_ideal_m(self) -> float:
        return float(self.plain_range_m * range_ratio(self.rel_db_ideal))

    @property
    def range_expected_m(self) -> float:
        return float(self.plain_range_m * range_ratio(self.rel_db_expected))

    def reduction_m(self, expected: bool = True) -> float:
        """Range the formations take from the radar (negative: they give it range)."""
        return self.plain_range_m - (self.range_expected_m if expected else self.range_ideal_m)

    def reduction_fraction(self, expected: bool = True) -> float:
        return self.reduction_m(expected) / self.plain_range_m


def _worst(peaks: np.ndarray) -> tuple[float, int]:
    finite = np.isfinite(peaks)
    if not finite.any():
        return math.nan, -1
    k = int(np.nanargmax(np.where(finite, peaks, -np.inf)))
    return float(peaks[k]), k


def detection_ranges(plan: Plan, scenario: Scenario, pds=(0.5,)) -> tuple[RadarRange, ...]:
    """Per scenario radar and detection probability in ``pds`` (radar-major order), the plain and the
    formation's detection range along ``plan`` (see the module docstring)."""
    sw = scenario.swarm
    sigma_m2 = sw.uav_count * sw.uav_rcs_m2
    det = scenario.detection
    n_r = len(scenario.radars)
    recorded = all(len(c.peak_db_per_radar) == n_r and len(c.expected_peak_db_per_radar) == n_r
                   for c in plan.cells)
    if recorded:
        ideal = np.array([c.peak_db_per_radar for c in plan.cells], dtype=float).reshape(len(plan.cells), n_r)
        expected = np.array([c.expected_peak_db_per_radar for c in plan.cells], dtype=float).reshape(ideal.shape)
    else:
        ideal = expected = np.full((len(plan.cells), n_r), np.nan)
    out = []
    for r, radar in enumerate(scenario.radars):
        seen = np.isfinite(ideal[:, r]) | np.isfinite(expected[:, r])
        rel_i, k_i = _worst(ideal[:, r])
        rel_e, k_e = _worst(expected[:, r])
        for pd in pds:
            try:
                plain = detection.range_for_pd(radar, sw.wavelength_m, sigma_m2, float(pd), det.model,
                                               det.albersheim_low_snr)
            except ValueError:
                plain = math.nan
            out.append(RadarRange(radar=radar.name, pd=float(pd), plain_range_m=float(plain),
                                  cells=tuple(int(k) for k in np.flatnonzero(seen)), recorded=recorded,
                                  rel_db_ideal=rel_i, rel_db_expected=rel_e, worst_cell_ideal=k_i,
                                  worst_cell_expected=k_e))
    return tuple(out)
