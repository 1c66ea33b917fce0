"""Flight-log files on the vehicle: unique names, retention, free space.

Names. One run's log is ``flight-<vehicle>-<UTC stamp to the microsecond>-<n>.mcap`` (its
rotated files ``….1.mcap``, ``….2.mcap``, ... next to it). The first file is created
exclusively (``O_EXCL``): if a file of that name exists — a Pi without an RTC restores its
clock from the last shutdown and can repeat a stamp — the counter ``n`` goes up, so the log of
the flight that crashed is never truncated. Nothing here opens a log with ``overwrite``.

Retention (:func:`enforce_retention`, run when the daemon opens its log). Logs older than
``log.max_age_days`` are deleted, then the oldest ones until all logs together take at most
``log.max_total_mb``; the files of the log being written are never deleted. Ages come from the
files' modification times, so a clock that jumped back makes files look younger, never older:
the policy then keeps too much rather than too little, and the size limit still holds.

Free space (:func:`free_space_refusal`). Before a takeoff or a drop the daemon checks that the
file systems of the log and state directories have at least ``log.min_free_mb`` free; below it
the request is refused ``disk_full``: the flight log and the payload state file, which every
drop must write, would fail mid-flight otherwise.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion.flightlog.writer import FlightLogExistsError, FlightLogWriter

__all__ = [
    "LOG_GLOB",
    "RetentionResult",
    "enforce_retention",
    "free_space_refusal",
    "log_stem",
    "open_flight_log",
]

_log = logging.getLogger(__name__)

#: The daemon's flight logs in a log directory (first and rotated files).
LOG_GLOB = "flight-*.mcap"
#: Names tried for one stamp before giving up (a counter of three digits).
_MAX_COUNTER = 1000


def log_stem(vehicle: str, now: datetime, counter: int) -> str:
    """``flight-<vehicle>-<YYYYmmddTHHMMSS.ffffff>Z-<nnn>``.

    >>> log_stem("drone1", datetime(2026, 1, 2, 3, 4, 5, 678, tzinfo=UTC), 1)
    'flight-drone1-20260102T030405.000678Z-001'
    """
    return f"flight-{vehicle}-{now.astimezone(UTC).strftime('%Y%m%dT%H%M%S.%f')}Z-{counter:03d}"


def open_flight_log(
    directory: Path,
    vehicle: str,
    *,
    now: datetime | None = None,
    **writer_kwargs: Any,
) -> FlightLogWriter:
    """A started :class:`FlightLogWriter` on a new, unique file in ``directory`` (created if
    missing). ``writer_kwargs`` go to the writer (never ``overwrite``)."""
    if writer_kwargs.get("overwrite"):
        raise ValueError("flight logs are never overwritten")
    directory.mkdir(parents=True, exist_ok=True)
    stamp = now or datetime.now(UTC)
    for counter in range(_MAX_COUNTER):
        writer = FlightLogWriter(
            directory / f"{log_stem(vehicle, stamp, counter)}.mcap", **writer_kwargs
        )
        try:
            writer.start()
        except FlightLogExistsError:
            continue
        return writer
    raise FlightLogExistsError(f"{_MAX_COUNTER} flight logs named for {stamp} in {directory}")


@dataclass(frozen=True, slots=True)
class RetentionResult:
    """What :func:`enforce_retention` did: deleted files, bytes freed, bytes kept."""

    deleted: tuple[Path, ...]
    freed_bytes: int
    kept_bytes: int


def enforce_retention(
    directory: Path,
    *,
    max_total_bytes: int,
    max_age_s: float,
    keep: Collection[Path],
    now_s: float | None = None,
) -> RetentionResult:
    """Delete old flight logs in ``directory``: those modified more than ``max_age_s`` ago,
    then the oldest until the rest take at most ``max_total_bytes``. ``keep`` (the current
    log's files) is never deleted. A file that cannot be deleted is logged and kept."""
    now = time.time() if now_s is None else now_s
    keep_set = {Path(p).resolve() for p in keep}
    files: list[tuple[float, int, Path]] = []
    for path in directory.glob(LOG_GLOB):
        try:
            st = path.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, path))
    files.sort()  # oldest first
    total = sum(size for _, size, _ in files)
    deleted: list[Path] = []
    freed = 0
    for mtime, size, path in files:
        if path.resolve() in keep_set:
            continue
        if now - mtime <= max_age_s and total <= max_total_bytes:
            continue
        try:
            path.unlink()
        except OSError as exc:
            _log.warning("retention: cannot delete %s: %s", path, exc)
            continue
        total -= size
        freed += size
        deleted.append(path)
    if deleted:
        _log.info(
            "retention: deleted %d old flight log file(s), %.1f MB; %.1f MB kept",
            len(deleted),
            freed / 1e6,
            total / 1e6,
        )
    return RetentionResult(deleted=tuple(deleted), freed_bytes=freed, kept_bytes=total)


def free_space_refusal(
    directories: Mapping[str, Path],
    *,
    min_free_bytes: int,
    statvfs: Callable[[str], os.statvfs_result] | None = None,
) -> str | None:
    """``None`` if every directory's file system has ``min_free_bytes`` free for this
    (unprivileged) process, else why not (for a ``disk_full`` refusal). A directory that
    cannot be examined counts as full. ``statvfs``: default :func:`os.statvfs`."""
    for what, directory in directories.items():
        try:
            st = (statvfs or os.statvfs)(str(directory))
        except OSError as exc:
            return f"cannot check the free space of the {what} directory {directory}: {exc}"
        free = st.f_bavail * st.f_frsize
        if free < min_free_bytes:
            return (
                f"{free / 1e6:.0f} MB free for the {what} directory {directory}, "
                f"below log.min_free_mb = {min_free_bytes / 1e6:g} MB"
            )
    return None
