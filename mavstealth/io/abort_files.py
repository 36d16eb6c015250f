"""``missions/abort.json``: the abort plan (:mod:`mavstealth.model.abort_plan`) as a file.

Written in the same atomic directory as the missions (``mission_files.write_mission_dir``), so
a plan directory never holds missions and an abort plan of two different runs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mavstealth.model.abort_plan import AbortPlan, EscapeWindow
from mavstealth.model.errors import MissionFileError

ABORT_FILE_NAME = "abort.json"
ABORT_FORMAT = "mavstealth-abort-plan"
ABORT_FORMAT_VERSION = 1
_SCALARS = ("min_separation_m", "layer_spacing_m", "band_top_m", "home_alt_m", "brake_accel_m_s2", "climb_speed_m_s",
            "lateral_speed_m_s", "transit_speed_m_s", "descent_speed_m_s", "descent_gap_s")


def abort_plan_to_dict(plan: AbortPlan) -> dict[str, Any]:
    return {
        "format": ABORT_FORMAT,
        "version": ABORT_FORMAT_VERSION,
        "procedure": {
            "swarm": "formation brake (relative velocities stopped first, the common one decelerated alike); one synchronized climb to layers_m by altitude rank (lowest to lowest); level to "
                     "over the own pad; descend, lowest layer first, descent_gap_s apart",
            "single": "keep the formation's velocity, move lateral_m (formation frame), climb to layers_m[uav]; then "
                      "BRAKE, level to over the own pad, descend",
        },
        **{k: getattr(plan, k) for k in _SCALARS},
        "layers_m": list(plan.layers_m),
        "uavs": [{"uav": i, "name": f"uav-{i + 1:02d}", "sysid": plan.sysids[i],
                  "pad_lat_deg": float(plan.pads_deg[i, 0]), "pad_lon_deg": float(plan.pads_deg[i, 1]),
                  "layer_m": plan.layers_m[i], "bound_s": plan.bound_s[i] if plan.bound_s else None}
                 for i in range(plan.uav_count)],
        "windows": [{"label": w.label, "kind": w.kind, "t0_s": w.t0_s, "t1_s": w.t1_s,
                     "lateral_m": np.round(w.lateral_m, 6).tolist(), "clearance_m": np.round(w.clearance_m, 6).tolist(),
                     "blocked": [int(i) for i in np.flatnonzero(w.blocked)]}
                    for w in plan.windows],
    }


def abort_plan_json_text(plan: AbortPlan) -> str:
    return json.dumps(abort_plan_to_dict(plan), indent=1, allow_nan=False) + "\n"


def _field(d: dict, key: str, path: str):
    if key not in d:
        raise MissionFileError(f"{path}: field {key!r} missing")
    return d[key]


def _num(d: dict, key: str, path: str) -> float:
    v = _field(d, key, path)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MissionFileError(f"{path}: {key} = {v!r}: must be a finite number")
    return float(v)


def abort_plan_from_dict(d: Any, path: str = "<abort plan>") -> AbortPlan:
    """Parse and validate; every error names the file and the field."""
    if not isinstance(d, dict):
        raise MissionFileError(f"{path}: must be a JSON object")
    if d.get("format") != ABORT_FORMAT or d.get("version") != ABORT_FORMAT_VERSION:
        raise MissionFileError(f"{path}: format/version {d.get('format')!r}/{d.get('version')!r}: expected "
                               f"{ABORT_FORMAT!r}/{ABORT_FORMAT_VERSION}")
    scalars = {k: _num(d, k, path) for k in _SCALARS}
    layers = _field(d, "layers_m", path)
    uavs = _field(d, "uavs", path)
    wins = _field(d, "windows", path)
    if not isinstance(layers, list) or not isinstance(uavs, list) or not isinstance(wins, list) or \
            len(uavs) != len(layers):
        raise MissionFileError(f"{path}: layers_m, uavs and windows must be lists, one layer and one uav per UAV")
    pads, sysids, bounds = [], [], []
    for k, u in enumerate(uavs):
        where = f"{path}: uavs[{k}]"
        if not isinstance(u, dict) or u.get("uav") != k:
            raise MissionFileError(f"{where}: must be an object with uav = {k}")
        sysid = _field(u, "sysid", where)
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise MissionFileError(f"{where}: sysid = {sysid!r}: must be an int in [1, 255]")
        sysids.append(sysid)
        pads.append((_num(u, "pad_lat_deg", where), _num(u, "pad_lon_deg", where)))
        if u.get("bound_s") is not None:
            bounds.append(_num(u, "bound_s", where))
    windows = []
    for k, w in enumerate(wins):
        where = f"{path}: windows[{k}]"
        if not isinstance(w, dict):
            raise MissionFileError(f"{where}: must be an object")
        n = len(layers)
        try:
            lateral = np.array(_field(w, "lateral_m", where), dtype=float)
            clearance = np.array(_field(w, "clearance_m", where), dtype=float)
            blocked = np.zeros(n, dtype=bool)
            idx = [int(i) for i in _field(w, "blocked", where)]
            if any(i < 0 or i >= n for i in idx):
                raise ValueError(f"blocked {idx}: UAV indices must be in [0, {n - 1}]")
            blocked[idx] = True
            windows.append(EscapeWindow(str(_field(w, "label", where)), _num(w, "t0_s", where), _num(w, "t1_s", where),
                                        lateral, clearance, blocked, str(w.get("kind", "held"))))
        except (TypeError, ValueError) as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    try:
        return AbortPlan(layers_m=tuple(float(x) for x in layers), pads_deg=np.array(pads), sysids=tuple(sysids),
                         windows=tuple(windows), bound_s=tuple(bounds) if len(bounds) == len(uavs) else (), **scalars)
    except (TypeError, ValueError) as exc:
        raise MissionFileError(f"{path}: {exc}") from None


def read_abort_plan(path: str | Path) -> AbortPlan:
    """``PATH`` (a file, a ``missions/`` directory or a plan directory) -> AbortPlan."""
    p = Path(path)
    if p.is_dir():
        p = p / ABORT_FILE_NAME if (p / ABORT_FILE_NAME).is_file() else p / "missions" / ABORT_FILE_NAME
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionFileError(f"{p}: cannot read the abort plan: {exc.strerror} (written by `mavstealth missions`)") \
            from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise MissionFileError(f"{p}: not JSON: {exc}") from None
    return abort_plan_from_dict(doc, str(p))
