"""Local ENU <-> WGS84 geodetic, and the int32 deg*1e7 encoding of MISSION_ITEM_INT.

The planner works on a flat-earth ENU plane around the scenario origin. Mapping that plane
onto the ellipsoid with one tangent plane would stretch a 30 m formation by ~6 cm at 280 km
from the origin (more than lambda/10 at 1 GHz), so missions use two steps:

1. the swarm *reference point* ``(east_m, north_m)`` of the plan is mapped to a latitude and
   longitude (:func:`reference_to_geodetic`, the foot of the ellipsoid normal through the
   tangent-plane point), at the swarm's height above the origin;
2. each UAV's formation offset is applied in the *local* ENU frame at that reference point
   (:func:`local_enu_to_geodetic`), so the formation is exact in the local level frame.

Distances between mission positions are measured in the local ENU frame of the first point
(:func:`local_delta_enu`), which is what a vehicle flying a leg covers (the tangent-plane
error over a 5 km leg is ~3 mm absolute and common to all UAVs of a formation).
Heights are ellipsoidal metres; relative altitudes (the mission frame) are heights minus the
home height. All functions broadcast numpy arrays and never modify their inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d

from mavstealth.model.errors import MissionError

DEG_E7 = 1e7  # MISSION_ITEM_INT lat/lon scale: int32 degrees * 1e7
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
WGS84_A_M = 6378137.0
WGS84_F = 1 / 298.257223563


def reference_to_geodetic(east_m, north_m, lat0_deg: float, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude of plan-plane points (flat-earth ENU around the origin).

    Parameters
    ----------
    east_m, north_m : array_like
        Plan coordinates, metres, any broadcastable shape.
    lat0_deg, lon0_deg : float
        Origin of the plan plane, degrees.

    Returns
    -------
    lat_deg, lon_deg : ndarray
        Geodetic latitude and longitude of the foot of the ellipsoid normal, degrees.
    """
    e = np.asarray(east_m, dtype=float)
    n = np.asarray(north_m, dtype=float)
    lat, lon, _ = pymap3d.enu2geodetic(e, n, np.zeros(np.broadcast(e, n).shape), lat0_deg, lon0_deg, 0.0)
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)


def geodetic_to_reference(lat_deg, lon_deg, h_m, lat0_deg: float, lon0_deg: float, h0_m: float) -> np.ndarray:
    """Geodetic points -> the plan plane: east, north of the origin and height above it, (..., 3), metres.

    Inverse of :func:`reference_to_geodetic` (the foot of the ellipsoid normal through a
    tangent-plane point), by fixed-point iteration on the height of that foot above the
    tangent plane; the third coordinate is ``h_m - h0_m``, as missions place the swarm.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    h = np.zeros(np.broadcast(lat, lon).shape)
    for _ in range(4):
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, lat0_deg, lon0_deg, 0.0)
        h = h - np.asarray(u)
    return np.stack([np.asarray(e), np.asarray(n), np.asarray(h_m) - h0_m], axis=-1)


def local_enu_to_geodetic(enu_m, lat0_deg, lon0_deg, h0_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points given in the local ENU frame at ``(lat0, lon0, h0)`` -> geodetic.

    Parameters
    ----------
    enu_m : array_like, shape (..., 3)
        East, north, up, metres.
    lat0_deg, lon0_deg, h0_m : array_like
        Frame origins, broadcastable to ``enu_m[..., 0]``.

    Returns
    -------
    lat_deg, lon_deg, h_m : ndarray, shape (...)
    """
    enu = np.asarray(enu_m, dtype=float)
    lat, lon, h = pymap3d.enu2geodetic(enu[..., 0], enu[..., 1], enu[..., 2], lat0_deg, lon0_deg, h0_m)
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(h, dtype=float)


def local_delta_enu(lat_deg, lon_deg, h_m, lat0_deg, lon0_deg, h0_m) -> np.ndarray:
    """Geodetic points in the local ENU frame at ``(lat0, lon0, h0)``, shape (..., 3), metres."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, h_m, lat0_deg, lon0_deg, h0_m)
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)


def encode_deg_e7(deg, what: str = "latitude/longitude") -> np.ndarray:
    """Degrees -> int32 deg*1e7 (rounded to nearest), as int64 array; raises if out of int32."""
    v = np.rint(np.asarray(deg, dtype=float) * DEG_E7)
    if not np.all(np.isfinite(v)) or (v < INT32_MIN).any() or (v > INT32_MAX).any():
        raise MissionError(f"{what}: value outside the int32 deg*1e7 range of MISSION_ITEM_INT")
    return v.astype(np.int64)


def decode_deg_e7(value) -> np.ndarray:
    """int32 deg*1e7 -> degrees (float64), correctly rounded."""
    return np.asarray(value, dtype=np.int64) / DEG_E7


def quantize_altitude_m(z_m) -> np.ndarray:
    """Round altitudes to float32, as ``MISSION_ITEM_INT.z`` carries them."""
    return np.asarray(z_m, dtype=float).astype(np.float32).astype(float)


def quantize_altitude_cm_m(z_m) -> tuple[np.ndarray, np.ndarray]:
    """Altitudes for an autopilot that stores whole centimetres, truncated (ArduPilot).

    ArduPilot keeps ``int32(float32(z) * 100.0f)`` centimetres (truncation toward zero), so a
    float32 of a whole centimetre is stored 1 cm low about one time in twenty. Sent instead:
    the nearest whole centimetre plus a half-centimetre guard away from zero, as float32; its
    product with 100 lies 0.5 cm from every integer, so the stored centimetre is known.

    Returns
    -------
    wire_m : ndarray
        The float32 values to send in ``MISSION_ITEM_INT.z``, metres.
    stored_m : ndarray
        The altitudes the autopilot keeps and flies (whole centimetres), metres; within 5 mm
        of ``z_m``.
    """
    cm = np.round(np.asarray(z_m, dtype=float) * 100.0)
    guard = np.where(cm < 0, -0.5, 0.5)
    return quantize_altitude_m((cm + guard) / 100.0), cm / 100.0


def deg_e7_step_m(lat_deg: float) -> tuple[float, float]:
    """Size of one 1e-7 degree step (north, east) in metres at ``lat_deg`` on WGS84."""
    phi = math.radians(lat_deg)
    e2 = WGS84_F * (2 - WGS84_F)
    w = math.sqrt(1 - e2 * math.sin(phi) ** 2)
    meridian_m = WGS84_A_M * (1 - e2) / w**3  # radius of curvature in the meridian
    normal_m = WGS84_A_M / w  # in the prime vertical
    step = math.radians(1 / DEG_E7)
    return meridian_m * step, normal_m * math.cos(phi) * step


def encoding_error_bound_m(lat_deg: float) -> float:
    """Worst horizontal error of rounding one position to deg*1e7 (half a step each way), metres."""
    dn, de = deg_e7_step_m(lat_deg)
    return 0.5 * math.hypot(dn, de)


def round_trip_enu_m(enu_m, lat0_deg, lon0_deg, h0_m) -> np.ndarray:
    """ENU -> geodetic -> int32 deg*1e7 (and float32 altitude) -> ENU, shape (..., 3), metres.

    The altitude is quantized as the relative altitude above ``h0_m`` (how missions carry it).
    """
    lat, lon, h = local_enu_to_geodetic(enu_m, lat0_deg, lon0_deg, h0_m)
    lat_q = decode_deg_e7(encode_deg_e7(lat))
    lon_q = decode_deg_e7(encode_deg_e7(lon))
    h_q = np.asarray(h0_m, dtype=float) + quantize_altitude_m(h - np.asarray(h0_m, dtype=float))
    return local_delta_enu(lat_q, lon_q, h_q, lat0_deg, lon0_deg, h0_m)


def round_trip_error_m(enu_m, lat0_deg, lon0_deg, h0_m) -> np.ndarray:
    """Error vectors of :func:`round_trip_enu_m` (decoded minus planned), shape (..., 3), metres."""
    return round_trip_enu_m(enu_m, lat0_deg, lon0_deg, h0_m) - np.asarray(enu_m, dtype=float)
