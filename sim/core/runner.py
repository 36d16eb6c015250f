"""The one place where vehicle, controller, disturbance and mission executor are wired together.

:class:`FleetSim` advances N vehicles in lockstep at a fixed rate. It can be driven step by
step (``step``/``advance``: what ``mavstealth sim serve`` does for vehicles flown in real time)
or run a set of missions to completion (:func:`run_missions`, what ``mavstealth check`` does),
which returns a :class:`RunResult` with an exit status.

Per block of steps: the executor gives the reference, :mod:`sim.core.blockstep` integrates the
closed loop (closed form while no limit acts, step by step where one does), the executor
checks the arrivals and says how much of the block holds; observers (``sim.core.checks``) see each
committed block of positions.
"""

from __future__ import annotations

import datetime as _dt
import enum
from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

from mavstealth.model.mission_item import Autopilot, Mission, MissionItem

from sim.core.blockstep import integrate_linear, integrate_nonlinear
from sim.core.disturbance import Disturbance, DisturbanceConfig
from sim.core.executor import EventKind, FleetExecutor, MissionEvent, VehicleMode
from sim.core.params import VehicleParams
from sim.core.vehicle import VehicleState

LINEAR_BLOCK_STEPS = 512
NONLINEAR_BLOCK_STEPS = 50


class BlockObserver(Protocol):
    def on_block(self, k_first: int, t_s: np.ndarray, p: np.ndarray, events: Sequence[MissionEvent]) -> None:
        """States ``k_first .. k_first+m-1`` (times ``t_s`` (m,), true positions ``p`` (3, N, m))
        and the events of that stretch."""


class FleetSim:
    """N simulated multirotors flying MAVLink missions in one ENU frame.

    Parameters
    ----------
    n_vehicles : int
    params : VehicleParams
    origin : (lat_deg, lon_deg, alt_m)
        ENU origin (WGS84, ellipsoidal height); a scenario's ``origin``.
    rate_hz : float
        Simulation rate (default 50 Hz).
    disturbance : DisturbanceConfig, optional
        Off when None.
    rng : numpy.random.Generator, optional
        Required when the disturbance is on (never the global RNG).
    epoch_utc : datetime, optional
        UTC time of ``t = 0`` (for NAV_DELAY to a time of day).
    """

    def __init__(self, n_vehicles: int, params: VehicleParams, origin: tuple[float, float, float],
                 rate_hz: float = 50.0, disturbance: DisturbanceConfig | None = None,
                 rng: np.random.Generator | None = None, epoch_utc: _dt.datetime | None = None):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz = {rate_hz}: must be > 0")
        self.n = n_vehicles
        self.params = params
        self.dt_s = 1.0 / rate_hz
        self.executor = FleetExecutor(n_vehicles, params, *origin, self.dt_s, epoch_utc)
        self.state = VehicleState.at_rest(np.zeros((n_vehicles, 3)))
        self.integral_m_s = np.zeros((n_vehicles, 3))  # the controllers' integral of the position error
        self.k = 0  # step counter; t = k * dt
        dist = disturbance or DisturbanceConfig()
        if dist.enabled and rng is None:
            raise ValueError("a disturbance needs rng (a seeded numpy.random.Generator)")
        self.disturbance = Disturbance(dist, n_vehicles, self.dt_s, params.drag_per_s, rng) if dist.enabled else None
        self._linear = True
        self._event_cursor = 0
        self.stats = {"linear_blocks": 0, "nonlinear_blocks": 0, "nonlinear_steps": 0, "linear_steps": 0}

    # ------------------------------------------------------------------ setup
    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    def load_mission(self, i: int, mission: Mission | Sequence[MissionItem], autopilot: Autopilot | None = None) -> None:
        """Load a mission into vehicle ``i``; a vehicle on the ground is placed at its home."""
        on_ground = self.executor.mode[i] in (VehicleMode.IDLE, VehicleMode.LANDED)
        self.executor.load_mission(i, mission, autopilot, self.t_s, self.state.position_m[i])
        if on_ground:
            self.state.position_m[i] = self.executor.home_enu[i]
            self.state.velocity_m_s[i] = 0.0
            self.executor.freeze(i, self.executor.home_enu[i], self.t_s)

    def clear_mission(self, i: int) -> None:
        """Remove vehicle ``i``'s mission; in the air it holds where it is."""
        self.executor.clear_mission(i, self.t_s, self.state.position_m[i])

    def set_home(self, i: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        pos = self.executor.set_home(i, lat_deg, lon_deg, alt_m)
        if self.executor.mode[i] in (VehicleMode.IDLE, VehicleMode.LANDED):
            self.state.position_m[i] = pos
            self.state.velocity_m_s[i] = 0.0

    def start(self, vehicles: int | Sequence[int] | None = None, first_seq: int | None = None) -> None:
        """MISSION_START for one vehicle, several, or all (None), now."""
        if vehicles is None:
            vehicles = range(self.n)
        elif isinstance(vehicles, (int, np.integer)):
            vehicles = [int(vehicles)]
        for i in vehicles:
            self.integral_m_s[i] = 0.0
            self.executor.start(i, self.t_s, self.executor.reference_at(i, self.t_s)
                                if self.executor.mode[i] is not VehicleMode.IDLE else self.state.position_m[i],
                                first_seq)

    def set_current(self, i: int, seq: int) -> None:
        self.executor.set_current(i, seq)

    def pause(self, i: int) -> None:
        """Hold: a running vehicle holds its reference, one waiting for an item brakes where it is."""
        self.executor.pause(i, self.t_s, self.state.position_m[i])

    def resume(self, i: int) -> None:
        self.executor.resume(i, self.t_s)

    def guided(self, i: int, position_m, velocity_m_s, accel_m_s2) -> None:
        """A GUIDED position/velocity/acceleration target for flying vehicle ``i``, now
        (:meth:`sim.core.executor.FleetExecutor.guided`)."""
        self.executor.guided(i, self.t_s, position_m, velocity_m_s, accel_m_s2)

    # ------------------------------------------------------------------ queries
    def position_enu(self, i: int) -> np.ndarray:
        return self.state.position_m[i].copy()

    def velocity_enu(self, i: int) -> np.ndarray:
        return self.state.velocity_m_s[i].copy()

    def position_geodetic(self, i: int) -> tuple[float, float, float, float]:
        """``(lat_deg, lon_deg, alt_rel_home_m, height_m)`` of vehicle ``i`` (WGS84 ellipsoidal height)."""
        lat, lon, h = self.executor.enu_to_geodetic(self.state.position_m[i])
        return float(lat), float(lon), float(h) - self.executor.home_geodetic[i][2], float(h)

    def velocity_ned(self, i: int) -> tuple[float, float, float]:
        """Velocity north/east/down (m/s) in the local level frame at the vehicle."""
        lat, lon, _ = self.executor.enu_to_geodetic(self.state.position_m[i])
        up = self.executor._up(lat, lon)
        v = self.state.velocity_m_s[i]
        down = -float(v @ up)
        # horizontal part rotated to the local frame: small-angle, east/north of the ENU frame
        h = v - (v @ up) * up
        return float(h[1]), float(h[0]), down

    def current_seq(self, i: int) -> int:
        return self.executor.current_seq(i)

    def mode(self, i: int) -> VehicleMode:
        return self.executor.mode[i]

    def landed(self, i: int) -> bool:
        return self.executor.mode[i] in (VehicleMode.IDLE, VehicleMode.LANDED)

    def pop_events(self) -> list[MissionEvent]:
        """Events since the last call."""
        ev = self.executor.events[self._event_cursor:]
        self._event_cursor = len(self.executor.events)
        return ev

    def reached(self, i: int | None = None) -> list[MissionEvent]:
        return [e for e in self.executor.events if e.kind is EventKind.REACHED and (i is None or e.vehicle == i)]

    # ------------------------------------------------------------------ stepping
    def advance(self, dt_s: float, observers: Sequence[BlockObserver] = ()) -> list[MissionEvent]:
        """Advance by ``dt_s`` (rounded to whole steps); returns the events of that time."""
        return self.step(int(round(dt_s / self.dt_s)), observers)

    def step(self, n_steps: int = 1, observers: Sequence[BlockObserver] = ()) -> list[MissionEvent]:
        """Advance exactly ``n_steps`` steps; returns the events that happened meanwhile."""
        first_event = len(self.executor.events)
        remaining = int(n_steps)
        while remaining > 0:
            done = self._block(min(remaining, LINEAR_BLOCK_STEPS if self._linear else NONLINEAR_BLOCK_STEPS),
                               observers, first_event)
            remaining -= done
        return self.executor.events[first_event:]

    def _block(self, steps: int, observers, first_event: int) -> int:
        exe = self.executor
        k0 = self.k
        active = exe.active
        p_ref, v_ref = exe.reference(k0, steps)
        accel = noise = None
        if self.disturbance is not None:
            accel, noise = self.disturbance.block(k0, steps + 1)
            if accel is not None:
                accel = accel[..., :steps]
        noise_ctrl = None if noise is None else noise[..., :steps]
        if self._linear:
            p, v, q, valid = integrate_linear(self.state, p_ref, v_ref, self.dt_s, self.params, noise_ctrl, accel,
                                              self.integral_m_s)
            self.stats["linear_blocks"] += 1
            if valid == 0:
                # a limit acts right away: integrate a short stretch step by step instead
                steps = min(steps, NONLINEAR_BLOCK_STEPS)
                p_ref, v_ref = p_ref[..., :steps], v_ref[..., :steps]
                accel = None if accel is None else accel[..., :steps]
                noise_ctrl = None if noise_ctrl is None else noise_ctrl[..., :steps]
                noise = None if noise is None else noise[..., :steps + 1]
                p, v, q, last = integrate_nonlinear(self.state, p_ref, v_ref, self.dt_s, self.params, noise_ctrl,
                                                    accel, self.integral_m_s)
                valid = steps
                self.stats["nonlinear_blocks"] += 1
                self._linear = last < steps - 10
            elif valid < steps:
                self._linear = False
        else:
            p, v, q, last = integrate_nonlinear(self.state, p_ref, v_ref, self.dt_s, self.params, noise_ctrl, accel,
                                                self.integral_m_s)
            valid = steps
            self.stats["nonlinear_blocks"] += 1
            self._linear = last < steps - 10
        if not active.all():
            still = ~active
            p[:, still, :] = self.state.position_m[still].T[:, :, None]
            v[:, still, :] = 0.0
        measured = p if noise is None else p + noise
        n_events = len(exe.events)
        n_commit, frozen = exe.resolve(k0, measured, valid)
        for i, k in frozen:
            p[:, i, k:] = p[:, i, k:k + 1]
            v[:, i, k:] = 0.0
            exe.freeze(i, p[:, i, k], (k0 + k) * self.dt_s)
        if self._linear:
            self.stats["linear_steps"] += n_commit
        else:
            self.stats["nonlinear_steps"] += n_commit
        if n_commit > 0 and observers:
            t = (k0 + 1 + np.arange(n_commit)) * self.dt_s
            block_events = exe.events[n_events:]
            for obs in observers:
                obs.on_block(k0 + 1, t, p[..., 1:n_commit + 1], block_events)
        self.state = VehicleState(p[..., n_commit].T.copy(), v[..., n_commit].T.copy())
        integral = q(n_commit).T.copy()
        integral[~exe.active] = 0.0  # on the ground: no integral
        self.integral_m_s = integral
        self.k = k0 + n_commit
        return n_commit

    def run(self, max_time_s: float, observers: Sequence[BlockObserver] = (),
            progress: Callable[[float], None] | None = None, guards: Sequence = ()) -> bool:
        """Step until every started mission is done or ``max_time_s``; True if all finished.

        ``guards`` (:mod:`sim.core.guards`: the fence, the battery) see every block like the
        observers and, at most every ``guard.chunk_s()`` seconds, act on the vehicles (``apply``).
        """
        max_k = int(round(max_time_s / self.dt_s))
        observers = [*observers, *guards]
        while not self.executor.done() and self.k < max_k:
            chunk = LINEAR_BLOCK_STEPS * 4
            if guards:
                chunk = max(1, min(chunk, int(round(min(g.chunk_s() for g in guards) / self.dt_s))))
            self.step(min(chunk, max_k - self.k), observers)
            for g in guards:
                g.apply(self)
            if progress is not None:
                progress(self.t_s)
        return self.executor.done()


class ExitStatus(enum.IntEnum):
    """Exit status of a sim run and of ``mavstealth check``."""

    OK = 0
    VIOLATION = 1  # formation tolerance or separation violated
    ERROR = 2  # bad input (set by the CLI for MavstealthError)
    INCOMPLETE = 3  # a mission did not finish within the time limit


class Recorder:
    """Records every vehicle's true position at ``record_hz`` (decimated from the sim rate)."""

    def __init__(self, rate_hz: float, record_hz: float):
        self.every = max(1, int(round(rate_hz / record_hz)))
        self._t: list[np.ndarray] = []
        self._p: list[np.ndarray] = []

    def on_block(self, k_first, t_s, p, events) -> None:
        k = k_first + np.arange(len(t_s))
        sel = (k % self.every) == 0
        if sel.any():
            self._t.append(t_s[sel])
            self._p.append(p[..., sel])

    @property
    def t_s(self) -> np.ndarray:
        return np.concatenate(self._t) if self._t else np.zeros(0)

    @property
    def positions_m(self) -> np.ndarray:
        """(3, N, M) true positions at :attr:`t_s`."""
        return np.concatenate(self._p, axis=-1) if self._p else np.zeros((3, 0, 0))


@dataclass
class RunResult:
    """Outcome of :func:`run_missions`."""

    completed: bool
    t_end_s: float
    events: list[MissionEvent]
    recorder: Recorder
    stats: dict
    wall_s: float
    steps: int
    extra: dict = field(default_factory=dict)

    @property
    def status(self) -> ExitStatus:
        return ExitStatus.OK if self.completed else ExitStatus.INCOMPLETE


def run_missions(missions: Sequence[Mission], params: VehicleParams, origin: tuple[float, float, float], *,
                 rate_hz: float = 50.0, disturbance: DisturbanceConfig | None = None,
                 rng: np.random.Generator | None = None, epoch_utc: _dt.datetime | None = None,
                 max_time_s: float | None = None, record_hz: float = 2.0,
                 observers: Sequence[BlockObserver] = (), progress: Callable[[float], None] | None = None) -> RunResult:
    """Fly every mission from its home, all started together at ``t = 0``, to completion.

    Parameters
    ----------
    missions : sequence of Mission
        One per vehicle; vehicle ``i`` flies ``missions[i]``.
    max_time_s : float, optional
        Time limit; default: twice the planned duration (``metadata['arrival_s']``) + 600 s,
        or 24 h when unknown.
    """
    import time

    sim = FleetSim(len(missions), params, origin, rate_hz, disturbance, rng, epoch_utc)
    for i, m in enumerate(missions):
        sim.load_mission(i, m)
    if max_time_s is None:
        planned = [max(m.metadata.get("arrival_s", [0.0]) or [0.0]) for m in missions]
        max_time_s = 2.0 * max(planned) + 600.0 if max(planned) > 0 else 86400.0
    recorder = Recorder(rate_hz, record_hz)
    sim.start()
    t0 = time.perf_counter()
    completed = sim.run(max_time_s, [recorder, *observers], progress)
    wall = time.perf_counter() - t0
    return RunResult(completed=completed, t_end_s=sim.t_s, events=list(sim.executor.events), recorder=recorder,
                     stats=dict(sim.stats), wall_s=wall, steps=sim.k)
