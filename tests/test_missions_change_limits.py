"""Formation changes at their limits: zero length, the flight margin at a step's end, the item budget."""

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


def test_missions_fit_the_item_budget_by_fewer_change_steps(monkeypatch):
    # The budget policy alone: a build whose missions grow with the balanced changes' steps.
    from dataclasses import replace

    import pytest

    from mavstealth.missions import build
    from mavstealth.model.errors import MissionError

    tried = []

    def fake_build(plan, scenario, opts):
        tried.append(opts.change_steps if not opts.merge_speeds else (opts.change_steps, "merged"))
        items = 300 + 25 * opts.change_steps if opts.change_path is build.ChangePath.BALANCED else 300
        return replace(REPORT, item_counts=(items, items), change_steps=opts.change_steps)

    monkeypatch.setattr(build, "_build", fake_build)
    report = build.build_missions(None, None, max_items=650)
    assert tried == [16, 12] and report.change_steps == 12 and max(report.item_counts) == 600
    tried.clear()
    assert build.build_missions(None, None, max_items=None).change_steps == 16 and tried == [16]
    tried.clear()
    with pytest.raises(MissionError, match="more than max_items = 200"):
        build.build_missions(None, None, max_items=200)
    steps = [16, 12, 9, 6, 4, 3, 2, 1]  # every step count, then again with the speed commands merged
    assert tried == steps + [(k, "merged") for k in steps]
    tried.clear()
    with pytest.raises(MissionError, match="more than max_items = 200"):
        build.build_missions(None, None, max_items=200, change_path="linear")
    assert tried == [16, (16, "merged")]


def _report():
    from mavstealth.missions.build import MissionReport
    return MissionReport(missions=(), item_counts=(0,), leg_times_s=(), leg_spread_s=(), min_separation_planned_m=3.2,
                         min_separation_decoded_m=3.2, closest_text="", encoding_error_abs_m=0.0,
                         encoding_error_rel_m=0.0, encoding_bound_m=0.0, tolerance_m=0.03, tolerance_source="",
                         transitions=(), duration_s=0.0, generation_s=0.0, pad_spacing_m=6.0)


REPORT = _report()
