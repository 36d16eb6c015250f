"""Smoke tests of `mavstealth detect` through the real console entry point."""

import json
import subprocess
import sys
from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[1] / "missions" / "paper-six-radars.toml"


def mavstealth(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mavstealth", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_detect_prints_tables_and_writes_json_and_plot(tmp_path):
    out = mavstealth("detect", str(SHIPPED), "--ranges-km", "30:50:10", "--model", "albersheim",
                     "--json", str(tmp_path / "d.json"), "--plot", str(tmp_path / "pd.png"))
    assert out.returncode == 0, out.stderr
    assert "Pd albersheim" in out.stdout and "Pd exact" in out.stdout
    data = json.loads((tmp_path / "d.json").read_text())
    assert abs(data["radars"][0]["range_km_at_pd"]["0.5"] - 40.0) < 0.5  # Albersheim, close to exact here
    assert (tmp_path / "pd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_detect_bad_input_is_a_clean_error(tmp_path):
    out = mavstealth("detect", str(tmp_path / "nope.toml"))
    assert out.returncode == 2 and "cannot read scenario file" in out.stderr and "Traceback" not in out.stderr
    out = mavstealth("detect", str(SHIPPED), "--ranges-km", "0:5")
    assert out.returncode == 2 and "--ranges-km" in out.stderr


def test_detect_bad_files_and_values_are_one_error_line(tmp_path):
    png = tmp_path / "map.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    for args, says in ((["detect", str(png)], f"{png}: not a scenario TOML file"),
                       (["detect", str(SHIPPED), "--suppression-db", "nan"], "--suppression-db = nan: must be a finite number of dB"),
                       (["detect", str(SHIPPED), "--suppression-db=-inf"], "--suppression-db = -inf")):
        out = mavstealth(*args)
        assert out.returncode == 2 and out.stderr.count("error:") == 1 and says in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
