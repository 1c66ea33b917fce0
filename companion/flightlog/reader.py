"""Tolerant flight-log reader: every message of every complete chunk, even without a footer.

A file the daemon did not finish (SIGKILL, power cut) ends inside a chunk. The summary
section is missing, so the indexed ``mcap`` reader cannot open it; this reader walks the
records from the start with mcap's :class:`~mcap.stream_reader.StreamReader`, decodes a chunk
only when it is complete and its CRC matches, and stops quietly at the first damaged record.

>>> import tempfile, pathlib
>>> from companion.flightlog import FlightLogWriter
>>> p = pathlib.Path(tempfile.mkdtemp()) / "f.mcap"
>>> with FlightLogWriter(p, config_snapshot={"rate_hz": 100}, background=False) as w:
...     w.write("/pose", 1.0, {"seq": 0, "x_m": 0, "y_m": 0, "z_m": 1.5,
...                            "qw": 1, "qx": 0, "qy": 0, "qz": 0})
>>> log = read_flight_log(p)
>>> log["/pose"][0][1]["z_m"], log.truncated
(1.5, False)
>>> topic_array(log, "/pose", "z_m")[1].tolist()
[1.5]
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from companion.flightlog.writer import FlightLogError, rotated_path

__all__ = ["FlightLog", "Record", "read_flight_log", "rotation_paths", "topic_array"]

_log = logging.getLogger(__name__)

_MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))

#: One logged message: ``(t_s, message_dict)``.
Record = tuple[float, dict[str, Any]]


class FlightLog(dict[str, list[Record]]):
    """Topic → list of ``(t_s, message)`` in file order, plus what the reader found.

    Attributes: ``paths`` (files read), ``schemas`` (topic → JSON Schema dict),
    ``truncated`` (a file ended without its footer or with a damaged chunk) and
    ``config`` (the first ``/config`` snapshot, ``{}`` if none).
    """

    def __init__(self) -> None:
        super().__init__()
        self.paths: list[Path] = []
        self.schemas: dict[str, dict[str, Any]] = {}
        self.truncated = False

    @property
    def config(self) -> dict[str, Any]:
        """The daemon's config snapshot (first ``/config`` message)."""
        records = self.get("/config", [])
        return records[0][1] if records else {}


def rotation_paths(path: str | os.PathLike[str]) -> list[Path]:
    """``path`` and the rotated files that follow it (``<stem>.1.mcap``, ...) that exist."""
    first = Path(path)
    out = [first]
    index = 1
    while (candidate := rotated_path(first, index)).exists():
        out.append(candidate)
        index += 1
    return out


def _read_one(path: Path, log: FlightLog) -> None:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    finished = False

    def add_message(msg: Message) -> None:
        channel = channels.get(msg.channel_id)
        if channel is None:
            return
        try:
            decoded = json.loads(msg.data) if channel.message_encoding == "json" else {}
        except ValueError:
            _log.warning("%s: undecodable message on %s skipped", path, channel.topic)
            return
        t_s = decoded.get("t_s") if isinstance(decoded, dict) else None
        if not isinstance(t_s, int | float):
            t_s = msg.log_time / 1e9
        log.setdefault(channel.topic, []).append((float(t_s), decoded))

    def add_record(record: object) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
            schema = schemas.get(record.schema_id)
            if schema is not None and schema.encoding == "jsonschema":
                log.schemas.setdefault(record.topic, json.loads(schema.data))
        elif isinstance(record, Message):
            add_message(record)

    with open(path, "rb") as f:
        magic = f.read(len(_MAGIC))
        if len(magic) == len(_MAGIC) and magic != _MAGIC:
            raise FlightLogError(f"{path} is not an MCAP file")
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)  # all or nothing
                    for r in inner:
                        add_record(r)
                elif isinstance(record, DataEnd | Footer):
                    finished = True
                    break
                else:
                    add_record(record)
        except (McapError, ValueError, EOFError, OSError, KeyError) as exc:
            _log.info("%s: stopped at a truncated or damaged record (%s)", path, exc)
        except Exception as exc:  # zstd/lz4 raise their own types on a cut-off frame
            _log.info("%s: stopped at an undecodable record (%s)", path, exc)
    if not finished:
        log.truncated = True
    log.paths.append(path)


def read_flight_log(path: str | os.PathLike[str], *, follow_rotation: bool = True) -> FlightLog:
    """Read a flight log (and, by default, the rotated files after it) into memory.

    Messages of a truncated final chunk are skipped; everything before it is returned.

    :raises FileNotFoundError: ``path`` does not exist.
    :raises FlightLogError: the file is not MCAP.
    """
    log = FlightLog()
    for p in rotation_paths(path) if follow_rotation else [Path(path)]:
        _read_one(p, log)
    return log


def topic_array(
    log: FlightLog,
    topic: str,
    field: str,
    *,
    where: Callable[[dict[str, Any]], bool] | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Times (s) and values of ``field`` on ``topic`` as float arrays (missing/null → NaN).

    ``where`` selects messages (e.g. ``lambda m: m["dob"] == "hybrid"``). Booleans become
    0.0/1.0. An absent topic gives two empty arrays.
    """
    t: list[float] = []
    v: list[float] = []
    for t_s, msg in log.get(topic, []):
        if where is not None and not where(msg):
            continue
        value = msg.get(field)
        t.append(t_s)
        v.append(float(value) if isinstance(value, int | float) else float("nan"))
    return np.asarray(t, dtype=np.float64), np.asarray(v, dtype=np.float64)
