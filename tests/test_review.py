"""`mavstealth review`: the review of a complete log, of truncated and corrupted ones (both
readers, the indexed and the stream fallback, give the same messages), the CLI and its PNGs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from mavstealth.runlog import schemas as rs
from mavstealth.cli.main import main
from mavstealth.model.errors import RunLogError
from mavstealth.runlog.review import RunLogContents, _finish, _read_stream, build_review, metrics_table, read_run_log

sys.path.insert(0, str(Path(__file__).parent))
import runlog_fixtures as fx  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("review") / "run.mcap"
    # Small chunks and no background flush: many chunks, laid out the same way every time.
    fx.write_full_run(path, flush_interval_s=None, chunk_size_bytes=16 * 1024)
    return path


@pytest.fixture(scope="module")
def full(run_log):
    return read_run_log(run_log)


def test_complete_log_is_read_by_the_index(full):
    assert full.reader == "indexed" and full.complete and full.problems == []
    assert full.message_count > 400


def test_stream_reader_gives_the_same_messages(run_log, full):
    stream = RunLogContents(path=str(run_log), size_bytes=run_log.stat().st_size, reader="stream")
    _read_stream(run_log, stream)
    _finish(stream)
    assert stream.raw == full.raw
    assert stream.messages == full.messages
    fix = rs.SIM_FIX_PREFIX + "uav-01"
    assert fix not in full.messages and len(full.topic(fix)) == len(full.raw[fix]) > 0  # decoded on demand
    assert stream.metadata == full.metadata
    assert stream.schemas == full.schemas


def test_review_sections(full):
    r = build_review(full)
    assert r["scenario"]["name"] == "paper-six-radars" and r["scenario"]["uav_count"] == 31
    assert r["scenario"]["tolerance_m"] == pytest.approx(0.029979, abs=1e-6)
    assert r["plan"]["mode"] == "stealth" and r["plan"]["cells"] == fx.N_CELLS
    assert r["plan"]["metrics_table"]["max_pd"] == {"stealth": 6e-4, "baseline": 0.3}
    assert r["plan"]["convergence"]["gap_percent"] == pytest.approx(0.5)
    assert [p["mode"] for p in r["plan"]["paths"]] == ["stealth", "baseline"]
    assert len(r["formation"]) == fx.N_CELLS
    assert [row["tolerance_sufficient"] for row in r["formation"]] == [k not in (2, 3) for k in range(fx.N_CELLS)]
    assert r["missions"]["vehicles"] == fx.N_UAV and r["missions"]["items_max"] == 4 + fx.N_CELLS
    assert r["sim"]["summary"]["passed"] is False
    assert r["sim"]["max_error_m_per_uav"][fx.SPIKE[1]] == pytest.approx(fx.SPIKE[2])
    assert r["sim"]["min_separation_logged"]["min_m"] == pytest.approx(fx.DIP[1])
    assert [v["vehicle"] for v in r["upload"]["vehicles"]] == ["uav-01", "uav-02"]
    assert r["mavlink"]["uav-01"] == {"sent": 25, "received": 25, "messages": {"HEARTBEAT": 50}}
    assert r["verdicts"] == {"tolerance": "FAIL", "separation": "FAIL",
                             "planned_tolerance": "too loose in 2 of 2 threatened cells", "upload": "FAIL",
                             "log": "complete"}


# (substring expected among the anomalies) for the synthetic run, each planted in runlog_fixtures.
EXPECTED_ANOMALIES = [
    "the run ended with status 'failed'",
    "2 of 6 planned cells need a tighter tolerance",
    "achieved Pd exceeds the plan in 1 cell(s); worst cell 4",
    "formation tolerance violated: max error 50.0 mm against 30.0 mm",
    "separation violated: 1.200 m against 3.000 m required",
    "upload to uav-02 (udpout:127.0.0.1:22002) failed: timeout after 5 retries",
]


@pytest.mark.parametrize("text", EXPECTED_ANOMALIES)
def test_anomalies_found(full, text):
    assert any(text in a for a in build_review(full)["anomalies"]), build_review(full)["anomalies"]


def test_no_false_anomalies(full):
    assert len(build_review(full)["anomalies"]) == len(EXPECTED_ANOMALIES)


@pytest.mark.parametrize("metrics, expected", [
    ({"stealth": {"max_pd": 0.1}, "baseline": {"max_pd": 0.2}}, {"max_pd": {"stealth": 0.1, "baseline": 0.2}}),
    ({"max_pd_stealth": 0.1, "max_pd_baseline": 0.2, "gap": 0.3},
     {"max_pd": {"stealth": 0.1, "baseline": 0.2}, "gap": {"value": 0.3}}),
    ({}, {}),
])
def test_metrics_table(metrics, expected):
    assert metrics_table(metrics) == expected


# --------------------------------------------------------------------------------------------
# Damaged files.


@pytest.mark.parametrize("fraction", [0.02, 0.3, 0.6, 0.95, 0.999])
def test_truncated_file_reviews_what_was_read(run_log, full, tmp_path, fraction):
    data = run_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: max(9, int(len(data) * fraction))])
    c = read_run_log(cut)
    assert c.reader == "stream" and not c.complete and c.problems
    # Every message read is one of the originals, in the same order per topic (a prefix).
    for topic, msgs in c.raw.items():
        assert msgs == full.raw[topic][: len(msgs)]
    assert c.message_count <= full.message_count
    review = build_review(c)
    assert review["verdicts"]["log"] == "INCOMPLETE"
    assert any("no footer" in a or "no end record" in a for a in review["anomalies"])


def test_truncated_late_keeps_almost_everything(run_log, full, tmp_path):
    data = run_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.999)])  # only the summary and footer are lost
    c = read_run_log(cut)
    assert c.message_count == full.message_count
    assert rs.META_END in c.metadata  # the end record is written before the summary


def test_corrupted_chunk_is_skipped(run_log, full, tmp_path):
    from mcap.reader import make_reader

    with open(run_log, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    victim = chunks[len(chunks) // 2]
    data = bytearray(run_log.read_bytes())
    # Inside the compressed payload: the record framing stays intact, the CRC fails.
    start = victim.chunk_start_offset + victim.chunk_length - victim.compressed_size // 2
    for i in range(start, start + 16):
        data[i] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    c = read_run_log(bad)
    assert c.reader == "indexed" and not c.complete  # the summary is intact: read chunk by chunk through it
    assert any("damaged" in p and "skipped" in p for p in c.problems)
    assert 0 < full.message_count - c.message_count  # one chunk lost ...
    assert c.message_count > full.message_count * 0.5  # ... the others read
    assert rs.META_END in c.metadata


def _official_count(path: Path) -> int:
    """The most messages the official ``mcap`` library reads from a damaged file: its reader's
    ``iter_messages`` until it fails, or every chunk its summary indexes read and broken up as its
    seeking reader does, skipping those that fail."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    through_reader = 0
    with open(path, "rb") as f:
        try:
            for _ in make_reader(f, validate_crcs=True).iter_messages():
                through_reader += 1
        except Exception:
            pass
    per_chunk = 0
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:
            summary = None
        for idx in summary.chunk_indexes if summary is not None else ():
            try:
                f.seek(idx.chunk_start_offset + 1 + 8)
                chunk = Chunk.read(ReadDataStream(f))
                per_chunk += sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))
            except Exception:
                continue
    return max(through_reader, per_chunk)


def _layout(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        footer = reader.get_footer() if hasattr(reader, "get_footer") else None
    first_chunk = min(c.chunk_start_offset for c in summary.chunk_indexes)
    data_end = footer.summary_start if footer is not None else max(
        c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    return first_chunk, data_end


def _assert_subset_of(c: RunLogContents, full: RunLogContents) -> None:
    """Every message read is one of the originals (no message invented or garbled)."""
    for topic, msgs in c.raw.items():
        original = list(full.raw[topic])
        for m in msgs:
            original.remove(m)


def test_damaged_head_is_read_through_the_index(run_log, full, tmp_path):
    """Header and leading metadata zeroed: the summary and chunk indexes at the end are intact."""
    first_chunk, _ = _layout(run_log)
    data = bytearray(run_log.read_bytes())
    data[8:first_chunk] = bytes(first_chunk - 8)
    bad = tmp_path / "head.mcap"
    bad.write_bytes(bytes(data))
    official = _official_count(bad)
    assert official == full.message_count  # the official reader reads them all through the index
    c = read_run_log(bad)
    assert c.message_count >= official
    assert c.message_count == full.message_count and c.reader == "indexed"
    _assert_subset_of(c, full)
    assert not c.complete and any("damaged" in p for p in c.problems)  # the run's metadata records are gone
    assert rs.META_END in c.metadata  # (written at the end)


def test_zeroed_middle_is_read_through_the_index(run_log, full, tmp_path):
    """A zeroed 64 KiB in the middle of the data section: the chunks after it are read too."""
    first_chunk, data_end = _layout(run_log)
    mid = (first_chunk + data_end) // 2
    lo, hi = mid - 32 * 1024, mid + 32 * 1024
    assert first_chunk < lo and hi < data_end
    data = bytearray(run_log.read_bytes())
    data[lo:hi] = bytes(hi - lo)
    bad = tmp_path / "middle.mcap"
    bad.write_bytes(bytes(data))
    official = _official_count(bad)
    c = read_run_log(bad)
    assert c.message_count >= official > 0
    assert c.message_count < full.message_count
    _assert_subset_of(c, full)
    assert not c.complete and any("damaged" in p and "skipped" in p for p in c.problems)
    assert rs.META_END in c.metadata and rs.META_RUN in c.metadata
    # the chunks past the hole were read: messages logged after everything before it
    before = read_run_log(_cut(run_log, tmp_path, lo))
    assert c.message_count > before.message_count


def _cut(path: Path, tmp_path: Path, n: int) -> Path:
    out = tmp_path / f"cut-{n}.mcap"
    out.write_bytes(path.read_bytes()[:n])
    return out


@pytest.mark.parametrize("content, message", [
    (b"", "empty"),
    (b"PK\x03\x04 not an mcap at all", "not an MCAP file"),
])
def test_not_an_mcap_file(tmp_path, content, message):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(RunLogError, match=message):
        read_run_log(p)


def test_missing_file(tmp_path):
    with pytest.raises(RunLogError, match="cannot read run log"):
        read_run_log(tmp_path / "nope.mcap")


# --------------------------------------------------------------------------------------------
# The command.


def test_cli_json(run_log, capsys):
    assert main(["review", str(run_log), "--json"]) == 0
    review = json.loads(capsys.readouterr().out)
    assert review["verdicts"]["tolerance"] == "FAIL" and review["file"]["complete"] is True


def test_cli_tables(run_log, capsys):
    assert main(["review", str(run_log)]) == 0
    out = capsys.readouterr().out
    for text in ("Path metrics", "Formation per planned cell", "Planned vs achieved per cell", "Upload", "Verdicts",
                 "Anomalies (6)"):
        assert text in out


@pytest.mark.slow
def test_cli_plots_write_non_empty_pngs(run_log, tmp_path, capsys):
    out_dir = tmp_path / "plots"
    assert main(["review", str(run_log), "--plot", str(out_dir), "--cell", "2"]) == 0
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ["cell_pattern.png", "formation_error.png", "pd_along_path.png", "separation.png", "trajectory.png"]
    for p in out_dir.iterdir():
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, p.name
    assert "wrote" in capsys.readouterr().out


def test_cli_bad_cell(run_log, tmp_path, capsys):
    plots = tmp_path / "plots"
    assert main(["review", str(run_log), "--plot", str(plots), "--cell", "99"]) == 2
    assert "cell 99 is not on the planned path" in capsys.readouterr().err
    assert not plots.exists()  # refused before any figure is written


def test_cli_truncated_exit_2_with_review(run_log, tmp_path, cli):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[: run_log.stat().st_size // 2])
    proc = cli("review", str(cut), "--json")
    assert proc.returncode == 2
    assert "is truncated or damaged" in proc.stderr
    review = json.loads(proc.stdout)
    assert review["file"]["complete"] is False and review["file"]["messages"] > 0


def test_cli_not_mcap(tmp_path, capsys):
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    assert main(["review", str(p)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_review_of_an_upload_only_log(tmp_path):
    """`mavstealth upload --log` and `sim serve --log` write logs without plan or sim."""
    from mavstealth.runlog.messages import UploadResult, mission_messages, upload_messages
    from mavstealth.runlog.writer import RunLog

    path = tmp_path / "upload.mcap"
    with RunLog(path, flush_interval_s=None) as log:
        log.write_run_metadata(command="upload", argv=["mavstealth", "upload", "d"])
        log.write_messages(mission_messages(fx.make_missions()[:2], log.now_ns()))
        sink = log.frame_sink()
        for i in range(10):
            sink(fx.frame(i, 0))
        frames = log.write_queued_frames()
        log.write_messages(upload_messages([UploadResult("uav-01", "udpout:127.0.0.1:22001", 1, 10, 0, 0.4, True, True)],
                                           target="udpout:127.0.0.1:{22001+i}", backend="pymavlink", seconds=0.4,
                                           frames=frames, time_ns=log.now_ns()))
    r = build_review(read_run_log(path))
    assert r["plan"] == {} and r["sim"] == {} and r["scenario"] == {}
    assert r["missions"]["vehicles"] == 2 and r["upload"]["summary"]["ok"] == 1
    assert r["verdicts"]["upload"] == "pass" and r["verdicts"]["tolerance"] == "unknown"
    assert r["anomalies"] == ["no plan in the log"]


@pytest.mark.parametrize("pd_stealth, pd_baseline, flagged", [
    (0.105, 0.000456, True),  # cell 38 of the shipped scenario: a default formation near a radar
    (0.02, 0.015, False),  # within PD_EXCESS_ABS
    (1e-4, 0.3, False),
])
def test_formation_more_visible_than_baseline(full, pd_stealth, pd_baseline, flagged):
    import copy

    c = copy.deepcopy(full)
    t, cell = c.messages[rs.PLAN_CELLS][1]
    cell.update(pd_stealth=pd_stealth, pd_baseline=pd_baseline)
    hit = [a for a in build_review(c)["anomalies"] if "more visible than the incoherent swarm" in a]
    assert bool(hit) == flagged
    if flagged:
        assert f"worst cell 1 (1, 1): Pd {pd_stealth:.3g} against {pd_baseline:.3g} baseline" in hit[0]


@pytest.mark.parametrize("x, text", [
    (-0.0, "0"),  # the Pd of a cell no radar sees
    (0.0, "0"),
    (0, "0"),
    (-1.5e-4, "-1.50e-04"),
    (-30.83, "-30.83"),
    (0.04603, "0.04603"),
    (None, "-"),
])
def test_fmt_prints_negative_zero_without_the_minus(x, text):
    from mavstealth.runlog.review import _fmt

    assert _fmt(x) == text


@pytest.mark.parametrize("pd, text", [(-0.0, "0.0000"), (0.0, "0.0000"), (-1e-9, "0.0000"), (0.04603, "0.0460")])
def test_plan_cell_table_pd_without_the_minus(pd, text):
    from mavstealth.cli.commands.plan import _pd

    assert _pd(pd) == text


@pytest.mark.parametrize("sim, text", [
    ({"vehicle_s": 300.4, "wall_s": 60.0}, "300 s of vehicle time, 60 s wall"),  # a flown log at x5
    ({"vehicle_s": 300.0, "wall_s": None}, "300 s of vehicle time"),
    ({"vehicle_s": None, "wall_s": 60.0}, "60 s wall"),
    ({}, "60 s flown"),  # the sim's own flight (its time is the vehicles')
])
def test_flown_span_names_its_clock(sim, text):
    from mavstealth.runlog.review import _flown_span

    assert _flown_span(sim, 60.0) == text
