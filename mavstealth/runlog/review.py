"""Review of a run log: what was planned and flown, from ``run.mcap`` alone.

:func:`read_run_log` reads every message and metadata record with the official ``mcap``
library. When the summary is intact it reads every chunk and metadata record through the
summary's indexes, as ``mcap``'s seeking reader does, skipping one whose framing, CRC or
compression is bad (a damaged head or a hole in the middle costs only the records it hit);
when the summary or footer is missing (a killed run), it reads the file front to back with
``mcap``'s stream reader, chunk by chunk, skipping a bad chunk and stopping at the first record
it cannot frame (and it keeps the front-to-back read when that gets more than the index).
Whatever was read is reviewed; every problem is listed in ``problems`` (and among the anomalies).

:func:`build_review` turns the contents into a JSON-ready review: scenario summary, path
metrics in both modes, formation suppression per cell, tolerance and separation verdicts,
upload results per vehicle, MAVLink traffic, anomalies. :func:`render_review` prints it with
rich.
"""

from __future__ import annotations

import io
import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rich import box
from rich.table import Table

from mavstealth.runlog import schemas as rs
from mavstealth.model.errors import RunLogError
from mavstealth.model.check_result import PD_EXCESS_ABS, pd_exceeds

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RunLogContents:
    """Everything read from a run log.

    ``raw[topic]`` is a list of ``(log_time_ns, JSON bytes)`` in log-time order;
    ``messages[topic]`` the same decoded, filled when reading for every topic except the bulk
    per-UAV tracks (:data:`LAZY_PREFIXES`), which :meth:`topic` decodes on first use.
    ``schemas`` maps topics to schema names; ``metadata`` maps record names to their key/value
    dicts. ``complete`` is True when the summary was read and nothing was lost.
    """

    path: str
    size_bytes: int
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict, repr=False)
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    reader: str = "indexed"
    complete: bool = True
    problems: list[str] = field(default_factory=list)
    undecodable: int = 0

    def timed(self, name: str) -> list[tuple[int, Any]]:
        """``(log_time_ns, message)`` of one topic, in log-time order (decoded on first use)."""
        if name not in self.messages and name in self.raw:
            self.messages[name] = _decode(self, self.raw[name])
        return self.messages.get(name, [])

    def topic(self, name: str) -> list[Any]:
        """Messages of one topic, in log-time order."""
        return [m for _, m in self.timed(name)]

    def topics_with_prefix(self, prefix: str) -> dict[str, list[Any]]:
        return {t: self.topic(t) for t in sorted(self.raw) if t.startswith(prefix)}

    @property
    def message_count(self) -> int:
        return sum(len(v) for v in self.raw.values())


LAZY_PREFIXES = (rs.SIM_FIX_PREFIX,)  # topics decoded only when asked for (the review never reads them)


def _decode(contents: "RunLogContents", items: list[tuple[int, bytes]]) -> list[tuple[int, Any]]:
    out = []
    for t, data in items:
        try:
            out.append((t, json.loads(data)))
        except (UnicodeDecodeError, json.JSONDecodeError):
            contents.undecodable += 1
    return out


# --------------------------------------------------------------------------------------------
# Reading.


def read_run_log(path: str | Path) -> RunLogContents:
    """Read a run log; raises :class:`RunLogError` only when nothing at all can be read.

    With an intact summary, every chunk and metadata record is read through its index, and a
    damaged one is skipped (so a damaged head or a hole in the middle costs only what it hit);
    without one (a killed run), or when the front-to-back read gets more, the stream is used.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RunLogError(f"{path}: cannot read run log: {exc.strerror}") from exc
    if magic != MCAP_MAGIC:
        what = "empty" if size == 0 else "not an MCAP file (bad magic)"
        raise RunLogError(f"{path}: {what}; a run log starts with the MCAP magic bytes")

    contents = RunLogContents(path=str(path), size_bytes=size)
    try:
        _read_indexed(path, contents)
    except Exception as exc:  # no usable summary: start again, front to back
        reason = _describe(exc)
    else:
        if contents.complete:
            return _finish(contents)
        stream = RunLogContents(path=str(path), size_bytes=size, reader="stream", complete=False)
        _read_stream(path, stream)
        if (stream.message_count, len(stream.metadata)) <= (contents.message_count, len(contents.metadata)):
            return _finish(contents)
        stream.problems.insert(0, f"the summary's index missed records ({'; '.join(contents.problems)}); "
                                  f"read the file front to back instead")
        return _finish(stream)
    contents = RunLogContents(path=str(path), size_bytes=size, reader="stream", complete=False)
    contents.problems.append(f"indexed read failed ({reason}); read the file front to back instead")
    _read_stream(path, contents)
    return _finish(contents)


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if not isinstance(exc, McapError) else text


def _read_indexed(path: Path, contents: RunLogContents) -> None:
    """Every chunk and metadata record through the summary's indexes (as ``mcap``'s seeking
    reader reads them), skipping a damaged one with a problem noted (``complete`` False then).
    Raises when the summary itself cannot be used."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        try:
            summary = reader.get_summary()
        except Exception as exc:
            raise McapError(f"no valid footer at the end of the file ({type(exc).__name__})") from exc
        if summary is None:
            raise McapError("the file has a footer but no summary section")
        if not summary.chunk_indexes and summary.statistics and summary.statistics.message_count:
            raise McapError("the summary lists messages but no chunk index")
        for idx in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                chunk = _record_at(f, idx.chunk_start_offset, Opcode.CHUNK, idx.chunk_length, Chunk)
                records = breakup_chunk(chunk, validate_crc=True)
            except Exception as exc:
                contents.complete = False
                contents.problems.append(f"chunk at byte {idx.chunk_start_offset} is damaged ({_describe(exc)}): "
                                         f"its messages were skipped")
                continue
            for record in records:
                if isinstance(record, Message):
                    channel = summary.channels.get(record.channel_id)
                    if channel is None:
                        contents.undecodable += 1
                        continue
                    _add_message(contents, summary.schemas.get(channel.schema_id), channel, record)
        for idx in summary.metadata_indexes:
            try:
                record = _record_at(f, idx.offset, Opcode.METADATA, idx.length, Metadata)
            except Exception as exc:
                contents.complete = False
                contents.problems.append(f"metadata record {idx.name!r} at byte {idx.offset} is damaged "
                                         f"({_describe(exc)}): skipped")
                continue
            contents.metadata[record.name] = dict(record.metadata)
        expected = summary.statistics.message_count if summary.statistics is not None else None
        if contents.complete and expected is not None and expected != contents.message_count:
            contents.complete = False
            contents.problems.append(f"the summary counts {expected} messages, the chunks hold "
                                     f"{contents.message_count}: some are damaged")


def _record_at(f, offset: int, opcode: int, length: int, kind: type) -> Any:
    """The record of type ``kind`` at ``offset`` (its opcode and ``length``, framing included, as
    the summary's index gives them), read with ``mcap``'s record reader."""
    f.seek(offset)
    head = f.read(9)
    if len(head) < 9 or head[0] != opcode:
        raise McapError(f"no {kind.__name__} record there (opcode {head[:1].hex() or 'none'})")
    body_len = int.from_bytes(head[1:9], "little")
    if body_len != length - 9:
        raise McapError(f"{kind.__name__} record length {body_len}, the index says {length - 9}")
    body = f.read(body_len)
    if len(body) != body_len:
        raise McapError(f"{kind.__name__} record cut short")
    return kind.read(ReadDataStream(io.BytesIO(body)))


def _read_stream(path: Path, contents: RunLogContents) -> None:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    bad_chunks = 0
    footer = False
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, record_size_limit=1 << 30)
        records = reader.records
        while True:
            offset = f.tell()
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:
                where = "ends in the middle of a record" if _at_eof(f, contents.size_bytes) else "has a damaged record"
                contents.problems.append(
                    f"the file {where} near byte {offset} of {contents.size_bytes} "
                    f"({_describe(exc)}): the run did not finish writing it (killed or crashed?); "
                    f"everything before that point was read")
                break
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:
                    bad_chunks += 1
                    contents.problems.append(f"chunk near byte {offset} is damaged ({_describe(exc)}): its messages were skipped")
                    continue
                for r in inner:
                    _add_record(contents, r, schemas, channels)
            elif isinstance(record, Footer):
                footer = True
            else:
                _add_record(contents, record, schemas, channels)
    if footer and not bad_chunks and not any("ends in the middle" in p or "damaged" in p for p in contents.problems):
        contents.problems.append("the summary could not be used, but every record was read")
    if not footer:
        contents.problems.append("no footer: the MCAP summary is missing (the writer was not finished)")


def _at_eof(f, size: int) -> bool:
    try:
        return f.tell() >= size
    except (OSError, ValueError):
        return True


def _add_record(contents: RunLogContents, record: Any, schemas: dict[int, Schema], channels: dict[int, Channel]) -> None:
    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        channels[record.id] = record
    elif isinstance(record, Message):
        channel = channels.get(record.channel_id)
        if channel is None:
            contents.undecodable += 1
            return
        _add_message(contents, schemas.get(channel.schema_id), channel, record)
    elif isinstance(record, Metadata):
        contents.metadata[record.name] = dict(record.metadata)


def _add_message(contents: RunLogContents, schema: Schema | None, channel: Channel, message: Message) -> None:
    if channel.topic not in contents.schemas:
        contents.schemas[channel.topic] = schema.name if schema is not None else ""
    if channel.message_encoding != "json":
        contents.undecodable += 1
        return
    contents.raw.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))


def _finish(contents: RunLogContents) -> RunLogContents:
    for topic, items in contents.raw.items():
        items.sort(key=lambda tm: tm[0])
        if not topic.startswith(LAZY_PREFIXES):
            contents.messages[topic] = _decode(contents, items)
    if contents.undecodable:
        contents.problems.append(f"{contents.undecodable} message(s) could not be decoded as JSON")
    if rs.META_END not in contents.metadata:
        contents.complete = False
        contents.problems.append("no end record: the run was killed or crashed before the log was finished")
    return contents


# --------------------------------------------------------------------------------------------
# The review.


def build_review(c: RunLogContents, *, flown: tuple[Any, str] | None = None) -> dict[str, Any]:
    """A JSON-ready review of a run log (see the module docstring for its sections).

    ``flown``: ``(CheckReport, plan directory)`` of the log's recorded telemetry
    (:func:`sim.core.flown.check_flown`), reviewed in a ``flown`` section as the sim's flight is.
    """
    anomalies: list[str] = list(c.problems)
    run = dict(c.metadata.get(rs.META_RUN, {}))
    if "argv" in run:
        run["argv"] = _json_or(run["argv"], [])
    end = dict(c.metadata.get(rs.META_END, {}))
    if end.get("status") and end.get("status") != "ok":
        anomalies.append(f"the run ended with status {end['status']!r}" + (f": {end['error']}" if end.get("error") else ""))
    for line in c.topic(rs.LOG):
        if int(line.get("level", 0)) >= 4:
            first = str(line.get("message", "")).strip().splitlines()
            anomalies.append(f"logged error: {first[-1] if first else ''}")

    review: dict[str, Any] = {
        "file": {
            "path": c.path, "size_bytes": c.size_bytes, "reader": c.reader, "complete": c.complete,
            "messages": c.message_count, "problems": list(c.problems),
            "topics": {t: {"schema": c.schemas.get(t, ""), "messages": len(m)} for t, m in sorted(c.raw.items())},
        },
        "run": {**run, "end": end},
        "versions": dict(c.metadata.get(rs.META_VERSIONS, {})),
        "scenario": _scenario_section(c),
        "plan": _plan_section(c, anomalies),
        "formation": _formation_section(c, anomalies),
        "missions": _missions_section(c),
        "sim": _sim_section(c, anomalies),
        "upload": _upload_section(c, anomalies),
        "mavlink": _mavlink_section(c),
    }
    if flown is not None:
        review["flown"], flown_anomalies = flown_section(flown[0], plan_dir=flown[1])
        anomalies.extend(flown_anomalies)
    review["verdicts"] = _verdicts(review)
    review["anomalies"] = anomalies
    return review


def _json_or(text: str, default: Any) -> Any:
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return default


def _scenario_section(c: RunLogContents) -> dict[str, Any]:
    meta = c.metadata.get(rs.META_SCENARIO)
    if not meta:
        return {}
    parsed = _json_or(meta.get("parsed_json", ""), {}) or {}
    swarm = parsed.get("swarm", {}) or {}
    freq = swarm.get("freq_hz")
    wavelength = 299_792_458.0 / freq if freq else None
    out = {
        "name": meta.get("name") or parsed.get("name", ""),
        "path": meta.get("path", ""),
        "description": parsed.get("description", ""),
        "region_km": [parsed.get("region", {}).get("width_km"), parsed.get("region", {}).get("height_km")],
        "cell_size_km": parsed.get("region", {}).get("cell_size_km"),
        "start_km": [parsed.get("start", {}).get("x_km"), parsed.get("start", {}).get("y_km")],
        "goal_km": [parsed.get("goal", {}).get("x_km"), parsed.get("goal", {}).get("y_km")],
        "uav_count": swarm.get("uav_count"),
        "uav_rcs_m2": swarm.get("uav_rcs_m2"),
        "freq_hz": freq,
        "wavelength_m": wavelength,
        "tolerance_m": (swarm.get("tolerance_wavelengths", 0.1) * wavelength) if wavelength else None,
        "min_separation_m": swarm.get("min_separation_m"),
        "altitude_m": swarm.get("altitude_m"),
        "cruise_speed_m_s": swarm.get("cruise_speed_m_s"),
        "detection_model": (parsed.get("detection") or {}).get("model"),
        "radars": [{"name": r.get("name"), "x_km": r.get("x_km"), "y_km": r.get("y_km")} for r in parsed.get("radars", [])],
        "toml_chars": len(meta.get("toml", "")),
    }
    return out


def _plan_section(c: RunLogContents, anomalies: list[str]) -> dict[str, Any]:
    summaries = c.topic(rs.PLAN_SUMMARY)
    if not summaries:
        anomalies.append("no plan in the log")
        return {}
    s = summaries[-1]
    conv = (c.topic(rs.PLAN_CONVERGENCE) or [{}])[-1]
    gap = conv.get("gap_percent")
    if gap is not None and gap > 1.0 + 1e-9:
        anomalies.append(f"the ant colony is {gap:.2f} % above the Dijkstra optimum (target <= 1 %)")
    if gap is not None and gap < -1e-6:
        anomalies.append(f"the ant colony beats the Dijkstra optimum by {-gap:.3g} %: the two costs disagree")
    return {
        "mode": s.get("mode"),
        "uav_count": s.get("uav_count"),
        "cells": s.get("cells"),
        "tolerance_m": s.get("tolerance_m"),
        "required_tolerance_m": s.get("required_tolerance_m"),
        "metrics": s.get("metrics", {}),
        "figures": s.get("figures"),
        "metrics_table": metrics_table(s.get("metrics", {}),
                                       {p.get("mode"): p.get("metrics") or {} for p in s.get("paths", [])}),
        "paths": [{"mode": p.get("mode"), "length_km": p.get("length_km"), "cells": len(p.get("cells", []))}
                  for p in s.get("paths", [])],
        "convergence": {k: conv.get(k) for k in ("iterations", "aco_cost", "dijkstra_cost", "gap_percent")},
        "detection_maps": [m.get("mode") for m in c.topic(rs.PLAN_DETECTION_MAP)],
    }


def metrics_table(metrics: dict[str, Any], by_mode: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """Path metrics as ``{metric: {mode: value}}``.

    ``by_mode`` (each planned path's own metrics, as ``mavstealth run`` logs them) gives one
    column per mode from the numbers at the top of each; without it, ``metrics`` may hold
    ``{"stealth": {...}, "baseline": {...}}`` sections or flat keys ending in ``_stealth`` /
    ``_baseline``.
    """
    table: dict[str, dict[str, Any]] = defaultdict(dict)
    for mode, m in (by_mode or {}).items():
        for k, v in m.items():
            if _is_number(v):
                table[k][mode] = v
    if table:
        return dict(table)
    for mode, section in metrics.items():
        if isinstance(section, dict) and any(_is_number(v) for v in section.values()):
            for k, v in section.items():
                if _is_number(v) or isinstance(v, str):
                    table[k][mode] = v
    for k, v in metrics.items():
        if not _is_number(v):
            continue
        for mode in ("stealth", "baseline"):
            if k.endswith("_" + mode):
                table[k[: -len(mode) - 1]][mode] = v
                break
        else:
            table[k]["value"] = v
    return dict(table)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _formation_section(c: RunLogContents, anomalies: list[str]) -> list[dict[str, Any]]:
    rows = []
    insufficient = []
    for cell in c.topic(rs.PLAN_CELLS):
        row = {k: cell.get(k) for k in (
            "k", "ix", "iy", "suppression_db", "expected_suppression_db", "required_tolerance_m", "tolerance_m",
            "tolerance_sufficient", "pd_stealth", "pd_stealth_expected", "pd_baseline", "min_separation_m")}
        row["radars"] = len(cell.get("radars", []))
        row["uavs"] = len(cell.get("offsets_m", []))
        rows.append(row)
        if cell.get("radars") and not cell.get("tolerance_sufficient", True):
            insufficient.append(row)
    worse = [r for r in rows if (r.get("pd_stealth") or 0.0) > (r.get("pd_baseline") or 0.0) + PD_EXCESS_ABS]
    if worse:
        w = max(worse, key=lambda r: r["pd_stealth"] - r["pd_baseline"])
        anomalies.append(f"{len(worse)} planned cell(s) have a formation more visible than the incoherent swarm "
                         f"(worst cell {w['k']} ({w['ix']}, {w['iy']}): Pd {w['pd_stealth']:.3g} against "
                         f"{w['pd_baseline']:.3g} baseline)")
    if insufficient:
        worst = min(r["required_tolerance_m"] or math.inf for r in insufficient)
        tol = insufficient[0].get("tolerance_m")
        anomalies.append(
            f"{len(insufficient)} of {len(rows)} planned cells need a tighter tolerance than the configured "
            f"{_mm(tol)} to keep their suppression within 1 dB (tightest: {_mm(worst)}); under the configured "
            f"tolerance the expected suppression is what the 'expected' columns show")
    return rows


def _mm(x: Any) -> str:
    return "n/a" if x is None or not math.isfinite(float(x)) else f"{float(x) * 1e3:.1f} mm"


def _missions_section(c: RunLogContents) -> dict[str, Any]:
    missions = c.topics_with_prefix(rs.MISSIONS_PREFIX)
    per = {}
    for topic, msgs in missions.items():
        m = msgs[-1]
        per[m.get("vehicle", topic[len(rs.MISSIONS_PREFIX):])] = {
            "sysid": m.get("sysid"), "autopilot": m.get("autopilot"), "items": len(m.get("items", [])),
            "segments": len(m.get("segments", [])),
        }
    counts = [v["items"] for v in per.values()]
    return {"vehicles": len(per), "items_min": min(counts) if counts else None,
            "items_max": max(counts) if counts else None, "per_vehicle": per}


def _sim_section(c: RunLogContents, anomalies: list[str]) -> dict[str, Any]:
    summary = (c.topic(rs.SIM_SUMMARY) or [None])[-1]
    cells = c.topic(rs.SIM_CELLS)
    violations = c.topic(rs.SIM_VIOLATIONS)
    errors = c.topic(rs.SIM_FORMATION_ERROR)
    seps = c.topic(rs.SIM_SEPARATION)
    if summary is None and not (cells or errors or seps):
        return {}
    out: dict[str, Any] = {"summary": summary, "samples": len(errors), "violations_logged": len(violations),
                           "first_violations": [v.get("text", "") for v in violations[:10]]}
    if errors:
        out["max_error_m_logged"] = max(e.get("max_m", 0.0) for e in errors)
        per_uav = [0.0] * max(len(e.get("error_m", [])) for e in errors)
        for e in errors:
            for u, v in enumerate(e.get("error_m", [])):
                per_uav[u] = max(per_uav[u], v or 0.0)
        out["max_error_m_per_uav"] = per_uav
    if seps:
        worst = min(seps, key=lambda s: s.get("min_m", math.inf))
        out["min_separation_logged"] = {"min_m": worst.get("min_m"), "pair": worst.get("pair"), "t_s": worst.get("t_s")}
    out["cells"] = [{k: cell.get(k) for k in (
        "k", "ix", "iy", "pd_planned", "pd_planned_expected", "pd_achieved", "pd_baseline", "max_error_m",
        "rms_error_m", "tolerance_m", "tolerance_ok", "min_separation_m")} for cell in cells]
    exceeded = [cell for cell in cells
                if cell.get("pd_achieved") is not None and cell.get("pd_planned") is not None
                and pd_exceeds(cell["pd_achieved"], cell["pd_planned"])]
    if exceeded:
        worst = max(exceeded, key=lambda x: x["pd_achieved"] - x["pd_planned"])
        anomalies.append(
            f"achieved Pd exceeds the plan in {len(exceeded)} cell(s); worst cell {worst['k']} "
            f"({worst['ix']}, {worst['iy']}): planned {worst['pd_planned']:.3g}, achieved {worst['pd_achieved']:.3g}")
    if summary is not None:
        if not summary.get("tolerance_ok", True):
            anomalies.append(f"formation tolerance violated: max error {_mm(summary.get('max_error_m'))} against "
                             f"{_mm(summary.get('tolerance_m'))}")
        if not summary.get("separation_ok", True):
            anomalies.append(f"separation violated: {summary.get('min_separation_m', float('nan')):.3f} m against "
                             f"{summary.get('required_separation_m', float('nan')):.3f} m required")
    elif cells or errors:
        anomalies.append("the sim was logged but has no summary (the run stopped during the sim?)")
    return out


def flown_section(report: Any, *, plan_dir: str) -> tuple[dict[str, Any], list[str]]:
    """The review's ``flown`` section and its anomalies: a flown log's check
    (:func:`sim.core.flown.check_flown` on the recorded positions) reported exactly as the sim
    section reports the sim's flight, from the same messages (:func:`messages.check_messages`)."""
    from mavstealth.runlog.messages import check_messages, dumps

    c = RunLogContents(path="", size_bytes=0)
    for m in check_messages(report, epoch_ns=0, time_ns=0):
        c.raw.setdefault(m.topic, []).append((m.log_time_ns, m.data if isinstance(m.data, bytes) else dumps(m.data)))
    for topic, items in c.raw.items():
        c.messages[topic] = _decode(c, items)
    anomalies: list[str] = []
    out = _sim_section(c, anomalies)
    stats = report.stats or {}
    out.update(source=str(stats.get("flown_source", "")), plan_dir=plan_dir, vehicles=list(stats.get("vehicles", [])),
               subset=bool(stats.get("subset")), completed=bool(report.completed), samples=int(stats.get("samples", 0)),
               sample_hz=float(report.rate_hz), vehicle_s=stats.get("vehicle_s"), wall_s=stats.get("wall_s"))
    fl = stats.get("flown") or {}
    if fl:
        # the per-cell verdicts below say it, on the axis they were taken on (the summary's
        # "violated" is the common clock's, which is not a clock the vehicles share in every log)
        if fl.get("verdict_axis") == "aligned":
            tol = fl.get("tolerance") or {}
            anomalies[:] = [a for a in anomalies if not a.startswith("formation tolerance violated")]
            if tol.get("verdict") == "fail":
                anomalies.insert(0, f"formation tolerance violated (per-vehicle aligned): {tol.get('reason')}")
        out["clock"] = fl.get("clock")
        out["aligned_by"] = fl.get("aligned")
        out["time_shift_s"] = fl.get("time_shift_s", {})
        out["modes"] = fl.get("modes", {})
        out["verdicts"] = {"tolerance": fl.get("tolerance"), "separation": fl.get("separation")}
        out["verdict_axis"] = fl.get("verdict_axis", "common")
        by_cell = {c.cell: c for c in report.cells}
        rows = []
        for row in fl.get("cells", []):
            c = by_cell.get(row["cell"])
            rows.append({**row, "min_separation_m": None if c is None or not math.isfinite(c.min_separation_m)
                         else c.min_separation_m,
                         "pd_planned": None if c is None else c.pd_planned,
                         "pd_achieved": None if c is None or math.isnan(c.pd_achieved_max) else c.pd_achieved_max,
                         "t_open_s": None if c is None else c.t_open_s, "t_close_s": None if c is None else c.t_close_s})
        out["held"] = rows
        for row in rows:
            if row["verdict"] == "fail":
                anomalies.append(f"cell {row['cell']}: {row['reason']}")
    if not report.completed:
        anomalies.append("the flown log ends before every vehicle left its last held segment (a partial flight)")
    if out["subset"]:
        anomalies.append(f"only {', '.join(out['vehicles'])} in the flown log: formation error, separation and Pd "
                         "among these vehicles alone")
    return out, [f"flown: {a}" for a in anomalies]


def _upload_section(c: RunLogContents, anomalies: list[str]) -> dict[str, Any]:
    results = c.topic(rs.UPLOAD_RESULTS)
    summary = (c.topic(rs.UPLOAD_SUMMARY) or [None])[-1]
    if not results and summary is None:
        return {}
    for r in results:
        if not r.get("ok"):
            anomalies.append(f"upload to {r.get('vehicle')} ({r.get('endpoint')}) failed: {r.get('error') or 'not verified'}")
    return {"summary": summary, "vehicles": results}


def _mavlink_section(c: RunLogContents) -> dict[str, Any]:
    out = {}
    for topic, frames in c.topics_with_prefix(rs.MAVLINK_PREFIX).items():
        directions = Counter(f.get("direction") for f in frames)
        names = Counter(f.get("msg_name") for f in frames)
        label = frames[0].get("vehicle") if frames else None
        out[label or topic[len(rs.MAVLINK_PREFIX):]] = {
            "sent": directions.get("sent", 0), "received": directions.get("received", 0),
            "messages": dict(names.most_common()),
        }
    return out


def _verdicts(review: dict[str, Any]) -> dict[str, str]:
    sim = (review.get("sim") or {}).get("summary") or {}
    formation = review.get("formation") or []
    upload = review.get("upload") or {}

    def verdict(value: Any) -> str:
        return "unknown" if value is None else ("pass" if value else "FAIL")

    planned = [r for r in formation if r.get("radars")]
    results = upload.get("vehicles") or []
    flown = (review.get("flown") or {}).get("summary")
    measured = (review.get("flown") or {}).get("verdicts") or {}

    def flown_verdict(key: str, ok_key: str) -> str:
        v = measured.get(key)
        if v is None:  # a check without per-cell verdicts (an older report)
            return verdict(flown.get(ok_key))
        return {"pass": "pass", "fail": "FAIL"}.get(v["verdict"], "unknown")

    return {
        "tolerance": verdict(sim.get("tolerance_ok")),
        "separation": verdict(sim.get("separation_ok")),
        **({"flown_tolerance": flown_verdict("tolerance", "tolerance_ok"),
            "flown_separation": flown_verdict("separation", "separation_ok")} if flown else {}),
        "planned_tolerance": "unknown" if not planned else (
            "sufficient" if all(r.get("tolerance_sufficient") for r in planned)
            else f"too loose in {sum(not r.get('tolerance_sufficient') for r in planned)} of {len(planned)} threatened cells"),
        "upload": "not run" if not results else verdict(all(r.get("ok") for r in results)),
        "log": "complete" if review["file"]["complete"] else "INCOMPLETE",
    }


# --------------------------------------------------------------------------------------------
# Printing.


def render_review(review: dict[str, Any], console: Any, *, max_cells: int = 40) -> None:
    """Print a review with rich tables (borderless, so the per-cell tables fit 80 columns), one
    section after the other; ``max_cells`` rows at most per per-cell table."""
    for section in (_render_file, _render_scenario, _render_plan, _render_formation, _render_missions,
                    _render_sim, _render_flown, _render_upload, _render_mavlink, _render_verdicts):
        section(review, console, max_cells)


def _table(title: str) -> Table:
    return Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 0), pad_edge=False)


def _render_file(review: dict[str, Any], console: Any, max_cells: int) -> None:
    f = review["file"]
    run = review.get("run", {})
    end = run.get("end", {})
    console.print(f"[bold]Run log[/bold] {f['path']} ({f['size_bytes'] / 1e6:.2f} MB, {f['messages']} messages, "
                  f"{len(f['topics'])} topics, {f['reader']} read, {'complete' if f['complete'] else 'INCOMPLETE'})")
    if run:
        console.print(f"  {run.get('command_line', '')}")
        console.print(f"  mavstealth {run.get('version', '?')}, seed {run.get('seed') or '-'}, started "
                      f"{run.get('start_time_utc', '?')}, status [bold]{end.get('status', 'unknown (no end record)')}"
                      f"[/bold]" + (f", {end.get('duration_s')} s" if end.get("duration_s") else ""))


def _render_scenario(review: dict[str, Any], console: Any, max_cells: int) -> None:
    sc = review.get("scenario") or {}
    if sc:
        console.print(f"[bold]Scenario[/bold] {sc.get('name')}: {sc.get('uav_count')} UAVs at "
                      f"{(sc.get('freq_hz') or 0) / 1e9:g} GHz, {len(sc.get('radars', []))} radars, region "
                      f"{sc['region_km'][0]:g} x {sc['region_km'][1]:g} km in {sc.get('cell_size_km'):g} km cells, "
                      f"tolerance {_mm(sc.get('tolerance_m'))} (lambda = {(sc.get('wavelength_m') or 0) * 1e3:.0f} mm), "
                      f"min separation {sc.get('min_separation_m')} m, model {sc.get('detection_model')}")


def _render_plan(review: dict[str, Any], console: Any, max_cells: int) -> None:
    plan = review.get("plan") or {}
    if not plan:
        return
    table = _table(f"Path metrics (planned in {plan.get('mode')} mode)")
    table.add_column("metric")
    modes = sorted({m for row in plan["metrics_table"].values() for m in row})
    for m in modes:
        table.add_column(m, justify="right")
    for metric, row in plan["metrics_table"].items():
        table.add_row(metric, *[_fmt(row.get(m)) for m in modes])
    if modes:
        console.print(table)
    if plan.get("figures"):  # the named figures, as `plan`, `run` and `check` print them
        from mavstealth.model.figures import NamedFigures, figures_text

        try:
            console.print(figures_text(NamedFigures.from_dict(plan["figures"])))
        except (KeyError, TypeError):
            console.print("  named figures: not readable in this log (another version's record)")
    for p in plan.get("paths", []):
        console.print(f"  {p['mode']} path: {p['cells']} cells, {_fmt(p['length_km'])} km through the cell centres")
    conv = plan.get("convergence", {})
    console.print(f"  ant colony: {conv.get('iterations')} iterations, cost {_fmt(conv.get('aco_cost'))}, "
                  f"Dijkstra {_fmt(conv.get('dijkstra_cost'))}, gap {_fmt(conv.get('gap_percent'))} %")


def _render_formation(review: dict[str, Any], console: Any, max_cells: int) -> None:
    formation = review.get("formation") or []
    if not formation:
        return
    table = _table("Formation per planned cell")
    for col in ("k", "cell", "radars", "planned dB", "expected dB", "needs", "Pd stealth", "Pd expected",
                "Pd baseline"):
        table.add_column(col, justify="right")
    shown = _pick_rows(formation, max_cells)
    for r in shown:
        needs = _mm(r.get("required_tolerance_m"))
        if r.get("radars") and not r.get("tolerance_sufficient"):
            needs = f"[red]{needs}[/red]"
        table.add_row(str(r["k"]), f"{r['ix']},{r['iy']}", str(r["radars"]), _fmt(r.get("suppression_db")),
                      _fmt(r.get("expected_suppression_db")), needs, _fmt(r.get("pd_stealth")),
                      _fmt(r.get("pd_stealth_expected")), _fmt(r.get("pd_baseline")))
    if len(shown) < len(formation):
        table.caption = f"{len(shown)} of {len(formation)} cells shown (the threatened ones first); --json has all"
    console.print(table)


def _render_missions(review: dict[str, Any], console: Any, max_cells: int) -> None:
    missions = review.get("missions") or {}
    if missions.get("vehicles"):
        console.print(f"[bold]Missions[/bold] {missions['vehicles']} vehicles, {missions['items_min']}-"
                      f"{missions['items_max']} items each")


def _render_flown(review: dict[str, Any], console: Any, max_cells: int) -> None:
    flown = review.get("flown") or {}
    if flown:
        console.print(f"[bold]Flown[/bold] recorded telemetry of {', '.join(flown.get('vehicles', []))} checked "
                      f"against {flown.get('plan_dir')} (positions resampled at {flown.get('sample_hz', 0):g} Hz; "
                      f"completed: {flown.get('completed')})")
        _render_sim(review, console, max_cells, key="flown", label="Flown")
        _render_held(flown, console, max_cells)


def _render_sim(review: dict[str, Any], console: Any, max_cells: int, *, key: str = "sim", label: str = "Sim") -> None:
    sim = review.get(key) or {}
    if not sim:
        return
    s = sim.get("summary") or {}
    console.print(f"[bold]{label}[/bold] {_flown_span(sim, s.get('duration_s', 0))}; max formation error "
                  f"{_mm(s.get('max_error_m'))} (tolerance {_mm(s.get('tolerance_m'))}); min separation "
                  f"{_fmt(s.get('min_separation_m'))} m (required {_fmt(s.get('required_separation_m'))} m); "
                  f"{s.get('violations', sim.get('violations_logged', 0))} violations; max Pd planned "
                  f"{_fmt(s.get('pd_planned_max'))}, achieved {_fmt(s.get('pd_achieved_max'))}")
    for text in sim.get("first_violations", [])[:5]:
        console.print(f"  [yellow]{text}[/yellow]")
    if sim.get("cells"):
        table = _table("Planned vs achieved per cell" + ("" if key == "sim" else f" ({label.lower()})"))
        for col in ("k", "cell", "Pd planned", "Pd expected", "Pd achieved", "Pd baseline", "max err", "tol ok"):
            table.add_column(col, justify="right")
        for r in _pick_rows(sim["cells"], max_cells, key="pd_achieved"):
            table.add_row(str(r["k"]), f"{r['ix']},{r['iy']}", _fmt(r.get("pd_planned")),
                          _fmt(r.get("pd_planned_expected")), _fmt(r.get("pd_achieved")), _fmt(r.get("pd_baseline")),
                          _mm(r.get("max_error_m")),
                          "-" if r.get("max_error_m") is None else "yes" if r.get("tolerance_ok") else "[red]NO[/red]")
        console.print(table)


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _render_held(flown: dict[str, Any], console: Any, max_cells: int) -> None:
    """Per cell of a flown log: the window's source, the formation error on the common clock and
    per-vehicle aligned side by side (worst pair), the min separation, Pd, the verdict and why."""
    rows = flown.get("held") or []
    if not rows:
        return
    shifts = ", ".join(f"{k} {v * 1e3:+.1f} ms" for k, v in (flown.get("time_shift_s") or {}).items())
    console.print(f"[bold]Held windows[/bold] formation error on [bold]common[/bold] = {flown.get('clock')}; "
                  f"[bold]aligned[/bold] = {flown.get('aligned_by')} ({shifts}). The verdicts use the "
                  + ("common clock." if flown.get("verdict_axis", "common") == "common" else
                     "aligned figure: the vehicles share no clock in this log."))
    for name, spans in (flown.get("modes") or {}).items():
        guided = [s for s in spans if s["mode"] == "GUIDED"]
        if guided:
            console.print(f"  {name}: {len(guided)} GUIDED span(s) (the time-keeping's held segments), "
                          f"{sum(s['t_end_s'] - s['t_start_s'] for s in guided):.0f} s")
    shown = [r for r in rows if r.get("common") or r["verdict"] != "unknown" or r.get("window_source")]
    hidden = [r["cell"] for r in rows if r not in shown]
    table = _table("Flown held windows per cell: formation error on the common clock | aligned")
    for col in ("k", "window from", "verdict", "max", "within", "max al.", "within al.", "worst pair p95 al.",
                "min sep m", "Pd plan", "Pd flown"):
        table.add_column(col, justify="left" if col in ("window from", "verdict") else "right")
    for r in shown[:max_cells]:
        c, a = r.get("common") or {}, r.get("aligned") or {}
        ap = (a.get("pairs") or [{}])[0]
        colour = {"pass": "green", "fail": "red"}.get(r["verdict"])
        verdict = r["verdict"]
        table.add_row(str(r["cell"]), "+".join(r.get("window_source") or []) or "-",
                      f"[{colour}]{verdict}[/{colour}]" if colour else verdict,
                      _mm(c.get("max_m")), _pct(c.get("within")), _mm(a.get("max_m")), _pct(a.get("within")),
                      "-" if not ap else f"{_mm(ap['p95_m'])} ({ap['pair'][0]}-{ap['pair'][1]})",
                      _fmt(r.get("min_separation_m")), _fmt(r.get("pd_planned")), _fmt(r.get("pd_achieved")))
    console.print(table)
    for r in shown[:max_cells]:
        console.print(f"  cell {r['cell']}: {r['verdict']}, {r.get('reason', '')}")
    if hidden:
        console.print(f"  cells {_ranges(hidden)}: unknown, not flown within the log")
    for key, v in (flown.get("verdicts") or {}).items():
        if v:
            console.print(f"  flown {key}: {_color(v['verdict'] if v['verdict'] != 'fail' else 'FAIL')} ({v['reason']})")


def _ranges(ks: list[int]) -> str:
    out, start = [], None
    for i, k in enumerate(ks):
        if start is None:
            start = k
        if i + 1 == len(ks) or ks[i + 1] != k + 1:
            out.append(str(start) if start == k else f"{start}-{k}")
            start = None
    return ", ".join(out)


def _flown_span(sim: dict[str, Any], duration_s: float) -> str:
    """How long was flown: a flown log's span in the vehicles' own time and in wall time when the
    log tells them (``300 s of vehicle time, 60 s wall`` at a x5 speedup), else ``N s flown``."""
    parts = []
    if sim.get("vehicle_s") is not None:
        parts.append(f"{sim['vehicle_s']:.0f} s of vehicle time")
    if sim.get("wall_s") is not None:
        parts.append(f"{sim['wall_s']:.0f} s wall")
    return ", ".join(parts) or f"{duration_s:.0f} s flown"


def _render_upload(review: dict[str, Any], console: Any, max_cells: int) -> None:
    upload = review.get("upload") or {}
    if not upload.get("vehicles"):
        return
    table = _table("Upload")
    for col in ("vehicle", "endpoint", "sysid", "items", "retries", "s", "verified", "error"):
        table.add_column(col)
    for r in upload["vehicles"]:
        table.add_row(r["vehicle"], r["endpoint"], str(r["sysid"]), str(r["items"]), str(r["retries"]),
                      f"{r['seconds']:.2f}", "yes" if r["verified"] else "[red]no[/red]", r.get("error", ""))
    console.print(table)


def _render_mavlink(review: dict[str, Any], console: Any, max_cells: int) -> None:
    mav = review.get("mavlink") or {}
    if mav:
        sent = sum(v["sent"] for v in mav.values())
        recv = sum(v["received"] for v in mav.values())
        links = [k for k in mav if ":" in k]  # frames labelled by connection (e.g. the GCS heartbeat)
        console.print(f"[bold]MAVLink[/bold] {sent} frames sent, {recv} received; {len(mav) - len(links)} vehicles"
                      + (f", {len(links)} link-level labels" if links else ""))


def _render_verdicts(review: dict[str, Any], console: Any, max_cells: int) -> None:
    v = review.get("verdicts", {})
    console.print("[bold]Verdicts[/bold] " + ", ".join(f"{k}: {_color(val)}" for k, val in v.items()))
    anomalies = review.get("anomalies", [])
    if anomalies:
        console.print(f"[bold]Anomalies[/bold] ({len(anomalies)})")
        for a in anomalies:
            console.print(f"  [yellow]- {a}[/yellow]")
    else:
        console.print("[bold]Anomalies[/bold] none")


def _pick_rows(rows: list[dict[str, Any]], limit: int, key: str = "pd_stealth") -> list[dict[str, Any]]:
    if len(rows) <= limit:
        return rows
    ranked = sorted(rows, key=lambda r: -(r.get(key) or 0.0))[:limit]
    return sorted(ranked, key=lambda r: r["k"])


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        if x == 0:
            return "0"  # also -0.0 (e.g. the Pd of a cell no radar sees)
        if (abs(x) < 1e-3 or abs(x) >= 1e6):
            return f"{x:.2e}"
        return f"{x:.4g}"
    return str(x)


def _color(v: str) -> str:
    if v in ("pass", "sufficient", "complete"):
        return f"[green]{v}[/green]"
    if v in ("unknown", "not run"):
        return v
    return f"[red]{v}[/red]"


def review_file(path: str | Path) -> tuple[RunLogContents, dict[str, Any]]:
    """Read and review a run log in one call."""
    contents = read_run_log(path)
    return contents, build_review(contents)


def iter_messages(contents: RunLogContents, topics: Iterable[str]) -> Iterable[tuple[str, int, Any]]:
    """``(topic, log_time_ns, message)`` of several topics, merged in log-time order."""
    merged = [(t, topic, m) for topic in topics for t, m in contents.timed(topic)]
    merged.sort(key=lambda x: x[0])
    for t, topic, m in merged:
        yield topic, t, m


__all__ = ["RunLogContents", "build_review", "flown_section", "metrics_table", "read_run_log", "render_review",
           "review_file"]
