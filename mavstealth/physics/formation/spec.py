"""What a formation must satisfy: threat sectors and the formation spec (plain, picklable data)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mavstealth.model.errors import SynthesisError
from mavstealth.physics import separation

ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class Sector:
    """A threat sector: the directions in which a radar is seen from the swarm.

    Azimuth in the ENU frame from +x (east) counter-clockwise; ``az_max_rad`` may exceed
    ``2 pi`` (or ``az_min_rad`` be negative) to wrap through east. Elevation above the horizon;
    its sign does not matter since ``|AF(-r)| = |AF(r)|``. A zero span means a single cut.
    """

    az_min_rad: float
    az_max_rad: float
    el_min_rad: float
    el_max_rad: float

    def __post_init__(self):
        for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise SynthesisError(f"Sector.{name} = {value!r}: must be a number (radians)")
            if not math.isfinite(value):
                raise SynthesisError(f"Sector.{name} = {value!r}: must be finite")
            object.__setattr__(self, name, float(value))
        if self.az_max_rad < self.az_min_rad:
            raise SynthesisError(
                f"Sector.az_max_rad = {self.az_max_rad!r}: must be >= az_min_rad = {self.az_min_rad!r} "
                "(add 2 pi to wrap through east)"
            )
        if self.az_max_rad - self.az_min_rad > 2 * math.pi + 1e-12:
            raise SynthesisError(
                f"Sector azimuth span {self.az_max_rad - self.az_min_rad!r} rad: must be at most 2 pi"
            )
        if self.el_max_rad < self.el_min_rad:
            raise SynthesisError(
                f"Sector.el_max_rad = {self.el_max_rad!r}: must be >= el_min_rad = {self.el_min_rad!r}"
            )
        for name in ("el_min_rad", "el_max_rad"):
            if abs(getattr(self, name)) > math.pi / 2 + 1e-12:
                raise SynthesisError(f"Sector.{name} = {getattr(self, name)!r}: must lie in [-pi/2, pi/2]")

    @classmethod
    def from_deg(cls, az_min_deg: float, az_max_deg: float, el_min_deg: float = 0.0,
                 el_max_deg: float = 0.0) -> "Sector":
        return cls(math.radians(az_min_deg), math.radians(az_max_deg),
                   math.radians(el_min_deg), math.radians(el_max_deg))

    @property
    def solid_angle_sr(self) -> float:
        """Solid angle of the sector (0 for a cut of zero span)."""
        return (self.az_max_rad - self.az_min_rad) * abs(math.sin(self.el_max_rad) - math.sin(self.el_min_rad))


@dataclass(frozen=True)
class FormationSpec:
    """What a formation must satisfy.

    ``box_m`` is the extent (east, north, up) of the box centred on the swarm reference point;
    ``tolerance_m`` the radius of the ball each UAV stays in (the paper's lambda/10).
    """

    uav_count: int
    wavelength_m: float
    box_m: tuple[float, float, float]
    min_separation_m: float
    phase_bits: bool = False
    tolerance_m: float = 0.0

    def __post_init__(self):
        if isinstance(self.uav_count, bool) or not isinstance(self.uav_count, (int, np.integer)) or self.uav_count < 1:
            raise SynthesisError(f"FormationSpec.uav_count = {self.uav_count!r}: must be an integer >= 1")
        object.__setattr__(self, "uav_count", int(self.uav_count))
        for name in ("wavelength_m", "min_separation_m", "tolerance_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise SynthesisError(f"FormationSpec.{name} = {value!r}: must be a number")
            object.__setattr__(self, name, float(value))
        if not (math.isfinite(self.wavelength_m) and self.wavelength_m > 0):
            raise SynthesisError(f"FormationSpec.wavelength_m = {self.wavelength_m!r}: must be > 0")
        try:
            box = tuple(float(b) for b in self.box_m)
        except (TypeError, ValueError):
            box = ()
        if len(box) != 3 or not all(math.isfinite(b) and b >= 0 for b in box):
            raise SynthesisError(f"FormationSpec.box_m = {self.box_m!r}: must be three extents >= 0 (m)")
        object.__setattr__(self, "box_m", box)
        if not (math.isfinite(self.min_separation_m) and self.min_separation_m >= 0):
            raise SynthesisError(f"FormationSpec.min_separation_m = {self.min_separation_m!r}: must be >= 0")
        if not (math.isfinite(self.tolerance_m) and self.tolerance_m >= 0):
            raise SynthesisError(f"FormationSpec.tolerance_m = {self.tolerance_m!r}: must be >= 0")
        object.__setattr__(self, "phase_bits", bool(self.phase_bits))

    @classmethod
    def from_swarm(cls, swarm) -> "FormationSpec":
        """The spec of a scenario's :class:`~mavstealth.model.scenario.Swarm`.

        Formations are synthesized at the planning separation (``min_separation_m`` plus the
        swarm's ``separation_margin_m``), so that flying them within the tolerance keeps every
        pair above ``min_separation_m``.
        """
        return cls(
            uav_count=swarm.uav_count,
            wavelength_m=swarm.wavelength_m,
            box_m=tuple(swarm.box_m),
            min_separation_m=swarm.planning_separation_m,
            phase_bits=swarm.phase_bits,
            tolerance_m=swarm.tolerance_m,
        )

    @property
    def half_box_m(self) -> np.ndarray:
        return 0.5 * np.asarray(self.box_m, dtype=float)


def _as_sectors(sectors) -> tuple[Sector, ...]:
    if isinstance(sectors, Sector):
        sectors = (sectors,)
    sectors = tuple(sectors)
    if not sectors:
        raise SynthesisError("sectors = (): at least one threat sector is needed")
    for i, s in enumerate(sectors):
        if not isinstance(s, Sector):
            raise SynthesisError(f"sectors[{i}] = {s!r}: must be a Sector")
    return sectors


def _min_sep(offsets: np.ndarray) -> float:
    if offsets.shape[0] < 2:
        return math.inf
    return float(separation.min_separation_m(offsets))


def _check_capacity(spec: FormationSpec) -> None:
    if spec.uav_count < 2 or spec.min_separation_m == 0:
        return
    d = spec.min_separation_m
    vol = math.prod(b + d for b in spec.box_m)
    capacity = 0.7405 * vol / (math.pi / 6 * d**3)  # sphere packing bound (Kepler density)
    if capacity < spec.uav_count:
        raise SynthesisError(
            f"box_m = {list(spec.box_m)} cannot hold {spec.uav_count} UAVs {d:g} m apart "
            f"(at most ~{int(capacity)} by the sphere-packing bound)"
        )
