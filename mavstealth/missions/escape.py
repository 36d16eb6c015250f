"""The planned escape of every UAV, and the swarm abort (:mod:`mavstealth.model.abort_plan`).

Layers: ``layer_spacing_m = min_separation_m + LAYER_MARGIN_M`` apart, the lowest one spacing
above the highest point any UAV is planned to fly (``band_top_m``): a UAV on its layer is at
least one spacing above every UAV still in the formation, whatever the formation does.

Single escape of UAV ``i`` in a window: in the formation's frame (positions relative to the
centroid, the other UAVs where the plan has them at several moments of the window) ``i`` first
moves level by ``lateral`` and then climbs until it is one spacing above the highest other UAV.
Candidates: straight up, then level moves of ``LATERAL_STEPS_M`` in ``LATERAL_DIRECTIONS``
directions; the shortest whose exact closest approach to every other UAV
(:func:`mavstealth.missions.separation.still_approaches`, synchronized straight moves with the
others standing still in that frame) keeps the minimum separation plus the swarm's
``separation_margin_m`` (room for the flight's tracking errors, as the formations) wins; if none does, the one
with the largest clearance is written and marked ``blocked`` (the swarm abort is then its escape).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mavstealth.missions.planned_track import PlannedTrack, WindowKind
from mavstealth.missions.separation import still_approaches
from mavstealth.missions.trajectory import SPEED_MARGIN, linear_step_m_s
from mavstealth.model.abort_plan import AbortPlan, EscapeWindow
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, Mission, MissionItem
from mavstealth.physics.geodesy import encode_deg_e7, local_delta_enu
from mavstealth.model.scenario import Scenario

LAYER_MARGIN_M = 0.5  # layers are min_separation + this apart
LATERAL_STEPS_M = (1.5, 3.0, 4.5, 6.0, 9.0)
LATERAL_DIRECTIONS = 8
CHANGE_SAMPLES = 25  # moments of a formation change the exits are checked at (about one a second)
DESCENT_GAP_S = 2.0  # swarm abort: one layer starts its descent this long after the one below


def _candidates() -> np.ndarray:
    """Level moves tried before the climb, (C, 3) (the first is none)."""
    ang = 2 * np.pi * np.arange(LATERAL_DIRECTIONS) / LATERAL_DIRECTIONS
    out = [np.zeros(3)]
    for r in LATERAL_STEPS_M:
        out.extend(np.column_stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)]))
    return np.array(out)


def exit_clearance_m(configs_m: np.ndarray, i: int, lateral_m: np.ndarray, climb_above_m: float) -> np.ndarray:
    """Closest approach of UAV ``i``'s exit to every other UAV, per candidate.

    Parameters
    ----------
    configs_m : (S, N, 3)
        The formation (relative positions) at S moments; the others stand still in each.
    i : int
    lateral_m : (C, 3)
        Level moves before the climb.
    climb_above_m : float
        The climb ends this far above the highest other UAV of each configuration.

    Returns
    -------
    (C,) metres: the smallest over the moments, both legs and every other UAV.
    """
    return exit_clearances_m(configs_m, np.array([i]), lateral_m, climb_above_m)[0]


def exit_clearances_m(configs_m: np.ndarray, rows: np.ndarray, lateral_m: np.ndarray, climb_above_m: float) -> np.ndarray:
    """:func:`exit_clearance_m` of the UAVs ``rows`` (R,) at once: (R, C) metres.

    Every (moment, UAV, candidate, other UAV) is the same arithmetic as one UAV's alone (the
    pair of a UAV with itself is left out as ``inf``), so the figures do not depend on ``rows``.
    """
    configs = np.asarray(configs_m, dtype=float)
    rows = np.asarray(rows, dtype=int)
    n = configs.shape[1]
    self_pair = rows[:, None] == np.arange(n)[None, :]  # (R, N)
    z = configs[:, :, 2]  # (S, N)
    top = np.where(self_pair[None], -np.inf, z[:, None, :]).max(axis=2)  # (S, R): highest other UAV
    start = np.broadcast_to(configs[:, rows, None], (configs.shape[0], len(rows), len(lateral_m), 3))
    level = start + lateral_m[None, None]
    climbed = level.copy()
    climbed[..., 2] = np.maximum(level[..., 2], top[:, :, None] + climb_above_m)
    j = configs[:, None, None, :]  # (S, 1, 1, N, 3): standing still

    def legs(a_i, b_i):  # UAV i moving a -> b, every other UAV standing still: (R, C) over moments and others
        d = still_approaches(a_i[:, :, :, None], b_i[:, :, :, None], j)  # (S, R, C, N)
        return np.where(self_pair[None, :, None, :], np.inf, d).min(axis=(0, 3))

    return np.minimum(legs(start, level), legs(level, climbed))


def _window_configs(track: PlannedTrack, t0_s: float, t1_s: float, kind: WindowKind) -> np.ndarray:
    t = np.array([0.5 * (t0_s + t1_s)]) if kind is WindowKind.HELD else np.linspace(t0_s, t1_s, CHANGE_SAMPLES)
    return track.local_configs(t)


def plan_abort(track: PlannedTrack, scenario: Scenario, sysids: Sequence[int], pads_deg: np.ndarray,
               bound_s: Sequence[float] = ()) -> AbortPlan:
    """The abort plan of a set of missions (module docstring).

    Parameters
    ----------
    track : PlannedTrack
        The missions' planned track.
    scenario : Scenario
        Minimum separation and the vehicle's limits.
    sysids : sequence of int
        MAVLink system id of every UAV.
    pads_deg : (N, 2)
        Launch pads, WGS84 lat/lon degrees.
    bound_s : sequence of float, optional
        Per UAV: the margin past which it leaves (``missions.margins``).
    """
    sw, veh = scenario.swarm, scenario.vehicle
    d_min = sw.min_separation_m
    spacing = d_min + LAYER_MARGIN_M
    n = track.uav_count
    band_top = float(track.alt_m.max())
    layers = tuple(band_top + spacing * (k + 1) for k in range(n))
    cands = _candidates()
    rings = [(0, 1)] + [(1 + LATERAL_DIRECTIONS * s, 1 + LATERAL_DIRECTIONS * (s + 1))
                        for s in range(len(LATERAL_STEPS_M))]
    windows = []
    for w in track.windows:
        configs = _window_configs(track, w.t0_s, w.t1_s, w.kind)
        lateral = np.zeros((n, 2))
        clearance = np.zeros(n)
        blocked = np.zeros(n, dtype=bool)
        cl = np.full((n, len(cands)), np.nan)
        pending = np.arange(n)
        # the candidates ring by ring (none, then each step's directions), every UAV still without
        # one at once, up to the first ring that holds one that keeps the separation: the
        # shortest, as over all of them
        for r0, r1 in rings:
            cl[pending, r0:r1] = exit_clearances_m(configs, pending, cands[r0:r1], spacing)
            ok = cl[pending, r0:r1] >= d_min + sw.separation_margin_m
            done = ok.any(axis=1)
            k = r0 + np.argmax(ok[done], axis=1)  # the first that keeps it
            rows = pending[done]
            lateral[rows], clearance[rows] = cands[k, :2], cl[rows, k]
            pending = pending[~done]
            if not pending.size:
                break
        if pending.size:  # none keeps it: the one with the largest clearance, blocked
            k = np.argmax(cl[pending], axis=1)
            lateral[pending], clearance[pending], blocked[pending] = cands[k, :2], cl[pending, k], True
        windows.append(EscapeWindow(w.label, w.t0_s, w.t1_s, lateral, clearance, blocked, w.kind.value))
    return AbortPlan(
        min_separation_m=d_min, layer_spacing_m=spacing, band_top_m=band_top, layers_m=layers,
        pads_deg=np.asarray(pads_deg, dtype=float), sysids=tuple(int(s) for s in sysids),
        home_alt_m=float(track.origin[2]), brake_accel_m_s2=veh.max_accel_m_s2,
        climb_speed_m_s=SPEED_MARGIN * veh.max_vertical_speed_m_s, lateral_speed_m_s=linear_step_m_s(veh),
        transit_speed_m_s=SPEED_MARGIN * veh.max_horizontal_speed_m_s,
        descent_speed_m_s=0.5 * SPEED_MARGIN * veh.max_vertical_speed_m_s, descent_gap_s=DESCENT_GAP_S,
        windows=tuple(windows), bound_s=tuple(float(b) for b in bound_s),
    )


def swarm_abort_missions(plan: AbortPlan, lat_deg, lon_deg, alt_m, autopilot, *, home_alt_m: float | None = None,
                         sysid_of=None):
    """The swarm abort from where the UAVs are now, as one mission per UAV (after a BRAKE/hold).

    Parameters
    ----------
    plan : AbortPlan
    lat_deg, lon_deg, alt_m : (N,) arrays
        Where every UAV holds now (WGS84 degrees; altitude above home, metres).
    autopilot : Autopilot
        Mission flavour (ArduPilot: item 0 is a home placeholder).
    home_alt_m : float, optional
        AMSL of the home placeholder (default the plan's).
    sysid_of : callable, optional
        ``sysid_of(i)``: the system id of UAV ``i`` (default the plan's).

    Every mission: the climb to the UAV's layer by altitude rank (one synchronized vertical leg:
    each UAV's climb speed set so that all take the same time, so the vertical order is kept),
    level flight to over its pad at the transit speed, a hold there until every UAV has arrived
    plus ``descent_gap_s`` per layer below its own, NAV_LAND on the pad.
    """
    lat, lon, alt = (np.asarray(a, dtype=float) for a in (lat_deg, lon_deg, alt_m))
    n = plan.uav_count
    if not (lat.shape == lon.shape == alt.shape == (n,)):
        raise ValueError(f"swarm abort: positions of shape {lat.shape}, {lon.shape}, {alt.shape} for {n} UAVs")
    autopilot = Autopilot(autopilot)
    ranks = plan.layer_ranks(alt)
    layer = np.asarray(plan.layers_m)[ranks]
    dz = layer - alt
    t_climb = max(float(np.abs(dz).max()) / plan.climb_speed_m_s, 1.0)
    pads = plan.pads_deg
    h0 = plan.home_alt_m if home_alt_m is None else float(home_alt_m)
    d = local_delta_enu(pads[:, 0], pads[:, 1], np.full(n, h0), lat, lon, np.full(n, h0))
    t_transit = np.hypot(d[:, 0], d[:, 1]) / plan.transit_speed_m_s
    arrive = float(t_transit.max())
    px, py = encode_deg_e7(pads[:, 0], "latitude"), encode_deg_e7(pads[:, 1], "longitude")
    x, y = encode_deg_e7(lat, "latitude"), encode_deg_e7(lon, "longitude")
    missions = []
    for i in range(n):
        items = []

        def add(**kw):
            items.append(MissionItem(seq=len(items), **kw))

        if autopilot is Autopilot.ARDUPILOT:
            add(command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=int(px[i]), y=int(py[i]), z=float(h0))
        climb = max(abs(float(dz[i])) / t_climb, 0.05)
        add(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, current=1,
            param1=2.0 if dz[i] >= 0 else 3.0, param2=float(np.float32(climb)), param3=-1.0)
        add(command=MavCmd.NAV_WAYPOINT, param1=0.0, x=int(x[i]), y=int(y[i]), z=float(np.float32(layer[i])))
        add(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param1=1.0,
            param2=float(np.float32(plan.transit_speed_m_s)), param3=-1.0)
        hold = arrive - float(t_transit[i]) + plan.descent_gap_s * int(ranks[i]) + 1.0
        add(command=MavCmd.NAV_WAYPOINT, param1=float(np.float32(math.ceil(hold))), x=int(px[i]), y=int(py[i]),
            z=float(np.float32(layer[i])))
        add(command=MavCmd.NAV_LAND, x=int(px[i]), y=int(py[i]), z=0.0)
        sysid = plan.sysids[i] if sysid_of is None else int(sysid_of(i))
        missions.append(Mission(uav=i, sysid=sysid, autopilot=autopilot, items=tuple(items),
                                home_lat_deg=float(pads[i, 0]), home_lon_deg=float(pads[i, 1]), home_alt_m=h0,
                                metadata={"abort": "swarm abort (missions.escape.swarm_abort_missions)",
                                          "layer_m": float(layer[i]), "climb_s": t_climb,
                                          "transit_s": float(t_transit[i]), "hold_s": hold}))
    return missions
