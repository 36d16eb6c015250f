"""The formation brake and the synchronized climb (``mavstealth.physics.formation_brake``): the
profiles ``mavstealth abort`` streams and the sweep samples, checked by finite differences and by
the geometry they promise (no one asked for more than the deceleration, the formation kept)."""

from __future__ import annotations

import numpy as np
import pytest

from mavstealth.physics.formation_brake import FormationBrake, SynchronizedClimb


def _fd(x, t):
    return np.gradient(x, t, axis=0)


def test_brake_is_consistent_within_its_limit_and_keeps_the_formation():
    rng = np.random.default_rng(4)
    p0 = rng.uniform(-15, 15, (12, 3))
    v0 = np.array([12.0, -9.0, 0.0]) + rng.uniform(-0.8, 0.8, (12, 3))  # a formation change at 15 m/s
    accel = 3.0
    b = FormationBrake(p0, v0, accel)
    dt = 1e-3
    tau = np.arange(0.0, b.t_stop_s + 1.0, dt)
    p, v, a = b.state(tau)
    assert p.shape == v.shape == a.shape == (len(tau), 12, 3)
    # v is dp/dt, a is dv/dt (away from the two switches, where a jumps)
    assert np.abs(_fd(p, tau) - v)[1:-1].max() <= 2 * accel * dt
    smooth = np.ones(len(tau), dtype=bool)
    for t_switch in (*b.t_relative_s, b.t_relative_stop_s, b.t_stop_s):
        smooth &= np.abs(tau - t_switch) > 3 * dt
    assert np.abs(_fd(v, tau) - a)[smooth][1:-1].max() <= 1e-6 * accel
    assert np.linalg.norm(a, axis=-1).max() <= accel * (1 + 1e-12)  # never more than the limit
    assert np.abs(v[tau >= b.t_stop_s]).max() == 0.0 and np.abs(a[tau >= b.t_stop_s]).max() == 0.0
    # relative positions move by at most |r|^2 / (2 accel) each: the formation is kept
    rel = p - p.mean(axis=1, keepdims=True)
    r = v0 - v0.mean(axis=0)
    bound = 2 * (np.linalg.norm(r, axis=-1) ** 2 / (2 * accel)).max()
    assert np.linalg.norm(rel - rel[0], axis=-1).max() <= bound + 1e-9
    # every UAV stops where v^2/2a puts it: the common part after the relative phase's cruise
    c = v0.mean(axis=0)
    expect = p0 + c * (b.t_relative_stop_s + np.linalg.norm(c) / (2 * accel)) \
        + r * (np.linalg.norm(r, axis=-1) / (2 * accel))[:, None]
    assert np.allclose(p[-1], expect, rtol=0, atol=1e-9 * np.abs(expect).max())


def test_climb_keeps_one_progress_for_all_and_ends_on_the_layers():
    p0 = np.array([[0.0, 0.0, 90.0], [2.0, 0.0, 95.0], [0.0, 2.0, 100.0]])
    dz = np.array([20.0, 18.5, 17.0])
    c = SynchronizedClimb(p0, dz, speed_m_s=2.4, accel_m_s2=1.0)
    tau = np.linspace(-1.0, c.duration_s + 2.0, 4001)
    p, v, a = c.state(tau)
    s = (p[:, :, 2] - p0[:, 2]) / dz
    assert np.ptp(s, axis=1).max() <= 1e-12  # one progress: every configuration is p0 + s dz
    assert np.allclose(p[-1, :, 2], p0[:, 2] + dz) and np.abs(v[-1]).max() == 0.0
    assert np.abs(v[:, :, 2]).max() <= 2.4 * (1 + 1e-12) and np.abs(a[:, :, 2]).max() <= 1.0 * (1 + 1e-12)
    assert np.abs(p[:, :, :2] - p0[None, :, :2]).max() == 0.0  # straight up
    assert c.duration_s == pytest.approx(20.0 / 2.4 + 2.4 / 1.0, rel=1e-12)


@pytest.mark.parametrize("kwargs, field", [
    ({"p0_m": np.zeros((2, 2)), "v0_m_s": np.zeros((2, 2)), "accel_m_s2": 1.0}, "p0_m"),
    ({"p0_m": np.zeros((2, 3)), "v0_m_s": np.full((2, 3), np.nan), "accel_m_s2": 1.0}, "finite"),
    ({"p0_m": np.zeros((2, 3)), "v0_m_s": np.zeros((2, 3)), "accel_m_s2": 0.0}, "accel_m_s2"),
])
def test_brake_names_the_bad_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FormationBrake(**kwargs)
