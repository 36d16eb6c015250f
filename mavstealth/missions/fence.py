"""The geofence of a fleet's missions: the planned corridor's hull plus a buffer, ceiling and floor.

One fence for the whole fleet (every vehicle gets the same one): the convex hull of every
planned position of every UAV (take-off pads, formation waypoints, formation changes, landing
pads) grown by ``buffer_m``. The growth is the hull of each position moved ``buffer_m /
cos(pi/sides)`` along ``sides`` directions: the circumscribed polygon of the buffer circle, so
every point within ``buffer_m`` of a planned position (and of the hull) is inside the fence.
The hull is taken in the local ENU frame of the first UAV's home (``local_delta_enu``) and
mapped back with the same frame; over the kilometres of a flyable scenario the frame's
distortion is millimetres. An edge that is straight in that frame is not straight in latitude and
longitude, where the autopilot (and :meth:`~mavstealth.model.geofence.Geofence.contains`) draws
it: over a 200 km edge the two part by hundreds of metres. So the fence is checked the way it
will be enforced: every planned position moved ``buffer_m`` along each of the ``sides``
directions (in its own local frame) must be inside; if one is not, the hull is grown 1.5 times
more and tried again (``buffer_m`` stays the promise: at least that much room; a 200 km corridor
gets more). A convex hull is a superset of the corridor: a winding path gets
more room than its corridor (a non-convex corridor fence is not built).

Altitudes (metres above home, as ``FENCE_ALT_MAX`` / ``FENCE_ALT_MIN``): the ceiling is the
highest planned altitude plus ``ceiling_margin_m``; the floor is the lowest planned altitude
of the formation legs (between the first waypoint after take-off and the last before the
landing) minus ``floor_margin_m``, never below 0.
"""

from __future__ import annotations

import math

import numpy as np

from mavstealth.model.geofence import MAX_FENCE_VERTICES, Geofence
from mavstealth.model.mission_item import MavCmd, MavFrame, Mission
from mavstealth.physics.geodesy import encode_deg_e7, local_delta_enu, local_enu_to_geodetic

DEFAULT_BUFFER_M = 30.0
DEFAULT_CEILING_MARGIN_M = 15.0
DEFAULT_FLOOR_MARGIN_M = 10.0
BUFFER_SIDES = 8
GROW_TRIES = 12  # the hull's growth is raised 1.5x until the fence holds every probe (1.5^11 = 86x)
_RELATIVE_FRAMES = (int(MavFrame.GLOBAL_RELATIVE_ALT), int(MavFrame.GLOBAL_RELATIVE_ALT_INT))


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain) of (N, 2) points, counter-clockwise, not closed."""
    pts = sorted(set(map(tuple, np.round(points, 6).tolist())))
    if len(pts) < 3:
        return np.array(pts, dtype=float)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def planned_positions(missions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat deg, lon deg, relative altitude m or NaN) of every positioned item of ``missions``.

    The ArduPilot home item (seq 0, absolute altitude) gives its position and NaN altitude.
    """
    lat, lon, alt = [], [], []
    for m in missions:
        for it in m.items:
            if it.x == 0 and it.y == 0:
                continue  # DO_CHANGE_SPEED, NAV_DELAY, RTL: no position
            lat.append(it.x * 1e-7)
            lon.append(it.y * 1e-7)
            alt.append(float(it.z) if int(it.frame) in _RELATIVE_FRAMES else float("nan"))
    return np.array(lat), np.array(lon), np.array(alt)


def _formation_altitudes(m: Mission) -> list[float]:
    """Relative altitudes of the waypoints after take-off and before the landing."""
    wps = [it for it in m.items if int(it.command) == int(MavCmd.NAV_WAYPOINT) and int(it.frame) in _RELATIVE_FRAMES]
    return [float(it.z) for it in wps[1:-1]] or [float(it.z) for it in wps]


def fence_for_missions(missions, buffer_m: float = DEFAULT_BUFFER_M,
                       ceiling_margin_m: float = DEFAULT_CEILING_MARGIN_M,
                       floor_margin_m: float = DEFAULT_FLOOR_MARGIN_M, margin_m: float = 2.0,
                       sides: int = BUFFER_SIDES) -> Geofence:
    """The fleet's fence (see the module docstring).

    Parameters
    ----------
    missions : sequence of Mission
    buffer_m : float
        Horizontal room beyond every planned position (m, > 0).
    ceiling_margin_m, floor_margin_m : float
        Above the highest / below the lowest planned formation altitude (m, >= 0).
    margin_m : float
        ``FENCE_MARGIN`` (m).
    sides : int
        Sides of the polygon standing in for the buffer circle (>= 4).

    Returns
    -------
    Geofence
    """
    missions = tuple(missions)
    if not missions:
        raise ValueError("fence: no missions")
    if not (math.isfinite(buffer_m) and buffer_m > 0):
        raise ValueError(f"fence: buffer_m = {buffer_m!r}: must be > 0")
    for name, v in (("ceiling_margin_m", ceiling_margin_m), ("floor_margin_m", floor_margin_m)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"fence: {name} = {v!r}: must be >= 0")
    if sides < 4:
        raise ValueError(f"fence: sides = {sides}: must be >= 4")
    lat, lon, alt = planned_positions(missions)
    if lat.size == 0:
        raise ValueError("fence: the missions hold no positioned item")
    lat0, lon0 = float(lat[0]), float(lon[0])
    en = local_delta_enu(lat, lon, 0.0, lat0, lon0, 0.0)[:, :2]
    core = _hull(en)
    angles = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    # Every planned position moved buffer_m each way, in its own local frame: these must be inside.
    probe_lat, probe_lon = _probes(lat, lon, buffer_m, unit)
    ceiling = float(np.nanmax(alt)) + ceiling_margin_m
    floor = max(0.0, min(min(_formation_altitudes(m)) for m in missions) - floor_margin_m)
    grow_m = buffer_m
    for _ in range(GROW_TRIES):
        ring = (grow_m / math.cos(math.pi / sides)) * unit
        grown = _hull((core[:, None, :] + ring[None, :, :]).reshape(-1, 2))
        if len(grown) > MAX_FENCE_VERTICES:
            raise ValueError(f"fence: the corridor's hull has {len(grown)} vertices, more than {MAX_FENCE_VERTICES}")
        glat, glon, _h = local_enu_to_geodetic(np.column_stack([grown, np.zeros(len(grown))]), lat0, lon0, 0.0)
        fence = Geofence(tuple((int(a), int(b)) for a, b in zip(encode_deg_e7(glat, "fence latitude"),
                                                                 encode_deg_e7(glon, "fence longitude"))),
                         alt_max_m=round(ceiling, 2), alt_min_m=round(floor, 2), buffer_m=float(buffer_m),
                         margin_m=float(margin_m))
        if fence.contains_all(probe_lat, probe_lon):
            return fence
        grow_m *= 1.5
    raise ValueError(f"fence: no polygon within {GROW_TRIES} tries holds every planned position with {buffer_m:g} m around it")


def _probes(lat, lon, buffer_m: float, unit: np.ndarray):
    """Each position moved ``buffer_m`` along each of ``unit``'s directions, in its own local ENU frame."""
    off = np.zeros((len(lat), len(unit), 3))
    off[..., :2] = buffer_m * unit[None, :, :]
    plat, plon, _h = local_enu_to_geodetic(off, lat[:, None], lon[:, None], 0.0)
    return np.concatenate([lat, plat.ravel()]), np.concatenate([lon, plon.ravel()])
