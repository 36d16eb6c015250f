"""Separation along synchronized transitions: exact closest approach and conflict resolution."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.errors import MissionError
from mavstealth.missions.build import build_missions
from mavstealth.missions.separation import (
    Resolution,
    closest_approach,
    closest_approach_path,
    plan_transition,
    sampled_min_separation_m,
)

from missions_support import make_plan, random_formation

PAIR = np.array([[-1.5, 0.0, 0.0], [1.5, 0.0, 0.0]])
PAIR_ROTATED = np.array([[0.0, -1.5, 0.0], [0.0, 1.5, 0.0]])  # 90 deg: every assignment passes 2.12 m


@given(st.integers(2, 8), st.integers(0, 2**32 - 1))
@settings(max_examples=150, deadline=None)
def test_closest_approach_exact_against_fine_sampling(n, seed):
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-15, 15, (n, 3)), rng.uniform(-15, 15, (n, 3))
    exact = closest_approach(a, b).distance_m
    sampled = sampled_min_separation_m(a, b, samples=4001)
    assert exact <= sampled + 1e-12  # the minimum is never above any sample
    assert sampled - exact <= 40.0 / 4000  # relative speed <= ~2*|box| per unit s


def test_crossing_pair_closest_point():
    c = closest_approach(PAIR, PAIR_ROTATED)
    assert c.distance_m == pytest.approx(1.5 * np.sqrt(2), abs=1e-12)
    assert c.s == pytest.approx(0.5)


def test_rotation_resolved_by_intermediate_formation():
    tr = plan_transition(PAIR, PAIR_ROTATED, 3.0, label="crafted")
    assert tr.resolution is Resolution.EXPANDED
    assert tr.expansion == pytest.approx(3.0 / (1.5 * np.sqrt(2)) * 1.001)
    assert len(tr.configurations) == 4
    c, _ = closest_approach_path(tr.configurations)
    assert c.distance_m >= 3.0
    for a, b in zip(tr.configurations[:-1], tr.configurations[1:]):
        assert sampled_min_separation_m(a, b, 2001) >= 3.0
    np.testing.assert_allclose(tr.configurations[-1], PAIR_ROTATED[tr.perm])


def test_conflict_resolved_by_another_assignment():
    # found by random search: the bottleneck assignment passes 2.55 m, the CAPT one 3.48 m
    a = np.array([[4.0, 3, 0], [0, 2, 0], [-2, -1, 0]])
    b = np.array([[-2.0, 2, 0], [2, -4, 0], [-1, -2, 0]])
    tr = plan_transition(a, b, 3.0)
    assert tr.resolution is Resolution.MIN_SQUARES
    assert tr.perm.tolist() == [1, 0, 2]
    assert tr.closest.distance_m == pytest.approx(3.4785, abs=1e-4)
    assert sampled_min_separation_m(a, b[tr.perm]) >= 3.0


def test_unresolvable_names_transition_and_uavs():
    with pytest.raises(MissionError) as info:
        plan_transition(PAIR, PAIR_ROTATED, 3.0, label="transition cell 4 (3, 2) -> cell 5 (4, 3)", max_expansion=1.2)
    text = str(info.value)
    assert "transition cell 4 (3, 2) -> cell 5 (4, 3)" in text
    assert "uav-01 and uav-02 come within 2.121 m" in text
    assert "x1.42" in text and "max_expansion = 1.2" in text


def test_formation_below_minimum_refused():
    with pytest.raises(MissionError, match="already 2.000 m apart"):
        plan_transition(np.array([[0.0, 0, 0], [2, 0, 0]]), PAIR, 3.0)


def test_fixed_assignment_is_kept_or_refused():
    moved = PAIR + np.array([0.0, 5.0, 0.0])
    tr = plan_transition(PAIR, moved, 3.0, perm=np.array([0, 1]))
    assert tr.resolution is Resolution.FIXED and tr.perm.tolist() == [0, 1]
    # an imposed swap runs the pair through each other: nothing can scale a 0 m approach apart
    with pytest.raises(MissionError, match="fixed assignment: uav-01 and uav-02 come within 0.000 m at 50%.*no expansion"):
        plan_transition(PAIR, PAIR[::-1].copy(), 3.0, perm=np.array([0, 1]))


@pytest.fixture(scope="module")
def scenario(shipped_scenario):
    return shipped_scenario


def test_crafted_plan_transition_resolved_in_missions(scenario):
    rng = np.random.default_rng(11)
    f0 = random_formation(rng, 31, scenario.swarm.box_m, 3.0)
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # the same formation turned 90 deg
    f1 = f0 @ rot.T
    plan = make_plan(scenario, "E", formations=[f0, f1])
    report = build_missions(plan, scenario)
    (t,) = report.transitions
    assert t.resolution is not Resolution.BOTTLENECK  # the straight bottleneck move collides here
    assert t.closest_m >= 3.0
    assert report.min_separation_planned_m >= 3.0 - 1e-6
    # decoded positions: the int32 encoding moves each UAV by < 1 cm
    assert report.min_separation_decoded_m >= 3.0 - 2 * report.encoding_error_abs_m - 1e-6


def test_bottleneck_straight_move_would_collide_in_that_plan(scenario):
    from mavstealth.missions.assignment import bottleneck_assignment

    rng = np.random.default_rng(11)
    f0 = random_formation(rng, 31, scenario.swarm.box_m, 3.0)
    f1 = f0 @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]).T
    perm = bottleneck_assignment(f0, f1)
    assert sampled_min_separation_m(f0, f1[perm]) < 3.0
