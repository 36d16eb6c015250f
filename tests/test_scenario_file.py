"""The scenario reader keeps the verbatim TOML (for plan.json) outside the scenario's equality."""

from dataclasses import replace
from pathlib import Path

from mavstealth.io.scenario_file import parse_scenario_toml, read_scenario

SHIPPED = Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"


def test_the_reader_keeps_the_verbatim_text():
    text = SHIPPED.read_text(encoding="utf-8")
    s = read_scenario(SHIPPED)
    assert s.source == str(SHIPPED) and s.source_text == text
    assert parse_scenario_toml(text, source=str(SHIPPED)) == s


def test_the_text_takes_no_part_in_equality_and_survives_a_new_layout():
    s = read_scenario(SHIPPED)
    assert replace(s, source_text="") == s
    assert s.with_radars(s.radars[:2]).source_text == s.source_text
    assert "source_text" not in repr(s)
