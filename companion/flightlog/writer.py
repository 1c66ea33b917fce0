"""MCAP flight-log writer: JSON messages on JSON-schema channels, crash-safe chunks, rotation.

Lifecycle (mcap's ``start → register_schema → register_channel → add_message → finish``,
wrapped so that leaving the ``with`` block, normally or by an exception, finishes the file)::

    with FlightLogWriter(path, config_snapshot=cfg) as log:
        log.write("/pose", t_s, {"seq": 1, "x_m": 0.0, ...})

Crash safety. Messages are grouped in MCAP chunks. A chunk is closed when it exceeds
``chunk_size`` bytes *and* at least every ``flush_interval_s`` seconds (mcap's public
``Writer.flush()`` ends the chunk in progress); each closed chunk is flushed to the OS and, with
``fsync=True``, to the disk. A process killed with SIGKILL (or a power cut, with fsync) loses
only the chunk in progress — at most about ``flush_interval_s`` of data — and the file up to
its last complete chunk reads back with :func:`companion.flightlog.read_flight_log`.

Threading. With ``background=True`` (the default, for the daemon) :meth:`FlightLogWriter.write`
only copies the message (one level) and puts it on a queue; a writer thread serialises it
(``json``), adds it to the MCAP file, closes chunks on time and does the disk I/O, so neither
encoding, compression nor fsync runs on the control loop. The thread does not wake per
message: the write that brings the queue to ``drain_batch`` messages wakes it, and so do chunk
boundaries, :meth:`~FlightLogWriter.flush` and :meth:`~FlightLogWriter.close`. A 100 Hz loop
logging three messages per sample thereby costs it about ten wake-ups a second instead of three
hundred (each a context switch and a GIL hand-off against the loop), and the thread encodes a
batch at a time, right after a sample, while the loop is idle. It drains the queue before
closing a chunk, so the crash loss is unchanged, and closes a chunk on time even when no
message arrives. With ``background=False`` everything happens inside :meth:`write`, and a chunk
is closed by the first write after the interval has elapsed.

Rotation. When a file has grown past ``rotate_bytes`` (checked at every chunk boundary, so a
file exceeds it by at most one interval of data) it is finished and the log continues in
``<stem>.1.mcap``, ``<stem>.2.mcap``, ... next to it; every file starts with the same schemas,
channels and the ``/config`` snapshot, so each one opens on its own.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final

from mcap.writer import CompressionType, Writer

from companion import __version__
from companion.errors import CompanionError
from companion.flightlog.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, TOPIC_SCHEMAS

__all__ = ["FlightLogError", "FlightLogExistsError", "FlightLogWriter", "rotated_path"]

_log = logging.getLogger(__name__)

_STOP: Final = object()
#: Existing rotated files skipped before rotation gives up.
_MAX_ROTATION_SKIPS: Final = 100


class FlightLogError(CompanionError):
    """The flight log cannot be used (closed, unknown topic, existing file, I/O failure)."""


class FlightLogExistsError(FlightLogError):
    """A file of the log's name (or of its first rotation) exists and is not overwritten."""


def rotated_path(path: Path, index: int) -> Path:
    """Path of the ``index``-th file of a rotated log: ``flight.mcap`` → ``flight.<index>.mcap``.

    >>> rotated_path(Path("logs/flight.mcap"), 0).as_posix()
    'logs/flight.mcap'
    >>> rotated_path(Path("logs/flight.mcap"), 2).as_posix()
    'logs/flight.2.mcap'
    """
    if index == 0:
        return path
    return path.with_name(f"{path.stem}.{index}{path.suffix or '.mcap'}")


def _name_os_thread(name: str) -> None:
    """Give the calling thread ``name`` (≤ 15 bytes) in ``/proc/<pid>/task/<tid>/comm``, so
    per-thread CPU figures can tell the writer from the other threads; no-op off Linux."""
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _sanitize(obj: Any) -> Any:
    """Replace non-finite floats by ``None`` (JSON has no NaN) and numpy values by Python ones."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy scalar or array
        return _sanitize(obj.tolist())
    return obj


#: ``json.dumps(..., allow_nan=False, separators=(",", ":"))`` without building an encoder per
#: call (``encode`` keeps no state between calls, so one instance serves every thread).
_ENCODER: Final = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _dumps(msg: Mapping[str, Any]) -> bytes:
    """Serialise one message; the fast path is a plain JSON encoding.

    >>> _dumps({"t_s": 1.5, "x_m": float("nan"), "seq": 3})
    b'{"t_s":1.5,"x_m":null,"seq":3}'
    """
    try:
        return _ENCODER.encode(msg).encode()
    except (ValueError, TypeError):
        return _ENCODER.encode(_sanitize(msg)).encode()


class _McapFile:
    """One MCAP file of the log: header, schemas, channels, config, then messages."""

    def __init__(
        self,
        path: Path,
        *,
        topics: Mapping[str, tuple[str, bytes]],
        config: bytes,
        t_s: float,
        chunk_size: int,
        compression: CompressionType,
        fsync: bool,
        file_index: int,
        exclusive: bool,
    ) -> None:
        self.path = path
        self._fsync = fsync
        self._stream: IO[bytes] = open(path, "xb" if exclusive else "wb")  # noqa: SIM115
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile="", library=f"companion/{__version__}")
        self.channel_ids: dict[str, int] = {}
        for topic, (name, data) in topics.items():
            schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, data)
            self.channel_ids[topic] = self._writer.register_channel(
                topic, MESSAGE_ENCODING, schema_id
            )
        self._writer.add_metadata(
            "companion", {"version": __version__, "file_index": str(file_index)}
        )
        self.add("/config", max(0, int(t_s * 1e9)), config)
        self.flush_chunk()

    def add(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self._writer.add_message(
            self.channel_ids[topic], log_time=log_time_ns, data=data, publish_time=log_time_ns
        )

    def flush_chunk(self) -> None:
        """End the chunk in progress and push it to the OS (and the disk with fsync)."""
        self._writer.flush()  # type: ignore[no-untyped-call]  # mcap has no annotation
        if self._fsync:
            os.fsync(self._stream.fileno())

    def size_bytes(self) -> int:
        return self._stream.tell()

    def finish(self) -> None:
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]  # mcap has no annotation
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()


class FlightLogWriter:
    """Flight log of one daemon run (see the module docstring).

    :param path: first file, e.g. ``logs/flight-20250101T120000.mcap``.
    :param config_snapshot: JSON-serialisable config, written as ``/config`` in every file.
    :param chunk_size: MCAP chunk size in bytes before a chunk is closed early (> 0).
    :param rotate_bytes: file size in bytes after which the log rotates; ``None``: never.
    :param flush_interval_s: longest time in seconds a chunk stays open (the crash loss).
    :param background: write on a background thread (see the module docstring).
    :param fsync: fsync the file at every chunk boundary.
    :param compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
    :param overwrite: replace an existing file at ``path`` instead of refusing.
    :param extra_topics: more topics, ``{topic: json_schema_dict}`` (``title`` names the schema).
    :param max_pending: messages queued for the thread beyond which new ones are dropped.
    :param drain_batch: in background mode, queued messages that wake the writer thread (≥ 1).
    :param clock: monotonic clock in seconds (for the flush interval and the config time).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config_snapshot: Mapping[str, Any] | None = None,
        chunk_size: int = 512 * 1024,
        rotate_bytes: int | None = 256 * 1024 * 1024,
        flush_interval_s: float = 1.0,
        background: bool = True,
        fsync: bool = True,
        compression: str = "zstd",
        overwrite: bool = False,
        extra_topics: Mapping[str, Mapping[str, Any]] | None = None,
        max_pending: int = 100_000,
        drain_batch: int = 32,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        if rotate_bytes is not None and rotate_bytes <= 0:
            raise ValueError(f"rotate_bytes must be > 0 bytes or None, got {rotate_bytes}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0 s, got {flush_interval_s}")
        if drain_batch < 1:
            raise ValueError(f"drain_batch must be ≥ 1, got {drain_batch}")
        self.path = Path(path)
        self._config = _dumps(dict(config_snapshot or {}))
        self._chunk_size = chunk_size
        self._rotate_bytes = rotate_bytes
        self._flush_interval_s = flush_interval_s
        self._drain_batch = drain_batch
        self._background = background
        self._fsync = fsync
        self._compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[compression]
        self._overwrite = overwrite
        self._max_pending = max_pending
        self._clock = clock
        self._topics: dict[str, tuple[str, bytes]] = {
            t: (s.name, s.data()) for t, s in TOPIC_SCHEMAS.items()
        }
        for topic, doc in (extra_topics or {}).items():
            name = str(doc.get("title", f"companion{topic.replace('/', '.')}"))
            self._topics[topic] = (name, json.dumps(dict(doc), sort_keys=True).encode())
        self._file: _McapFile | None = None
        self._file_index = 0
        self._next_flush_s = 0.0
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        #: Set to make the writer thread drain the queue now (a full batch, flush, close).
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # guards _file between write/flush in sync mode
        self._open = False
        self._closed = False
        #: Files written so far, in order.
        self.paths: list[Path] = []
        #: Messages accepted by :meth:`write`.
        self.messages_written = 0
        #: Messages lost (queue overflow, or after an I/O error).
        self.messages_dropped = 0
        #: The I/O error that stopped the writer, if any.
        self.error: BaseException | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Create the first file and, in background mode, start the writer thread."""
        if self._open or self._closed:
            raise FlightLogError(f"flight log {self.path} already started")
        if not self._overwrite:
            for candidate in (self.path, rotated_path(self.path, 1)):
                if candidate.exists():
                    raise FlightLogExistsError(f"refusing to overwrite existing log {candidate}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # exclusive create: the check above can race with another writer
            self._file = self._open_file(exclusive=not self._overwrite)
        except FileExistsError as exc:
            raise FlightLogExistsError(f"refusing to overwrite existing log {self.path}") from exc
        self._open = True
        if self._background:
            self._thread = threading.Thread(
                target=self._run, name=f"flightlog:{self.path.name}", daemon=True
            )
            self._thread.start()

    def close(self) -> None:
        """Write everything pending and finish the current file (idempotent)."""
        if not self._open:
            self._closed = True
            return
        self._open = False
        self._closed = True
        if self._thread is not None:
            self._queue.put(_STOP)
            self._wake.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._file is not None:
                try:
                    self._file.finish()
                except OSError as exc:
                    self._fail(exc)
                self._file = None

    def __enter__(self) -> FlightLogWriter:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- hot path --------------------------------------------------------------------------
    def write(self, topic: str, t_s: float, msg: Mapping[str, Any]) -> None:
        """Log ``msg`` on ``topic`` at ``t_s`` (monotonic seconds; also the MCAP log time).

        ``t_s`` is added to the message if it has no ``t_s`` field. Non-finite floats are
        logged as ``null``, numpy values as Python ones. The caller may reuse the dict once
        this returns (it is copied one level deep in background mode, serialised otherwise);
        values nested in it must not be changed afterwards. I/O failures never raise here:
        they are logged once, counted in :attr:`messages_dropped` and kept in :attr:`error`.
        In background mode a message that cannot be serialised is dropped and logged (it
        cannot raise from the writer thread); without, it raises ``TypeError``.

        :raises FlightLogError: the log is not open, or ``topic`` has no schema.
        """
        if not self._open:
            raise FlightLogError(f"flight log {self.path} is not open")
        if topic not in self._topics:
            raise FlightLogError(f"topic {topic!r} has no schema in the flight log")
        log_time_ns = int(t_s * 1e9) if t_s > 0 else 0
        if self.error is not None:
            self.messages_dropped += 1
            return
        if self._background:
            pending = self._queue.qsize()
            if pending >= self._max_pending:
                self.messages_dropped += 1
                return
            self.messages_written += 1
            self._queue.put((topic, log_time_ns, t_s, dict(msg)))
            if pending + 1 >= self._drain_batch:
                self._wake.set()
            return
        data = _dumps(msg if "t_s" in msg else {"t_s": t_s, **msg})
        self.messages_written += 1
        with self._lock:
            self._add(topic, log_time_ns, data)
            if self._clock() >= self._next_flush_s:
                self._flush_chunk()

    def flush(self, timeout_s: float = 5.0) -> None:
        """Close the chunk in progress now and push it to disk (waits for the thread)."""
        if not self._open:
            return
        if self._thread is not None:
            done = threading.Event()
            self._queue.put(done)
            self._wake.set()
            done.wait(timeout_s)
            return
        with self._lock:
            self._flush_chunk()

    # -- internals -------------------------------------------------------------------------
    def _open_file(self, *, exclusive: bool) -> _McapFile:
        path = rotated_path(self.path, self._file_index)
        f = _McapFile(
            path,
            topics=self._topics,
            config=self._config,
            t_s=self._clock(),
            chunk_size=self._chunk_size,
            compression=self._compression,
            fsync=self._fsync,
            file_index=self._file_index,
            exclusive=exclusive,
        )
        self.paths.append(path)
        self._next_flush_s = self._clock() + self._flush_interval_s
        _log.info("flight log %s opened", path)
        return f

    def _open_next_rotation(self) -> _McapFile:
        """The next rotated file; an index whose file exists (left by another run) is
        skipped, never overwritten."""
        for _ in range(_MAX_ROTATION_SKIPS):
            self._file_index += 1
            try:
                return self._open_file(exclusive=not self._overwrite)
            except FileExistsError:
                _log.warning(
                    "flight log %s exists, skipped", rotated_path(self.path, self._file_index)
                )
        raise FlightLogExistsError(f"no free rotation index for {self.path}")

    def _fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
            _log.error("flight log %s failed, logging stops: %s", self.path, exc)

    def _add(self, topic: str, log_time_ns: int, data: bytes) -> None:
        if self._file is None or self.error is not None:
            self.messages_dropped += 1
            return
        try:
            self._file.add(topic, log_time_ns, data)
        except (OSError, ValueError) as exc:
            self.messages_dropped += 1
            self._fail(exc)

    def _flush_chunk(self) -> None:
        self._next_flush_s = self._clock() + self._flush_interval_s
        if self._file is None or self.error is not None:
            return
        try:
            self._file.flush_chunk()
            if self._rotate_bytes is not None and self._file.size_bytes() > self._rotate_bytes:
                self._file.finish()
                self._file = None
                self._file = self._open_next_rotation()
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def _encode_and_add(
        self, topic: str, log_time_ns: int, t_s: float, msg: dict[str, Any]
    ) -> None:
        if "t_s" not in msg:
            msg = {"t_s": t_s, **msg}
        try:
            data = _dumps(msg)
        except (TypeError, ValueError, RecursionError) as exc:
            self.messages_dropped += 1
            _log.error("flight log: %s message not serialisable, dropped: %s", topic, exc)
            return
        self._add(topic, log_time_ns, data)

    def _run(self) -> None:
        """Writer thread: sleep until a batch is queued, a chunk is due, a flush or the close;
        then drain the queue (encode and add each message) and close the chunk if due."""
        _name_os_thread("flightlog")
        while True:
            self._wake.wait(max(0.0, self._next_flush_s - self._clock()))
            self._wake.clear()
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    return
                if isinstance(item, threading.Event):
                    self._flush_chunk()
                    item.set()
                else:
                    self._encode_and_add(*item)
            if self._clock() >= self._next_flush_s:
                self._flush_chunk()
