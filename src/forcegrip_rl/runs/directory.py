"""The run directory: its lock and its identity.

The lock is ``fcntl.flock`` on ``<run dir>/.lock``, held for the whole training: a second training
in the same directory fails at once, naming the holder (pid, host, start time, written into the
file). The kernel drops the lock when its process ends, however it ends (kill -9 included), so a
lock is never stale; the file's contents are only the last holder's description. (flock needs a
local file system or NFS with lock support.)

The identity is ``run.json``: an id (also the wandb run id), the directory's absolute path and
creation time. A directory that finds itself at another path is either a *copy* (the recorded
path still holds a run with the same id: the copy becomes a fork with a new id and
``forked_from``) or a *move* (it keeps its id).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from forcegrip_rl.runs.checkpoints import list_checkpoints
from forcegrip_rl.runs.errors import RunError, RunLockedError
from forcegrip_rl.runs.files import aside_path, same_path, utc_stamp, write_json

__all__ = ["RUN_FORMAT", "RunDirectory"]

RUN_FORMAT = "forcegrip-run/1"


def _now() -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S")


class RunDirectory:
    """One run's directory (``config.toml``, ``run.json``, ``log.csv``, ``checkpoints/``, ``wandb/``)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._aside: Path | None = None  # where an unreadable run.json goes (the note names it)

    @property
    def checkpoints(self) -> list[Path]:
        """Its ``checkpoints/epoch_*.pt`` files, oldest first."""
        return list_checkpoints(self.path) if (self.path / "checkpoints").is_dir() else []

    # ------------------------------------------------------------------ lock
    @contextlib.contextmanager
    def locked(self) -> Iterator[RunDirectory]:
        """Create the directory if needed and hold its lock for the block.

        Raises :class:`RunError` if it cannot be created, :class:`RunLockedError` if another
        process holds the lock."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise RunError(f"cannot create run directory {self.path}: {err.strerror or err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise RunLockedError(
                f"{self.path} is in use by {holder}: wait for that training to end (or stop it), "
                "or train under another run.name"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {_now()}\n".encode(), 0)
        try:
            yield self
        finally:
            os.close(fd)  # releases the lock

    def remove_stale_temporaries(self) -> list[Path]:
        """Remove the temporary files of atomic writes (``.<name>.tmp-<pid>``, see ``files.py``) that a
        process killed mid-write (kill -9, power loss) left here and in ``checkpoints/``; a
        checkpoint's can be hundreds of MB. One whose process still runs on this host stays. Call
        it with the lock held (no training of this directory writes then). Returns those removed."""
        removed = []
        for folder in (self.path, self.path / "checkpoints"):
            for tmp in folder.glob(".*.tmp-*") if folder.is_dir() else ():
                pid = tmp.name.rpartition(".tmp-")[2]
                if pid.isdigit() and not _running(int(pid)) and tmp.is_file():
                    tmp.unlink(missing_ok=True)
                    removed.append(tmp)
        return removed

    # ------------------------------------------------------------------ identity
    def read_identity(self) -> dict[str, Any] | None:
        """``run.json``, or None when the directory has none (yet) or it is unreadable."""
        try:
            meta = json.loads((self.path / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return meta if isinstance(meta, dict) and meta.get("format") == RUN_FORMAT else None

    def identity(self, legacy_id: str | None = None) -> tuple[dict[str, Any], str | None]:
        """This directory's identity as it should now be recorded, and a note when it changed.

        A new directory gets a new id (``legacy_id``, the wandb id of a checkpoint written before
        ``run.json`` existed, if given). Found at another path than recorded: a copy whose
        original still exists becomes a fork (new id, ``forked_from``); a moved one keeps its id."""
        here = str(self.path.resolve())
        meta = self.read_identity()
        if meta is None:
            new = {"format": RUN_FORMAT, "id": legacy_id or self._new_id(), "path": here, "created": _now()}
            if not (self.path / "run.json").exists():
                return new, None
            return new, (
                f"{self.path / 'run.json'} is unreadable: it is kept as {self._set_aside_name().name} and the run "
                f"continues as run id {new['id']}"
            )
        if meta.get("path") == here:
            return meta, None
        original = RunDirectory(meta.get("path", ""))
        other = original.read_identity() if meta.get("path") else None
        if other is not None and other.get("id") == meta.get("id") and not same_path(original.path, self.path):
            fork = {
                "format": RUN_FORMAT,
                "id": self._new_id(),
                "path": here,
                "created": _now(),
                "forked_from": {"id": meta.get("id"), "path": meta.get("path")},
            }
            return fork, f"{self.path} is a copy of {original.path}: it continues as a fork (run id {fork['id']})"
        return {**meta, "path": here}, None

    def write_identity(self, meta: dict[str, Any]) -> None:
        """Write ``run.json``; an unreadable one already there is kept as ``run.json.<UTC time>.corrupt``
        first (named in :meth:`identity`'s note)."""
        path = self.path / "run.json"
        if path.exists() and self.read_identity() is None:
            os.replace(path, self._set_aside_name())
        write_json(path, meta)

    def _set_aside_name(self) -> Path:
        if self._aside is None:
            self._aside = aside_path(self.path / "run.json", f"{utc_stamp()}.corrupt")
        return self._aside

    def _new_id(self) -> str:
        """Unique, readable and drawn from the OS (no process RNG stream is touched)."""
        return f"{self.path.name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def _running(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (one of another user's counts)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
