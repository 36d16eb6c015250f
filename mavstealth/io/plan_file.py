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
    except UnicodeDecodeError as exc:
        raise PlanFileError(f"{target}: not a plan file (not UTF-8 text at byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{target}: not JSON: {exc}") from exc
    except RecursionError:
        raise PlanFileError(f"{target}: not a plan file: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise PlanFileError(f"{target}: not a plan file: the JSON is a {type(data).__name__}, not an object")
    cells = data.get("cells")
    if "cells" in data and not (isinstance(cells, list) and all(isinstance(c, dict) for c in cells)):
        raise PlanFileError(f"{target}: cells = {_short(cells)}: must be a list of cell objects")
    try:
        return plan_from_dict(data)
    except ValueError as exc:
        raise PlanFileError(f"{target}: {exc}") from exc
    except (TypeError, KeyError, IndexError, AttributeError, RecursionError, OverflowError) as exc:
        # a damaged file (flipped bits, a list where a table belongs): name the file, not a traceback
        what = f"missing field {exc}" if isinstance(exc, KeyError) else (str(exc) or type(exc).__name__)
        raise PlanFileError(f"{target}: not a valid plan: {what}") from None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def check_plan_cells(plan: Plan, scenario, source: str | Path) -> None:
    """Check that every cell of ``plan`` lies in ``scenario``'s grid, with finite numbers.

    ``plan_from_dict`` checks the plan on its own; only its scenario (``plan.scenario_toml``)
    knows the grid, so a damaged file's ``ix = -5`` is caught here, before missions are built.

    Raises
    ------
    PlanFileError
        Names ``source``, the cell, the field, its value and what is allowed.
    """
    import numpy as np

    reg = scenario.region
    nx = max(1, math.ceil(reg.width_km / reg.cell_size_km - 1e-9))
    ny = max(1, math.ceil(reg.height_km / reg.cell_size_km - 1e-9))
    for k, c in enumerate(plan.cells):
        for name, value, n in (("ix", c.ix, nx), ("iy", c.iy, ny)):
            if not (isinstance(value, (int, np.integer)) and 0 <= value < n):
                raise PlanFileError(f"{source}: cells[{k}].{name} = {value!r}: must be an integer in "
                                    f"[0, {n - 1}] (the scenario's grid is {nx} x {ny} cells)")
        center = np.asarray(c.center_m, dtype=float)
        if center.shape != (2,) or not np.isfinite(center).all():
            raise PlanFileError(f"{source}: cells[{k}].center_m = {c.center_m!r}: must be two finite numbers (m)")
        if not np.isfinite(c.offsets_m).all():
            raise PlanFileError(f"{source}: cells[{k}].offsets_m: must be finite numbers (m)")
