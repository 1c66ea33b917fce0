"""Flight-log writer thread: batched wake-ups, encoding on the thread, equivalence with json."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from companion.flightlog import FlightLogWriter, read_flight_log
from companion.flightlog.writer import _dumps


def _pose(seq: int, t_s: float) -> dict[str, float | int]:
    return {"t_s": t_s, "seq": seq, "x_m": 0.1 * seq, "y_m": -0.2, "z_m": 1.0,
            "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}  # fmt: skip


def test_dumps_matches_json_dumps() -> None:
    """The cached encoder gives the bytes json.dumps gives, and nulls what JSON cannot hold."""
    msgs = [_pose(3, 1.25), {"kind": "limit", "nested": {"a": [1, 2.5, "x"]}, "ok": True}]
    for m in msgs:
        assert _dumps(m) == json.dumps(m, allow_nan=False, separators=(",", ":")).encode()
    assert json.loads(_dumps({"v": math.inf, "n": np.int64(4), "f": np.float32(0.5)})) == {
        "v": None,
        "n": 4,
        "f": 0.5,
    }


def test_background_writes_below_batch_reach_the_file_on_flush(tmp_path: Path) -> None:
    """Fewer messages than a batch are not woken for, but flush() writes them all, in order."""
    path = tmp_path / "a.mcap"
    with FlightLogWriter(path, drain_batch=1000, flush_interval_s=60.0) as log:
        for k in range(5):
            log.write("/pose", 10.0 + 0.01 * k, _pose(k, 10.0 + 0.01 * k))
        log.flush()
        assert log.messages_written == 5
    got = read_flight_log(path)["/pose"]
    assert [m["seq"] for _, m in got] == [0, 1, 2, 3, 4]
    assert [t for t, _ in got] == [m["t_s"] for _, m in got]


def test_full_batch_wakes_the_writer_thread(tmp_path: Path) -> None:
    """The write that completes a batch wakes the thread (no flush, chunk interval 60 s)."""
    with FlightLogWriter(tmp_path / "b.mcap", drain_batch=8, flush_interval_s=60.0) as log:
        for k in range(7):
            log.write("/pose", 1.0 + k, _pose(k, 1.0 + k))
        time.sleep(0.2)
        assert log._queue.qsize() == 7  # below a batch: the thread sleeps
        log.write("/pose", 9.0, _pose(8, 9.0))
        deadline = time.monotonic() + 5.0
        while log._queue.qsize() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert log._queue.qsize() == 0


def test_caller_may_reuse_the_dict(tmp_path: Path) -> None:
    """The message is copied at write(): changing the dict afterwards does not change the log."""
    path = tmp_path / "c.mcap"
    msg = _pose(1, 2.0)
    with FlightLogWriter(path, drain_batch=1000) as log:
        log.write("/pose", 2.0, msg)
        msg["seq"] = 99
        msg["z_m"] = -5.0
    (_, rec), = read_flight_log(path)["/pose"]  # fmt: skip
    assert rec["seq"] == 1
    assert rec["z_m"] == 1.0


def test_unserialisable_message_is_dropped_on_the_thread(tmp_path: Path) -> None:
    """A message json cannot encode is counted dropped; the thread goes on with the rest."""
    path = tmp_path / "d.mcap"
    with FlightLogWriter(path, drain_batch=1) as log:
        log.write("/event", 1.0, {"kind": "x", "bad": object()})
        log.write("/event", 2.0, {"kind": "y"})
        log.flush()
        assert log.messages_dropped == 1
        assert log.error is None
    events = read_flight_log(path)["/event"]
    assert [m["kind"] for _, m in events] == ["y"]
    assert events[0][1]["t_s"] == 2.0  # added by the writer thread
