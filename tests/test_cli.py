"""The command line's error handling (mavstealth.cli.main), in-process."""

import pytest

from paths import SHIPPED_SCENARIO as SHIPPED


@pytest.mark.parametrize("args", [
    ["plan", str(SHIPPED), "--out", "{file}", "--no-cache"],
    ["run", str(SHIPPED), "--out", "{file}", "--no-progress"],
    ["study", str(SHIPPED), "--out", "{file}", "--no-cache"],
    ["formation", str(SHIPPED), "--sector", "0:10", "--out", "{file}"],
    ["detect", str(SHIPPED), "--ranges-km", "30:40:10", "--json", "{file}/d.json"],
])
def test_an_output_path_that_is_a_file_is_one_error_line(tmp_path, cli, args):
    """An OSError on an output path (here: a file where a directory must go) is a clean error."""
    blocker = tmp_path / "blocker"
    blocker.write_text("keep me\n")
    r = cli(*[a.replace("{file}", str(blocker)) for a in args])
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("error:") == 1 and str(blocker) in r.stderr and "Traceback" not in r.stderr
    assert blocker.read_text() == "keep me\n"
    assert "colony" not in r.stderr and "synthesiz" not in r.stdout  # refused before any work


def test_piped_output_gets_wide_tables_and_a_users_columns_win(monkeypatch):
    """rich cuts tables at 80 columns when stdout is not a terminal ("24.6/31…"): while a
    command runs, an unset COLUMNS reads as PIPED_COLUMNS; a user's own COLUMNS is kept."""
    import os

    from rich.console import Console

    import mavstealth.cli.main as cli_main

    widths = []
    monkeypatch.setattr(cli_main, "_main", lambda argv: widths.append(Console().width) or 0)
    monkeypatch.delenv("COLUMNS", raising=False)
    assert cli_main.main(["detect"]) == 0
    assert widths == [cli_main.PIPED_COLUMNS] and "COLUMNS" not in os.environ
    monkeypatch.setenv("COLUMNS", "100")
    assert cli_main.main(["detect"]) == 0
    assert widths[-1] == 100 and os.environ["COLUMNS"] == "100"


@pytest.mark.parametrize("option", ["--sysid-base", "--allow-precision-m"])
def test_an_option_given_double_dash_as_its_value_is_one_error(cli, tmp_path, option):
    """argparse hands ``--opt=--`` to the command as an empty list, past the option's type
    (hypothesis found a TypeError in the missions stage)."""
    r = cli("missions", tmp_path, f"{option}=--")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == f"mavstealth missions: error: {option} '--': not a value"
