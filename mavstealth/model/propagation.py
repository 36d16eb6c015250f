"""How radar waves travel to the swarm: the scenario's ``[propagation]`` table (types only).

The geometry that uses these choices is :mod:`mavstealth.physics.geometry`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

#: Standard atmosphere: the effective earth radius is 4/3 of the true one (ITU-R P.834).
STANDARD_K_FACTOR = 4.0 / 3.0


class PropagationModel(enum.Enum):
    """Which geometry the radar look directions come from."""

    EARTH = "earth"  # WGS84 positions, refraction through an effective earth radius, radar horizon
    FLAT_PAPER = "flat_paper"  # the paper's flat plane, straight lines, no horizon (paper fidelity)


@dataclass(frozen=True)
class Propagation:
    """``model`` and the effective earth radius factor ``k_factor`` (1: straight line of sight)."""

    model: PropagationModel = PropagationModel.EARTH
    k_factor: float = STANDARD_K_FACTOR

    def __post_init__(self):
        if not isinstance(self.model, PropagationModel):
            raise ValueError(f"model = {self.model!r}: must be a PropagationModel")
        if not (math.isfinite(self.k_factor) and self.k_factor > 0):
            raise ValueError(f"k_factor = {self.k_factor!r}: must be a finite number > 0")
