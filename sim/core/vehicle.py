"""3D point-mass multirotor: speed limits, acceleration limit, first-order velocity response.

The vehicle receives a velocity command (what an autopilot's position loop hands its velocity
loop). Per step of ``dt`` seconds, for N vehicles at once:

* the command is clipped to the airframe limits (horizontal norm, vertical magnitude);
* the commanded acceleration ``(v_cmd - v) / tau`` is clipped to ``max_accel_m_s2`` (3D norm);
* an external acceleration (wind drag, see ``sim.core.disturbance``) is added;
* semi-implicit Euler: ``v += a dt``, then ``p += v dt``.

Without disturbance the velocity moves along the segment towards the clipped command, so it
never leaves the speed limits. Unsaturated, the closed loop with ``sim.core.controller`` is linear
and ``sim.core.blockstep`` integrates it in closed form; both give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.core.params import VehicleParams


@dataclass
class VehicleState:
    """Kinematic state of N vehicles (local ENU, metres).

    Attributes
    ----------
    position_m : (N, 3) array
    velocity_m_s : (N, 3) array
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray

    @classmethod
    def at_rest(cls, position_m) -> "VehicleState":
        p = np.array(position_m, dtype=float).reshape(-1, 3)
        return cls(p, np.zeros_like(p))

    def copy(self) -> "VehicleState":
        return VehicleState(self.position_m.copy(), self.velocity_m_s.copy())


def clip_velocity(v_cmd_m_s: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Clip velocity commands (N, 3) to the horizontal-norm and vertical limits (new array)."""
    v = np.array(v_cmd_m_s, dtype=float)
    h = np.hypot(v[:, 0], v[:, 1])
    scale = np.minimum(1.0, params.max_horizontal_speed_m_s / np.maximum(h, 1e-300))
    v[:, 0] *= scale
    v[:, 1] *= scale
    np.clip(v[:, 2], -params.max_vertical_speed_m_s, params.max_vertical_speed_m_s, out=v[:, 2])
    return v


def commanded_accel(state: VehicleState, v_cmd_m_s: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Acceleration (N, 3) the vehicle produces for a (clipped) velocity command, norm-limited."""
    a = (v_cmd_m_s - state.velocity_m_s) / params.velocity_time_constant_s
    norm = np.sqrt((a * a).sum(axis=1))
    scale = np.minimum(1.0, params.max_accel_m_s2 / np.maximum(norm, 1e-300))
    return a * scale[:, None]


def step(state: VehicleState, control: np.ndarray, dt: float, params: VehicleParams,
         external_accel_m_s2: np.ndarray | None = None) -> VehicleState:
    """Advance N vehicles by ``dt`` seconds.

    Parameters
    ----------
    state : VehicleState
        Not modified.
    control : (N, 3) array
        Velocity command, m/s (clipped here to the airframe limits).
    dt : float
        Step, s.
    params : VehicleParams
    external_accel_m_s2 : (N, 3) array, optional
        Disturbance acceleration added after the limits (wind drag).

    Returns
    -------
    VehicleState
        The new state.
    """
    v_cmd = clip_velocity(control, params)
    a = commanded_accel(state, v_cmd, params)
    if external_accel_m_s2 is not None:
        a = a + external_accel_m_s2
    v = state.velocity_m_s + a * dt
    p = state.position_m + v * dt
    return VehicleState(p, v)
