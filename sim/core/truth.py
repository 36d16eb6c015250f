"""An independent truth for the stealth a swarm presents: positions in, Pd per radar out.

What the radars see of UAVs at given WGS84 positions, computed without the planner's threat or
geometry code (docs/design.md section 3): only pymap3d, the array factor kernel
(:func:`mavstealth.physics.scattering.power_pattern`) and the radar equation
(:mod:`mavstealth.physics.detection`). It is built on purpose from other constructions than
:mod:`mavstealth.physics.geometry`, so that the two can disagree:

* look direction and range: ``pymap3d.geodetic2aer`` from the swarm centroid toward the radar,
  in the local ENU at the centroid (the frame in which missions lay out the offsets; the
  offsets of the UAVs are taken in the same frame with ``pymap3d.ecef2enu``);
* refraction: the ray is a circular arc of curvature ``(1 - 1/k) / R`` (``R`` the ellipsoid's
  radius of curvature along the ray's azimuth at the centroid), bowed above the chord: its
  tangent at the swarm lies ``s (1 - 1/k) / (2 R)`` above the chord of length ``s``;
* horizon: the Vincenty ground distance (``pymap3d.vincenty.vdist``) against the textbook
  ``sqrt(2 k R h_s) + sqrt(2 k R h_r)``, heights above the smooth surface at the origin's height.

A held segment is flown from the decoded entry positions to the decoded exit positions, the
UAVs on straight ECEF lines with a common schedule. Two figures per radar:

* ``track``: ``|AF|^2`` of the swarm at each of ``track_samples`` points along the segment,
  toward the radar's true direction there (what the radar actually sees, far field);
* ``box``: the largest ``|AF|^2`` of the formations at the segment's start, middle and end
  over the whole rectangle of directions (azimuth x elevation) that the radar takes along the
  segment, on a grid of at most ``grid_deg`` (what a sector bound over the segment must cover).

Pd per radar from the largest power and the smallest range of the segment; the radars combine
as ``1 - prod (1 - P_r)``. Radars below the horizon all along the segment do not count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
import pymap3d.vincenty

from mavstealth.model.scenario import Radar, Scenario
from mavstealth.physics import detection, scattering

STANDARD_K = 4.0 / 3.0
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3
_CHUNK = 20000  # directions per array-factor batch


def radar_geodetic(scenario: Scenario) -> np.ndarray:
    """Radar positions (R, 3): latitude, longitude (deg), ellipsoidal height (m).

    The scenario places radars on its plan plane around the origin (km east, north) at
    ``alt_m`` above the origin's height; the plane's points map to the foot of the ellipsoid
    normal (``pymap3d.enu2geodetic`` at zero height), as the scenario format defines them.
    """
    o = scenario.origin
    x = np.array([r.x_km * 1e3 for r in scenario.radars])
    y = np.array([r.y_km * 1e3 for r in scenario.radars])
    lat, lon, _ = pymap3d.enu2geodetic(x, y, np.zeros_like(x), o.lat_deg, o.lon_deg, 0.0)
    h = o.alt_m + np.array([r.alt_m for r in scenario.radars])
    return np.stack([np.asarray(lat, float), np.asarray(lon, float), h], axis=-1)


def path_radius_m(lat_deg, compass_rad) -> np.ndarray:
    """WGS84 radius of curvature along the compass azimuth: ``1/R = cos^2 A / M + sin^2 A / N``."""
    s2 = np.sin(np.radians(np.asarray(lat_deg, dtype=float))) ** 2
    w2 = 1.0 - WGS84_E2 * s2
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / w2**1.5
    normal = WGS84_A_M / np.sqrt(w2)
    return 1.0 / (np.cos(compass_rad) ** 2 / meridian + np.sin(compass_rad) ** 2 / normal)


@dataclass(frozen=True)
class Sight:
    """Radars seen from points: ENU azimuth (from east, counter-clockwise), elevation, slant range, visible."""

    az_rad: np.ndarray
    el_rad: np.ndarray
    range_m: np.ndarray
    visible: np.ndarray


def sight(lat_deg, lon_deg, h_m, radar_llh, surface_h_m: float, k_factor: float = STANDARD_K) -> Sight:
    """Where each radar is seen from the points (P,) -> arrays (P, R); see the module docstring."""
    lat = np.asarray(lat_deg, dtype=float)[:, None]
    lon = np.asarray(lon_deg, dtype=float)[:, None]
    h = np.asarray(h_m, dtype=float)[:, None]
    rl = np.asarray(radar_llh, dtype=float)
    rlat, rlon, rh = rl[None, :, 0], rl[None, :, 1], rl[None, :, 2]
    az_c, el, srange = pymap3d.geodetic2aer(rlat, rlon, rh, lat, lon, h)
    az_c, el, srange = np.radians(az_c), np.radians(el), np.asarray(srange, dtype=float)
    radius = path_radius_m(lat, az_c) + surface_h_m
    el = el + srange * (1.0 - 1.0 / k_factor) / (2.0 * radius)
    shape = np.broadcast(lat, rlat).shape
    ground, _ = pymap3d.vincenty.vdist(np.broadcast_to(lat, shape).ravel(), np.broadcast_to(lon, shape).ravel(),
                                       np.broadcast_to(rlat, shape).ravel(), np.broadcast_to(rlon, shape).ravel())
    ground = np.asarray(ground, dtype=float).reshape(shape)
    keff = k_factor * radius
    horizon = np.sqrt(2 * keff * np.maximum(h - surface_h_m, 0)) + np.sqrt(2 * keff * np.maximum(rh - surface_h_m, 0))
    return Sight(np.mod(np.pi / 2 - az_c, 2 * np.pi), el, srange, ground <= horizon)


@dataclass(frozen=True)
class SegmentTruth:
    """One held segment toward every radar, arrays of shape (R,) (combined figures scalars).

    ``power_box``/``power_track`` are ``|AF|^2`` (units of one UAV's RCS), ``pd_box``/``pd_track``
    the Pd from them at ``range_min_m``; radars never above the horizon have Pd 0 and power nan.
    ``az_span_deg``/``el_span_deg`` (R, 2) are the true direction ranges along the segment.
    """

    visible: np.ndarray
    range_min_m: np.ndarray
    az_span_deg: np.ndarray
    el_span_deg: np.ndarray
    power_box: np.ndarray
    power_track: np.ndarray
    pd_box: np.ndarray
    pd_track: np.ndarray
    pd_box_combined: float
    pd_track_combined: float


def _frames(ecef_n3: np.ndarray):
    """Centroid geodetic and the UAV offsets (N, 3) in the local ENU at the centroid."""
    c = ecef_n3.mean(axis=0)
    lat, lon, h = (float(v) for v in pymap3d.ecef2geodetic(c[0], c[1], c[2]))
    e, n, u = pymap3d.ecef2enu(ecef_n3[:, 0], ecef_n3[:, 1], ecef_n3[:, 2], lat, lon, h)
    return (lat, lon, h), np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1)


def track_frames(positions_llh):
    """Swarm centroids and the UAV offsets in the local ENU at each centroid, for T instants.

    Parameters
    ----------
    positions_llh : (T, N, 3) array
        Every UAV's latitude, longitude (deg) and ellipsoidal height (m).

    Returns
    -------
    centroid_llh : (T, 3) array
        Geodetic position of the ECEF mean of the UAVs.
    offsets_m : (T, N, 3) array
        East, north, up of every UAV in the local ENU at its instant's centroid (``pymap3d.ecef2enu``).
    """
    p = np.asarray(positions_llh, dtype=float)
    ecef = np.stack([np.asarray(v, dtype=float) for v in pymap3d.geodetic2ecef(p[..., 0], p[..., 1], p[..., 2])],
                    axis=-1)
    c = ecef.mean(axis=1)  # (T, 3)
    lat, lon, h = (np.asarray(v, dtype=float) for v in pymap3d.ecef2geodetic(c[:, 0], c[:, 1], c[:, 2]))
    e, n, u = pymap3d.ecef2enu(ecef[..., 0], ecef[..., 1], ecef[..., 2], lat[:, None], lon[:, None], h[:, None])
    return np.stack([lat, lon, h], axis=-1), np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1)


@dataclass(frozen=True)
class TrackTruth:
    """What the radars see of a flown track, arrays (T, R) (``pd_combined`` (T,)).

    ``power`` is ``|AF|^2`` toward each radar's true direction (nan below the horizon),
    ``pd`` the Pd at the true range (0 below the horizon).
    """

    power: np.ndarray
    range_m: np.ndarray
    visible: np.ndarray
    pd: np.ndarray
    pd_combined: np.ndarray


def track(positions_llh, phase_bits, scenario: Scenario, radar_llh, *, k_factor: float = STANDARD_K) -> TrackTruth:
    """The truth along flown (or decoded) positions, for a sim check.

    Parameters
    ----------
    positions_llh : (T, N, 3) array
        Every UAV's latitude, longitude (deg) and ellipsoidal height (m) at T instants.
    phase_bits : (N,) or (T, N) array of {0, 1}
        The paper's ``C_n`` of each UAV (of its slot in the cell flown at that instant).
    scenario : Scenario
        Swarm, detection model, radars, origin height (the smooth surface).
    radar_llh : (R, 3) array
        :func:`radar_geodetic` of the scenario.
    """
    p = np.asarray(positions_llh, dtype=float)
    bits = np.broadcast_to(np.asarray(phase_bits), p.shape[:2])
    llh, offsets = track_frames(p)
    look = sight(llh[:, 0], llh[:, 1], llh[:, 2], radar_llh, scenario.origin.alt_m, k_factor)
    sw, det = scenario.swarm, scenario.detection
    power = np.full(look.range_m.shape, np.nan)
    pd = np.zeros(look.range_m.shape)
    seen = np.flatnonzero(look.visible.any(axis=1))
    if seen.size:
        dirs = scattering.directions(look.az_rad[seen], look.el_rad[seen])  # (S, R, 3)
        af = scattering.array_factor_along(offsets[seen][:, None], dirs, sw.wavelength_m, bits[seen][:, None])
        power[seen] = np.where(look.visible[seen], af.real**2 + af.imag**2, np.nan)
    for r, radar in enumerate(scenario.radars):
        vis = look.visible[:, r]
        if vis.any():
            pd[vis, r] = detection.pd_radar(radar, sw.wavelength_m, look.range_m[vis, r], sw.uav_rcs_m2 * power[vis, r],
                                            det.model, det.albersheim_low_snr)
    return TrackTruth(power=power, range_m=look.range_m, visible=look.visible, pd=pd,
                      pd_combined=detection.combine(pd, axis=1))


def _max_power(offsets, az, el, wavelength_m, phase_bits) -> float:
    dirs = scattering.directions(*np.meshgrid(az, el, indexing="ij")).reshape(-1, 3)
    best = 0.0
    for i in range(0, len(dirs), _CHUNK):
        best = max(best, float(scattering.power_pattern(offsets, dirs[i:i + _CHUNK], wavelength_m, phase_bits).max()))
    return best


def held_segment(entry_llh, exit_llh, phase_bits, scenario: Scenario, radar_llh, *, k_factor: float = STANDARD_K,
                 grid_deg: float = 0.005, track_samples: int = 101, radars: tuple[Radar, ...] | None = None) -> SegmentTruth:
    """The truth of one held segment (see the module docstring).

    Parameters
    ----------
    entry_llh, exit_llh : (N, 3) arrays
        Each UAV's decoded entry and exit position: latitude, longitude (deg), ellipsoidal height (m).
    phase_bits : (N,) array of {0, 1}
        The paper's ``C_n`` of each UAV.
    scenario : Scenario
        Swarm (wavelength, UAV RCS), detection model, origin height (the smooth surface).
    radar_llh : (R, 3) array
        Radar positions (:func:`radar_geodetic`).
    """
    radars = scenario.radars if radars is None else radars
    sw, det = scenario.swarm, scenario.detection
    lam = sw.wavelength_m
    surface = scenario.origin.alt_m
    a = np.asarray(pymap3d.geodetic2ecef(*np.asarray(entry_llh, dtype=float).T)).T
    b = np.asarray(pymap3d.geodetic2ecef(*np.asarray(exit_llh, dtype=float).T)).T
    ts = np.linspace(0.0, 1.0, max(int(track_samples), 2))
    frames = [_frames((1 - t) * a + t * b) for t in ts]
    llh = np.array([f[0] for f in frames])
    look = sight(llh[:, 0], llh[:, 1], llh[:, 2], radar_llh, surface, k_factor)  # (T, R)
    n_r = len(radars)
    visible = look.visible.any(axis=0)
    power_track = np.full(n_r, np.nan)
    power_box = np.full(n_r, np.nan)
    range_min = np.full(n_r, np.nan)
    az_span = np.full((n_r, 2), np.nan)
    el_span = np.full((n_r, 2), np.nan)
    step = math.radians(grid_deg)
    box_formations = [frames[0][1], frames[len(frames) // 2][1], frames[-1][1]]
    for r in np.flatnonzero(visible):
        seen = look.visible[:, r]
        dirs = scattering.directions(look.az_rad[:, r], look.el_rad[:, r])
        power_track[r] = max(float(scattering.power_pattern(frames[i][1], dirs[i:i + 1], lam, phase_bits)[0])
                             for i in np.flatnonzero(seen))
        range_min[r] = float(look.range_m[seen, r].min())
        az = look.az_rad[:, r]
        az = az[0] + np.angle(np.exp(1j * (az - az[0])))  # unwrapped around the start
        el = look.el_rad[:, r]
        grid_az = np.linspace(az.min(), az.max(), max(2, math.ceil((az.max() - az.min()) / step) + 1))
        grid_el = np.linspace(el.min(), el.max(), max(2, math.ceil((el.max() - el.min()) / step) + 1))
        power_box[r] = max(_max_power(f, grid_az, grid_el, lam, phase_bits) for f in box_formations)
        az_span[r] = np.degrees([az.min(), az.max()])
        el_span[r] = np.degrees([el.min(), el.max()])

    def pd_of(power):
        out = np.zeros(n_r)
        for r in np.flatnonzero(visible):
            out[r] = float(detection.pd_radar(radars[r], lam, range_min[r], sw.uav_rcs_m2 * power[r],
                                              det.model, det.albersheim_low_snr))
        return out

    pd_box, pd_track = pd_of(power_box), pd_of(power_track)
    return SegmentTruth(
        visible=visible, range_min_m=range_min, az_span_deg=az_span, el_span_deg=el_span,
        power_box=power_box, power_track=power_track, pd_box=pd_box, pd_track=pd_track,
        pd_box_combined=float(detection.combine(pd_box)), pd_track_combined=float(detection.combine(pd_track)),
    )


@dataclass(frozen=True)
class ChangeTruth:
    """A formation change toward every radar, arrays (R,) (combined figures scalars).

    ``power`` the largest ``|AF|^2`` toward the radar's true direction along the change (nan:
    never above the horizon), ``pd`` the largest Pd over the samples (each at its own range),
    ``samples`` how many instants were evaluated.
    """

    visible: np.ndarray
    power: np.ndarray
    pd: np.ndarray
    pd_combined: float
    samples: int


PHASE_STEP_RAD = 0.1  # largest two-way phase step of a UAV relative to the centroid between samples


def transition(waypoints_llh, phase_bits, scenario: Scenario, radar_llh, *, k_factor: float = STANDARD_K,
               min_samples: int = 16) -> ChangeTruth:
    """The truth of a formation change flown through decoded waypoints.

    The UAVs fly straight ECEF lines from each waypoint to the next with a common schedule (the
    missions synchronize every leg); on every leg the instants are spaced so that no UAV's
    position relative to the centroid moves the two-way phase by more than
    :data:`PHASE_STEP_RAD`. At each instant the offsets are taken in the local ENU at the
    centroid (``pymap3d.ecef2enu``), the radars' true directions from :func:`sight`, ``|AF|^2``
    toward them, the SNR at the true range; Pd per radar from its largest SNR, combined.

    Parameters
    ----------
    waypoints_llh : (W, N, 3) array
        Every UAV's successive decoded waypoints of the change (first: the held segment's exit,
        last: the next one's entry): latitude, longitude (deg), ellipsoidal height (m).
    phase_bits : (N,) or (B, N) array of {0, 1}
        ``C_n`` of each UAV; with several rows (the bits before and after) the larger power counts.
    """
    w = np.asarray(waypoints_llh, dtype=float)
    sw, det = scenario.swarm, scenario.detection
    lam = sw.wavelength_m
    k2 = 4.0 * math.pi / lam
    ecef = np.stack([np.asarray(v, dtype=float) for v in pymap3d.geodetic2ecef(w[..., 0], w[..., 1], w[..., 2])],
                    axis=-1)  # (W, N, 3)
    points = []
    for a, b in zip(ecef[:-1], ecef[1:]):
        rel = (b - b.mean(axis=0)) - (a - a.mean(axis=0))
        n_s = max(int(min_samples), math.ceil(k2 * float(np.linalg.norm(rel, axis=1).max()) / PHASE_STEP_RAD) + 1)
        s = np.linspace(0.0, 1.0, n_s)[:, None, None]
        points.append(a[None] + s * (b - a)[None])
    p = np.concatenate(points)  # (T, N, 3)
    c = p.mean(axis=1)
    lat, lon, h = (np.asarray(v, dtype=float) for v in pymap3d.ecef2geodetic(c[:, 0], c[:, 1], c[:, 2]))
    e, n, u = pymap3d.ecef2enu(p[..., 0], p[..., 1], p[..., 2], lat[:, None], lon[:, None], h[:, None])
    offsets = np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1)  # (T, N, 3)
    look = sight(lat, lon, h, radar_llh, scenario.origin.alt_m, k_factor)  # (T, R)
    signs = 1.0 - 2.0 * np.atleast_2d(np.asarray(phase_bits, dtype=float))  # (B, N)
    n_r = len(scenario.radars)
    visible = look.visible.any(axis=0)
    power = np.full(n_r, np.nan)
    pd = np.zeros(n_r)
    for r in np.flatnonzero(visible):
        seen = np.flatnonzero(look.visible[:, r])
        dirs = scattering.directions(look.az_rad[seen, r], look.el_rad[seen, r])  # (S, 3)
        pw = np.zeros(seen.size)
        for i in range(0, seen.size, _CHUNK // 8):
            sl = slice(i, i + _CHUNK // 8)
            terms = np.exp(1j * k2 * np.einsum("snx,sx->sn", offsets[seen[sl]], dirs[sl]))
            af = np.einsum("bn,sn->bs", signs, terms)
            pw[sl] = (af.real**2 + af.imag**2).max(axis=0)
        radar = scenario.radars[r]
        snr = detection.snr(radar, lam, look.range_m[seen, r], sw.uav_rcs_m2 * pw)
        best = int(np.argmax(snr))
        power[r] = float(pw.max())
        pd[r] = float(detection.pd_radar(radar, lam, look.range_m[seen[best], r], sw.uav_rcs_m2 * pw[best],
                                         det.model, det.albersheim_low_snr))
    return ChangeTruth(visible=visible, power=power, pd=pd, pd_combined=float(detection.combine(pd)),
                       samples=int(p.shape[0]))
