"""Atomic file writes and strict JSON.

A file written here is either its old version or its complete new one, never a mix: the data go to
a temporary file in the same directory (its name starts with "." and ends with ".tmp-<pid>", so
no glob of the run's files picks it up), are flushed to disk, then renamed over the target. A
failed write (a full disk, say) removes the temporary file and leaves the target as it was.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

__all__ = ["aside_path", "atomic_write", "atomic_writer", "same_path", "strict_json", "utc_stamp", "write_json"]


def atomic_writer(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(f)`` on a temporary binary file, then atomically rename it onto ``path``.

    Raises the ``OSError`` of a failed write (after removing the temporary file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, or a second Ctrl-C in the middle: leave no partial file
        tmp.unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a directory; the rename already happened
    finally:
        os.close(fd)
    return path


def aside_path(path: str | Path, tag: str) -> Path:
    """A free name beside ``path`` for keeping a file set aside: ``<name>.<tag>``, or ``<name>.<tag>-N``
    where that is taken (an earlier one set aside stays)."""
    path = Path(path)
    target, n = path.with_name(f"{path.name}.{tag}"), 1
    while target.exists():
        target, n = path.with_name(f"{path.name}.{tag}-{n}"), n + 1
    return target


def same_path(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` both exist and are the same file or directory (however spelled)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def utc_stamp() -> str:
    """The UTC time as ``YYYYMMDDTHHMMSSZ``, for names of files set aside."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Replace ``path`` by ``data`` (text is written as UTF-8) atomically."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return atomic_writer(path, lambda f: f.write(raw))


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, inf) replaced by None, recursively, so that
    ``json.dumps(..., allow_nan=False)`` accepts it (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def write_json(path: str | Path, value: Any) -> Path:
    """``value`` as strict, indented JSON (non-finite numbers as null), written atomically."""
    return atomic_write(path, json.dumps(strict_json(value), indent=2, allow_nan=False) + "\n")
