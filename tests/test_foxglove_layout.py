"""docs/foxglove-layout.json against what the recorder and the live view publish.

The layout (Map, 3D, two Plots, Raw Messages, Log) names topics and message paths; a renamed
topic or field would leave its panel empty without a word. So the real SITL flight of
tests/data/sitl_timekeeping_3uav.mcap (three ArduCopters with the time-keeping, cells 0-1 held)
is replayed, frame by frame as it was logged, through the :class:`FlownTrackStream` that both
``upload --log`` (its run log's frame observer) and every ``--live`` server publish, and every
topic the layout names must be one the stream advertises and one it published on that flight,
every plotted field a number in every published message, the 3D panel's frame the one the
scene is in, and the Log panel's topic a ``foxglove.Log``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from live_helpers import replay_flown  # noqa: E402

from mavstealth.runlog import schemas as rs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
DATA = Path(__file__).resolve().parent / "data"
FLIGHT = DATA / "sitl_timekeeping_3uav.mcap"
PLAN = DATA / "sitl_timekeeping_plan.tar.xz"
PANEL_TYPES = {"map", "3D", "Plot", "RawMessages", "RosOut"}  # Foxglove's and Lichtblick's built-in panel ids


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """``(advertised topics, {topic: [messages]})`` of the recorded SITL flight through the stream."""
    advertised, messages = replay_flown(FLIGHT, PLAN, tmp_path_factory.mktemp("plan"))
    out: dict[str, list] = {}
    for _t, topic, data in messages:
        out.setdefault(topic, []).append(data)
    return advertised, out


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _topic_paths(layout: dict) -> list[tuple[str, str, str | None]]:
    """``(panel id, topic, field or None)`` of every topic the layout names."""
    out = []
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!", 1)[0]
        paths = []
        if kind == "Plot":
            paths = [p["value"] for p in cfg["paths"]]
        elif kind == "RawMessages":
            paths = [cfg["topicPath"]]
        elif kind == "RosOut":
            paths = [cfg["topicToRender"]]
        elif kind == "3D":
            paths = list(cfg["topics"])
        elif kind == "map" and cfg["followTopic"]:
            paths = [cfg["followTopic"]]
        for path in paths:
            topic, _, field = path.partition(".")
            out.append((pid, topic, field or None))
    return out


def test_the_layout_is_one_tree_of_known_panels(layout):
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"]), "every panel placed once, every placed panel configured"
    assert {pid.split("!", 1)[0] for pid in leaves} == PANEL_TYPES
    assert all(isinstance(layout[k], dict) for k in ("globalVariables", "userNodes", "playbackConfig"))


def test_every_topic_and_field_the_layout_names_is_published(layout, published):
    advertised, got = published
    named = _topic_paths(layout)
    assert {t for _p, t, _f in named} >= {rs.FLOWN_FORMATION, rs.FLOWN_SEPARATION, rs.FLOWN_SWARM, rs.FLOWN_LOG}
    for pid, topic, field in named:
        assert topic in advertised, (pid, topic, advertised)
        assert got.get(topic), (pid, topic, "never published on the recorded flight", sorted(got))
        props = json.loads(rs.schema_bytes(rs.schema_for_topic(topic)))["properties"]
        if field is None:
            continue
        assert field in props, (pid, topic, field, sorted(props))
        values = [m[field] for m in got[topic]]
        if pid.startswith("Plot!"):
            assert all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values), (pid, field)
        else:
            assert all(isinstance(v, str) and v for v in values), (pid, field)


def test_the_map_3d_and_log_panels_get_what_they_draw(layout, published):
    _advertised, got = published
    cfg = layout["configById"]
    (three_d,) = [c for pid, c in cfg.items() if pid.startswith("3D!")]
    assert three_d["followTf"] == rs.SWARM_FRAME
    assert all(m["child_frame_id"] == rs.SWARM_FRAME and m["parent_frame_id"] == rs.WORLD_FRAME for m in got[rs.FLOWN_TF])
    assert all(e["frame_id"] == rs.SWARM_FRAME for m in got[rs.FLOWN_SWARM] for e in m["entities"])
    for topic in three_d["topics"]:
        assert rs.schema_for_topic(topic) == "foxglove.SceneUpdate"
    (log,) = [c for pid, c in cfg.items() if pid.startswith("RosOut!")]
    assert rs.schema_for_topic(log["topicToRender"]) == "foxglove.Log"
    # the Map draws every foxglove.LocationFix topic it is not told to hide: one per vehicle
    (map_cfg,) = [c for pid, c in cfg.items() if pid.startswith("map!")]
    fixes = [t for t in got if t.startswith(rs.FLOWN_FIX_PREFIX)]
    assert len(fixes) == 3 and not set(map_cfg["disabledTopics"]) & set(fixes)
    assert all(rs.schema_for_topic(t) == "foxglove.LocationFix" for t in fixes)
