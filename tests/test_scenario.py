"""Scenario parsing: the shipped file loads; every bad input names its field, value and rule."""

import copy
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavstealth.model.errors import ScenarioError
from mavstealth.io.scenario_file import read_scenario
from mavstealth.model.scenario import DetectionModel, PlanRcs, Scenario
from paths import SHIPPED_SCENARIO

SHIPPED = SHIPPED_SCENARIO
BASE = tomllib.loads(SHIPPED.read_text())


def load(mutate):
    data = copy.deepcopy(BASE)
    mutate(data)
    return Scenario.from_dict(data, source="test.toml")


def test_shipped_scenario_loads():
    s = read_scenario(SHIPPED)
    assert s.swarm.uav_count == 31
    assert len(s.radars) == 6
    assert s.swarm.freq_hz == 1e9 and all(r.bandwidth_hz == 10e6 for r in s.radars)
    assert s.planner.alpha == s.planner.beta == 0.5
    assert s.region.width_km == s.region.height_km == 200
    assert s.swarm.tolerance_m == pytest.approx(0.0299792458)
    assert s.detection.model is DetectionModel.MARCUM and s.detection.plan_rcs is PlanRcs.EXPECTED


def set_key(section, key, value, index=None):
    def mutate(d):
        target = d[section] if index is None else d[section][index]
        target[key] = value
    return mutate


@pytest.mark.parametrize(
    "mutate, message",
    [
        (set_key("radars", "bandwidth_hz", -1, 2), "test.toml: radars[2].bandwidth_hz = -1: must be > 0"),
        (set_key("radars", "pfa", 1.5, 0), "radars[0].pfa = 1.5: must be < 1"),
        (set_key("radars", "pulses", 0, 1), "radars[1].pulses = 0: must be >= 1"),
        (set_key("radars", "color", "red", 3), "radars[3].color = 'red': unknown key"),
        (set_key("swarm", "uav_count", 2.5), "swarm.uav_count = 2.5: must be an integer"),
        (set_key("swarm", "box_m", [30, 30]), "swarm.box_m = [30, 30]: must be [east_m, north_m, up_m]"),
        (set_key("swarm", "freq_hz", "1 GHz"), "swarm.freq_hz = '1 GHz': must be a number"),
        (set_key("swarm", "phase_bits", 1), "swarm.phase_bits = 1: must be true or false"),
        (set_key("detection", "model", "swerling7"), "detection.model = 'swerling7': must be one of 'marcum', 'swerling1', 'albersheim'"),
        (set_key("planner", "alpha", 0.0), "planner.alpha = 0.0: must be > 0"),
        (set_key("planner", "beta", 0.4), "planner.beta = 0.4: alpha + beta must equal 1"),
        (set_key("planner", "beta", -0.5), "planner.beta = -0.5: must be > 0"),
        (set_key("region", "cell_size_km", 500.0), "region.cell_size_km = 500.0: must not exceed the region"),
        (set_key("start", "x_km", -3.0), "start.x_km = -3.0: must lie in the region [0, 200] km"),
        (set_key("goal", "y_km", 250.0), "goal.y_km = 250.0: must lie in the region [0, 200] km"),
        (lambda d: d["radars"][0].update(x_km=1.0, y_km=4.0), "radars[0] = (1.0, 4.0): must not lie inside the start cell"),
        (set_key("swarm", "box_m", [3.0, 3.0, 0.0]), "swarm.box_m = [3.0, 3.0, 0.0]: is too small to hold 31 UAVs"),
        (set_key("swarm", "cruise_speed_m_s", 25.0), "must not exceed vehicle.max_horizontal_speed_m_s = 20"),
        (set_key("radars", "name", "R1", 1), "radars[1].name = 'R1': must be unique among radars"),
        (lambda d: d.pop("origin"), "origin = None: is required"),
        (lambda d: d["swarm"].pop("uav_rcs_m2"), "swarm.uav_rcs_m2 = None: is required"),
        (lambda d: d.update(extra={"a": 1}), "extra = {'a': 1}: unknown key"),
        (lambda d: d.update(radars=[]), "radars = []: must be a non-empty array"),
        # robust sectors (issue 11 item 2)
        (set_key("radars", "position_uncertainty_m", -5.0, 1), "radars[1].position_uncertainty_m = -5.0: must be >= 0"),
        (set_key("radars", "alt_uncertainty_m", 2000, 0), "radars[0].alt_uncertainty_m = 2000: must be <= 1000"),
        (set_key("swarm", "heading_error_deg", 15.0), "swarm.heading_error_deg = 15.0: must be <= 10"),
        (lambda d: d.update(propagation={"k_factor_min": 1.5}),
         "propagation.k_factor_min = 1.5: must be <= k_factor = 1.33333 (the range must hold the nominal k)"),
        (lambda d: d.update(propagation={"k_factor": 2.0, "k_factor_max": 1.5}),
         "propagation.k_factor_max = 1.5: must be >= k_factor = 2 (the range must hold the nominal k)"),
        (lambda d: d.update(propagation={"k_factor_min": 0}), "propagation.k_factor_min = 0: must be > 0"),
        (lambda d: d.update(propagation={"ground_reflection": "yes"}),
         "propagation.ground_reflection = 'yes': must be true or false"),
    ],
)
def test_bad_fields_are_named(mutate, message):
    with pytest.raises(ScenarioError) as info:
        load(mutate)
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_bad_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        read_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[region\nwidth_km = 3")
    with pytest.raises(ScenarioError, match="bad.toml.*not valid TOML"):
        read_scenario(bad)


@pytest.mark.parametrize("cell_size_km", [2.2250738585e-313, 1e-3])
def test_a_too_fine_grid_is_refused(cell_size_km):
    """Found by hypothesis: a denormal cell size overflowed the cell index arithmetic."""
    def mutate(d):
        d["region"]["cell_size_km"] = cell_size_km
    with pytest.raises(ScenarioError, match="region.cell_size_km = .*too fine.*1,000,000 grid cells"):
        load(mutate)


def test_unreadable_files_name_the_file(tmp_path):
    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match=f"^{missing}: cannot read scenario file"):
        read_scenario(missing)
    png = tmp_path / "map.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(ScenarioError, match=f"^{png}: not a scenario TOML file"):
        read_scenario(png)
    with pytest.raises(ScenarioError, match=f"^{tmp_path}: cannot read scenario file"):
        read_scenario(tmp_path)


def test_defaults_fill_optional_sections():
    def mutate(d):
        for key in ("vehicle", "detection", "planner", "formation"):
            d.pop(key)
    s = load(mutate)
    assert s.detection.model is DetectionModel.MARCUM
    assert s.detection.plan_rcs is PlanRcs.EXPECTED  # the honest error budget by default (issue 11)
    assert s.length_unit_km == s.region.cell_size_km


def test_robust_sector_fields_default_and_load():
    s = load(lambda d: None)
    assert [(r.position_uncertainty_m, r.alt_uncertainty_m) for r in s.radars] == [(50.0, 5.0)] * len(s.radars)
    assert s.swarm.heading_error_deg == 0.05
    p = s.propagation
    assert (p.k_factor_min, p.k_factor_max, p.ground_reflection) == (1.0, pytest.approx(4 / 3), False)
    s = load(lambda d: d.update(propagation={"k_factor": 2.0}))
    assert (s.propagation.k_factor_min, s.propagation.k_factor_max) == (1.0, 2.0)  # widened to hold k
    s = load(lambda d: (d.update(propagation={"k_factor_min": 0.8, "k_factor_max": 1.6, "ground_reflection": True}),
                        d["radars"][2].update(position_uncertainty_m=0, alt_uncertainty_m=1.5)))
    assert (s.propagation.k_factor_min, s.propagation.k_factor_max, s.propagation.ground_reflection) == (0.8, 1.6, True)
    assert (s.radars[2].position_uncertainty_m, s.radars[2].alt_uncertainty_m) == (0.0, 1.5)


def test_plan_rcs_defaults_to_expected_and_keeps_ideal():
    s = load(lambda d: d["detection"].pop("plan_rcs"))
    assert s.detection.plan_rcs is PlanRcs.EXPECTED
    s = load(set_key("detection", "plan_rcs", "ideal"))
    assert s.detection.plan_rcs is PlanRcs.IDEAL


NUMERIC_FIELDS = [
    ("swarm", "uav_rcs_m2"), ("swarm", "freq_hz"), ("swarm", "min_separation_m"), ("swarm", "altitude_m"),
    ("swarm", "tolerance_wavelengths"), ("region", "cell_size_km"), ("region", "width_km"),
    ("start", "x_km"), ("goal", "y_km"), ("planner", "alpha"), ("vehicle", "max_accel_m_s2"),
    ("origin", "lat_deg"),
]


@settings(max_examples=200, deadline=None)
@given(
    field=st.sampled_from(NUMERIC_FIELDS + [("radars", k) for k in ("tx_power_w", "bandwidth_hz", "pfa", "x_km", "gain_db",
                                                                     "position_uncertainty_m", "alt_uncertainty_m")]
                          + [("swarm", "heading_error_deg"), ("propagation", "k_factor_min"),
                             ("propagation", "k_factor_max"), ("propagation", "ground_reflection")]),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-10**6, 10**6),
        st.text(max_size=5),
        st.booleans(),
        st.lists(st.integers(), max_size=2),
    ),
)
def test_any_value_loads_or_raises_scenario_error(field, value):
    section, key = field

    def mutate(d):
        target = d[section][0] if section == "radars" else d.setdefault(section, {})
        target[key] = value

    try:
        s = load(mutate)
    except ScenarioError as exc:
        assert key in str(exc) or "region" in str(exc) or "start" in str(exc) or "goal" in str(exc) or "radars" in str(exc)
    else:
        assert isinstance(s, Scenario)


def test_scenario_is_frozen():
    s = read_scenario(SHIPPED)
    with pytest.raises(Exception):
        s.swarm.uav_count = 3
