"""The swarm reference track through the planned cells, and the timing of synchronized legs.

Geometry (plan plane: flat-earth ENU around the scenario origin, metres):

* boundary point ``m_k``: midpoint of the centres of cells ``k`` and ``k+1`` (on their common
  edge for 4-neighbours, their common corner for diagonal moves); the *chord* of cell ``k``
  runs from ``m_{k-1}`` to ``m_k`` (from the centre of the first cell, to the centre of the
  last);
* the *held segment* of cell ``k`` is one straight leg from its entry to its exit, which lies
  on the chord half a transition before ``m_k``; the cell's formation is held there exactly
  at cruise speed;
* the *transition stretch* of length ``L_k`` continues straight on from exit ``k`` along the
  held direction (no turn while the formation changes) and ends at entry ``k+1`` inside cell
  ``k+1``, where the reference turns: there every UAV flies the same formation, so identical
  vehicles fly the turn identically and the formation is kept through it.

Duration of a formation change (:func:`transition_time_s`) for moves ``d_i`` relative to the
reference, which flies at cruise speed ``v``, with limits ``v_h``, ``v_z``, ``a`` and the
velocity time constant ``tau``:

* horizontal speed: ``v + |d_h|/T <= v_h``  ->  ``T >= |d_h| / (v_h - v)``;
* vertical speed: ``T >= |d_z| / v_z``
  (both with the limits scaled by :data:`SPEED_MARGIN`, which leaves the tracking
  controller headroom to correct errors);
* acceleration: the relative velocity steps by ``|d|/T`` at both ends of the move; spending at
  most a quarter of the stretch on it, ``|d|/(T a) <= T/4``  ->  ``T >= 2 sqrt(|d|/a)``,
  which is also the least time of an acceleration-limited rest-to-rest move of ``|d|``;
* linear tracking: that step stays below ``a tau`` (:func:`linear_step_m_s`), so the velocity
  loop never saturates and every UAV's tracking lag is the same linear response
  (``T >= |d| / (a tau)``: 0.9 m/s with the shipped limits); this bound dominates;
* progress: the reference covers at least 2.5 ``|d_h|`` so that no UAV's ground track
  degenerates (every UAV keeps a positive ground speed);

never less than :data:`MIN_TRANSITION_S`. The stretch adds a settling leg in the new
formation (``missions``): ``L_k = v (T + settle)``.
"""

from __future__ import annotations

import math

import numpy as np

from mavstealth.model.errors import MissionError
from mavstealth.model.scenario import Vehicle

MIN_TRANSITION_S = 2.0  # shortest transition stretch, seconds of cruise
# Fraction of the speed limits planned with: headroom for the tracking controller to correct
# errors (a leg flown at the limit cannot catch up), and the plan-plane-to-ellipsoid scale.
SPEED_MARGIN = 0.8


def unit(v: np.ndarray) -> np.ndarray:
    """Unit vector of ``v`` (zero stays zero)."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros_like(v)


def boundary_points_m(centers_m: np.ndarray) -> np.ndarray:
    """Midpoints ``m_k`` between consecutive cell centres, shape (K-1, 2), metres."""
    c = np.asarray(centers_m, dtype=float)
    return 0.5 * (c[:-1] + c[1:])


def held_chords_m(centers_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end of each cell's chord, both (K, 2): ``m_{k-1} -> m_k`` (centres at the ends)."""
    c = np.asarray(centers_m, dtype=float)
    if len(c) < 2:
        raise MissionError(f"plan has {len(c)} cell: missions need at least two cells (start and goal differ)")
    m = boundary_points_m(c)
    starts = np.vstack([c[:1], m])
    ends = np.vstack([m, c[-1:]])
    return starts, ends


def linear_step_m_s(vehicle: Vehicle) -> float:
    """Largest velocity step the velocity loop follows without saturating the acceleration.

    A first-order velocity loop (time constant ``tau``) asks for ``dv / tau`` at a step of
    ``dv``; below ``a tau`` the response stays linear, so identical vehicles flying different
    steps keep the relative geometry the separation check assumes (``separation`` module).
    """
    return vehicle.max_accel_m_s2 * vehicle.velocity_time_constant_s


def transition_time_s(moves_m: np.ndarray, cruise_m_s: float, vehicle: Vehicle) -> float:
    """Duration of a formation change flown while the reference cruises (module docstring).

    Parameters
    ----------
    moves_m : ndarray, shape (N, 3)
        Offset change of every UAV (next slot minus current), metres.
    cruise_m_s : float
        Speed of the swarm reference, m/s.
    vehicle : Vehicle
        Speed, acceleration limits and velocity time constant.

    Returns
    -------
    float
        Seconds.
    """
    d = np.asarray(moves_m, dtype=float)
    d_h = float(np.linalg.norm(d[:, :2], axis=1).max()) if len(d) else 0.0
    d_z = float(np.abs(d[:, 2]).max()) if len(d) else 0.0
    d_3 = float(np.linalg.norm(d, axis=1).max()) if len(d) else 0.0
    margin = SPEED_MARGIN * vehicle.max_horizontal_speed_m_s - cruise_m_s
    if d_h > 0 and margin <= 0:
        raise MissionError(
            f"vehicle.max_horizontal_speed_m_s = {vehicle.max_horizontal_speed_m_s:g} leaves no margin over "
            f"swarm.cruise_speed_m_s = {cruise_m_s:g}: formation changes need a faster vehicle or a slower cruise"
        )
    bounds = [
        MIN_TRANSITION_S,
        d_3 / linear_step_m_s(vehicle),
        d_h / margin if d_h > 0 else 0.0,
        d_z / (SPEED_MARGIN * vehicle.max_vertical_speed_m_s),
        2.0 * math.sqrt(d_3 / vehicle.max_accel_m_s2),
        2.5 * d_h / cruise_m_s,
    ]
    return max(bounds)


def leg_time_s(displacements_m: np.ndarray, relative_moves_m: np.ndarray, vehicle: Vehicle, minimum_s: float = 0.0) -> float:
    """Shortest duration of a synchronized leg whose endpoints are fixed (climb, descent).

    Parameters
    ----------
    displacements_m : ndarray, shape (N, 3)
        Full displacement of every UAV over the leg (reference move plus offset change).
    relative_moves_m : ndarray, shape (N, 3)
        Offset change of every UAV relative to the reference.
    vehicle : Vehicle
        Limits: horizontal and vertical speed, acceleration.
    minimum_s : float
        Lower bound, seconds.
    """
    d = np.asarray(displacements_m, dtype=float)
    r = np.asarray(relative_moves_m, dtype=float)
    return max(
        minimum_s,
        float(np.linalg.norm(r, axis=1).max()) / linear_step_m_s(vehicle),
        float(np.linalg.norm(d[:, :2], axis=1).max()) / (SPEED_MARGIN * vehicle.max_horizontal_speed_m_s),
        float(np.abs(d[:, 2]).max()) / (SPEED_MARGIN * vehicle.max_vertical_speed_m_s),
        2.0 * math.sqrt(float(np.linalg.norm(r, axis=1).max()) / vehicle.max_accel_m_s2),
    )


def pad_grid_m(count: int, spacing_m: float) -> np.ndarray:
    """Launch/landing pads: a square grid centred on the origin, row-major, shape (count, 3)."""
    cols = max(1, math.ceil(math.sqrt(count)))
    rows = math.ceil(count / cols)
    k = np.arange(count)
    east = (k % cols - (cols - 1) / 2) * spacing_m
    north = (k // cols - (rows - 1) / 2) * spacing_m
    return np.column_stack([east, north, np.zeros(count)])
