"""Position controller: velocity feed-forward plus proportional position feedback.

``v_cmd = v_ref + K_p (p_ref - p_measured)``. The reference (``sim.executor``) moves along the
mission legs at the commanded speed; with the feed-forward the vehicle flies the leg's velocity
and the feedback pulls it onto the moving reference point, so a straight leg is tracked with
zero steady error and every UAV that flies the same leg time keeps its place in the formation.
The controller sees the *measured* position (true position plus the positioning-sensor error of
``sim.disturbance``), like an autopilot that trusts its RTK GNSS.

With the first-order velocity response of ``sim.vehicle`` the error dynamics are
``tau e'' + e' + K_p e = 0``: poles ``(-1 +- sqrt(1 - 4 tau K_p)) / (2 tau)``; the defaults
(``tau = 0.3 s``, ``K_p = 1 /s``) give a damping ratio of 0.91 and a settling rate of 1.67 /s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import VehicleParams
from .vehicle import VehicleState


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
               measured_position_m: np.ndarray | None = None) -> np.ndarray:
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
        """
        p = state.position_m if measured_position_m is None else measured_position_m
        return ref.velocity_m_s + self.params.position_gain_per_s * (ref.position_m - p)
