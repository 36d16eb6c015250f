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
  It stays the paper's: never padded, no ground reflection.

Robust sectors (earth model)
----------------------------
What is not known exactly pads the spans by an angular margin (:class:`Uncertainty`), derived
per boundary sample from the geometry (``d`` ground distance, ``dh = |h_r - h_s|`` the height
difference, ``R_min = a (1 - e^2)`` the smallest WGS84 radius of curvature, ``delta`` the
radar's horizontal position uncertainty, ``delta_h`` its mast height uncertainty, ``psi`` the
formation's heading error):

* refraction, ``k`` anywhere in ``[k_min, k_max]``: the elevation grows with ``k``
  (``el_k - el_1 ~ (1 - 1/k) d / (2 R)``), so the spans are taken at ``k_min`` and ``k_max``
  too: downward ``el(k) - el(k_min) ~ (1/k_min - 1/k) d / (2 R)``, upward
  ``el(k_max) - el(k) ~ (1/k - 1/k_max) d / (2 R)`` (exact on the equivalent sphere; 0.045 deg
  at 40 km for k in [1, 4/3]); no effect on the azimuth;
* radar position, anywhere within ``delta`` of its stated site: azimuth ``asin(delta / d)``
  (the whole circle when ``d <= delta``); elevation, by the mean value theorem on
  ``el(d) ~ (h_r - h_s)/d - d/(2 k R)``: ``delta (dh / (d - delta)^2 + 1 / (2 k_min R_min))``;
* mast height, within ``delta_h``: elevation ``delta_h / (d - delta)``
  (``d el / d h_r = cos^2(el) / d <= 1 / d``); no effect on the azimuth;
* heading: a formation yawed by ``psi`` about the local vertical sees every radar ``psi`` off
  in azimuth, at the same elevation. (Along a held segment the entry and exit layouts, each in
  its own local ENU, interpolate without rotation to first order: the residual yaw is
  ``O(theta^2)`` for the segment's central angle ``theta``, 6e-7 rad over 5 km; ``psi`` is the
  stated bound on the rest, e.g. common controller and estimator biases.)

The terms are combined as a worst case: their sum, each a bound on its own (the cross terms are
second order), added to every boundary sample's direction before the hull is taken. The
margin a cell reports (``margin_az_rad``, ``margin_el_rad``) is how far the padded span reaches
beyond the unpadded one (the larger of its two sides). The visibility takes the largest
horizon (``k_max``, the mast ``delta_h`` higher) and the range ``delta`` closer; ranges and
Pd stay those of the stated site.

Ground reflection: the four-path model (``[propagation] ground_reflection``)
---------------------------------------------------------------------------
Over flat ground or sea at grazing angles of 0.1-0.3 deg the reflected rays are as strong as
the direct one. Assumptions: a smooth surface (no roughness loss), reflection coefficient
``Gamma = -1`` (horizontal polarization at grazing incidence, and vertical below the Brewster
angle; any ``|Gamma| <= 1`` is covered by the bound below), no divergence loss (``D = 1``). The
wave reaches the swarm along the direct unit vector ``u_d`` and from the image direction
``u_i`` (the radar mirrored below the tangent plane at the specular point,
:func:`mavstealth.physics.geometry.image_elevation_rad`: same azimuth, elevation ``el_i``), and
is scattered back along both. The monostatic two-way field has four terms,

    E ~ AF(u_d) + 2 Gamma e^{j Delta} AF_m + Gamma^2 e^{j 2 Delta} AF(u_i),
    AF_m = sum_n exp(j pi C_n) exp(j k b_n . (u_d + u_i)),

``Delta`` the path difference phase: direct-direct, image-image and the two mixed paths
(out on one ray, back on the other), whose phase is the *mixed direction*
``m = (u_d + u_i) / 2``: the same azimuth, elevation exactly ``(el_d + el_i) / 2``, length
``cos((el_d - el_i) / 2)``. That length is 1 to within ``(el_d - el_i)^2 / 8``: the pattern at
``m`` is the one at its direction with a phase error under ``2 k |b| (el_d - el_i)^2 / 8``
(0.05 rad for a 26 m formation at 1 GHz 1 km from a 10 m mast, far less beyond). Whatever
``Delta``, ``|E| <= |AF(u_d)| + 2 |AF_m| + |AF(u_i)|``: the nulls must hold toward all three.
The spans therefore gain the image elevations (``image_el_min_rad`` / ``image_el_max_rad``,
padded as the direct ones, with ``h_r + h_s`` for ``dh``); :meth:`ThreatMap.elevation_bands`
gives each radar's direct, mixed and image elevation bands (overlapping ones merged), which
become one formation sector each, over the direct azimuth span. The propagation factor itself
(up to ``|1 + Gamma e^{j Delta}|^4 = 16`` for a point target) is not in the Pd figures, for
the stealth and the baseline swarm alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavstealth.model.propagation import Propagation, PropagationModel
from mavstealth.physics import geometry
from mavstealth.physics.geodesy import WGS84_A_M, WGS84_F

TWO_PI = 2.0 * np.pi
HALF_PI = 0.5 * np.pi
#: The smallest radius of curvature of the WGS84 ellipsoid (the meridian's at the equator), m.
R_MIN_M = WGS84_A_M * (1.0 - WGS84_F * (2.0 - WGS84_F))


@dataclass(frozen=True)
class Uncertainty:
    """What the threat sectors are padded for (module docstring, "Robust sectors"), SI units.

    ``k_factor_min`` / ``k_factor_max`` the refraction range (None: the propagation's own
    nominal ``k``, no refraction margin), ``radar_position_m`` / ``radar_alt_m`` each radar's
    horizontal position and mast height bound (one value for all radars, or one per radar),
    ``heading_error_rad`` the formation's yaw bound.
    """

    k_factor_min: float | None = None
    k_factor_max: float | None = None
    radar_position_m: float | tuple[float, ...] = 0.0
    radar_alt_m: float | tuple[float, ...] = 0.0
    heading_error_rad: float = 0.0

    def __post_init__(self):
        for name in ("radar_position_m", "radar_alt_m", "heading_error_rad"):
            v = np.asarray(getattr(self, name), dtype=float)
            if not (np.isfinite(v).all() and (v >= 0).all()):
                raise ValueError(f"{name} = {getattr(self, name)!r}: must be finite and >= 0")
        for name in ("k_factor_min", "k_factor_max"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number > 0")

    @classmethod
    def from_scenario(cls, scenario) -> "Uncertainty":
        """The scenario's stated uncertainties: ``[propagation] k_factor_min/max``, each radar's
        ``position_uncertainty_m`` / ``alt_uncertainty_m`` and ``swarm.heading_error_deg``."""
        p = scenario.propagation
        return cls(
            k_factor_min=p.k_factor_min, k_factor_max=p.k_factor_max,
            radar_position_m=tuple(float(r.position_uncertainty_m) for r in scenario.radars),
            radar_alt_m=tuple(float(r.alt_uncertainty_m) for r in scenario.radars),
            heading_error_rad=float(np.radians(scenario.swarm.heading_error_deg)),
        )
FLAT_PAPER = Propagation(model=PropagationModel.FLAT_PAPER)
EDGE_POINTS = 9  # samples per cell edge (corners included) for the earth geometry


@dataclass(frozen=True)
class ThreatMap:
    """Per cell and radar spans, arrays of shape (cells, radars), SI units (m, rad).

    ``visible[c, r]`` is False where the radar lies farther than the threat range from the
    whole cell (it is then ignored in that cell). The angular spans are padded by
    ``margin_az_rad`` / ``margin_el_rad`` (module docstring, "Robust sectors"; 0 unpadded);
    ``image_el_min_rad`` / ``image_el_max_rad`` span the ground-reflected ray's elevations
    (nan without ground reflection).
    """

    az_min_rad: np.ndarray
    az_max_rad: np.ndarray
    el_min_rad: np.ndarray
    el_max_rad: np.ndarray
    range_min_m: np.ndarray
    range_max_m: np.ndarray
    visible: np.ndarray
    margin_az_rad: np.ndarray | None = None
    margin_el_rad: np.ndarray | None = None
    image_el_min_rad: np.ndarray | None = None
    image_el_max_rad: np.ndarray | None = None

    def __post_init__(self):
        shape = np.shape(self.visible)
        for name, fill in (("margin_az_rad", 0.0), ("margin_el_rad", 0.0), ("image_el_min_rad", np.nan),
                           ("image_el_max_rad", np.nan)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(shape, fill))
        for name in ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible",
                     "margin_az_rad", "margin_el_rad", "image_el_min_rad", "image_el_max_rad"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def elevation_bands(self, cell: int, radar: int) -> tuple[tuple[float, float], ...]:
        """The elevation bands the nulls toward ``radar`` must cover from ``cell``, low to high.

        The direct span alone; with ground reflection also the image span and the mixed
        directions' ``[(el_min + image_el_min) / 2, (el_max + image_el_max) / 2]`` (module
        docstring), overlapping bands merged. All share the radar's azimuth span.
        """
        direct = (float(self.el_min_rad[cell, radar]), float(self.el_max_rad[cell, radar]))
        i0, i1 = float(self.image_el_min_rad[cell, radar]), float(self.image_el_max_rad[cell, radar])
        if not (np.isfinite(i0) and np.isfinite(i1)):
            return (direct,)
        bands = sorted([direct, (i0, i1), (0.5 * (direct[0] + i0), 0.5 * (direct[1] + i1))])
        merged = [bands[0]]
        for lo, hi in bands[1:]:
            if lo <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
            else:
                merged.append((lo, hi))
        return tuple(merged)

    def margins_deg(self) -> tuple[np.ndarray, np.ndarray]:
        """Per cell, the largest azimuth and elevation margin over the radars that see it, deg (C,)."""
        vis = self.visible
        az = np.where(vis, self.margin_az_rad, 0.0).max(axis=1, initial=0.0)
        el = np.where(vis, self.margin_el_rad, 0.0).max(axis=1, initial=0.0)
        return np.degrees(az), np.degrees(el)

    @property
    def shape(self) -> tuple[int, int]:
        return self.visible.shape

    def radars_of(self, cell: int) -> np.ndarray:
        """Indices of the radars that see ``cell``."""
        return np.flatnonzero(self.visible[cell])


def spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km=np.inf, *,
          origin=None, propagation: Propagation = FLAT_PAPER, edge_points: int = EDGE_POINTS,
          uncertainty: Uncertainty | None = None) -> ThreatMap:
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
    uncertainty : Uncertainty, optional
        What the earth model's spans are padded for (None: nothing). ``propagation
        .ground_reflection`` adds the image elevations (earth model).

    Returns
    -------
    ThreatMap with arrays of shape (C, R).
    """
    if propagation.model is PropagationModel.EARTH:
        if origin is None:
            raise ValueError("the earth propagation model needs the plan plane's origin (lat_deg, lon_deg, alt_m)")
        return _earth_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km,
                            origin, propagation, edge_points, uncertainty or Uncertainty())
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


def _earth_spans(x0_km, x1_km, y0_km, y1_km, altitude_m, radar_xyz_m, threat_range_km, origin,
                 propagation: Propagation, edge_points, unc: Uncertainty) -> ThreatMap:
    """WGS84 with refraction and horizon, the hull over the sampled cell, padded (module docstring)."""
    x0 = np.asarray(x0_km, dtype=float) * 1e3
    x1 = np.asarray(x1_km, dtype=float) * 1e3
    y0 = np.asarray(y0_km, dtype=float) * 1e3
    y1 = np.asarray(y1_km, dtype=float) * 1e3
    radars = np.asarray(radar_xyz_m, dtype=float).reshape(-1, 3)
    n_radars = len(radars)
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
    ex = np.concatenate([np.broadcast_to(bx[:, None, :], (len(x0), n_radars, bx.shape[1])), cx], axis=2)
    ny = np.concatenate([np.broadcast_to(by[:, None, :], ex.shape[:2] + (by.shape[1],)), cy], axis=2)
    lat0, lon0, h0 = (float(v) for v in origin)
    reflect = bool(propagation.ground_reflection)

    k = propagation.k_factor
    k_lo = k if unc.k_factor_min is None else min(float(unc.k_factor_min), k)
    k_hi = k if unc.k_factor_max is None else max(float(unc.k_factor_max), k)
    nominal = geometry.look_plan(ex, ny, float(altitude_m), xr, yr, zr, origin_lat_deg=lat0, origin_lon_deg=lon0,
                                 origin_h_m=h0, model=PropagationModel.EARTH, k_factor=k, image=reflect)
    delta = np.broadcast_to(np.asarray(unc.radar_position_m, dtype=float), (n_radars,))[None, :, None]
    delta_h = np.broadcast_to(np.asarray(unc.radar_alt_m, dtype=float), (n_radars,))[None, :, None]

    # ---- per sample margins (module docstring): position, mast height, heading --------------------
    d = nominal.ground_range_m
    near = np.maximum(d - delta, 1.0)  # the displaced radar's closest ground distance (>= 1 m)
    with np.errstate(invalid="ignore", divide="ignore"):
        az_pos = np.where(d > delta, np.arcsin(np.minimum(delta / np.maximum(d, 1e-9), 1.0)), np.pi)
    az_pad = az_pos + float(unc.heading_error_rad)
    curv = 1.0 / (2.0 * k_lo * R_MIN_M)
    el_pad = delta * (np.abs(zr - float(altitude_m)) / near**2 + curv) + delta_h / near
    el_pad = np.where(d > delta, el_pad, np.pi)  # the radar may be under the cell: straight down/up

    # ---- azimuth: hull of az +- pad over the samples, unwrapped around the first one --------------
    az = nominal.az_rad
    rel = np.angle(np.exp(1j * (az - az[..., :1])))
    lo0, hi0 = az[..., 0] + rel.min(axis=-1), az[..., 0] + rel.max(axis=-1)
    lo, hi = az[..., 0] + (rel - az_pad).min(axis=-1), az[..., 0] + (rel + az_pad).max(axis=-1)
    over = np.hypot(cx - xr, cy - yr)[..., 0] <= 1.0 + delta[..., 0]  # radar (maybe) under the cell
    full = over | (hi - lo >= TWO_PI)
    az_min = np.where(full, 0.0, np.mod(lo, TWO_PI))
    az_max = np.where(full, TWO_PI, np.mod(lo, TWO_PI) + (hi - lo))
    margin_az = np.maximum(lo0 - lo, hi - hi0)  # pi where the radar may be under the cell

    # ---- elevation: refraction range (exact at k_lo, k_hi) plus the pads ----------------------------
    def el_span(el_nom, el_lo, el_hi, pad):
        # the hull over k in [k_lo, k_hi] (the elevation is monotonic in k), padded; nan samples
        # (no reflected ray at that k) drop out, a span without any sample is nan
        e0 = np.fmin(np.fmin(el_nom, el_lo), el_hi) - pad
        e1 = np.fmax(np.fmax(el_nom, el_lo), el_hi) + pad
        lo_ = np.where(np.isnan(e0), np.inf, e0).min(axis=-1)
        hi_ = np.where(np.isnan(e1), -np.inf, e1).max(axis=-1)
        empty = np.isinf(lo_)
        return (np.where(empty, np.nan, np.clip(lo_, -HALF_PI, HALF_PI)),
                np.where(empty, np.nan, np.clip(hi_, -HALF_PI, HALF_PI)))

    def at(fn, kk):
        return fn(nominal, kk) if kk != k else None

    el_lo = at(geometry.elevation_at_k, k_lo)
    el_hi = at(geometry.elevation_at_k, k_hi)
    el_min, el_max = el_span(nominal.el_rad, nominal.el_rad if el_lo is None else el_lo,
                             nominal.el_rad if el_hi is None else el_hi, el_pad)
    margin_el = np.maximum(nominal.el_rad.min(axis=-1) - el_min, el_max - nominal.el_rad.max(axis=-1))
    image_min = image_max = None
    if reflect:
        # the image's height difference is h_r + h_s (module docstring)
        pad_i = delta * ((np.maximum(zr, 0.0) + float(altitude_m)) / near**2 + curv) + delta_h / near
        pad_i = np.where(d > delta, pad_i, np.pi)
        im_lo = at(geometry.image_elevation_at_k, k_lo)
        im_hi = at(geometry.image_elevation_at_k, k_hi)
        image_min, image_max = el_span(nominal.image_el_rad, nominal.image_el_rad if im_lo is None else im_lo,
                                       nominal.image_el_rad if im_hi is None else im_hi, pad_i)

    # ---- visibility: the largest horizon (k_hi, the mast delta_h higher), delta closer ------------
    range_min = nominal.range_m.min(axis=-1)
    seen = nominal.visible
    if k_hi != k or (delta_h > 0).any():
        seen = geometry.visible_at(nominal, k_hi, delta_h)
    visible = seen.any(axis=-1) & (range_min - delta[..., 0] <= float(threat_range_km) * 1e3)
    return ThreatMap(
        az_min_rad=az_min,
        az_max_rad=az_max,
        el_min_rad=el_min,
        el_max_rad=el_max,
        range_min_m=range_min,
        range_max_m=nominal.range_m.max(axis=-1),
        visible=visible,
        margin_az_rad=margin_az,
        margin_el_rad=margin_el,
        image_el_min_rad=image_min,
        image_el_max_rad=image_max,
    )


def scenario_spans(scenario, x0_km, x1_km, y0_km, y1_km) -> ThreatMap:
    """Spans of the given cells toward every scenario radar, in the scenario's propagation model,
    padded for the scenario's stated uncertainties (:meth:`Uncertainty.from_scenario`)."""
    radars = np.array([r.position_m for r in scenario.radars], dtype=float)
    o = scenario.origin
    return spans(x0_km, x1_km, y0_km, y1_km, scenario.swarm.altitude_m, radars, scenario.planner.threat_range_km,
                 origin=(o.lat_deg, o.lon_deg, o.alt_m), propagation=getattr(scenario, "propagation", Propagation()),
                 uncertainty=Uncertainty.from_scenario(scenario))


def threat_map(grid, scenario) -> ThreatMap:
    """Spans of every grid cell toward every scenario radar (threat range from the planner)."""
    x0, x1, y0, y1 = grid.extents_km()
    return scenario_spans(scenario, x0, x1, y0, y1)
