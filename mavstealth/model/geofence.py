"""A mission's geofence: one inclusion polygon with an altitude ceiling and floor (no I/O).

The fence travels with every UAV's mission (:attr:`~mavstealth.model.mission_item.Mission.fence`),
is written into the ``.plan`` ``geoFence`` (QGroundControl's format, version 2) and uploaded on
``MISSION_TYPE_FENCE`` as ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` items
(:meth:`Geofence.items`): ``param1`` the vertex count, ``x``/``y`` the vertex at int32
deg*1e7, as QGroundControl and ArduPilot exchange them. The altitudes are parameters, not
items: ``FENCE_ALT_MAX`` / ``FENCE_ALT_MIN`` (metres above home).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavstealth.model.mission_item import MavFrame, MissionItem, MissionType

MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAX_FENCE_VERTICES = 70  # ArduCopter stores up to ~84 fence points in its default storage; keep clear of it
INT32_MAX = 2**31 - 1


@dataclass(frozen=True)
class Geofence:
    """An inclusion polygon (lat/lon int32 deg*1e7, counter-clockwise, not closed) and altitudes.

    Parameters
    ----------
    vertices_e7 : tuple of (lat, lon) int pairs
        3 to :data:`MAX_FENCE_VERTICES` vertices.
    alt_max_m, alt_min_m : float
        Ceiling and floor, metres above home (``FENCE_ALT_MAX`` / ``FENCE_ALT_MIN``).
    buffer_m : float
        The distance from every planned position to the polygon's edges, at least (m).
    margin_m : float
        ``FENCE_MARGIN``: how far inside the fence the autopilot keeps (m).
    """

    vertices_e7: tuple[tuple[int, int], ...]
    alt_max_m: float
    alt_min_m: float
    buffer_m: float
    margin_m: float = 2.0

    def __post_init__(self):
        n = len(self.vertices_e7)
        if not 3 <= n <= MAX_FENCE_VERTICES:
            raise ValueError(f"fence: {n} vertices: must be 3 to {MAX_FENCE_VERTICES}")
        for k, v in enumerate(self.vertices_e7):
            if (len(v) != 2 or not all(isinstance(c, int) and not isinstance(c, bool) for c in v)
                    or not (-900_000_000 <= v[0] <= 900_000_000 and -1_800_000_000 <= v[1] <= 1_800_000_000)):
                raise ValueError(f"fence: vertices_e7[{k}] = {v!r}: must be (lat, lon) int deg*1e7 within "
                                 "[-90, 90] / [-180, 180] deg")
        for name in ("alt_max_m", "alt_min_m", "buffer_m", "margin_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"fence: {name} = {getattr(self, name)!r}: must be finite")
        if not self.alt_max_m > self.alt_min_m:
            raise ValueError(f"fence: alt_max_m = {self.alt_max_m} must be above alt_min_m = {self.alt_min_m}")
        if self.buffer_m < 0 or self.margin_m < 0:
            raise ValueError(f"fence: buffer_m = {self.buffer_m}, margin_m = {self.margin_m}: must be >= 0")

    def items(self) -> tuple[MissionItem, ...]:
        """The ``MISSION_TYPE_FENCE`` items: one inclusion vertex each, ``param1`` = vertex count."""
        n = float(len(self.vertices_e7))
        return tuple(MissionItem(seq=k, command=MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                 frame=MavFrame.GLOBAL, current=0, autocontinue=1, param1=n,
                                 x=lat, y=lon, z=0.0, mission_type=MissionType.FENCE)
                     for k, (lat, lon) in enumerate(self.vertices_e7))

    @classmethod
    def from_items(cls, items, alt_max_m: float, alt_min_m: float, buffer_m: float = 0.0,
                   margin_m: float = 2.0) -> Geofence:
        """The fence of ``items`` read back from a vehicle (one inclusion polygon)."""
        return cls(tuple((int(it.x), int(it.y)) for it in items), alt_max_m, alt_min_m, buffer_m, margin_m)

    def to_dict(self) -> dict:
        return {"vertices_e7": [list(v) for v in self.vertices_e7], "alt_max_m": self.alt_max_m,
                "alt_min_m": self.alt_min_m, "buffer_m": self.buffer_m, "margin_m": self.margin_m}

    def contains_all(self, lat_deg, lon_deg) -> bool:
        """Whether every point (sequences of degrees) is inside (:meth:`contains`, vectorized)."""
        import numpy as np

        scale = math.cos(math.radians(self.vertices_e7[0][0] * 1e-7))
        px = np.array([v[1] * 1e-7 * scale for v in self.vertices_e7])
        py = np.array([v[0] * 1e-7 for v in self.vertices_e7])
        x, y = np.asarray(lon_deg, dtype=float) * scale, np.asarray(lat_deg, dtype=float)
        inside = np.zeros(x.shape, dtype=bool)
        j = len(px) - 1
        for i in range(len(px)):
            crosses = (py[i] > y) != (py[j] > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_at = px[i] + (y - py[i]) * (px[j] - px[i]) / (py[j] - py[i])
            inside ^= crosses & (x < x_at)
            j = i
        return bool(inside.all())

    def contains(self, lat_deg: float, lon_deg: float) -> bool:
        """Whether the point is inside the polygon (even-odd rule).

        In degrees with longitude scaled by cos(latitude) of the first vertex, as ArduPilot
        checks its polygon in a local north-east plane: good to centimetres over a few km.
        """
        scale = math.cos(math.radians(self.vertices_e7[0][0] * 1e-7))
        px = [v[1] * 1e-7 * scale for v in self.vertices_e7]
        py = [v[0] * 1e-7 for v in self.vertices_e7]
        x, y = lon_deg * scale, lat_deg
        inside = False
        j = len(px) - 1
        for i in range(len(px)):
            if (py[i] > y) != (py[j] > y):
                if x < px[i] + (y - py[i]) * (px[j] - px[i]) / (py[j] - py[i]):
                    inside = not inside
            j = i
        return inside
