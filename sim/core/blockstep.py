"""Integrating the closed loop (controller + vehicle) over a block of steps, fast and exactly.

Unsaturated, controller and vehicle form, on each axis of each vehicle, the same linear
recursion (state ``p, v`` and the controller's integral ``q``; ``tau`` velocity time constant,
``K_p`` position gain, ``K_i`` integral gain, ``r = p_ref - n`` the reference minus the sensor
error, ``d`` the wind acceleration)::

    e_k     = r_k - p_k
    v_cmd,k = v_ref,k + K_p e_k + K_i q_k
    v_{k+1} = v_k + dt ((v_cmd,k - v_k) / tau + d_k)
    p_{k+1} = p_k + dt v_{k+1}
    q_{k+1} = q_k + dt e_k

:func:`integrate_linear` runs it as IIR filters (``scipy.signal.lfilter``) over all vehicles
and axes at once and then checks whether any limit would have acted; it reports the first
step where one did, and the states up to there are exactly those of the step-by-step loop.
:func:`integrate_nonlinear` is the step-by-step loop of ``sim.core.vehicle.step`` driven by
``sim.core.controller.PositionController`` with every limit (and the integral frozen while a limit
acts, the usual anti-windup), used where the linear form does not hold (corners, take-off).
Block arrays are axis-major, ``(3, N, K)``: axis (east, north, up), vehicle, step.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import signal

from sim.core.params import VehicleParams
from sim.core.vehicle import VehicleState

_LIMIT_SLACK = 1e-9  # relative slack of the saturation test (round-off of the closed form)


@lru_cache(maxsize=32)
def _filter(dt: float, tau: float, kp: float, ki: float):
    """Denominator ``a``, numerators ``b_g`` (input g) and ``b_r`` (input r) of the transfer
    functions to p, and the map from the state to lfilter's ``zi``.

    ``g = (v_ref + K_p r) / tau + d`` enters the velocity, ``r`` the integral.
    """
    a_mat = np.array([
        [1.0 - dt * dt * kp / tau, dt * (1.0 - dt / tau), dt * dt * ki / tau],
        [-dt * kp / tau, 1.0 - dt / tau, dt * ki / tau],
        [-dt, 0.0, 1.0],
    ])
    b_mat = np.array([[dt * dt, 0.0], [dt, 0.0], [0.0, dt]])
    c = np.array([[1.0, 0.0, 0.0]])
    if ki == 0.0:  # the integral does not act: second order (no pole-zero pair at z = 1)
        a_mat, b_mat, c = a_mat[:2, :2], b_mat[:2, :1], c[:, :2]
    num_g, den = signal.ss2tf(a_mat, b_mat, c, np.zeros((1, b_mat.shape[1])), input=0)
    b_g = np.asarray(num_g[0], dtype=float)
    if ki == 0.0:
        b_r = None
    else:
        num_r, _ = signal.ss2tf(a_mat, b_mat, c, np.zeros((1, 2)), input=1)
        b_r = np.asarray(num_r[0], dtype=float)
    a = np.asarray(den, dtype=float)
    m = len(a) - 1
    # Direct form II transposed with zero input: y = s1, s_i' = -a_i s1 + s_{i+1}.
    a_c = np.zeros((m, m))
    a_c[:, 0] = -a[1:]
    a_c[:-1, 1:] = np.eye(m - 1)
    obs_df = np.vstack([np.linalg.matrix_power(a_c, j)[0] for j in range(m)])
    obs_phys = np.vstack([c @ np.linalg.matrix_power(a_mat, j) for j in range(m)])
    t_map = np.linalg.solve(obs_df, obs_phys)  # (m, m): state -> zi
    return a, b_g, b_r, t_map


def integrate_linear(state: VehicleState, ref_p: np.ndarray, ref_v: np.ndarray, dt: float,
                     params: VehicleParams, noise_m: np.ndarray | None = None,
                     accel_m_s2: np.ndarray | None = None, integral_m_s: np.ndarray | None = None):
    """Closed-form integration of the unsaturated closed loop over K steps.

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
    integral_m_s : (N, 3) array, optional
        The controller's integral of the position error at step 0 (zero when None).

    Returns
    -------
    p, v : (3, N, K+1) arrays
        Positions and velocities at steps ``0..K``.
    q_at : callable
        ``q_at(k)``: the controller integral (3, N) at step ``k`` (0..K).
    valid : int
        Number of steps whose control stayed within every limit: the states ``0..valid`` equal
        the step-by-step integration; ``valid == K`` when no limit acted.
    """
    _, n, k = ref_p.shape
    tau = params.velocity_time_constant_s
    kp = params.position_gain_per_s
    ki = params.integral_gain_per_s2
    a, b_g, b_r, t_map = _filter(float(dt), float(tau), float(kp), float(ki))
    m3 = 3 * n
    origin = state.position_m.T.reshape(m3, 1)  # p and r relative to the start (shift invariant)
    r = ref_p.reshape(m3, k) - origin
    if noise_m is not None:
        r -= noise_m.reshape(m3, k)
    g = r * (kp / tau)
    g += ref_v.reshape(m3, k) * (1.0 / tau)
    if accel_m_s2 is not None:
        g += accel_m_s2.reshape(m3, k)
    v0 = state.velocity_m_s.T.reshape(m3)
    q0 = np.zeros(m3) if integral_m_s is None else np.asarray(integral_m_s, dtype=float).T.reshape(m3)
    x0 = np.stack([np.zeros(m3), v0, q0], axis=-1)[:, : t_map.shape[0]]  # relative p_0 = 0
    rel = np.empty((m3, k + 1))
    y, zf = signal.lfilter(b_g, a, g, axis=-1, zi=x0 @ t_map.T)
    p_last = zf[:, 0].copy()  # y_K = b_0 u_K + z_0 = z_0 (strictly proper)
    if b_r is not None:
        y2, zf2 = signal.lfilter(b_r, a, r, axis=-1, zi=np.zeros((m3, len(a) - 1)))
        y += y2
        p_last += zf2[:, 0]
    rel[:, :k] = y
    rel[:, k] = p_last
    v = np.empty((m3, k + 1))
    v[:, 0] = v0
    v[:, 1:] = np.diff(rel, axis=-1)
    v[:, 1:] *= 1.0 / dt
    # Which limits would have acted? The commanded acceleration and velocity follow from the
    # velocities: a_cmd,k = (v_{k+1} - v_k) / dt - d_k, v_cmd,k = v_k + tau a_cmd,k.
    acc = np.diff(v, axis=-1)
    acc *= 1.0 / dt
    if accel_m_s2 is not None:
        acc -= accel_m_s2.reshape(m3, k)
    acc3 = acc.reshape(3, n, k)
    slack = (1 + _LIMIT_SLACK) ** 2
    bad = (acc3 * acc3).sum(axis=0) > params.max_accel_m_s2 ** 2 * slack
    v_cmd = v[:, :k] + tau * acc
    vc3 = v_cmd.reshape(3, n, k)
    bad |= vc3[0] * vc3[0] + vc3[1] * vc3[1] > params.max_horizontal_speed_m_s ** 2 * slack
    bad |= vc3[2] * vc3[2] > params.max_vertical_speed_m_s ** 2 * slack
    bad_any = bad.any(axis=0)
    valid = int(np.argmax(bad_any)) if bad_any.any() else k
    err = r - y  # e_k = r_k - p_k, k = 0..K-1

    def q_at(step: int) -> np.ndarray:
        """The controller integral (3, N) at state ``step`` (0..K)."""
        return (q0 + dt * err[:, :step].sum(axis=-1)).reshape(3, n)

    rel += origin
    return rel.reshape(3, n, k + 1), v.reshape(3, n, k + 1), q_at, valid


def integrate_nonlinear(state: VehicleState, ref_p: np.ndarray, ref_v: np.ndarray, dt: float,
                        params: VehicleParams, noise_m: np.ndarray | None = None,
                        accel_m_s2: np.ndarray | None = None, integral_m_s: np.ndarray | None = None):
    """Step-by-step integration with every limit (same arguments as :func:`integrate_linear`).

    The loop is ``sim.core.vehicle.step`` driven by ``sim.core.controller.PositionController`` written
    out on preallocated arrays (the tests check both give the same numbers).

    Returns
    -------
    p, v : (3, N, K+1) arrays
    q_at : callable
        ``q_at(k)``: the controller integral (3, N) at step ``k``.
    last_saturated : int
        Index of the last step whose control hit a limit, -1 if none did.
    """
    _, n, k = ref_p.shape
    kp = params.position_gain_per_s
    ki = params.integral_gain_per_s2
    tau = params.velocity_time_constant_s
    vh_max = params.max_horizontal_speed_m_s
    vz_max = params.max_vertical_speed_m_s
    a_max = params.max_accel_m_s2
    vh2 = vh_max ** 2 * (1 + _LIMIT_SLACK) ** 2
    da2 = (a_max * tau) ** 2 * (1 + _LIMIT_SLACK) ** 2
    r_all = ref_p if noise_m is None else ref_p - noise_m
    push = None if accel_m_s2 is None else accel_m_s2 * dt
    gain = dt / tau
    vz_lim = vz_max * (1 + _LIMIT_SLACK)
    p = np.empty((3, n, k + 1))
    v = np.empty((3, n, k + 1))
    q = np.empty((3, n, k + 1))
    pos = state.position_m.T.copy()
    vel = state.velocity_m_s.T.copy()
    integ = np.zeros((3, n)) if integral_m_s is None else np.asarray(integral_m_s, dtype=float).T.copy()
    p[..., 0] = pos
    v[..., 0] = vel
    q[..., 0] = integ
    last = -1
    for j in range(k):
        err = r_all[..., j] - pos
        cmd = ref_v[..., j] + kp * err  # controller: v_ref + K_p e + K_i q
        if ki != 0.0:
            cmd += ki * integ
        h2 = cmd[0] * cmd[0] + cmd[1] * cmd[1]
        sat = np.zeros(n, dtype=bool)
        if h2.max() > vh2:
            over = h2 > vh2
            sat |= over
            scale = np.minimum(1.0, vh_max / np.sqrt(np.maximum(h2, 1e-300)))
            cmd[0] *= scale
            cmd[1] *= scale
        if np.abs(cmd[2]).max() > vz_lim:
            sat |= np.abs(cmd[2]) > vz_lim
            np.clip(cmd[2], -vz_max, vz_max, out=cmd[2])
        cmd -= vel  # tau * commanded acceleration
        d2 = (cmd * cmd).sum(axis=0)
        if d2.max() > da2:
            sat |= d2 > da2
            cmd *= np.minimum(1.0, a_max * tau / np.sqrt(np.maximum(d2, 1e-300)))
        if sat.any():
            last = j
            err[:, sat] = 0.0  # anti-windup: no integration while a limit acts
        integ += dt * err
        cmd *= gain
        if push is not None:
            cmd += push[..., j]
        vel += cmd
        pos += vel * dt
        p[..., j + 1] = pos
        v[..., j + 1] = vel
        q[..., j + 1] = integ
    return p, v, (lambda step: q[..., step]), last
