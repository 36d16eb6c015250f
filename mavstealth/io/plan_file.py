"""Reading and writing ``plan.json`` (the format is :func:`mavstealth.model.plan.plan_to_dict`, versioned).

Writes are atomic (temporary file + rename): a failed run never leaves half a plan. Strict JSON:
non-finite numbers are written as ``null`` (the plan format uses ``null`` for an infinite
required tolerance).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mavstealth.io.atomic import atomic_write_text
from mavstealth.model.errors import PlanFileError
from mavstealth.model.plan import Plan, plan_from_dict, plan_to_dict

PLAN_FILE_NAME = "plan.json"
BASELINE_PLAN_FILE_NAME = "plan-baseline.json"


def _plan_path(path: str | Path, name: str = PLAN_FILE_NAME) -> Path:
    path = Path(path)
    return path / name if path.is_dir() else path


def _strict(value: Any) -> Any:
    """The same data with nan/inf floats replaced by None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return _strict(value.item())  # numpy scalars
    return value


def plan_text(plan: Plan) -> str:
    """The JSON text of a plan (one cell per line block, strict JSON)."""
    return json.dumps(_strict(plan_to_dict(plan)), indent=1, allow_nan=False) + "\n"


def write_plan(path: str | Path, plan: Plan) -> Path:
    """Write ``plan`` atomically to ``path`` (a file, or a directory: ``DIR/plan.json``)."""
    target = _plan_path(path)
    atomic_write_text(target, plan_text(plan))
    return target


def read_plan(path: str | Path) -> Plan:
    """Read a plan file (or ``DIR/plan.json``); :class:`PlanFileError` names the file and the fault."""
    target = _plan_path(path)
    try:
        text = target.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlanFileError(f"{target}: cannot read: {exc.strerror}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{target}: not JSON: {exc}") from exc
    try:
        return plan_from_dict(data)
    except ValueError as exc:
        raise PlanFileError(f"{target}: {exc}") from exc
