"""Flight-log files on the vehicle: a repeated clock stamp never truncates a log, retention
deletes the oldest logs beyond its limits but never the current one, and takeoff/drop are
refused ``disk_full`` before the disk is full."""

from __future__ import annotations

import os
import time
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from companion.config import CompanionConfig
from companion.daemon.commands import MissionCommands
from companion.daemon.disk import disk_refusal
from companion.daemon.drop import DropSequence
from companion.daemon.state_store import PayloadState, VehicleState
from companion.flightlog import FlightLogExistsError, FlightLogWriter, read_flight_log
from companion.flightlog.files import enforce_retention, free_space_refusal, open_flight_log
from companion.wire.mission import TakeoffRequest

STAMP = datetime(2026, 12, 16, 12, 0, 0, 123456, tzinfo=UTC)
EVENT: dict[str, Any] = {"kind": "start"}


def _log(writer: FlightLogWriter, n: int) -> None:
    for i in range(n):
        writer.write("/event", float(i), {**EVENT, "i": i})


def test_same_stamp_keeps_both_logs(tmp_path: Path) -> None:
    """Two runs with the same clock stamp (a Pi's restored clock): two files, the first one
    intact — its messages all read back after the second run wrote its own."""
    a = open_flight_log(tmp_path, "drone1", now=STAMP, background=False)
    _log(a, 50)
    a.close()
    b = open_flight_log(tmp_path, "drone1", now=STAMP, background=False)
    _log(b, 7)
    b.close()
    assert a.path != b.path
    assert a.path.name == "flight-drone1-20261216T120000.123456Z-000.mcap"
    assert b.path.name == "flight-drone1-20261216T120000.123456Z-001.mcap"
    assert len(read_flight_log(a.path)["/event"]) == 50
    assert len(read_flight_log(b.path)["/event"]) == 7


def test_existing_file_of_the_name_is_never_overwritten(tmp_path: Path) -> None:
    """A file of the first name exists (not even a log): it is left as it was."""
    taken = tmp_path / "flight-drone1-20261216T120000.123456Z-000.mcap"
    taken.write_bytes(b"the crashed flight")
    w = open_flight_log(tmp_path, "drone1", now=STAMP, background=False)
    w.close()
    assert taken.read_bytes() == b"the crashed flight"
    assert w.path.name.endswith("-001.mcap")
    with pytest.raises(ValueError, match="never overwritten"):
        open_flight_log(tmp_path, "drone1", now=STAMP, overwrite=True)
    with pytest.raises(FlightLogExistsError):
        FlightLogWriter(taken, background=False).start()


def _file(directory: Path, name: str, size: int, age_s: float, now_s: float) -> Path:
    p = directory / name
    p.write_bytes(b"x" * size)
    os.utime(p, (now_s - age_s, now_s - age_s))
    return p


def test_retention_by_size_and_age_never_the_current_log(tmp_path: Path) -> None:
    now = time.time()
    mb = 1_000_000
    ancient = _file(tmp_path, "flight-drone1-a.mcap", 1 * mb, 200 * 86400.0, now)
    old = _file(tmp_path, "flight-drone1-b.mcap", 3 * mb, 30 * 86400.0, now)
    mid = _file(tmp_path, "flight-drone1-c.mcap", 3 * mb, 20 * 86400.0, now)
    new = _file(tmp_path, "flight-drone1-d.mcap", 3 * mb, 1 * 86400.0, now)
    other = _file(tmp_path, "notes.txt", 50 * mb, 400 * 86400.0, now)
    # the current log: the oldest file of all and over the size limit on its own
    current = _file(tmp_path, "flight-drone1-cur.mcap", 20 * mb, 500 * 86400.0, now)
    res = enforce_retention(
        tmp_path, max_total_bytes=27 * mb, max_age_s=90 * 86400.0, keep=[current], now_s=now
    )
    # ancient: too old; then old (the oldest left) while the total is above 27 MB
    assert set(res.deleted) == {ancient, old}
    assert res.freed_bytes == 4 * mb
    assert res.kept_bytes == 26 * mb
    assert current.exists()
    assert mid.exists()
    assert new.exists()
    assert other.exists()  # not a flight log


class _Statvfs:
    def __init__(self, free_bytes: int) -> None:
        self.f_frsize = 4096
        self.f_bavail = free_bytes // 4096


def test_free_space_refusal_threshold(tmp_path: Path) -> None:
    dirs = {"log": tmp_path, "state": tmp_path}
    assert free_space_refusal(dirs, min_free_bytes=100, statvfs=lambda _: _Statvfs(10**9)) is None
    why = free_space_refusal(dirs, min_free_bytes=10**9, statvfs=lambda _: _Statvfs(10**6))
    assert why is not None
    assert "below log.min_free_mb" in why
    assert free_space_refusal({"log": tmp_path / "nope"}, min_free_bytes=0) is not None


def _cfg(tmp_path: Path, min_free_mb: float) -> CompanionConfig:
    return CompanionConfig.model_validate(
        {
            "log": {"directory": str(tmp_path / "logs"), "min_free_mb": min_free_mb},
            "state": {"directory": str(tmp_path)},
        }
    )


def test_low_disk_refuses_takeoff_and_drop(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With 50 MB free and ``log.min_free_mb = 300``, a takeoff and a drop are refused
    ``disk_full`` before anything moves; with enough free space they pass the check."""
    (tmp_path / "logs").mkdir()
    cfg = _cfg(tmp_path, 300.0)
    monkeypatch.setattr(os, "statvfs", lambda _: _Statvfs(50 * 10**6))
    ref = disk_refusal(cfg)
    assert ref is not None
    assert ref["code"] == "disk_full"

    attached = VehicleState(payload=PayloadState.ATTACHED, vehicle="drone1")
    drops = DropSequence.__new__(DropSequence)
    drops.config = cfg
    drops.slot = SimpleNamespace(busy=None)  # type: ignore[assignment]
    drops.payload = SimpleNamespace(released=False, record=attached)  # type: ignore[assignment]
    refusal = drops.validate(0.095, "standard", "lifted")
    assert refusal is not None
    assert refusal["code"] == "disk_full", refusal

    cmds = MissionCommands.__new__(MissionCommands)
    cmds.config = cfg
    cmds.slot = SimpleNamespace(busy=None)  # type: ignore[assignment]
    cmds.link = SimpleNamespace(link_up=True)  # type: ignore[assignment]
    cmds.preflight_findings = []
    monkeypatch.setattr(MissionCommands, "_mocap_fresh", lambda self: True)
    reply = asyncio_run(cmds.takeoff(TakeoffRequest(v=1, cmd="takeoff", alt_m=1.0)))
    assert reply["code"] == "disk_full", reply

    monkeypatch.setattr(os, "statvfs", lambda _: _Statvfs(10**10))
    assert disk_refusal(cfg) is None


def asyncio_run(coro: Any) -> Any:
    import asyncio

    return asyncio.run(coro)
