"""Seeded disturbances: wind (steady + gusts) and positioning-sensor error.

Wind. Each vehicle feels ``w_i(t) = w_steady + g(t) + l_i(t)``: a steady wind, a gust ``g``
common to the swarm (the turbulence scale at low altitude, hundreds of metres, dwarfs a 30 m
formation), and a small local part ``l_i`` per vehicle (what differs across the formation).
Gusts are first-order Gauss-Markov (Ornstein-Uhlenbeck) processes per axis, the discrete form
of a Dryden spectrum's first-order approximation: ``x' = phi x + sigma sqrt(1 - phi^2) xi``,
``phi = exp(-dt / T)``, stationary from the first step. The vertical component is scaled by
``vertical_ratio``. Wind pushes the vehicle with ``drag_per_s * w`` (the autopilot compensates
the drag of its own motion; the wind is what it does not know about).

Sensor. The controller sees ``p + n_i(t)``: an RTK-GNSS-like error, again Gauss-Markov per axis
(``std_m`` horizontal, ``vertical_std_m`` vertical, correlation time ``time_s``). A slow error
is followed by the vehicle (it believes the sensor), so it moves the true position.

All draws come from the ``numpy.random.Generator`` passed in, in fixed chunks of steps, so
results depend only on the seed (not on how the runner cuts its blocks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class WindConfig:
    """Wind model (m/s, s). ``steady_m_s`` east/north/up; all zero: no wind."""

    steady_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_s: float = 3.0
    local_std_m_s: float = 0.0
    local_time_s: float = 1.0
    vertical_ratio: float = 0.5

    def __post_init__(self):
        for name in ("gust_std_m_s", "local_std_m_s", "vertical_ratio"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"WindConfig.{name} = {getattr(self, name)!r}: must be >= 0")
        for name in ("gust_time_s", "local_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WindConfig.{name} = {getattr(self, name)!r}: must be > 0")

    @property
    def enabled(self) -> bool:
        return any(self.steady_m_s) or self.gust_std_m_s > 0 or self.local_std_m_s > 0

    @classmethod
    def from_speed(cls, speed_m_s: float, from_deg: float = 225.0, **kw) -> "WindConfig":
        """Steady wind of ``speed_m_s`` blowing *from* ``from_deg`` (meteorological, clockwise from north)."""
        a = math.radians(from_deg)
        return cls(steady_m_s=(-speed_m_s * math.sin(a), -speed_m_s * math.cos(a), 0.0), **kw)

    @classmethod
    def parse(cls, text: str) -> "WindConfig":
        """``off`` or ``key=value,...`` with keys speed (m/s), from (deg), gust (std m/s),
        gust_time (s), local (std m/s), local_time (s), vertical (ratio)."""
        text = text.strip()
        if text.lower() in ("", "off", "none", "0"):
            return cls()
        keys = {"speed": 0.0, "from": 225.0, "gust": 0.0, "gust_time": 3.0, "local": 0.0, "local_time": 1.0,
                "vertical": 0.5}
        for part in text.split(","):
            if "=" not in part:
                raise ValueError(f"--wind {text!r}: {part!r} must be key=value (keys: {', '.join(keys)}) or 'off'")
            k, v = (s.strip() for s in part.split("=", 1))
            if k not in keys:
                raise ValueError(f"--wind {text!r}: unknown key {k!r} (allowed: {', '.join(keys)})")
            try:
                keys[k] = float(v)
            except ValueError:
                raise ValueError(f"--wind {text!r}: {k} = {v!r} must be a number") from None
            if not math.isfinite(keys[k]):
                raise ValueError(f"--wind {text!r}: {k} = {v!r} must be a finite number")
        if keys["speed"] < 0:
            raise ValueError(f"--wind {text!r}: speed = {keys['speed']:g} must be >= 0 (set the direction with from=DEG)")
        return cls.from_speed(keys["speed"], keys["from"], gust_std_m_s=keys["gust"], gust_time_s=keys["gust_time"],
                              local_std_m_s=keys["local"], local_time_s=keys["local_time"],
                              vertical_ratio=keys["vertical"])


@dataclass(frozen=True)
class SensorConfig:
    """Positioning-sensor error (RTK GNSS): std per horizontal axis, vertical std, correlation time."""

    std_m: float = 0.0
    vertical_std_m: float | None = None  # None: 1.5 x std_m (RTK vertical is worse)
    time_s: float = 2.0

    def __post_init__(self):
        if not self.std_m >= 0:
            raise ValueError(f"SensorConfig.std_m = {self.std_m!r}: must be >= 0")
        if self.vertical_std_m is not None and not self.vertical_std_m >= 0:
            raise ValueError(f"SensorConfig.vertical_std_m = {self.vertical_std_m!r}: must be >= 0")
        if not self.time_s > 0:
            raise ValueError(f"SensorConfig.time_s = {self.time_s!r}: must be > 0")

    @property
    def vertical_m(self) -> float:
        return 1.5 * self.std_m if self.vertical_std_m is None else self.vertical_std_m

    @property
    def enabled(self) -> bool:
        return self.std_m > 0 or self.vertical_m > 0


@dataclass(frozen=True)
class DisturbanceConfig:
    wind: WindConfig = WindConfig()
    sensor: SensorConfig = SensorConfig()

    @property
    def enabled(self) -> bool:
        return self.wind.enabled or self.sensor.enabled

    def describe(self) -> str:
        if not self.enabled:
            return "off"
        w, s = self.wind, self.sensor
        parts = []
        if w.enabled:
            speed = math.hypot(w.steady_m_s[0], w.steady_m_s[1])
            parts.append(f"wind {speed:g} m/s steady, common gust std {w.gust_std_m_s:g} m/s (T {w.gust_time_s:g} s), "
                         f"local gust std {w.local_std_m_s:g} m/s (T {w.local_time_s:g} s)")
        if s.enabled:
            parts.append(f"GNSS error std {1e3 * s.std_m:g} mm horizontal, {1e3 * s.vertical_m:g} mm vertical "
                         f"(T {s.time_s:g} s)")
        return "; ".join(parts)


#: The documented disturbance setting of the README figures: a moderate breeze with gusts and
#: RTK GNSS. Steady 3 m/s plus 1 m/s gusts (1 sigma) push with 0.9 + 0.3 m/s^2 (drag 0.3 /s):
#: at 4 sigma that is 2.1 of the scenario's 3 m/s^2, so the vehicles keep control authority
#: (a 5 m/s wind with 1.5 m/s gusts saturates it at gust peaks: 0.3 m transients).
MODERATE = DisturbanceConfig(
    wind=WindConfig.from_speed(3.0, 225.0, gust_std_m_s=1.0, gust_time_s=3.0, local_std_m_s=0.1, local_time_s=1.0),
    sensor=SensorConfig(std_m=0.005, vertical_std_m=0.008, time_s=2.0),
)


class _GaussMarkov:
    """Stationary first-order Gauss-Markov channels, drawn in chunks."""

    def __init__(self, stds: np.ndarray, time_s: float, dt_s: float, rng: np.random.Generator):
        self.stds = np.asarray(stds, dtype=float)
        self.phi = math.exp(-dt_s / time_s)
        self.rng = rng
        self.state = rng.standard_normal(self.stds.shape) * self.stds  # stationary start

    def draw(self, steps: int) -> np.ndarray:
        """Next ``steps`` values, shape ``stds.shape + (steps,)``."""
        shape = self.stds.shape
        flat_std = self.stds.reshape(-1)
        # float32 draws (twice as fast; a noise sample needs no 16 digits), filtered in float64
        xi = self.rng.standard_normal((flat_std.size, steps), dtype=np.float32).astype(np.float64)
        xi *= (flat_std * math.sqrt(1 - self.phi**2))[:, None]
        zi = (self.phi * self.state.reshape(-1))[:, None]
        out, _ = signal.lfilter([1.0], [1.0, -self.phi], xi, axis=-1, zi=zi)
        self.state = out[:, -1].reshape(shape)
        return out.reshape(shape + (steps,))


class Disturbance:
    """Wind acceleration and sensor error of N vehicles at every step, from a seeded generator.

    Parameters
    ----------
    config : DisturbanceConfig
    n_vehicles : int
    dt_s : float
    drag_per_s : float
        Wind to acceleration factor (``VehicleParams.drag_per_s``).
    rng : numpy.random.Generator
    chunk_steps : int
        Draw granularity (the results do not depend on it for a given seed only if it is fixed).
    """

    def __init__(self, config: DisturbanceConfig, n_vehicles: int, dt_s: float, drag_per_s: float,
                 rng: np.random.Generator, chunk_steps: int = 4096):
        self.config = config
        self.n = n_vehicles
        self.dt_s = dt_s
        self.drag_per_s = drag_per_s
        self.chunk = chunk_steps
        w, s = config.wind, config.sensor
        vr = w.vertical_ratio
        self._gust = _GaussMarkov(np.array([w.gust_std_m_s, w.gust_std_m_s, vr * w.gust_std_m_s])[:, None],
                                  w.gust_time_s, dt_s, rng) if w.gust_std_m_s > 0 else None
        self._local = _GaussMarkov(np.broadcast_to(np.array([1.0, 1.0, vr])[:, None] * w.local_std_m_s,
                                                   (3, n_vehicles)), w.local_time_s, dt_s, rng) if w.local_std_m_s > 0 else None
        self._sensor = _GaussMarkov(np.broadcast_to(np.array([s.std_m, s.std_m, s.vertical_m])[:, None],
                                                    (3, n_vehicles)), s.time_s, dt_s, rng) if s.enabled else None
        self._steady = np.asarray(w.steady_m_s, dtype=float)[:, None, None]
        self._chunks: dict[int, tuple[np.ndarray | None, np.ndarray | None]] = {}
        self._next_chunk = 0

    @property
    def enabled(self) -> bool:
        return self.config.enabled

    def _make_chunk(self) -> None:
        c = self.chunk
        wind = None
        if self.config.wind.enabled:
            wind = np.broadcast_to(self._steady, (3, self.n, c)).copy()
            if self._gust is not None:
                wind += self._gust.draw(c)[:, :, :]  # (3, 1, c) broadcast over vehicles
            if self._local is not None:
                wind += self._local.draw(c)
            wind *= self.drag_per_s
        noise = self._sensor.draw(c) if self._sensor is not None else None
        self._chunks[self._next_chunk] = (wind, noise)
        self._next_chunk += 1

    def block(self, k0: int, steps: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Wind acceleration (m/s^2) and sensor error (m) at steps ``k0 .. k0+steps-1``.

        Returns
        -------
        accel, noise : (3, N, steps) arrays, or None when that part is off
        """
        first, last = k0 // self.chunk, (k0 + steps - 1) // self.chunk
        while self._next_chunk <= last:
            self._make_chunk()
        for old in [c for c in self._chunks if c < first]:
            del self._chunks[old]
        parts_a, parts_n = [], []
        for c in range(first, last + 1):
            a, n = self._chunks[c]
            lo = max(k0 - c * self.chunk, 0)
            hi = min(k0 + steps - c * self.chunk, self.chunk)
            parts_a.append(None if a is None else a[..., lo:hi])
            parts_n.append(None if n is None else n[..., lo:hi])
        accel = None if parts_a[0] is None else np.concatenate(parts_a, axis=-1)
        noise = None if parts_n[0] is None else np.concatenate(parts_n, axis=-1)
        return accel, noise

    def update(self, k: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Wind acceleration and sensor error (N, 3) at one step (the rotorpy-style contract)."""
        a, n = self.block(k, 1)
        return (None if a is None else a[..., 0].T), (None if n is None else n[..., 0].T)
