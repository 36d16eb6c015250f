"""The formation map's disk cache: round trip, a foreign or broken file is a miss, writes never raise;
and the edge's process map returns every job's result."""

import numpy as np

from mavstealth.cli.process_pool import process_map
from mavstealth.io.cellmap_cache import DiskCellMapCache, default_cache_dir


def test_round_trip_and_misses(tmp_path):
    cache = DiskCellMapCache(tmp_path / "maps")
    arrays = {"offsets": np.arange(6.0).reshape(1, 2, 3), "status": np.array([4], dtype=np.int8)}
    assert cache.get("k") is None
    cache.put("k", arrays)
    back = cache.get("k")
    assert list(back) == ["offsets", "status"] and all(np.array_equal(back[k], v) for k, v in arrays.items())
    assert back["status"].dtype == np.int8
    cache.path("broken").write_bytes(b"not a zip")
    assert cache.get("broken") is None


def test_an_unwritable_directory_only_costs_the_warm_start(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    DiskCellMapCache(blocker / "maps").put("k", {"a": np.zeros(1)})  # no exception


def test_default_directory_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "mavstealth" / "cellmaps"
    assert DiskCellMapCache().directory == tmp_path / "mavstealth" / "cellmaps"


def test_process_map_returns_every_result():
    with process_map(1) as serial:
        assert serial is None
    with process_map(2) as parallel_map:
        assert sorted(parallel_map(abs, [-3, 1, -2])) == [1, 2, 3]
