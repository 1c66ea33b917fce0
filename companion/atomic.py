"""Atomic, durable file replacement: a crash leaves the old file or the new one, never a torn one.

:func:`atomic_write_bytes` writes a temporary file ``.tmp-<name>.<random>.tmp`` in the target's
directory, ``fsync`` s it, ``os.replace`` s the target with it and ``fsync`` s the directory
(:func:`fsync_directory`), so the rename itself survives a power cut. Used by the learning-signal
cache, the experiment's artefact manifests and the daemon's payload state file.

>>> import pathlib, tempfile
>>> with tempfile.TemporaryDirectory() as d:
...     p = pathlib.Path(d) / "x.json"
...     atomic_write_bytes(p, b"{}\\n")
...     p.read_bytes(), sorted(q.name for q in pathlib.Path(d).iterdir())
(b'{}\\n', ['x.json'])
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

__all__ = ["TMP_PREFIX", "atomic_write_bytes", "fsync_directory"]

_LOG = logging.getLogger(__name__)
#: Start of every temporary file's name (directory listings skip such leftovers of a crash).
TMP_PREFIX = ".tmp-"


def fsync_directory(path: Path) -> None:
    """Flush ``path``'s directory entries (a rename or a new file in it) to disk.

    Raises :class:`OSError` if the directory cannot be opened or synced.
    """
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` by a file holding ``data``, atomically and durably (module docstring).

    The directory must exist. On failure the temporary file is removed, ``path`` is unchanged
    and the :class:`OSError` propagates. A failed ``fsync`` of the directory after the rename
    is only logged: the data is in place, only the durability of the rename is unsure.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        fsync_directory(path.parent)
    except OSError as exc:
        _LOG.warning("could not fsync %s: %s", path.parent, exc)
