"""Atomic file and directory writes: a failed run leaves nothing half-written."""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename.

    The file gets the usual permissions (0666 minus the umask), not mkstemp's private 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # a failed write ("File too large") names no file
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling directory; on success it replaces ``path`` as a whole.

    On any exception the temporary directory is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():  # before any work: a file is not replaced by a directory
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a directory", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError) and exc.filename is None:  # a failed write ("File too large") names no file
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    old = None
    try:
        if path.is_symlink() or path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not path.exists():
            os.replace(old, path)  # put the previous one back
        raise
    if old is not None:
        _remove(old)


def _remove(path: Path) -> None:
    """Remove a file, a symlink or a directory tree (what a replaced output was)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """``path`` as an output directory, checked before any work: it may be missing (it is
    created when written) or a directory, not a file.

    Raises
    ------
    MavstealthError
        ``path`` exists and is not a directory (names ``option`` and the path).
    """
    from mavstealth.model.errors import MavstealthError

    if not str(path).strip():
        raise MavstealthError(f"{option} {str(path)!r}: must name a directory")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise MavstealthError(f"{option} {path}: exists and is not a directory")
    return path


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` as an output file, checked before any work: not empty, not a directory, and its
    parent, if it exists, a directory.

    Raises
    ------
    MavstealthError
        Names ``option``, the path and the fault.
    """
    from mavstealth.model.errors import MavstealthError

    if not str(path).strip():
        raise MavstealthError(f"{option} {str(path)!r}: must name a file")
    path = Path(path)
    if path.is_dir():
        raise MavstealthError(f"{option} {path}: is a directory")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise MavstealthError(f"{option} {path}: {parent} is not a directory")
    return path


def safe_file_name(text: str, fallback: str = "unnamed", max_len: int = 100) -> str:
    """``text`` as one safe path component: letters, digits, ``.``, ``_`` and ``-`` kept, every
    other run of characters (``/``, ``\\``, spaces, control characters) replaced by ``_``, no
    leading dot (``..`` or a hidden file), at most ``max_len`` characters; ``fallback`` when
    nothing is left.

    Examples
    --------
    >>> safe_file_name("a/b/../../../x")
    'a_b_.._.._.._x'
    """
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", text).lstrip(".")[:max_len]
    return name if name.strip("._-") else fallback
