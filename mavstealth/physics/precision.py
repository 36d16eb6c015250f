"""The precision the autopilot flies to, and the positioning error budget it leaves.

One owner for what the planner (``planning.cost_map``) and the missions (``missions.schedule``)
both need and the layers keep apart:

* :data:`ALTITUDE_STEP_M`: ArduPilot keeps whole centimetres of altitude;
* :func:`quantized_sector`: a synthesis sector rounded outward to a quantum (a superset of it);
* :func:`encoding_los_std_m`: the LOS std of the waypoint encoding (``MISSION_ITEM_INT``'s
  1e-7 deg and the whole centimetres);
* :func:`planning_los_std_m`: the tolerance ball and the encoding together, in quadrature
  (docs/design.md section 3: ``tolerance / sqrt 5`` for the ball);
* :func:`flight_tolerance_m`: what a total tolerance leaves for flight once the encoding is carried.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mavstealth.model.scenario import Scenario
from mavstealth.physics import geodesy, scattering
from mavstealth.physics.formation import Sector

#: Altitude step the autopilot keeps: ArduPilot's whole centimetres (the coarser autopilot).
ALTITUDE_STEP_M = 0.01


def quantized_sector(sector: Sector, quantum_rad: float) -> Sector:
    """The sector rounded outward to multiples of ``quantum_rad`` (a superset of it)."""
    half_pi = math.pi / 2
    az0 = math.floor(sector.az_min_rad / quantum_rad + 1e-9) * quantum_rad
    az1 = math.ceil(sector.az_max_rad / quantum_rad - 1e-9) * quantum_rad
    if az1 - az0 > 2 * math.pi:
        az1 = az0 + 2 * math.pi
    el0 = max(-half_pi, math.floor(sector.el_min_rad / quantum_rad + 1e-9) * quantum_rad)
    el1 = min(half_pi, math.ceil(sector.el_max_rad / quantum_rad - 1e-9) * quantum_rad)
    return Sector(az0, az1, el0, el1)


def encoding_los_std_m(lat_deg: float, el_rad: npt.ArrayLike = 0.0) -> np.ndarray:
    """LOS std of the waypoint encoding of each UAV, metres (broadcast over ``el_rad``).

    ``MISSION_ITEM_INT`` rounds latitude and longitude to 1e-7 deg and ArduPilot keeps whole
    centimetres of altitude: each UAV is moved by an error uniform over one step per axis
    (std ``step / sqrt 12``), independent across UAVs. Along a line of sight at elevation
    ``e`` that is at most ``hypot(max(step_n, step_e) cos e, 1 cm sin e) / sqrt 12`` (3.2 mm
    toward the horizon at 35 deg latitude, the larger horizontal step in any azimuth).
    """
    dn, de = geodesy.deg_e7_step_m(lat_deg)
    el = np.asarray(el_rad, dtype=float)
    return np.hypot(max(dn, de) * np.cos(el), ALTITUDE_STEP_M * np.sin(el)) / math.sqrt(12.0)


def planning_los_std_m(scenario: Scenario, el_rad: npt.ArrayLike = 0.0) -> np.ndarray:
    """LOS std of the total positioning error the expected RCS is planned with, metres.

    The tolerance ball (``tolerance / sqrt 5``) and the encoding of the decoded waypoints
    (:func:`encoding_los_std_m` at the origin's latitude), independent: in quadrature.
    """
    tol = float(scattering.los_std_from_tolerance(scenario.swarm.tolerance_m))
    return np.hypot(tol, encoding_los_std_m(scenario.origin.lat_deg, el_rad))


def flight_tolerance_m(required_tolerance_m: npt.ArrayLike, scenario: Scenario) -> np.ndarray:
    """Ball radius left for flight when a total ``required_tolerance_m`` (ball radius) must also
    carry the waypoint encoding; 0 where the encoding alone exceeds it, inf stays inf."""
    req = scattering.los_std_from_tolerance(required_tolerance_m)
    enc = float(encoding_los_std_m(scenario.origin.lat_deg))
    with np.errstate(invalid="ignore"):
        left = np.sqrt(np.maximum(req * req - enc * enc, 0.0))
    return scattering.tolerance_from_los_std(np.where(np.isinf(req), np.inf, left))
