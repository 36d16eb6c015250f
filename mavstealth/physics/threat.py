"""Threat geometry: how each radar sees the swarm while it crosses a cell (paper section 4.1).

For a cell ``[x0, x1] x [y0, y1]`` flown at altitude ``h`` and a radar at ``(xr, yr, zr)``:

* azimuth span: the directions from the points of the cell toward the radar. The cell is
  convex, so for a radar outside it the span is set by the four corners (width < 180 deg);
  a radar over the cell sees every azimuth;
* range span: from the closest point of the cell (horizontal distance to the rectangle) to the
  farthest corner, with the height difference ``zr - h``;
* elevation span: ``atan2(zr - h, horizontal distance)`` over the same horizontal distances.

Directions point from the swarm toward the radar, in the swarm's ENU frame (azimuth from +x
counter-clockwise, elevation above the horizon), as the paper's "the radar is located in the
(theta, phi) direction of the UAV swarm"; a ground radar under a flying swarm therefore has a
negative elevation. ``|AF(-r)| = |AF(r)|``, so the opposite convention gives the same RCS.

Azimuth spans are ``[az_min, az_max]`` with ``0 <= az_min < 2 pi`` and ``az_max`` possibly
above ``2 pi`` (a span across east wraps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class ThreatMap:
    """Per cell and radar spans, arrays of shape (cells, radars), SI units (m, rad).

    ``visible[c, r]`` is False where the radar lies farther than the threat range from the
    whole cell (it is then ignored in that cell).
    """

    az_min_rad: np.ndarray
    az_max_rad: np.ndarray
    el_min_rad: np.ndarray
    el_max_rad: np.ndarray
    range_min_m: np.ndarray
    range_max_m: np.ndarray
    visible: np.ndarray

    def __post_init__(self):
        for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def shape(self) -> tuple[int, int]:
        return self.visible.shape

    def radars_of(self, cell: int) -> np.ndarray:
        """Indices of the radars that see ``cell``."""
        return np.flatnonzero(self.visible[cell])


def spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km=np.inf) -> ThreatMap:
    """Threat spans of every cell toward every radar.

    Parameters
    ----------
    x0_km, x1_km, y0_km, y1_km : (C,) arrays
        Cell extents, km.
    altitude_m : float
        Swarm altitude in the same vertical frame as the radar heights, m.
    radar_xyz_m : (R, 3) array
        Radar positions (east, north, up), m.
    threat_range_km : float
        Radars whose closest range to a cell exceeds this are not visible there.

    Returns
    -------
    ThreatMap with arrays of shape (C, R).
    """
    x0 = np.asarray(x0_km, dtype=float)[:, None] * 1e3
    x1 = np.asarray(x1_km, dtype=float)[:, None] * 1e3
    y0 = np.asarray(y0_km, dtype=float)[:, None] * 1e3
    y1 = np.asarray(y1_km, dtype=float)[:, None] * 1e3
    radars = np.asarray(radar_xyz_m, dtype=float).reshape(-1, 3)
    xr, yr, zr = radars[:, 0][None, :], radars[:, 1][None, :], radars[:, 2][None, :]
    dz = zr - float(altitude_m)

    # Horizontal distance from the radar to the closest point of the rectangle and to the
    # farthest corner.
    ddx = np.maximum.reduce([x0 - xr, np.zeros_like(x0 - xr), xr - x1])
    ddy = np.maximum.reduce([y0 - yr, np.zeros_like(y0 - yr), yr - y1])
    h_min = np.hypot(ddx, ddy)
    h_max = np.hypot(np.maximum(np.abs(xr - x0), np.abs(xr - x1)), np.maximum(np.abs(yr - y0), np.abs(yr - y1)))
    range_min = np.hypot(h_min, dz)
    range_max = np.hypot(h_max, dz)

    el_a = np.arctan2(dz, h_min)
    el_b = np.arctan2(dz, h_max)
    el_min = np.minimum(el_a, el_b)
    el_max = np.maximum(el_a, el_b)

    # Azimuth toward the radar from the four corners; unwrap around the first corner.
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    angles = np.stack([np.arctan2(yr - cy, xr - cx) for cx, cy in corners], axis=0)
    rel = np.angle(np.exp(1j * (angles - angles[0])))
    lo = angles[0] + rel.min(axis=0)
    hi = angles[0] + rel.max(axis=0)
    az_min = np.mod(lo, TWO_PI)
    az_max = az_min + (hi - lo)
    over = h_min <= 1.0  # radar over the cell (or within 1 m of its edge): every azimuth
    az_min = np.where(over, 0.0, az_min)
    az_max = np.where(over, TWO_PI, az_max)
    # Over the cell, h_min = 0 and el_a = +-90 deg already covers straight up or down.

    visible = range_min <= float(threat_range_km) * 1e3
    return ThreatMap(
        az_min_rad=az_min,
        az_max_rad=az_max,
        el_min_rad=el_min,
        el_max_rad=el_max,
        range_min_m=range_min,
        range_max_m=range_max,
        visible=visible,
    )


def threat_map(grid, scenario) -> ThreatMap:
    """Spans of every grid cell toward every scenario radar (threat range from the planner)."""
    x0, x1, y0, y1 = grid.extents_km()
    radars = np.array([r.position_m for r in scenario.radars], dtype=float)
    return spans(x0, x1, y0, y1, scenario.swarm.altitude_m, radars, scenario.planner.threat_range_km)
