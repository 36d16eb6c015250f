"""Sim core: vehicle limits, closed-form integrator vs step by step, mission executor semantics,
disturbance statistics."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.errors import MissionError
from mavstealth.model.mission_item import Autopilot, MavCmd, MavFrame, MissionItem
from sim.core.blockstep import integrate_linear, integrate_nonlinear
from sim.core.controller import PositionController, Reference
from sim.core.disturbance import Disturbance, DisturbanceConfig, SensorConfig, WindConfig
from sim.core.executor import EventKind, VehicleMode
from sim.core.params import VehicleParams
from sim.core.runner import FleetSim
from sim.core.vehicle import VehicleState, clip_velocity, step

ORIGIN = (35.0, -117.0, 700.0)
P = VehicleParams()


# --------------------------------------------------------------------------- vehicle limits

@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.5, 60.0))
def test_vehicle_respects_speed_and_accel_limits(seed, cmd_scale):
    rng = np.random.default_rng(seed)
    s = VehicleState.at_rest(rng.normal(0, 10, (8, 3)))
    dt = 0.02
    for _ in range(150):
        cmd = rng.normal(0, cmd_scale, (8, 3))
        new = step(s, cmd, dt, P)
        acc = (new.velocity_m_s - s.velocity_m_s) / dt
        assert np.all(np.linalg.norm(acc, axis=1) <= P.max_accel_m_s2 * (1 + 1e-9))
        assert np.all(np.hypot(new.velocity_m_s[:, 0], new.velocity_m_s[:, 1]) <= P.max_horizontal_speed_m_s * (1 + 1e-9))
        assert np.all(np.abs(new.velocity_m_s[:, 2]) <= P.max_vertical_speed_m_s * (1 + 1e-9))
        np.testing.assert_allclose(new.position_m, s.position_m + new.velocity_m_s * dt, rtol=0, atol=1e-12)
        s = new


def test_velocity_response_time_constant():
    # Unsaturated step of 0.5 m/s: v(t) = 0.5 (1 - exp(-t/tau)) to first order in dt.
    s = VehicleState.at_rest(np.zeros((1, 3)))
    dt = 0.001
    for _ in range(int(P.velocity_time_constant_s / dt)):
        s = step(s, np.array([[0.5, 0.0, 0.0]]), dt, P)
    assert s.velocity_m_s[0, 0] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=2e-3)


# --------------------------------------------------------------------------- integrators

def _ramp(n, k, v=(10.0, 5.0, 0.5), jitter=0.3, seed=0):
    rng = np.random.default_rng(seed)
    s = VehicleState(rng.normal(0, 1, (n, 3)) + 2e5, np.array(v) + rng.normal(0, 0.1, (n, 3)))
    t = np.arange(k) * 0.02
    ref_v = np.broadcast_to(np.array(v)[:, None, None], (3, n, k)).copy()
    ref_p = s.position_m.T[:, :, None] + ref_v * t + jitter
    return s, ref_p, ref_v


@pytest.mark.parametrize("with_dist", [False, True])
@pytest.mark.parametrize("ki", [0.0, 0.1])
def test_closed_form_equals_step_by_step_when_unsaturated(with_dist, ki):
    n, k = 7, 400
    params = P.with_(integral_gain_per_s2=ki)
    s, ref_p, ref_v = _ramp(n, k)
    rng = np.random.default_rng(2)
    noise = rng.normal(0, 0.01, (3, n, k)) if with_dist else None
    acc = rng.normal(0, 0.05, (3, n, k)) if with_dist else None
    q0 = rng.normal(0, 0.5, (n, 3))
    p1, v1, q1, valid = integrate_linear(s, ref_p, ref_v, 0.02, params, noise, acc, q0)
    p2, v2, q2, last = integrate_nonlinear(s, ref_p, ref_v, 0.02, params, noise, acc, q0)
    assert valid == k and last == -1
    # The two integrators round differently at every step; their difference grows like a random
    # walk of a few ulp of the 2e5 m positions per step (velocities are position differences / dt).
    ulp_m = np.spacing(np.abs(p2).max())
    assert np.abs(p1 - p2).max() <= 64 * k * ulp_m  # 7.5e-7 m here; seen 1.8e-8 m
    assert np.abs(v1 - v2).max() <= 64 * k * ulp_m / 0.02
    for m in (0, 1, 57, k):  # m s: the integrals of the two position errors up to step m
        # each step adds dt x (the two positions' difference + the rounding of a 2e5 m difference)
        dp_m = np.abs(p1[..., :m + 1] - p2[..., :m + 1]).max()
        assert np.abs(q1(m) - q2(m)).max() <= m * 0.02 * (dp_m + 64 * ulp_m)


def test_step_by_step_loop_equals_contract_functions_with_saturation():
    n, k = 5, 300
    s, ref_p, ref_v = _ramp(n, k)
    ref_p[..., 100:] += 25.0  # a jump: speed and acceleration limits act
    rng = np.random.default_rng(3)
    noise = rng.normal(0, 0.01, (3, n, k))
    acc = rng.normal(0, 0.05, (3, n, k))
    p, v, q, last = integrate_nonlinear(s, ref_p, ref_v, 0.02, P, noise, acc)
    ctrl = PositionController(P)
    st_ = s.copy()
    integ = np.zeros((n, 3))
    for j in range(k):
        ref = Reference(ref_p[..., j].T, ref_v[..., j].T)
        meas = st_.position_m + noise[..., j].T
        cmd = ctrl.update(j * 0.02, st_, ref, meas, integ)
        clipped = clip_velocity(cmd, P)
        acc_cmd = (clipped - st_.velocity_m_s) / P.velocity_time_constant_s
        saturated = (np.abs(clipped - cmd).max(axis=1) > 0) | (np.linalg.norm(acc_cmd, axis=1) > P.max_accel_m_s2)
        integ = ctrl.next_integral(integ, ref, meas, saturated, 0.02)
        st_ = step(st_, cmd, 0.02, P, acc[..., j].T)
        np.testing.assert_allclose(p[..., j + 1].T, st_.position_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(q(j + 1).T, integ, rtol=0, atol=1e-9)
    assert last > 100
    lin_p, _, _, valid = integrate_linear(s, ref_p, ref_v, 0.02, P, noise, acc)
    assert valid == 100  # the first step whose control saturates
    ulp_m = np.spacing(np.abs(p).max())  # as in test_closed_form_equals_step_by_step_when_unsaturated
    assert np.abs(lin_p[..., :valid + 1] - p[..., :valid + 1]).max() <= 64 * valid * ulp_m  # seen 1.1e-9 m


def test_integral_removes_the_steady_wind_offset():
    # 5 m/s steady wind (1.5 m/s^2 push): P-only leaves a_w tau / K_p = 0.45 m; with K_i -> 0.
    sim_p = FleetSim(1, P.with_(integral_gain_per_s2=0.0), ORIGIN, disturbance=DisturbanceConfig(
        wind=WindConfig(steady_m_s=(5.0, 0.0, 0.0))), rng=np.random.default_rng(0))
    sim_i = FleetSim(1, P, ORIGIN, disturbance=DisturbanceConfig(
        wind=WindConfig(steady_m_s=(5.0, 0.0, 0.0))), rng=np.random.default_rng(0))
    items = (MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, z=30.0),)
    for sim in (sim_p, sim_i):
        sim.set_home(0, *ORIGIN)
        sim.load_mission(0, items)
        sim.start()
        sim.advance(200.0)
    off_p = sim_p.position_enu(0)[0] - sim_p.executor.home_enu[0][0]
    off_i = sim_i.position_enu(0)[0] - sim_i.executor.home_enu[0][0]
    assert off_p == pytest.approx(P.drag_per_s * 5.0 * P.velocity_time_constant_s / P.position_gain_per_s, rel=1e-3)
    assert abs(off_i) < 1e-3


# --------------------------------------------------------------------------- executor

def _enc(e, n, u):
    lat, lon, h = pymap3d.enu2geodetic(e, n, u, *ORIGIN)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), float(h - ORIGIN[2])


def _wp(seq, e, n, u, hold=0.0, radius=1.0, current=0):
    x, y, z = _enc(e, n, u)
    return MissionItem(seq=seq, command=MavCmd.NAV_WAYPOINT, param1=hold, param2=radius, x=x, y=y, z=z, current=current)


def _items(body, land=True):
    x0, y0, _ = _enc(0.0, 0.0, 0.0)
    items = [MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, x=x0, y=y0, z=20.0)]
    for f in body:
        items.append(f(len(items)))
    if land:
        items.append(MissionItem(seq=len(items), command=MavCmd.NAV_LAND))
    return tuple(items)


def _speed(v, kind=1.0):
    return lambda seq: MissionItem(seq=seq, command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param1=kind, param2=v, param3=-1)


def _fly(items, params=P, autopilot=Autopilot.PX4, max_s=2000.0, **kw):
    sim = FleetSim(1, params, ORIGIN, **kw)
    sim.set_home(0, *ORIGIN)
    sim.load_mission(0, items, autopilot)
    sim.start()
    track = []

    class Obs:
        def on_block(self, k, t, p, ev):
            track.append((t.copy(), p[:, 0].copy()))

    assert sim.run(max_s, [Obs()])
    t = np.concatenate([a for a, _ in track])
    p = np.concatenate([b for _, b in track], axis=1)
    return sim, t, p


def test_waypoints_reached_within_acceptance_radius_and_landed():
    pts = [(200.0, 0.0, 50.0), (200.0, 300.0, 50.0), (-100.0, 300.0, 80.0)]
    body = [_speed(8.0)] + [lambda s, q=q: _wp(s, *q) for q in pts]
    items = _items(body)
    sim, t, p = _fly(items)
    reached = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    assert set(reached) == {0, 2, 3, 4, 5}
    for seq, q in zip((2, 3, 4), pts):
        k = int(np.argmin(np.abs(t - reached[seq])))
        assert np.linalg.norm(p[:, k] - np.array(q)) <= 1.0 + 0.2  # radius + at most one step of travel
    assert sim.mode(0) is VehicleMode.LANDED
    assert abs(sim.position_geodetic(0)[2]) <= P.landed_tolerance_m
    assert sim.current_seq(0) == 5


def test_pass_through_waypoints_lose_no_time():
    # After a 600 m run-in, a straight 2 km line cut into 20 legs: the last waypoint is reached
    # exactly 2000 / v after the first, and the vehicle sits on the moving reference.
    v = 12.0
    body = [_speed(v), lambda s: _wp(s, 0.0, 0.0, 50.0)] + [
        lambda s, e=e: _wp(s, e, 0.0, 50.0) for e in np.arange(600.0, 2601.0, 100.0)]
    sim, t, p = _fly(_items(body))
    reached = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    first, last = 3, 3 + 20
    assert not [e for e in sim.executor.events if e.kind is EventKind.WAITING and first <= e.seq <= last]
    # leg times from the int32-decoded waypoints (1e-7 deg moves them by up to ~1 cm)
    enu = sim.executor._missions[0].enu
    up = sim.executor._missions[0].up
    expect = 0.0
    for seq in range(first + 1, last + 1):
        d = enu[seq] - enu[seq - 1]
        expect += np.linalg.norm(d - (d @ up[seq - 1]) * up[seq - 1]) / v
        assert reached[seq] - reached[first] == pytest.approx(expect, abs=1e-9)
    assert reached[last] - reached[first] == pytest.approx(2000.0 / v, abs=2e-3)
    sel = (t > reached[first]) & (t < reached[last])
    expected_e = 600.0 + (t[sel] - reached[first]) * v
    assert np.abs(p[0, sel] - expected_e).max() < 0.03  # on the reference, up to the encoding
    assert np.abs(p[1:, sel] - np.array([[0.0], [50.0]])).max() < 0.03


def test_tiny_acceptance_radius_waits_then_reaches():
    body = [_speed(10.0), lambda s: _wp(s, 40.0, 0.0, 20.0, radius=0.001)]  # 4 s leg: still accelerating
    sim, t, p = _fly(_items(body))
    kinds = [(e.kind, e.seq) for e in sim.executor.events]
    assert (EventKind.WAITING, 2) in kinds
    wait = next(e for e in sim.executor.events if e.kind is EventKind.WAITING and e.seq == 2)
    reach = next(e for e in sim.executor.events if e.kind is EventKind.REACHED and e.seq == 2)
    assert reach.t_s > wait.t_s
    k = int(np.argmin(np.abs(t - reach.t_s)))
    assert np.linalg.norm(p[:, k] - sim.executor._missions[0].enu[2]) <= 0.001 + 1e-6


def test_hold_and_delay_seconds():
    body = [_speed(10.0), lambda s: _wp(s, 100.0, 0.0, 30.0, hold=7.0),
            lambda s: MissionItem(seq=s, command=MavCmd.NAV_DELAY, frame=MavFrame.MISSION, param1=5.0, param2=-1, param3=-1, param4=-1),
            lambda s: _wp(s, 200.0, 0.0, 30.0)]
    sim, _, _ = _fly(_items(body))
    r = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    assert r[4] - r[2] == pytest.approx(7.0 + 5.0 + 10.0, abs=2e-3)  # 100 m leg, int32-encoded


def test_delay_until_utc_time_of_day():
    epoch = dt.datetime(2026, 3, 1, 9, 59, 0, tzinfo=dt.timezone.utc)
    body = [lambda s: MissionItem(seq=s, command=MavCmd.NAV_DELAY, frame=MavFrame.MISSION, param1=-1, param2=10, param3=0, param4=30),
            _speed(10.0), lambda s: _wp(s, 100.0, 0.0, 20.0)]
    sim, _, _ = _fly(_items(body), epoch_utc=epoch)
    r = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    assert r[3] == pytest.approx(90.0 + 10.0, abs=2e-3)  # 10:00:30 is 90 s after the epoch, then a 10 s leg


def test_change_speed_clamped_to_the_airframe_limit():
    body = [_speed(50.0), lambda s: _wp(s, 400.0, 0.0, 20.0)]
    sim, _, _ = _fly(_items(body))
    assert any(e.kind is EventKind.SPEED_CLAMPED for e in sim.executor.events)
    r = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    # the reference flies the leg at the limit (20 s); the vehicle, at its limit too, lags
    # behind, so the reference waits at the waypoint until it arrives
    wait = next(e for e in sim.executor.events if e.kind is EventKind.WAITING and e.seq == 2)
    assert wait.t_s - r[0] == pytest.approx(400.0 / P.max_horizontal_speed_m_s, abs=2e-3)
    assert r[2] > wait.t_s


def test_rtl_returns_home_and_lands():
    body = [_speed(10.0), lambda s: _wp(s, 300.0, 200.0, 30.0)]
    items = _items(body, land=False) + (MissionItem(seq=3, command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION),)
    sim, _, p = _fly(items)
    assert sim.mode(0) is VehicleMode.LANDED
    assert np.linalg.norm(sim.position_enu(0)[:2]) < 0.05
    assert p[2].max() > 29.0


def test_ardupilot_home_item_is_skipped():
    x0, y0, _ = _enc(0.0, 0.0, 0.0)
    items = (MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=x0, y=y0, z=ORIGIN[2]),
             MissionItem(seq=1, command=MavCmd.NAV_TAKEOFF, current=1, x=x0, y=y0, z=10.0),
             MissionItem(seq=2, command=MavCmd.NAV_LAND))
    sim, _, _ = _fly(items, autopilot=Autopilot.ARDUPILOT)
    assert [e.seq for e in sim.executor.events if e.kind is EventKind.REACHED] == [1, 2]


def test_unsupported_command_named():
    items = (MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, current=1, z=10.0),
             MissionItem(seq=1, command=31, x=1, y=1))  # NAV_LOITER_TO_ALT
    sim = FleetSim(1, P, ORIGIN)
    with pytest.raises(MissionError, match="seq 1: command 31"):
        sim.load_mission(0, items)


def test_pause_and_resume_keep_the_rest_of_the_leg():
    body = [_speed(10.0), lambda s: _wp(s, 500.0, 0.0, 20.0)]
    sim = FleetSim(1, P, ORIGIN)
    sim.set_home(0, *ORIGIN)
    sim.load_mission(0, _items(body))
    sim.start()
    sim.advance(30.0)  # take-off 8 s, then 22 s along the leg
    sim.pause(0)
    held = sim.position_enu(0)
    sim.advance(20.0)
    assert np.linalg.norm(sim.position_enu(0) - held) < 2.0
    sim.resume(0)
    sim.advance(200.0)
    r = {e.seq: e.t_s for e in sim.executor.events if e.kind is EventKind.REACHED}
    assert r[2] == pytest.approx(8.0 + 50.0 + 20.0, abs=0.05)  # the leg lasts 50 s, paused 20 s


# --------------------------------------------------------------------------- disturbance

def test_gauss_markov_statistics_and_block_independence():
    cfg = DisturbanceConfig(wind=WindConfig(gust_std_m_s=1.5, gust_time_s=2.0, local_std_m_s=0.2, local_time_s=0.5),
                            sensor=SensorConfig(std_m=0.01, vertical_std_m=0.02, time_s=1.0))
    dt = 0.02
    a = Disturbance(cfg, 6, dt, 1.0, np.random.default_rng(5))
    b = Disturbance(cfg, 6, dt, 1.0, np.random.default_rng(5))
    acc_a, noise_a = a.block(0, 60000)
    parts = [b.block(k, 777) for k in range(0, 60000, 777)]
    acc_b = np.concatenate([x for x, _ in parts], axis=-1)[..., :60000]
    noise_b = np.concatenate([y for _, y in parts], axis=-1)[..., :60000]
    np.testing.assert_array_equal(acc_a, acc_b)
    np.testing.assert_array_equal(noise_a, noise_b)
    # sensor std per axis within 10 % (1200 s at T = 1 s: ~1200 independent samples)
    std = noise_a.std(axis=-1).mean(axis=1)
    np.testing.assert_allclose(std, [0.01, 0.01, 0.02], rtol=0.1)
    # lag-T autocorrelation of the sensor error ~ exp(-1)
    x = noise_a[0, 0]
    lag = int(1.0 / dt)
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1), abs=0.12)
    # the gust is common to all vehicles; the local part is not
    diff = acc_a[0, 0] - acc_a[0, 1]
    assert diff.std() == pytest.approx(0.2 * math.sqrt(2), rel=0.15)


def test_wind_spec_parsing():
    w = WindConfig.parse("speed=5,from=270,gust=1.5,local=0.1")
    np.testing.assert_allclose(w.steady_m_s, (5.0, 0.0, 0.0), atol=1e-12)  # from the west: blows east
    assert w.gust_std_m_s == 1.5 and w.local_std_m_s == 0.1
    assert not WindConfig.parse("off").enabled
    with pytest.raises(ValueError, match="unknown key 'gusts'"):
        WindConfig.parse("gusts=1")
    with pytest.raises(ValueError, match="speed = -3 must be >= 0"):
        WindConfig.parse("speed=-3")
    for bad in ("speed=nan", "from=inf"):
        with pytest.raises(ValueError, match="must be a finite number"):
            WindConfig.parse(bad)


def test_disturbance_needs_a_generator():
    with pytest.raises(ValueError, match="rng"):
        FleetSim(2, P, ORIGIN, disturbance=DisturbanceConfig(sensor=SensorConfig(std_m=0.01)))


def test_stepping_one_step_at_a_time_equals_big_blocks():
    # What `mavstealth sim serve` does (one step per tick) must fly the same as a batch run.
    body = [_speed(12.0), lambda s: _wp(s, 150.0, 0.0, 30.0), lambda s: _wp(s, 150.0, 120.0, 35.0, hold=2.0),
            lambda s: _wp(s, 0.0, 0.0, 30.0)]
    items = _items(body)
    sims = []
    for _ in range(2):
        sim = FleetSim(1, P, ORIGIN)
        sim.set_home(0, *ORIGIN)
        sim.load_mission(0, items)
        sim.start()
        sims.append(sim)
    n = int(60.0 / sims[0].dt_s)
    for _ in range(n):
        sims[0].step(1)
    sims[1].step(n)
    np.testing.assert_allclose(sims[0].position_enu(0), sims[1].position_enu(0), rtol=0, atol=1e-6)
    ev0 = [(e.seq, e.kind, round(e.t_s, 9)) for e in sims[0].executor.events]
    ev1 = [(e.seq, e.kind, round(e.t_s, 9)) for e in sims[1].executor.events]
    assert ev0 == ev1 and len(ev0) >= 3
    assert sims[0].current_seq(0) == sims[1].current_seq(0)


def test_run_missions_exit_status():
    from sim.core.runner import ExitStatus, run_missions

    body = [_speed(10.0), lambda s: _wp(s, 100.0, 0.0, 20.0)]
    mission_items = _items(body)
    from mavstealth.model.mission_item import Mission

    m = Mission(uav=0, sysid=1, autopilot=Autopilot.PX4, items=mission_items, home_lat_deg=ORIGIN[0],
                home_lon_deg=ORIGIN[1], home_alt_m=ORIGIN[2])
    done = run_missions([m], P, ORIGIN, max_time_s=600.0)
    assert done.completed and done.status == ExitStatus.OK
    assert done.recorder.positions_m.shape[:2] == (3, 1)
    short = run_missions([m], P, ORIGIN, max_time_s=10.0)
    assert not short.completed and short.status == ExitStatus.INCOMPLETE
