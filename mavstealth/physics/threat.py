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

Two geometries (the scenario's ``[propagation] model``):

* ``earth`` (default): the look directions of :mod:`mavstealth.physics.geometry`, i.e. WGS84,
  each point of the cell in its own local ENU (where missions lay the formation out when the
  reference is there), elevations through the 4/3-earth (``k_factor``) refraction, radars
  below the radar horizon of the whole cell not visible. The spans are the hull over the
  cell's boundary (``edge_points`` per edge, corners included) and the point of the cell
  closest to the radar in the plan plane, which covers the held segment wherever the path
  puts it in the cell; ranges likewise;
* ``flat_paper``: the paper's flat plane, in closed form as described above (corners and the
  closest point of the rectangle, no horizon). :func:`spans` without an origin is this one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavstealth.model.propagation import Propagation, PropagationModel
from mavstealth.physics import geometry

TWO_PI = 2.0 * np.pi
FLAT_PAPER = Propagation(model=PropagationModel.FLAT_PAPER)
EDGE_POINTS = 9  # samples per cell edge (corners included) for the earth geometry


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


def spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km=np.inf, *,
          origin=None, propagation: Propagation = FLAT_PAPER, edge_points: int = EDGE_POINTS) -> ThreatMap:
    """Threat spans of every cell toward every radar.

    Parameters
    ----------
    x0_km, x1_km, y0_km, y1_km : (C,) arrays
        Cell extents in the plan plane around the origin, km.
    altitude_m : float
        Swarm altitude in the same vertical frame as the radar heights (above the origin), m.
    radar_xyz_m : (R, 3) array
        Radar positions (east, north in the plan plane, up above the origin), m.
    threat_range_km : float
        Radars whose closest range to a cell exceeds this are not visible there.
    origin : (lat_deg, lon_deg, alt_m), optional
        The plan plane's geodetic origin (``scenario.origin``); required by the earth model.
    propagation : Propagation
        ``FLAT_PAPER`` (default here) or the earth model with its ``k_factor``.
    edge_points : int
        Samples per cell edge for the earth model (corners included, >= 2).

    Returns
    -------
    ThreatMap with arrays of shape (C, R).
    """
    if propagation.model is PropagationModel.EARTH:
        if origin is None:
            raise ValueError("the earth propagation model needs the plan plane's origin (lat_deg, lon_deg, alt_m)")
        return _earth_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km,
                            origin, propagation.k_factor, edge_points)
    return _flat_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km)


def _flat_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km) -> ThreatMap:
    """The paper's flat plane, in closed form (module docstring)."""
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


def _earth_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km, origin, k_factor,
                 edge_points) -> ThreatMap:
    """WGS84 with refraction and horizon, the hull over the sampled cell (module docstring)."""
    x0 = np.asarray(x0_km, dtype=float) * 1e3
    x1 = np.asarray(x1_km, dtype=float) * 1e3
    y0 = np.asarray(y0_km, dtype=float) * 1e3
    y1 = np.asarray(y1_km, dtype=float) * 1e3
    radars = np.asarray(radar_xyz_m, dtype=float).reshape(-1, 3)
    xr, yr, zr = (radars[:, i][None, :, None] for i in range(3))
    n = max(int(edge_points), 2)
    t = np.linspace(0.0, 1.0, n)[:-1]
    # boundary, counter-clockwise from (x0, y0), each corner once: (C, 4 (n - 1))
    bx = np.concatenate([x0[:, None] + t * (x1 - x0)[:, None], np.repeat(x1[:, None], n - 1, axis=1),
                         x1[:, None] - t * (x1 - x0)[:, None], np.repeat(x0[:, None], n - 1, axis=1)], axis=1)
    by = np.concatenate([np.repeat(y0[:, None], n - 1, axis=1), y0[:, None] + t * (y1 - y0)[:, None],
                         np.repeat(y1[:, None], n - 1, axis=1), y1[:, None] - t * (y1 - y0)[:, None]], axis=1)
    # the point of the rectangle closest to each radar in the plan plane: (C, R, 1)
    cx = np.clip(xr, x0[:, None, None], x1[:, None, None])
    cy = np.clip(yr, y0[:, None, None], y1[:, None, None])
    ex = np.concatenate([np.broadcast_to(bx[:, None, :], (len(x0), len(radars), bx.shape[1])), cx], axis=2)
    ny = np.concatenate([np.broadcast_to(by[:, None, :], ex.shape[:2] + (by.shape[1],)), cy], axis=2)
    lat0, lon0, h0 = (float(v) for v in origin)
    look = geometry.look_plan(ex, ny, float(altitude_m), xr, yr, zr, origin_lat_deg=lat0, origin_lon_deg=lon0,
                              origin_h_m=h0, model=PropagationModel.EARTH, k_factor=k_factor)
    az = look.az_rad
    rel = np.angle(np.exp(1j * (az - az[..., :1])))
    lo = az[..., 0] + rel.min(axis=-1)
    hi = az[..., 0] + rel.max(axis=-1)
    az_min = np.mod(lo, TWO_PI)
    az_max = az_min + (hi - lo)
    over = np.hypot(cx - xr, cy - yr)[..., 0] <= 1.0  # radar under the cell: every azimuth
    az_min = np.where(over, 0.0, az_min)
    az_max = np.where(over, TWO_PI, az_max)
    range_min = look.range_m.min(axis=-1)
    visible = look.visible.any(axis=-1) & (range_min <= float(threat_range_km) * 1e3)
    return ThreatMap(
        az_min_rad=az_min,
        az_max_rad=az_max,
        el_min_rad=look.el_rad.min(axis=-1),
        el_max_rad=look.el_rad.max(axis=-1),
        range_min_m=range_min,
        range_max_m=look.range_m.max(axis=-1),
        visible=visible,
    )


def scenario_spans(scenario, x0_km, x1_km, y0_km, y1_km) -> ThreatMap:
    """Spans of the given cells toward every scenario radar, in the scenario's propagation model."""
    radars = np.array([r.position_m for r in scenario.radars], dtype=float)
    o = scenario.origin
    return spans(x0_km, x1_km, y0_km, y1_km, scenario.swarm.altitude_m, radars, scenario.planner.threat_range_km,
                 origin=(o.lat_deg, o.lon_deg, o.alt_m), propagation=getattr(scenario, "propagation", Propagation()))


def threat_map(grid, scenario) -> ThreatMap:
    """Spans of every grid cell toward every scenario radar (threat range from the planner)."""
    x0, x1, y0, y1 = grid.extents_km()
    return scenario_spans(scenario, x0, x1, y0, y1)
