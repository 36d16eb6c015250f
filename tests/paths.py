"""Paths the tests share: the repository root and the shipped scenario."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_SCENARIO = ROOT / "missions" / "paper-six-radars.toml"
