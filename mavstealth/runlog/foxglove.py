"""Foxglove message schemas (JSON encoding) and builders for the messages mavstealth logs.

Foxglove draws a JSON channel without any set-up when the channel's schema is named after one
of its own message types and its messages have that type's field layout. This module holds the
``jsonschema`` definitions of the types the run log uses, with Foxglove's names, field names,
types, enum values and ``{sec, nsec}`` time layout (foxglove/schemas, ``schemas/jsonschema``):

* ``foxglove.LocationFix`` (Map panel: one track per topic),
* ``foxglove.GeoJSON`` (Map panel: lines, points, polygons),
* ``foxglove.SceneUpdate`` (3D panel: spheres, cubes, cylinders, lines, texts, ...),
* ``foxglove.FrameTransform`` (3D panel: a moving frame the scene entities can sit in),
* ``foxglove.PosesInFrame`` (3D panel: a list of poses),
* ``foxglove.Log`` (Log panel).

The schemas are Foxglove's official files, vendored unchanged as package data
(``foxglove_schemas/``: ``@foxglove/schemas`` 2.1.0, MIT; its README says how to update them) and
registered in the log byte for byte. The builders return plain dictionaries ready for
``json.dumps``; they never validate (the tests do, against the official schemas). The only I/O
here is reading those package files.
"""

from __future__ import annotations

import enum
import functools
import importlib.resources
import json
from typing import Any, Iterable, Sequence

NS_PER_S = 1_000_000_000


class LogLevel(enum.IntEnum):
    """``foxglove.LogLevel``."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class PositionCovarianceType(enum.IntEnum):
    """``foxglove.PositionCovarianceType``."""

    UNKNOWN = 0
    APPROXIMATED = 1
    DIAGONAL_KNOWN = 2
    KNOWN = 3


class LineType(enum.IntEnum):
    """``foxglove.LineType``."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class SceneEntityDeletionType(enum.IntEnum):
    """``foxglove.SceneEntityDeletionType``."""

    MATCHING_ID = 0
    ALL = 1


# --------------------------------------------------------------------------------------------
# Small schema blocks for the mavstealth.* schemas (:mod:`mavstealth.runlog.schemas`).


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _string(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _boolean(description: str) -> dict[str, Any]:
    return {"type": "boolean", "description": description}


def _array(items: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


# --------------------------------------------------------------------------------------------
# The schemas: Foxglove's official files, vendored (foxglove_schemas/README.md: version, licence).

SCHEMA_DIR = "foxglove_schemas"  # package data beside this module
SCHEMA_FILES = {
    "foxglove.LocationFix": "LocationFix.json",
    "foxglove.GeoJSON": "GeoJSON.json",
    "foxglove.Log": "Log.json",
    "foxglove.FrameTransform": "FrameTransform.json",
    "foxglove.PosesInFrame": "PosesInFrame.json",
    "foxglove.SceneUpdate": "SceneUpdate.json",
}
"""Foxglove schema name -> its official ``schemas/jsonschema`` file, vendored unchanged."""


@functools.cache
def _schema_file_bytes(name: str) -> bytes:
    try:
        file = SCHEMA_FILES[name]
    except KeyError:
        raise ValueError(f"unknown Foxglove schema {name!r}: known are {', '.join(sorted(SCHEMA_FILES))}") from None
    return importlib.resources.files(__package__).joinpath(SCHEMA_DIR, file).read_bytes()


def schema_bytes(name: str) -> bytes:
    """The official jsonschema of Foxglove type ``name``, the file's bytes verbatim (what an MCAP
    Schema record holds)."""
    return _schema_file_bytes(name)


def schema_dict(name: str) -> dict[str, Any]:
    """The official jsonschema of Foxglove type ``name`` (a fresh dict)."""
    return json.loads(_schema_file_bytes(name))


def location_fix_schema() -> dict[str, Any]:
    return schema_dict("foxglove.LocationFix")


def geojson_schema() -> dict[str, Any]:
    return schema_dict("foxglove.GeoJSON")


def log_schema() -> dict[str, Any]:
    return schema_dict("foxglove.Log")


def frame_transform_schema() -> dict[str, Any]:
    return schema_dict("foxglove.FrameTransform")


def poses_in_frame_schema() -> dict[str, Any]:
    return schema_dict("foxglove.PosesInFrame")


def scene_update_schema() -> dict[str, Any]:
    return schema_dict("foxglove.SceneUpdate")


SCHEMA_BUILDERS = {
    "foxglove.LocationFix": location_fix_schema,
    "foxglove.GeoJSON": geojson_schema,
    "foxglove.Log": log_schema,
    "foxglove.FrameTransform": frame_transform_schema,
    "foxglove.PosesInFrame": poses_in_frame_schema,
    "foxglove.SceneUpdate": scene_update_schema,
}
"""Foxglove schema name -> function returning its official jsonschema (a fresh dict)."""


# --------------------------------------------------------------------------------------------
# Message builders.


def timestamp(time_ns: int) -> dict[str, int]:
    """``{sec, nsec}`` from integer nanoseconds (>= 0)."""
    time_ns = int(time_ns)
    if time_ns < 0:
        raise ValueError(f"time_ns = {time_ns}: must be >= 0 (Foxglove time is unsigned)")
    sec, nsec = divmod(time_ns, NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def duration(duration_ns: int) -> dict[str, int]:
    """``{sec, nsec}`` duration (``sec`` may be negative, ``nsec`` in [0, 1e9))."""
    sec, nsec = divmod(int(duration_ns), NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def vector3(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def quaternion(x: float = 0.0, y: float = 0.0, z: float = 0.0, w: float = 1.0) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def pose(position: Sequence[float], orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    return {"position": vector3(*position), "orientation": quaternion(*orientation)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def location_fix(time_ns: int, frame_id: str, latitude_deg: float, longitude_deg: float, altitude_m: float,
                 covariance_m2: Sequence[float] | None = None,
                 covariance_type: PositionCovarianceType = PositionCovarianceType.UNKNOWN) -> dict[str, Any]:
    """``foxglove.LocationFix``; ``covariance_m2`` is the 3x3 ENU covariance, row-major (9 numbers)."""
    cov = [0.0] * 9 if covariance_m2 is None else [float(c) for c in covariance_m2]
    if len(cov) != 9:
        raise ValueError(f"covariance_m2 has {len(cov)} numbers: must have 9 (3x3 ENU, row-major)")
    return {
        "timestamp": timestamp(time_ns),
        "frame_id": frame_id,
        "latitude": float(latitude_deg),
        "longitude": float(longitude_deg),
        "altitude": float(altitude_m),
        "position_covariance": cov,
        "position_covariance_type": int(covariance_type),
    }


def geojson(data: dict[str, Any]) -> dict[str, str]:
    """``foxglove.GeoJSON`` wrapping a GeoJSON object (a FeatureCollection, Feature or geometry)."""
    return {"geojson": json.dumps(data, separators=(",", ":"), allow_nan=False)}


def log(time_ns: int, level: LogLevel, message: str, name: str = "mavstealth", file: str = "",
        line: int = 0) -> dict[str, Any]:
    """``foxglove.Log``."""
    return {
        "timestamp": timestamp(time_ns),
        "level": int(level),
        "message": str(message),
        "name": name,
        "file": file,
        "line": int(line),
    }


def frame_transform(time_ns: int, parent_frame_id: str, child_frame_id: str, translation: Sequence[float],
                    rotation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    """``foxglove.FrameTransform`` (translation in metres, rotation as x, y, z, w)."""
    return {
        "timestamp": timestamp(time_ns),
        "parent_frame_id": parent_frame_id,
        "child_frame_id": child_frame_id,
        "translation": vector3(*translation),
        "rotation": quaternion(*rotation),
    }


def poses_in_frame(time_ns: int, frame_id: str, positions: Iterable[Sequence[float]]) -> dict[str, Any]:
    """``foxglove.PosesInFrame`` with identity orientations."""
    return {"timestamp": timestamp(time_ns), "frame_id": frame_id, "poses": [pose(p) for p in positions]}


def sphere(position: Sequence[float], diameter_m: float, rgba: Sequence[float]) -> dict[str, Any]:
    """``foxglove.SpherePrimitive``."""
    return {"pose": pose(position), "size": vector3(diameter_m, diameter_m, diameter_m), "color": color(*rgba)}


def cube(position: Sequence[float], size_m: Sequence[float], rgba: Sequence[float]) -> dict[str, Any]:
    """``foxglove.CubePrimitive``."""
    return {"pose": pose(position), "size": vector3(*size_m), "color": color(*rgba)}


def cylinder(position: Sequence[float], size_m: Sequence[float], rgba: Sequence[float],
             bottom_scale: float = 1.0, top_scale: float = 1.0) -> dict[str, Any]:
    """``foxglove.CylinderPrimitive`` (flat faces perpendicular to z)."""
    return {
        "pose": pose(position),
        "size": vector3(*size_m),
        "bottom_scale": float(bottom_scale),
        "top_scale": float(top_scale),
        "color": color(*rgba),
    }


def line_strip(points: Iterable[Sequence[float]], thickness: float, rgba: Sequence[float],
               line_type: LineType = LineType.LINE_STRIP, scale_invariant: bool = True) -> dict[str, Any]:
    """``foxglove.LinePrimitive``."""
    return {
        "type": int(line_type),
        "pose": pose((0.0, 0.0, 0.0)),
        "thickness": float(thickness),
        "scale_invariant": bool(scale_invariant),
        "points": [vector3(*p) for p in points],
        "color": color(*rgba),
        "colors": [],
        "indices": [],
    }


def text(position: Sequence[float], label: str, font_size: float, rgba: Sequence[float] = (1, 1, 1, 1),
         billboard: bool = True, scale_invariant: bool = True) -> dict[str, Any]:
    """``foxglove.TextPrimitive``."""
    return {
        "pose": pose(position),
        "billboard": bool(billboard),
        "font_size": float(font_size),
        "scale_invariant": bool(scale_invariant),
        "color": color(*rgba),
        "text": str(label),
    }


def scene_entity(time_ns: int, frame_id: str, entity_id: str, *, frame_locked: bool = False,
                 metadata: dict[str, str] | None = None, lifetime_ns: int = 0,
                 arrows: Sequence[dict] = (), cubes: Sequence[dict] = (), spheres: Sequence[dict] = (),
                 cylinders: Sequence[dict] = (), lines: Sequence[dict] = (), triangles: Sequence[dict] = (),
                 texts: Sequence[dict] = (), models: Sequence[dict] = ()) -> dict[str, Any]:
    """``foxglove.SceneEntity``; primitives come from :func:`sphere`, :func:`cube` ..."""
    return {
        "timestamp": timestamp(time_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": duration(lifetime_ns),
        "frame_locked": bool(frame_locked),
        "metadata": [{"key": str(k), "value": str(v)} for k, v in (metadata or {}).items()],
        "arrows": list(arrows),
        "cubes": list(cubes),
        "spheres": list(spheres),
        "cylinders": list(cylinders),
        "lines": list(lines),
        "triangles": list(triangles),
        "texts": list(texts),
        "models": list(models),
    }


def scene_update(entities: Sequence[dict] = (), deletions: Sequence[dict] = ()) -> dict[str, Any]:
    """``foxglove.SceneUpdate``."""
    return {"deletions": list(deletions), "entities": list(entities)}


def scene_deletion(time_ns: int, deletion_type: SceneEntityDeletionType = SceneEntityDeletionType.ALL,
                   entity_id: str = "") -> dict[str, Any]:
    """``foxglove.SceneEntityDeletion``."""
    return {"timestamp": timestamp(time_ns), "type": int(deletion_type), "id": entity_id}
