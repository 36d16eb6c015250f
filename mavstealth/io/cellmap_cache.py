"""The formation map's disk cache: one compressed ``.npz`` per map, named by its key.

:class:`DiskCellMapCache` is the :class:`~mavstealth.planning.cost_map.CellMapCache` the
commands pass to the planner. The key is a SHA-256 (first 32 hex digits) of everything that
decides the map (:class:`~mavstealth.planning.cost_map.MapInputs`: formation spec and settings,
synthesis settings, pruning, every cell's sectors, the reuse table), so a changed input never
reads a stale map. A missing, unreadable or foreign file is a miss; a directory that cannot be
written only costs the next run its warm start.
"""

from __future__ import annotations

import enum
import hashlib
import io
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Mapping

import numpy as np

from mavstealth.io.atomic import atomic_write_bytes
from mavstealth.planning.cost_map import MapInputs

#: 2: the figures of a map are measured on grids at each formation's own extent, on float32
#: phases (mavstealth.physics.formation.sector_bounds): maps of version 1 are recomputed.
#: 3: the lazy pruning searches the map with the incoherent fallback (issue 21), so a map decides
#: other cells to synthesize: maps of version 2 are recomputed.
CACHE_FORMAT_VERSION = 3


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/mavstealth/cellmaps`` (default ``~/.cache/mavstealth/cellmaps``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mavstealth" / "cellmaps"


def cellmap_key(inputs: MapInputs) -> str:
    """SHA-256 (32 hex digits) of everything that decides the map."""
    h = hashlib.sha256()
    meta = {
        "version": CACHE_FORMAT_VERSION,
        "spec": asdict(inputs.spec),
        "formation": {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in asdict(inputs.formation).items()},
        "settings": asdict(inputs.settings),
        "pruning": asdict(inputs.pruning) if inputs.pruning else None,
        "reuse": sorted(inputs.reuse.items()),
    }
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    for c, ev in sorted(inputs.eval_sectors.items()):
        h.update(np.asarray([c], dtype=np.int64).tobytes())
        h.update(np.round(np.asarray([[x.az_min_rad, x.az_max_rad, x.el_min_rad, x.el_max_rad] for x in ev],
                                     dtype=float), 12).tobytes())
        syn = inputs.synth_sectors.get(c, ())
        h.update(b"|")
        h.update(np.round(np.asarray([[x.az_min_rad, x.az_max_rad, x.el_min_rad, x.el_max_rad] for x in syn],
                                     dtype=float), 12).tobytes())
    return h.hexdigest()[:32]


class DiskCellMapCache:
    """Formation maps in ``directory`` (default :func:`default_cache_dir`), ``<key>.npz`` each."""

    def __init__(self, directory: str | Path | None = None):
        self.directory = Path(directory or default_cache_dir())

    def key(self, inputs: MapInputs) -> str:
        return cellmap_key(inputs)

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.npz"

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        try:
            with np.load(self.path(key), allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, KeyError, ValueError):
            return None

    def put(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        try:
            atomic_write_bytes(self.path(key), buf.getvalue())
        except OSError:
            pass  # a read-only cache directory only costs the next run its warm start
