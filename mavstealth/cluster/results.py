"""A study's files in ``DIR``: per-task results, the tidy table and the manifest.

* ``DIR/tasks/<task id>.json``: one task's :class:`~mavstealth.planning.study.TaskResult`
  (its rows, or its error), written atomically as soon as it arrives: a study restarted with
  the same arguments reads them back instead of running the tasks again (:class:`TaskStore`);
* ``DIR/study.parquet`` and ``DIR/study.csv``: one row per (point, layout, mode), every figure
  (:func:`write_table`; pyarrow);
* ``DIR/manifest.json``: scenario, sweep, seeds, versions, every task's status
  (:func:`manifest`).
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import io
import json
import math
import platform
from pathlib import Path
from typing import Any, Sequence

from mavstealth.io.atomic import atomic_write_bytes, atomic_write_text
from mavstealth.model.errors import MavstealthError
from mavstealth.planning.study import Study, TaskResult

MANIFEST_FORMAT = "mavstealth-study"
MANIFEST_VERSION = 1
TABLE_NAMES = ("study.parquet", "study.csv")


def _clean(value: Any) -> Any:
    """JSON without NaN: non-finite floats as None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _restore(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (math.nan if v is None else v) for k, v in row.items()}


class TaskStore:
    """``DIR/tasks/<task id>.json``, one per finished task (ok or failed)."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory) / "tasks"

    def path(self, task_id: str) -> Path:
        return self.directory / f"{task_id}.json"

    def load(self, task_id: str) -> TaskResult | None:
        """The stored result, or None (missing, unreadable or another task's)."""
        try:
            d = json.loads(self.path(task_id).read_text(encoding="utf-8"))
            result = TaskResult.from_dict(d)
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if result.task_id != task_id:
            return None
        return TaskResult(result.task_id, tuple(_restore(r) for r in result.rows), result.error, result.seconds,
                          result.worker)

    def save(self, result: TaskResult) -> None:
        atomic_write_text(self.path(result.task_id),
                          json.dumps(_clean(result.to_dict()), allow_nan=False, indent=None) + "\n")


def arrow_table(rows: Sequence[dict[str, Any]]):
    """The rows as a ``pyarrow.Table`` (columns in the first row's order)."""
    import pyarrow as pa

    if not rows:
        return pa.table({})
    names = list(rows[0])
    return pa.table({n: [r.get(n) for r in rows] for n in names})


def write_table(rows: Sequence[dict[str, Any]], out: str | Path) -> list[Path]:
    """``study.parquet`` and ``study.csv`` in ``out`` (atomic); returns their paths."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    table = arrow_table(rows)
    out = Path(out)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    atomic_write_bytes(out / TABLE_NAMES[0], buf.getvalue())
    buf = io.BytesIO()
    pacsv.write_csv(table, buf)
    atomic_write_bytes(out / TABLE_NAMES[1], buf.getvalue())
    return [out / n for n in TABLE_NAMES]


def read_table(out: str | Path) -> list[dict[str, Any]]:
    """The rows of ``out/study.parquet``."""
    import pyarrow.parquet as pq

    path = Path(out) / TABLE_NAMES[0]
    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise MavstealthError(f"{path}: cannot read the study table ({exc})") from None
    return [_restore(r) for r in table.to_pylist()]


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("mavstealth", "numpy", "scipy", "dask", "distributed", "pyarrow"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = ""
    return out


def manifest(study: Study, *, scenario_path: str, engine: dict[str, Any], random_layouts: int,
             scenario_layout: bool) -> dict[str, Any]:
    """The JSON manifest of a finished (or interrupted) study."""
    sc = study.tasks[0].scenario if study.tasks else None
    text = sc.source_text if sc is not None else ""
    return _clean({
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "scenario": {"path": scenario_path, "name": sc.name if sc else "", "sha256": hashlib.sha256(text.encode()).hexdigest(),
                     "toml": text},
        "sweep": study.sweep.to_dict(),
        "power": study.power.value,
        "layouts": {"random": random_layouts, "seed": study.seed, "scenario_layout": scenario_layout},
        "seeds": {"layouts": study.seed,
                  "colony": study.tasks[0].colony_seed if study.tasks and study.tasks[0].colony_seed is not None
                  else (sc.planner.seed if sc else None),
                  "formation": sc.formation.seed if sc else None},
        "engine": engine,
        "versions": versions(),
        "seconds": study.seconds,
        "tasks": [{"task": t.task_id, "point": t.point_index, "point_label": t.point.label, "layout": t.layout,
                   "status": "ok" if r.ok else "failed", "error": r.error, "seconds": r.seconds, "worker": r.worker}
                  for t, r in zip(study.tasks, study.results)],
        "done": sum(r.ok for r in study.results),
        "failed": sum(not r.ok for r in study.results),
        "table": list(TABLE_NAMES),
    })
