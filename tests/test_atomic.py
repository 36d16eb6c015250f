"""Atomic writes: all or nothing, usual permissions."""

import os
import stat

import pytest

from mavstealth.io.atomic import atomic_directory, atomic_write_text


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_write_replaces_and_keeps_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        target = tmp_path / "a" / "f.txt"
        atomic_write_text(target, "one")
        atomic_write_text(target, "two")
        assert target.read_text() == "two"
        assert mode(target) == 0o644
        assert [p.name for p in target.parent.iterdir()] == ["f.txt"]
    finally:
        os.umask(old)


def test_atomic_directory_all_or_nothing(tmp_path):
    out = tmp_path / "missions"
    with atomic_directory(out) as d:
        (d / "uav-01.json").write_text("{}")
    assert (out / "uav-01.json").exists() and mode(out) & 0o755 == mode(out)
    with pytest.raises(RuntimeError):
        with atomic_directory(out) as d:
            (d / "uav-02.json").write_text("{}")
            raise RuntimeError("failed half way")
    assert sorted(p.name for p in out.iterdir()) == ["uav-01.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["missions"]
