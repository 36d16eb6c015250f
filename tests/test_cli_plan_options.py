"""`mavstealth plan` and `study` refuse out-of-range --workers and --seed at once (exit 2, one
`error:` line naming the option, no output directory), in-process."""

import pytest

from paths import SHIPPED_SCENARIO as SHIPPED


@pytest.mark.parametrize("command, option, value, says", [
    ("plan", "--workers", "0", "argument --workers: 0 must be >= 1"),
    ("plan", "--workers", "-3", "argument --workers: -3 must be >= 1"),
    ("plan", "--seed", "-1", "argument --seed: -1 must be >= 0"),
    ("study", "--workers", "x", "argument --workers: 'x' is not an integer"),
    ("study", "--seed", "-2", "argument --seed: -2 must be >= 0"),
])
def test_out_of_range_planning_options(tmp_path, cli, command, option, value, says):
    out = tmp_path / "out"
    r = cli(command, SHIPPED, "--out", out, f"{option}={value}")
    assert r.returncode == 2 and r.stderr.count("error:") == 1 and says in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
