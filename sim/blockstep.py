"""Integrating the closed loop (controller + vehicle) over a block of steps, fast and exactly.

Unsaturated, controller and vehicle form, on each axis of each vehicle, the same linear
recursion (state ``p, v``; ``tau`` velocity time constant, ``K_p`` position gain)::

    g_k     = (v_ref,k + K_p (p_ref,k - n_k)) / tau + d_k      (n: sensor error, d: wind accel)
    v_{k+1} = (1 - dt/tau) v_k - (dt K_p / tau) p_k + dt g_k
    p_{k+1} = p_k + dt v_{k+1}

:func:`integrate_linear` runs it as one IIR filter (``scipy.signal.lfilter``) over all
vehicles and axes and then checks whether any limit would have acted; it reports the first step
where one did, and the states up to there are exactly those of the step-by-step integration.
:func:`integrate_nonlinear` is the step-by-step loop over ``sim.vehicle.step`` and
``sim.controller`` with every limit, used where the linear form does not hold (corners,
take-off). Both return positions and velocities at steps ``0..K``, axis-major ``(3, N, K+1)``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import signal

from .params import VehicleParams
from .vehicle import VehicleState

_LIMIT_SLACK = 1e-9  # relative slack of the saturation test (round-off of the closed form)


@lru_cache(maxsize=32)
def _filter(dt: float, tau: float, kp: float):
    """IIR coefficients (b, a) from g to p, and the map T from the state (p, v) to lfilter's zi."""
    a_mat = np.array([[1.0 - dt * dt * kp / tau, dt * (1.0 - dt / tau)],
                      [-dt * kp / tau, 1.0 - dt / tau]])
    b_mat = np.array([[dt * dt], [dt]])
    num, den = signal.ss2tf(a_mat, b_mat, np.array([[1.0, 0.0]]), np.array([[0.0]]))
    b = np.asarray(num[0], dtype=float)
    a = np.asarray(den, dtype=float)
    # Direct form II transposed with zero input: y_k = s1_k, s1' = -a1 s1 + s2, s2' = -a2 s1.
    obs_df = np.array([[1.0, 0.0], [-a[1], 1.0]])
    obs_phys = np.array([[1.0, 0.0], a_mat[0]])
    t_map = np.linalg.solve(obs_df, obs_phys)
    return b, a, t_map


def integrate_linear(state: VehicleState, ref_p: np.ndarray, ref_v: np.ndarray, dt: float,
                     params: VehicleParams, noise_m: np.ndarray | None = None,
                     accel_m_s2: np.ndarray | None = None):
    """Closed-form integration of the unsaturated closed loop over K steps.

    Block arrays are axis-major, ``(3, N, K)``: axis (east, north, up), vehicle, step.

    Parameters
    ----------
    state : VehicleState
        State at step 0 (N vehicles); not modified.
    ref_p, ref_v : (3, N, K) arrays
        Reference position (m) and velocity (m/s) used by the control of steps ``0..K-1``.
    dt : float
        Step, s.
    params : VehicleParams
    noise_m : (3, N, K) array, optional
        Position sensor error at steps ``0..K-1``.
    accel_m_s2 : (3, N, K) array, optional
        External acceleration during steps ``0..K-1``.

    Returns
    -------
    p, v : (3, N, K+1) arrays
        Positions and velocities at steps ``0..K``.
    valid : int
        Number of steps whose control stayed within every limit: ``p[..., :valid+1]`` equal the
        step-by-step integration; ``valid == K`` when no limit acted.
    """
    _, n, k = ref_p.shape
    tau = params.velocity_time_constant_s
    kp = params.position_gain_per_s
    b, a, t_map = _filter(float(dt), float(tau), float(kp))
    origin = state.position_m.T[:, :, None]  # (3, N, 1)
    r = ref_p - origin
    if noise_m is not None:
        r -= noise_m
    g = np.empty((3, n, k + 1))
    np.multiply(r, kp / tau, out=g[..., :k])
    g[..., :k] += ref_v * (1.0 / tau)
    if accel_m_s2 is not None:
        g[..., :k] += accel_m_s2
    g[..., k] = 0.0  # p_K does not depend on g_K
    v0 = state.velocity_m_s.T  # (3, N)
    zi = np.stack([t_map[0, 1] * v0, t_map[1, 1] * v0], axis=-1)  # relative p_0 = 0
    rel, _ = signal.lfilter(b, a, g, axis=-1, zi=zi)
    v = np.empty_like(rel)
    v[..., 0] = v0
    np.subtract(rel[..., 1:], rel[..., :-1], out=v[..., 1:])
    v[..., 1:] *= 1.0 / dt
    # Which limits would have acted? (squared norms: cheaper than hypot)
    r -= rel[..., :k]
    r *= kp
    r += ref_v  # r is now the velocity command
    vh2 = r[0] * r[0] + r[1] * r[1]
    slack = (1 + _LIMIT_SLACK) ** 2
    bad = vh2 > params.max_horizontal_speed_m_s ** 2 * slack
    bad |= r[2] * r[2] > params.max_vertical_speed_m_s ** 2 * slack
    r -= v[..., :k]
    r *= r
    acc2 = r[0] + r[1] + r[2]
    bad |= acc2 > (params.max_accel_m_s2 * tau) ** 2 * slack
    bad_any = bad.any(axis=0)
    valid = int(np.argmax(bad_any)) if bad_any.any() else k
    rel += origin
    return rel, v, valid


def integrate_nonlinear(state: VehicleState, ref_p: np.ndarray, ref_v: np.ndarray, dt: float,
                        params: VehicleParams, noise_m: np.ndarray | None = None,
                        accel_m_s2: np.ndarray | None = None):
    """Step-by-step integration with every limit (same arguments as :func:`integrate_linear`).

    The loop is ``sim.vehicle.step`` driven by ``sim.controller.PositionController`` written
    out on preallocated arrays (the tests check both give the same numbers).

    Returns
    -------
    p, v : (3, N, K+1) arrays
    last_saturated : int
        Index of the last step whose control hit a limit, -1 if none did.
    """
    _, n, k = ref_p.shape
    kp = params.position_gain_per_s
    tau = params.velocity_time_constant_s
    vh_max = params.max_horizontal_speed_m_s
    vz_max = params.max_vertical_speed_m_s
    a_max = params.max_accel_m_s2
    vh2 = vh_max ** 2 * (1 + _LIMIT_SLACK) ** 2
    da2 = (a_max * tau) ** 2 * (1 + _LIMIT_SLACK) ** 2
    # Per-step work reduced to what depends on the state: cmd = base_j - K_p p.
    base = ref_v + kp * (ref_p if noise_m is None else ref_p - noise_m)  # (3, N, K)
    push = None if accel_m_s2 is None else accel_m_s2 * dt
    gain = dt / tau
    vz_lim = vz_max * (1 + _LIMIT_SLACK)
    p = np.empty((3, n, k + 1))
    v = np.empty((3, n, k + 1))
    pos = state.position_m.T.copy()
    vel = state.velocity_m_s.T.copy()
    p[..., 0] = pos
    v[..., 0] = vel
    last = -1
    for j in range(k):
        cmd = base[..., j] - kp * pos  # controller: v_ref + K_p (p_ref - p_measured)
        h2 = cmd[0] * cmd[0] + cmd[1] * cmd[1]
        sat = False
        if h2.max() > vh2:
            sat = True
            scale = np.minimum(1.0, vh_max / np.sqrt(np.maximum(h2, 1e-300)))
            cmd[0] *= scale
            cmd[1] *= scale
        if np.abs(cmd[2]).max() > vz_lim:
            sat = True
            np.clip(cmd[2], -vz_max, vz_max, out=cmd[2])
        cmd -= vel  # tau * commanded acceleration
        d2 = (cmd * cmd).sum(axis=0)
        if d2.max() > da2:
            sat = True
            cmd *= np.minimum(1.0, a_max * tau / np.sqrt(np.maximum(d2, 1e-300)))
        if sat:
            last = j
        cmd *= gain
        if push is not None:
            cmd += push[..., j]
        vel += cmd
        pos += vel * dt
        p[..., j + 1] = pos
        v[..., j + 1] = vel
    return p, v, last
