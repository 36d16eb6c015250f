"""The abort plan flown from many moments of a simulated flight: the swarm abort and single escapes.

Input: the sim's own recorded flight (true positions, ENU at the scenario origin, at the
recorder's rate) and the abort plan the missions stage wrote (:mod:`mavstealth.model.abort_plan`).
Nothing of the planner's geometry is reused: positions come from the flight, the frame at each
moment is the local ENU at the swarm's centroid (``pymap3d``), distances from the separation
kernel (:func:`mavstealth.physics.separation.closest_pairs`) on sampled kinematics:

* **BRAKE**: the formation brake (:mod:`mavstealth.physics.formation_brake`: every UAV's relative
  velocity stopped first, then the common velocity, each at ``brake_accel_m_s2``; the profile
  ``mavstealth abort`` streams as GUIDED targets); ``brake="vehicle"``: each UAV on its own along
  its velocity, as ArduCopter's BRAKE mode (``mavstealth abort --hold brake``);
* **climb**: one synchronized straight vertical move to the layers by altitude rank;
* **level flight** to over the pads at the layers: every pair is at least its layers' height
  difference apart (each UAV flies level), the figure reported for that phase;
* **descent** over the pads, once all are over theirs: at least the pads' horizontal distance.

A single escape of UAV ``i`` (the others fly on as recorded): its recorded path plus the exit
(``lateral_m`` level at ``lateral_speed_m_s``, then the climb to ``layers_m[i]`` at
``climb_speed_m_s``), then BRAKE on its layer; its pair distances are sampled through all of it,
after which the layer's height above everything the others fly later bounds the rest, and the
descent column over its pad is checked against where the others are by then. A UAV whose exit
the plan marks ``blocked`` has the swarm abort as its escape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from mavstealth.model.abort_plan import AbortPlan
from mavstealth.physics.formation_brake import FormationBrake
from mavstealth.physics.separation import closest_pairs

DT_S = 0.1  # kinematics sampled at this step
RANDOM_MOMENTS = 100  # at least this many random moments per mission, plus every formation change


@dataclass(frozen=True)
class FlownTrack:
    """A recorded flight: ``t_s`` (M,), ``p_m`` (M, N, 3) ENU at ``origin`` (lat, lon, alt)."""

    t_s: np.ndarray
    p_m: np.ndarray
    origin: tuple[float, float, float]

    def __post_init__(self):
        _lat, _lon, h = pymap3d.enu2geodetic(self.p_m[..., 0], self.p_m[..., 1], self.p_m[..., 2], *self.origin)
        # (M, N): the highest each UAV flies from each record on (ellipsoidal height)
        object.__setattr__(self, "_later_top", np.maximum.accumulate(np.asarray(h)[::-1], axis=0)[::-1])

    def highest_after(self, t_s: float, uavs) -> float:
        """The highest ellipsoidal height any of ``uavs`` flies from ``t_s`` on (-inf after the record)."""
        k = int(np.searchsorted(self.t_s, t_s, side="left"))
        return float(self._later_top[k, uavs].max()) if k < len(self.t_s) else -math.inf

    @classmethod
    def from_recorder(cls, recorder, origin) -> "FlownTrack":
        """From a :class:`sim.core.runner.Recorder` ((3, N, M) positions)."""
        return cls(np.asarray(recorder.t_s, dtype=float), np.moveaxis(recorder.positions_m, [0, 1, 2], [2, 1, 0]),
                   tuple(float(v) for v in origin))

    def at(self, t_s) -> np.ndarray:
        """Positions at ``t_s`` (S,) -> (S, N, 3), linear between records, held at the ends."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        idx = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, len(self.t_s) - 2)
        t0, t1 = self.t_s[idx], self.t_s[idx + 1]
        s = np.clip(np.where(t1 > t0, (t - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0), 0.0, 1.0)[:, None, None]
        return self.p_m[idx] + s * (self.p_m[idx + 1] - self.p_m[idx])


class _Local:
    """The local ENU frame at a point (the swarm's centroid at the moment of the abort)."""

    def __init__(self, origin, at_enu_m: np.ndarray, home_alt_m: float):
        self.origin = origin
        self.lat, self.lon, self.h = pymap3d.enu2geodetic(*at_enu_m, *origin)
        self.home_alt_m = home_alt_m

    def of(self, enu_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origin-ENU positions (..., 3) -> local ENU (..., 3) and altitude above home (...)."""
        lat, lon, h = pymap3d.enu2geodetic(enu_m[..., 0], enu_m[..., 1], enu_m[..., 2], *self.origin)
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, self.lat, self.lon, self.h)
        return np.stack([e, n, u], axis=-1), np.asarray(h) - self.home_alt_m

    def pads(self, pads_deg: np.ndarray) -> np.ndarray:
        e, n, u = pymap3d.geodetic2enu(pads_deg[:, 0], pads_deg[:, 1], np.full(len(pads_deg), self.home_alt_m),
                                       self.lat, self.lon, self.h)
        return np.stack([e, n, u], axis=-1)


@dataclass(frozen=True)
class AbortOutcome:
    """The closest pair of one abort flown from ``t_s``: ``uav`` -1 for the swarm abort, else the
    escaping UAV; ``phases`` the smallest distance per phase (m); ``pair`` 0-based."""

    t_s: float
    label: str
    uav: int
    min_m: float
    pair: tuple[int, int]
    phase: str
    phases: dict = field(default_factory=dict)
    duration_s: float = 0.0


def _formation_brake(p0, v0, accel):
    """The swarm's formation brake (:class:`mavstealth.physics.formation_brake.FormationBrake`, the
    profile ``mavstealth abort`` streams to the vehicles): (S, N, 3) positions and the stop time."""
    brake = FormationBrake(p0, v0, accel)
    return brake.sample(DT_S), brake.t_stop_s


def _brake(p0, v0, accel):
    """Positions (S, N, 3) of every UAV braking at ``accel`` from (p0, v0), and the stop time."""
    speed = np.linalg.norm(v0, axis=-1)
    t_stop = speed / accel
    tau = np.arange(0.0, float(t_stop.max()) + DT_S, DT_S)
    tt = np.minimum(tau[:, None], t_stop[None, :])[..., None]  # (S, N, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(speed[:, None] > 0, v0 / np.where(speed > 0, speed, 1.0)[:, None], 0.0)
    return p0 + v0 * tt - 0.5 * accel * u * tt ** 2, float(t_stop.max())


def _velocity(track: FlownTrack, local: _Local, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local positions, velocities (central difference over the record step) and altitudes at ``t_s``."""
    h = max(float(np.median(np.diff(track.t_s))) if len(track.t_s) > 1 else DT_S, 1e-3)
    p, alt = local.of(track.at([t_s - h, t_s, t_s + h]))
    return p[1], (p[2] - p[0]) / (2 * h), alt[1]


def swarm_abort(track: FlownTrack, plan: AbortPlan, t_s: float, label: str = "", *,
                brake: str = "formation") -> AbortOutcome:
    """Every UAV aborts at ``t_s`` (module docstring). ``brake``: "formation" (the common velocity
    decelerated alike, the relative velocities stopped first: :func:`_formation_brake`) or
    "vehicle" (each UAV on its own at ``brake_accel_m_s2`` along its velocity: ArduCopter's BRAKE
    mode, which inside a formation change lets the UAVs' different stopping distances close pairs)."""
    c = track.at([t_s])[0].mean(axis=0)
    local = _Local(track.origin, c, plan.home_alt_m)
    p0, v0, alt0 = _velocity(track, local, t_s)
    brake_p, t_brake = (_formation_brake if brake == "formation" else _brake)(p0, v0, plan.brake_accel_m_s2)
    d_brake, bi, bj = closest_pairs(brake_p)
    k = int(np.argmin(d_brake))
    stop = brake_p[-1]
    alt_stop = alt0 + (stop[:, 2] - p0[:, 2])
    ranks = plan.layer_ranks(alt_stop)
    layer = np.asarray(plan.layers_m)[ranks]
    dz = layer - alt_stop
    t_climb = float(np.abs(dz).max()) / plan.climb_speed_m_s
    s = np.linspace(0.0, 1.0, max(2, int(math.ceil(t_climb / DT_S)) + 1))
    climb_p = stop[None] + s[:, None, None] * np.stack([np.zeros_like(dz), np.zeros_like(dz), dz], axis=-1)[None]
    d_climb, ci, cj = closest_pairs(climb_p)
    kc = int(np.argmin(d_climb))
    order = np.sort(layer)
    level_gap = float(np.diff(order).min()) if len(order) > 1 else math.inf
    pads = local.pads(plan.pads_deg)
    pads[:, 2] = 0.0
    pad_gap = float(closest_pairs(pads)[0])
    far = float(np.linalg.norm(pads[:, :2] - climb_p[-1, :, :2], axis=-1).max())
    phases = {"brake": float(d_brake[k]), "climb": float(d_climb[kc]), "level": level_gap, "descent": pad_gap}
    pairs = {"brake": (int(bi[k]), int(bj[k])), "climb": (int(ci[kc]), int(cj[kc])), "level": (-1, -1),
             "descent": (-1, -1)}
    phase = min(phases, key=phases.get)
    duration = t_brake + t_climb + far / plan.transit_speed_m_s + float(layer.max()) / plan.descent_speed_m_s \
        + plan.descent_gap_s * (len(layer) - 1)
    return AbortOutcome(float(t_s), label, -1, phases[phase], pairs[phase], phase, phases, duration)


def single_escape(track: FlownTrack, plan: AbortPlan, t_s: float, i: int, label: str = "") -> AbortOutcome:
    """UAV ``i`` escapes at ``t_s`` while the others fly on as recorded (module docstring)."""
    w = plan.window_at(t_s)
    if w is not None and w.blocked[i]:
        out = swarm_abort(track, plan, t_s, label)
        return AbortOutcome(out.t_s, label, i, out.min_m, out.pair, f"blocked exit: swarm abort {out.phase}",
                            out.phases, out.duration_s)
    lateral = np.zeros(3) if w is None else np.array([*w.lateral_m[i], 0.0])
    c = track.at([t_s])[0].mean(axis=0)
    local = _Local(track.origin, c, plan.home_alt_m)
    t_lat = float(np.linalg.norm(lateral)) / plan.lateral_speed_m_s
    _, _, alt_now = _velocity(track, local, t_s)
    t_climb = max(0.0, plan.layers_m[i] - float(alt_now[i])) / plan.climb_speed_m_s
    t_exit = t_lat + t_climb + 1.0
    tau = np.arange(0.0, t_exit + DT_S, DT_S)
    p, alt = local.of(track.at(t_s + tau))  # (S, N, 3) as flown
    frac = np.clip(tau / t_lat, 0.0, 1.0) if t_lat > 0 else np.ones_like(tau)
    q = p[:, i] + frac[:, None] * lateral[None]
    ramp = plan.climb_speed_m_s * np.maximum(tau - t_lat, 0.0)
    q[:, 2] += np.minimum(ramp, np.maximum(plan.layers_m[i] - alt[:, i], 0.0))
    # then BRAKE on the layer, from the velocity it has at the end of the exit
    v_end = (q[-1] - q[-2]) / DT_S if len(q) > 1 else np.zeros(3)
    v_end[2] = 0.0
    brake_q, t_brake = _brake(q[-1][None], v_end[None], plan.brake_accel_m_s2)
    tb = t_s + tau[-1] + np.arange(len(brake_q)) * DT_S
    pb, alt_b = local.of(track.at(tb))
    path = np.concatenate([q, brake_q[:, 0]])
    others = np.concatenate([p, pb])
    j = np.delete(np.arange(track.p_m.shape[1]), i)
    sets = np.stack([np.broadcast_to(path[:, None], others[:, j].shape), others[:, j]], axis=-2)
    d = closest_pairs(sets)[0]  # (S, N-1)
    k = np.unravel_index(np.argmin(d), d.shape)
    phases = {"exit": float(d[: len(q)].min()), "brake": float(d[len(q):].min()) if len(brake_q) else math.inf}
    # level flight on the layer: above everything the others fly from now on
    t_after = float(tb[-1])
    phases["level"] = float(plan.layers_m[i] + plan.home_alt_m - track.highest_after(t_after, j))
    pad = local.pads(plan.pads_deg[i:i + 1])[0]
    stop = brake_q[-1, 0]
    t_arrive = t_after + float(np.linalg.norm(pad[:2] - stop[:2])) / plan.transit_speed_m_s
    t_down = plan.layers_m[i] / plan.descent_speed_m_s
    when = np.linspace(t_arrive, t_arrive + t_down, 50)
    pd, _ = local.of(track.at(when)[:, j])
    column_z = np.clip(pd[..., 2], pad[2], pad[2] + plan.layers_m[i])
    gap = np.sqrt(((pd[..., :2] - pad[:2]) ** 2).sum(axis=-1) + (pd[..., 2] - column_z) ** 2)
    phases["descent"] = float(gap.min())
    phase = min(phases, key=phases.get)
    pair = (i, int(j[k[1]])) if phase in ("exit", "brake") else (i, -1)
    return AbortOutcome(float(t_s), label, i, phases[phase], pair, phase, phases,
                        t_after - t_s + (t_arrive - t_after) + t_down)


def sweep_moments(plan: AbortPlan, end_s: float, rng: np.random.Generator,
                  count: int = RANDOM_MOMENTS) -> list[tuple[float, str]]:
    """``count`` random moments in ``[0, end_s]`` plus the start, middle and end of every formation change."""
    out = [(float(t), "random") for t in np.sort(rng.uniform(0.0, end_s, count))]
    for w in plan.windows:
        if w.kind == "change":
            for t, where in ((w.t0_s, "start"), (0.5 * (w.t0_s + w.t1_s), "middle"), (w.t1_s, "end")):
                if 0.0 <= t <= end_s:
                    out.append((float(t), f"{where} of {w.label}"))
    return sorted(out)


@dataclass(frozen=True)
class SweepReport:
    """Every moment's swarm abort and every UAV's single escape; ``violations`` under ``min_separation_m``."""

    min_separation_m: float
    swarm: tuple[AbortOutcome, ...]
    single: tuple[AbortOutcome, ...]
    blocked: int

    @property
    def violations(self) -> tuple[AbortOutcome, ...]:
        return tuple(o for o in (*self.swarm, *self.single) if o.min_m < self.min_separation_m)

    @property
    def ok(self) -> bool:
        return not self.violations

    def worst(self, outcomes) -> AbortOutcome | None:
        return min(outcomes, key=lambda o: o.min_m) if outcomes else None


def abort_sweep(track: FlownTrack, plan: AbortPlan, *, end_s: float, rng: np.random.Generator,
                count: int = RANDOM_MOMENTS, single: bool = True, brake: str = "formation") -> SweepReport:
    """Fly the swarm abort, and every UAV's single escape, from every sweep moment."""
    if brake not in ("formation", "vehicle"):
        raise ValueError(f"brake {brake!r}: must be 'formation' or 'vehicle'")
    moments = sweep_moments(plan, end_s, rng, count)
    swarm = tuple(swarm_abort(track, plan, t, label, brake=brake) for t, label in moments)
    singles = []
    blocked = 0
    if single:
        for t, label in moments:
            w = plan.window_at(t)
            blocked += int(w.blocked.sum()) if w is not None else 0
            singles.extend(single_escape(track, plan, t, i, label) for i in range(plan.uav_count))
    return SweepReport(plan.min_separation_m, swarm, tuple(singles), blocked)
