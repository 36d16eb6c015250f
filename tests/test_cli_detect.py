"""Smoke tests of `mavstealth detect`: in-process, and once through the real console entry point."""

import json
import subprocess

import pytest

from paths import SHIPPED_SCENARIO as SHIPPED


@pytest.fixture(params=["in-process", pytest.param("console-script", marks=pytest.mark.slow)])
def mavstealth(request, cli, console_script):
    """Run ``mavstealth ARGS``: in this process, or as the installed command in a subprocess."""
    if request.param == "in-process":
        return cli
    return lambda *args: subprocess.run([*console_script, *map(str, args)], capture_output=True, text=True,
                                        timeout=120)


@pytest.mark.slow
def test_detect_prints_tables_and_writes_json_and_plot(tmp_path, mavstealth):
    out = mavstealth("detect", str(SHIPPED), "--ranges-km", "30:50:10", "--model", "albersheim",
                     "--json", str(tmp_path / "d.json"), "--plot", str(tmp_path / "pd.png"))
    assert out.returncode == 0, out.stderr
    assert "Pd albersheim" in out.stdout and "Pd exact" in out.stdout
    data = json.loads((tmp_path / "d.json").read_text())
    assert abs(data["radars"][0]["range_km_at_pd"]["0.5"] - 40.0) < 0.5  # Albersheim, close to exact here
    assert (tmp_path / "pd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_detect_bad_input_is_a_clean_error(tmp_path, cli):
    out = cli("detect", str(tmp_path / "nope.toml"))
    assert out.returncode == 2 and "cannot read scenario file" in out.stderr and "Traceback" not in out.stderr
    out = cli("detect", str(SHIPPED), "--ranges-km", "0:5")
    assert out.returncode == 2 and "--ranges-km" in out.stderr


def test_detect_bad_files_and_values_are_one_error_line(tmp_path, cli):
    png = tmp_path / "map.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    for args, says in ((["detect", str(png)], f"{png}: not a scenario TOML file"),
                       (["detect", str(SHIPPED), "--suppression-db", "nan"], "--suppression-db = nan: must be a finite number of dB"),
                       (["detect", str(SHIPPED), "--suppression-db=-inf"], "--suppression-db = -inf")):
        out = cli(*args)
        assert out.returncode == 2 and out.stderr.count("error:") == 1 and says in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
