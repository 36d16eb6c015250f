"""Where each radar is seen from the swarm: look direction, range and visibility.

This module owns every radar-to-swarm direction (docs/design.md section 3, "Geometry: the radars
are where the flown swarm sees them"); nothing else computes one.

Frames
------
Directions point from the swarm toward the radar and are expressed in the frame that the
formation offsets live in: the local ENU (x east, y north, z up) at the swarm's reference
point, exactly as missions lay the offsets out (``geodesy.reference_to_geodetic`` maps a
plan-plane reference point to latitude/longitude at ``origin.alt_m + up``, then
``geodesy.local_enu_to_geodetic`` applies the offsets in the local ENU there). Azimuth from +x
(east) counter-clockwise, elevation above the local horizontal (negative: look-down), as
:mod:`mavstealth.physics.scattering` and :mod:`mavstealth.physics.threat` use them. A compass
azimuth ``A`` (clockwise from north, pymap3d's ``geodetic2aer``) is ``pi/2 - A`` here.

Straight line (``k_factor = 1``)
--------------------------------
WGS84 through pymap3d: both points to ECEF (``geodetic2ecef``), the difference vector rotated
into the swarm point's ENU frame. This is ``pymap3d.geodetic2aer``'s geometry, with the
difference taken once (``tests/test_geometry.py`` checks it against ``geodetic2aer``).

Refraction: the effective earth radius
--------------------------------------
A standard atmosphere's refractive index falls with height, so rays bend toward the earth
with a curvature ``(1 - 1/k) / R``. Bean and Dutton's equivalent-earth construction replaces
the earth's radius ``R`` by ``k R`` and draws the rays straight, keeping the ground distance
``d`` and both heights above the surface; ``k = 4/3`` is the standard atmosphere. On that
sphere, for a swarm at height ``h_s`` and a radar at ``h_r`` (above the smooth surface),
``R_e = k R``, central angle ``g = d / R_e``, the radar seen from the swarm lies at

    horizontal  = (R_e + h_r) sin g
    vertical    = (h_r - h_s) - 2 (R_e + h_r) sin^2(g / 2)          [= (R_e + h_r) cos g - (R_e + h_s)]
    el_k(d)     = atan2(vertical, horizontal)
                ~ (h_r - h_s) / d - d / (2 k R)                     (small angles)

``R`` is the ellipsoid's radius of curvature in the vertical plane of the look direction at
the swarm (Euler: ``1/R = cos^2 A / M + sin^2 A / N``, ``A`` the compass azimuth, ``M``, ``N`` the
meridian and prime-vertical radii) plus the surface height. The WGS84 straight line gives the
exact ``el_1``; ``d`` and ``h_r`` are read off it on the same sphere
(``g = atan2(rho, R + h_s + u)``, ``rho``, ``u`` the horizontal and vertical ENU components), and
the refracted elevation is

    el = el_WGS84 + (el_k(d) - el_1(d)),     el_k - el_1 ~ (1 - 1/k) d / (2 R),

which is the ellipsoidal straight line exactly at ``k = 1`` (the two terms are the same
floating-point expression there). At 40 km, 100 m above a 10 m mast: -0.31 deg straight,
-0.27 deg with ``k = 4/3``. Refraction in a horizontally stratified atmosphere keeps the ray
in its vertical plane (the azimuth is the straight line's); the range is the straight chord
(the curved ray is longer by ``d^3 / (24 (kR/(k-1))^2)``, under 0.1 m at 150 km).

Radar horizon
-------------
The radar sees the swarm while the straight ray on the equivalent sphere clears it, i.e.
while the ground distance is within the sum of the two tangent distances

    d <= R_e (acos(R_e / (R_e + h_s)) + acos(R_e / (R_e + h_r)))
      ~ sqrt(2 k R h_s) + sqrt(2 k R h_r)                           (h << R)

(54 km for a 10 m mast and a swarm at 100 m). Heights below the surface count as zero.

Ground reflection: the image direction
--------------------------------------
Over flat ground or sea a second ray reaches the swarm from the radar, reflected at the
specular point ``P`` on the (equivalent) surface, where the grazing angles toward both ends
are equal. With ``psi(x, h)`` the elevation of a point at height ``h`` and ground distance
``x`` seen from the surface (``equivalent_earth_elevation_rad(x, 0, h, R, k)``), ``P`` lies at
the ground distance ``d1`` from the swarm that solves

    psi(d1, h_s) = psi(d - d1, h_r)                                 (0 < d1 < d, one root)

(the left side falls and the right side rises with ``d1``; flat earth: ``d1 = d h_s / (h_s + h_r)``).
The reflected ray arrives from ``P``: the *image direction* (the radar mirrored below the
tangent plane at ``P``, straight behind it) has the direct ray's azimuth and the elevation of
``P`` seen from the swarm, ``el_image = equivalent_earth_elevation_rad(d1, h_s, 0, R, k)``,
``-(h_s + h_r) / d`` on a flat earth (``2 h_r / d`` below the direct ray; on the curved earth a
little less, the heights over the tangent plane at ``P`` being lower: 9 % at 30 km for 100 m
over a 10 m mast). It is carried onto the WGS84 direct elevation as the
refraction is: ``el + (el_image - el_k(d))``. No reflected ray where ``P`` lies beyond the
horizon of either end (``psi <= 0`` at the root) or the radar is not above the surface: ``nan``.

Paper-faithful flat plane
-------------------------
``PropagationModel.FLAT_PAPER``: the plan plane is taken as flat, heights as plane heights,
straight lines and no horizon: ``az = atan2(dy, dx)``, ``el = atan2(dz, hypot(dx, dy))``. It is
what the paper (and this program before issue 11) does, and it is wrong by ``dlon sin(lat)``
in azimuth and ``-d / (2 k R)`` in elevation.

All functions broadcast numpy arrays and never modify their inputs; SI units and radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from mavstealth.model.propagation import STANDARD_K_FACTOR, PropagationModel
from mavstealth.physics.geodesy import WGS84_A_M, WGS84_F, reference_to_geodetic

TWO_PI = 2.0 * np.pi
_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class Look:
    """Radars seen from swarm points, arrays of one broadcast shape, SI units.

    ``az_rad`` in ``[0, 2 pi)`` from east counter-clockwise and ``el_rad`` above the local
    horizontal, both in the swarm point's local ENU, toward the radar; ``range_m`` the slant
    range, ``ground_range_m`` the distance along the (effective) earth's surface,
    ``visible`` False where the radar is below the swarm's horizon. ``image_el_rad``: elevation
    of the ground-reflected ray (the radar's image, same azimuth; module docstring), ``nan``
    where there is none or it was not asked for. ``el_line_rad`` (the straight WGS84 line),
    ``h_swarm_m``, ``h_radar_m`` (above the smooth surface) and ``radius_m`` (the sphere the
    refraction is reckoned on) let :func:`elevation_at_k` and :func:`image_elevation_at_k`
    redo the elevation for another ``k`` without the WGS84 step (nan: not recorded).
    """

    az_rad: np.ndarray
    el_rad: np.ndarray
    range_m: np.ndarray
    ground_range_m: np.ndarray
    visible: np.ndarray
    image_el_rad: np.ndarray | None = None
    el_line_rad: np.ndarray | None = None
    h_swarm_m: np.ndarray | None = None
    h_radar_m: np.ndarray | None = None
    radius_m: np.ndarray | None = None

    _OPTIONAL = ("image_el_rad", "el_line_rad", "h_swarm_m", "h_radar_m", "radius_m")

    def __post_init__(self):
        for name in self._OPTIONAL:
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(np.shape(self.el_rad), np.nan))
        for name in ("az_rad", "el_rad", "range_m", "ground_range_m", "visible") + self._OPTIONAL:
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


def compass_to_enu_azimuth_rad(compass_rad):
    """Azimuth clockwise from north -> counter-clockwise from east, in ``[0, 2 pi)``."""
    return np.mod(np.pi / 2.0 - np.asarray(compass_rad, dtype=float), TWO_PI)


def radius_of_curvature_m(lat_deg, az_rad):
    """WGS84 radius of curvature of the normal section in direction ``az_rad`` (ENU azimuth).

    Euler's formula ``1/R = cos^2 A / M + sin^2 A / N`` with the compass azimuth ``A``, the
    meridian radius ``M = a (1 - e^2) / W^3`` and the prime-vertical radius ``N = a / W``,
    ``W = sqrt(1 - e^2 sin^2 lat)``.
    """
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    w = np.sqrt(1.0 - _E2 * s**2)
    m = WGS84_A_M * (1.0 - _E2) / w**3
    n = WGS84_A_M / w
    az = np.asarray(az_rad, dtype=float)
    # compass A = pi/2 - az: cos A = sin az, sin A = cos az
    return 1.0 / (np.sin(az) ** 2 / m + np.cos(az) ** 2 / n)


def equivalent_earth_elevation_rad(ground_range_m, h_from_m, h_to_m, radius_m, k_factor=STANDARD_K_FACTOR):
    """Elevation of the straight ray on the equivalent sphere of radius ``k R`` (see module doc).

    Parameters
    ----------
    ground_range_m : array_like
        Distance along the surface between the two points, m.
    h_from_m, h_to_m : array_like
        Heights of the observing point and of the target above the surface, m.
    radius_m : array_like
        True earth radius ``R``, m.
    k_factor : float
        Effective earth radius factor.
    """
    re = float(k_factor) * np.asarray(radius_m, dtype=float)
    g = np.asarray(ground_range_m, dtype=float) / re
    r_to = re + np.asarray(h_to_m, dtype=float)
    vertical = (np.asarray(h_to_m, dtype=float) - np.asarray(h_from_m, dtype=float)) - 2.0 * r_to * np.sin(0.5 * g) ** 2
    return np.arctan2(vertical, r_to * np.sin(g))


def specular_ground_range_m(ground_range_m, h_from_m, h_to_m, radius_m, k_factor=STANDARD_K_FACTOR,
                            iterations: int = 16):
    """Ground distance ``d1`` from the observer to the specular point (module docstring), m.

    Solves ``psi(d1, h_from) = psi(d - d1, h_to)`` on the equivalent sphere: Kerr's cubic
    (``h << R``, within ~5e-5 d of the root) brackets it (the whole ``[0, d]`` where that
    bracket misses the sign change), ``iterations`` halvings and a final secant step narrow it
    (to well under a millimetre at 150 km). Returns ``(d1_m, grazing_rad)``; ``grazing_rad <= 0``
    means the specular point is beyond a horizon.
    """
    d, h1, h2, radius = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                              (ground_range_m, h_from_m, h_to_m, radius_m)))

    def f(x):
        return (equivalent_earth_elevation_rad(x, 0.0, h1, radius, k_factor)
                - equivalent_earth_elevation_rad(d - x, 0.0, h2, radius, k_factor))

    re = float(k_factor) * radius
    a, b = np.maximum(h1, 0.0), np.maximum(h2, 0.0)
    p = 2.0 / np.sqrt(3.0) * np.sqrt(re * (a + b) + 0.25 * d * d)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.arccos(np.clip(2.0 * re * (a - b) * d / p**3, -1.0, 1.0))
    guess = np.nan_to_num(0.5 * d + p * np.cos((phi + np.pi) / 3.0))
    width = 1e-4 * d + 1.0
    lo, hi = np.clip(guess - width, 0.0, d), np.clip(guess + width, 0.0, d)
    wide = ~((f(lo) >= 0) & (f(hi) <= 0))
    lo, hi = np.where(wide, 0.0, lo), np.where(wide, d, hi)
    steps = int(iterations) + (48 if wide.any() else 0)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    f_lo, f_hi = f(lo), f(hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        d1 = np.where(f_lo > f_hi, lo + f_lo * (hi - lo) / (f_lo - f_hi), 0.5 * (lo + hi))
    d1 = np.clip(np.nan_to_num(d1), lo, hi)
    return d1, equivalent_earth_elevation_rad(d1, 0.0, h1, radius, k_factor)


def image_elevation_rad(ground_range_m, h_from_m, h_to_m, radius_m, k_factor=STANDARD_K_FACTOR):
    """Elevation of the ground-reflected ray on the equivalent sphere (the image direction).

    ``equivalent_earth_elevation_rad(d1, h_from, 0, R, k)`` toward the specular point ``d1``
    (:func:`specular_ground_range_m`); ``nan`` where the specular point is beyond a horizon
    or either end is not above the surface (only the points within the horizon are solved).
    """
    d, h1, h2, radius = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                              (ground_range_m, h_from_m, h_to_m, radius_m)))
    out = np.full(d.shape, np.nan)
    todo = (h1 > 0) & (h2 > 0) & (d <= horizon_ground_range_m(h1, h2, radius, k_factor))
    if todo.any():
        d1, grazing = specular_ground_range_m(d[todo], h1[todo], h2[todo], radius[todo], k_factor)
        el = equivalent_earth_elevation_rad(d1, h1[todo], 0.0, radius[todo], k_factor)
        out[todo] = np.where(grazing > 0, el, np.nan)
    return out


def horizon_ground_range_m(h1_m, h2_m, radius_m, k_factor=STANDARD_K_FACTOR):
    """Largest ground distance at which points at heights ``h1_m`` and ``h2_m`` see each other.

    Exact on the equivalent sphere: ``R_e (acos(R_e/(R_e + h1)) + acos(R_e/(R_e + h2)))``,
    ``R_e = k R``; about ``sqrt(2 k R h1) + sqrt(2 k R h2)``. Negative heights count as 0.
    """
    re = float(k_factor) * np.asarray(radius_m, dtype=float)
    total = 0.0
    for h in (h1_m, h2_m):
        h = np.maximum(np.asarray(h, dtype=float), 0.0)
        # acos(re / (re + h)) = atan(sqrt(h (2 re + h)) / re), without cancellation for small h
        total = total + np.arctan2(np.sqrt(h * (2.0 * re + h)), re)
    return re * total


def smooth_earth_horizon_m(h1_m, h2_m, radius_m, k_factor=STANDARD_K_FACTOR):
    """The textbook radar horizon ``sqrt(2 k R h1) + sqrt(2 k R h2)`` (h << R), m."""
    re = float(k_factor) * np.asarray(radius_m, dtype=float)
    return np.sqrt(2.0 * re * np.maximum(h1_m, 0.0)) + np.sqrt(2.0 * re * np.maximum(h2_m, 0.0))


def _ecef(lat_deg, lon_deg, h_m):
    x, y, z = pymap3d.geodetic2ecef(lat_deg, lon_deg, h_m)
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(z, dtype=float)


def look_geodetic(lat_deg, lon_deg, h_m, radar_lat_deg, radar_lon_deg, radar_h_m, *,
                  k_factor: float = STANDARD_K_FACTOR, surface_h_m: float = 0.0, image: bool = False) -> Look:
    """Radars seen from swarm points given on WGS84 (all arguments broadcast together).

    Parameters
    ----------
    lat_deg, lon_deg, h_m : array_like
        Swarm reference points: geodetic latitude, longitude (degrees), ellipsoidal height (m).
        The direction is expressed in the local ENU frame at each of them.
    radar_lat_deg, radar_lon_deg, radar_h_m : array_like
        Radar positions, likewise.
    k_factor : float
        Effective earth radius factor (4/3 standard refraction, 1 straight line of sight).
    surface_h_m : float
        Ellipsoidal height of the smooth earth surface that the refraction and the horizon
        are reckoned from (the scenario origin's height), m.
    image : bool
        Also the elevation of the ground-reflected ray (``Look.image_el_rad``).

    Returns
    -------
    Look
    """
    if not (np.isfinite(k_factor) and k_factor > 0):
        raise ValueError(f"k_factor = {k_factor!r}: must be a finite number > 0")
    xs, ys, zs = _ecef(lat_deg, lon_deg, h_m)
    xr, yr, zr = _ecef(radar_lat_deg, radar_lon_deg, radar_h_m)
    e, n, u = pymap3d.uvw2enu(xr - xs, yr - ys, zr - zs, lat_deg, lon_deg)  # the ECEF difference in ENU
    rho = np.hypot(e, n)
    slant = np.sqrt(rho**2 + u**2)
    az = np.mod(np.arctan2(n, e), TWO_PI)
    el_line = np.arctan2(u, rho)

    radius = radius_of_curvature_m(np.broadcast_to(lat_deg, az.shape), az) + float(surface_h_m)
    h_s = np.asarray(h_m, dtype=float) - float(surface_h_m)
    r_s = radius + h_s
    g = np.arctan2(rho, r_s + u)  # central angle on the local sphere
    h_r = np.hypot(rho, r_s + u) - radius
    d = radius * g
    el_k = equivalent_earth_elevation_rad(d, h_s, h_r, radius, k_factor)
    el = el_line + (el_k - equivalent_earth_elevation_rad(d, h_s, h_r, radius, 1.0))
    visible = d <= horizon_ground_range_m(h_s, h_r, radius, k_factor)
    image_el = None
    if image:
        image_el = el + (image_elevation_rad(d, h_s, h_r, radius, k_factor) - el_k)
    return Look(az_rad=az, el_rad=el, range_m=slant, ground_range_m=d, visible=visible, image_el_rad=image_el,
                el_line_rad=el_line, h_swarm_m=np.broadcast_to(h_s, d.shape), h_radar_m=h_r, radius_m=radius)


def elevation_at_k(look: Look, k_factor: float) -> np.ndarray:
    """The elevation of ``look`` (from :func:`look_geodetic`) with another ``k_factor``, rad."""
    d, hs, hr, radius = look.ground_range_m, look.h_swarm_m, look.h_radar_m, look.radius_m
    return look.el_line_rad + (equivalent_earth_elevation_rad(d, hs, hr, radius, k_factor)
                               - equivalent_earth_elevation_rad(d, hs, hr, radius, 1.0))


def image_elevation_at_k(look: Look, k_factor: float) -> np.ndarray:
    """The ground-reflected ray's elevation of ``look`` with ``k_factor`` (module docstring), rad."""
    d, hs, hr, radius = look.ground_range_m, look.h_swarm_m, look.h_radar_m, look.radius_m
    return elevation_at_k(look, k_factor) + (image_elevation_rad(d, hs, hr, radius, k_factor)
                                             - equivalent_earth_elevation_rad(d, hs, hr, radius, k_factor))


def visible_at(look: Look, k_factor: float, radar_raise_m=0.0) -> np.ndarray:
    """Whether the radar of ``look``, ``radar_raise_m`` higher, is within the horizon at ``k_factor``."""
    return look.ground_range_m <= horizon_ground_range_m(look.h_swarm_m, look.h_radar_m + radar_raise_m,
                                                         look.radius_m, k_factor)


def look_flat_paper(east_m, north_m, up_m, radar_east_m, radar_north_m, radar_up_m) -> Look:
    """The paper's flat plane: straight lines in the plan plane, no horizon (broadcast).

    ``image_el_rad``: the radar mirrored in the plane ``up = 0``, ``atan2(-zr - z, ground)``.
    """
    dx = np.asarray(radar_east_m, dtype=float) - np.asarray(east_m, dtype=float)
    dy = np.asarray(radar_north_m, dtype=float) - np.asarray(north_m, dtype=float)
    dz = np.asarray(radar_up_m, dtype=float) - np.asarray(up_m, dtype=float)
    dx, dy, dz = np.broadcast_arrays(dx, dy, dz)
    ground = np.hypot(dx, dy)
    return Look(
        az_rad=np.mod(np.arctan2(dy, dx), TWO_PI),
        el_rad=np.arctan2(dz, ground),
        range_m=np.hypot(ground, dz),
        ground_range_m=ground,
        visible=np.ones(dx.shape, dtype=bool),
        image_el_rad=np.arctan2(-(np.asarray(radar_up_m, dtype=float) + np.asarray(up_m, dtype=float)) + 0 * dz,
                                ground),
    )


def look_plan(east_m, north_m, up_m, radar_east_m, radar_north_m, radar_up_m, *,
              origin_lat_deg: float, origin_lon_deg: float, origin_h_m: float,
              model: PropagationModel = PropagationModel.EARTH,
              k_factor: float = STANDARD_K_FACTOR, image: bool = False) -> Look:
    """Radars seen from swarm reference points given in the plan plane (broadcast).

    Plan-plane points ``(east_m, north_m)`` around the scenario origin and heights ``up_m``
    above the origin's height are placed on WGS84 as missions place the swarm reference
    (``geodesy.reference_to_geodetic``, height ``origin_h_m + up_m``), for the radars as for
    the swarm; the origin's height is the smooth surface. ``model = FLAT_PAPER`` keeps the
    paper's flat plane (:func:`look_flat_paper`, ``k_factor`` unused).
    """
    if model is PropagationModel.FLAT_PAPER:
        return look_flat_paper(east_m, north_m, up_m, radar_east_m, radar_north_m, radar_up_m)
    if model is not PropagationModel.EARTH:
        raise ValueError(f"unknown propagation model {model!r}")
    lat, lon = reference_to_geodetic(east_m, north_m, origin_lat_deg, origin_lon_deg)
    rlat, rlon = reference_to_geodetic(radar_east_m, radar_north_m, origin_lat_deg, origin_lon_deg)
    h = float(origin_h_m) + np.asarray(up_m, dtype=float)
    rh = float(origin_h_m) + np.asarray(radar_up_m, dtype=float)
    return look_geodetic(lat, lon, h, rlat, rlon, rh, k_factor=k_factor, surface_h_m=float(origin_h_m), image=image)
