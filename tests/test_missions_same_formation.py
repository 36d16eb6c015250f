"""A formation change of zero length (the same formation in two consecutive cells)."""

from __future__ import annotations

import numpy as np

from mavstealth.missions.build import _gentle_end
from mavstealth.missions.exposure import balanced_configurations
from mavstealth.model.scenario import Vehicle
from missions_support import random_formation


def _formation():
    return random_formation(np.random.default_rng(3), 31, (30.0, 30.0, 10.0), 3.2)


def test_balanced_change_of_zero_length_is_one_leg():
    a = _formation()
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -0.01]])
    legs = balanced_configurations(a, a.copy(), dirs, 0.3, 3.0, 0.2, steps=8)
    assert legs is not None and len(legs) == 2
    np.testing.assert_array_equal(legs[0], a)
    np.testing.assert_array_equal(legs[-1], a)


def test_gentle_end_of_a_single_configuration():
    a = _formation()
    configs, times = _gentle_end((a,), Vehicle(), 15.0)
    assert len(configs) == len(times) + 1 >= 2
    assert all(np.array_equal(c, a) for c in configs)
    assert all(t >= 0.0 for t in times)


def test_balanced_steps_keep_the_flight_margin_at_their_ends():
    # Every intermediate configuration (some UAVs moved, some waiting) keeps min + margin.
    a = _formation()
    turn = np.deg2rad(20.0)  # b: a turned about the vertical, as separated as a
    rot = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    b = a @ rot.T
    dirs = np.array([[1.0, 0.0, 0.0]])
    legs = balanced_configurations(a, b, dirs, 0.3, 3.0, 0.2, steps=16)
    assert legs is not None and len(legs) > 2
    for c in legs[1:-1]:
        d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 3.2 - 1e-6
