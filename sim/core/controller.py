"""Position controller: velocity feed-forward, proportional and integral position feedback.

``v_cmd = v_ref + K_p e + K_i q``, ``e = p_ref - p_measured``, ``q = integral of e`` (frozen
while a limit acts: anti-windup). The integral removes the steady offset a steady wind would
leave (as the I-term of an autopilot's position/velocity loop does). The reference (``sim.core.executor``) moves along the
mission legs at the commanded speed; with the feed-forward the vehicle flies the leg's velocity
and the feedback pulls it onto the moving reference point, so a straight leg is tracked with
zero steady error and every UAV that flies the same leg time keeps its place in the formation.
The controller sees the *measured* position (true position plus the positioning-sensor error of
``sim.core.disturbance``), like an autopilot that trusts its RTK GNSS.

With the first-order velocity response of ``sim.core.vehicle`` the error obeys
``tau e3 + e2 + K_p e1 + K_i e = 0`` (``eN``: N-th time derivative). Without the integral the
poles are ``(-1 +- sqrt(1 - 4 tau K_p)) / (2 tau)``: the defaults (``tau = 0.3 s``,
``K_p = 1 /s``) give a damping ratio of 0.91 and a settling rate of 1.67 /s; ``K_i = 0.1 /s^2``
adds a slow real pole near ``-K_i / K_p = -0.1 /s`` with a small residue.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.core.params import VehicleParams
from sim.core.vehicle import VehicleState


@dataclass(frozen=True)
class Reference:
    """Reference of N vehicles at one instant: ``position_m`` and ``velocity_m_s`` (N, 3)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray


class PositionController:
    """Stateless position controller for N vehicles (see the module docstring)."""

    def __init__(self, params: VehicleParams):
        self.params = params

    def update(self, t_s: float, state: VehicleState, ref: Reference,
               measured_position_m: np.ndarray | None = None, integral_m_s: np.ndarray | None = None) -> np.ndarray:
        """Velocity command (N, 3), m/s.

        Parameters
        ----------
        t_s : float
            Time, s (the law is time-invariant; kept for the contract).
        state : VehicleState
            True state; its position is used when ``measured_position_m`` is None.
        ref : Reference
        measured_position_m : (N, 3) array, optional
            Position as the vehicle's sensor reports it.
        integral_m_s : (N, 3) array, optional
            Integral of the position error (m s); see :meth:`next_integral`.
        """
        p = state.position_m if measured_position_m is None else measured_position_m
        cmd = ref.velocity_m_s + self.params.position_gain_per_s * (ref.position_m - p)
        if integral_m_s is not None:
            cmd = cmd + self.params.integral_gain_per_s2 * integral_m_s
        return cmd

    def next_integral(self, integral_m_s: np.ndarray, ref: Reference, measured_position_m: np.ndarray,
                      saturated: np.ndarray, dt: float) -> np.ndarray:
        """Integral after a step of ``dt``; vehicles whose command hit a limit (N,) keep theirs."""
        e = ref.position_m - measured_position_m
        return integral_m_s + dt * np.where(np.asarray(saturated)[:, None], 0.0, e)
