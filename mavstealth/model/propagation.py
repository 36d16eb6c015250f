"""How radar waves travel to the swarm: the scenario's ``[propagation]`` table (types only).

The geometry that uses these choices is :mod:`mavstealth.physics.geometry`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

#: Standard atmosphere: the effective earth radius is 4/3 of the true one (ITU-R P.834).
STANDARD_K_FACTOR = 4.0 / 3.0
#: The default refraction range the sectors are padded for: from a straight line of sight
#: (k = 1, no bending) to the standard atmosphere (k = 4/3), widened to hold ``k_factor``.
DEFAULT_K_FACTOR_RANGE = (1.0, STANDARD_K_FACTOR)


class PropagationModel(enum.Enum):
    """Which geometry the radar look directions come from."""

    EARTH = "earth"  # WGS84 positions, refraction through an effective earth radius, radar horizon
    FLAT_PAPER = "flat_paper"  # the paper's flat plane, straight lines, no horizon (paper fidelity)


@dataclass(frozen=True)
class Propagation:
    """``model`` and the effective earth radius factor ``k_factor`` (1: straight line of sight).

    ``k_factor_min`` / ``k_factor_max``: the refraction range the threat sectors are padded for
    (None: :data:`DEFAULT_K_FACTOR_RANGE` widened to hold ``k_factor``; resolved here, so the
    fields always hold numbers). ``ground_reflection``: the four-path model over a flat, smooth
    ground or sea (:mod:`mavstealth.physics.threat`): the nulls also cover the radar's image
    and the mixed two-way directions.
    """

    model: PropagationModel = PropagationModel.EARTH
    k_factor: float = STANDARD_K_FACTOR
    k_factor_min: float | None = None
    k_factor_max: float | None = None
    ground_reflection: bool = False

    def __post_init__(self):
        if not isinstance(self.model, PropagationModel):
            raise ValueError(f"model = {self.model!r}: must be a PropagationModel")
        if not (math.isfinite(self.k_factor) and self.k_factor > 0):
            raise ValueError(f"k_factor = {self.k_factor!r}: must be a finite number > 0")
        if self.k_factor_min is None:
            object.__setattr__(self, "k_factor_min", min(DEFAULT_K_FACTOR_RANGE[0], self.k_factor))
        if self.k_factor_max is None:
            object.__setattr__(self, "k_factor_max", max(DEFAULT_K_FACTOR_RANGE[1], self.k_factor))
        for name in ("k_factor_min", "k_factor_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number > 0")
        if not self.k_factor_min <= self.k_factor <= self.k_factor_max:
            raise ValueError(f"k_factor = {self.k_factor!r}: must lie in [k_factor_min, k_factor_max] = "
                             f"[{self.k_factor_min!r}, {self.k_factor_max!r}]")
        if not isinstance(self.ground_reflection, bool):
            raise ValueError(f"ground_reflection = {self.ground_reflection!r}: must be true or false")
