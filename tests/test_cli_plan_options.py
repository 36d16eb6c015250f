"""`mavstealth plan` and `study` refuse out-of-range --workers and --seed at once (exit 2, one
`error:` line naming the option, no output directory), through the real console entry point."""

import subprocess
import sys
from pathlib import Path

import pytest

SHIPPED = Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"


@pytest.mark.parametrize("command, option, value, says", [
    ("plan", "--workers", "0", "argument --workers: 0 must be >= 1"),
    ("plan", "--workers", "-3", "argument --workers: -3 must be >= 1"),
    ("plan", "--seed", "-1", "argument --seed: -1 must be >= 0"),
    ("study", "--workers", "x", "argument --workers: 'x' is not an integer"),
    ("study", "--seed", "-2", "argument --seed: -2 must be >= 0"),
])
def test_out_of_range_planning_options(tmp_path, command, option, value, says):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mavstealth", command, str(SHIPPED), "--out", str(out),
                        f"{option}={value}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("error:") == 1 and says in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
