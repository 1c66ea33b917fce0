"""Flight log: round trip through the real mcap reader, schemas, crash truncation, rotation."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from companion.flightlog import (
    TOPIC_SCHEMAS,
    TOPICS,
    FlightLogError,
    FlightLogWriter,
    read_flight_log,
    rotated_path,
    rotation_paths,
    topic_array,
)

CONFIG = {"vehicle": "drone1", "rate_hz": 100, "dob": {"mode": "thrust", "limit": 0.2}}


def sample_messages(n: int, t0_s: float = 100.0) -> list[tuple[str, float, dict[str, Any]]]:
    """n control ticks of /pose, /telemetry, /setpoint, /dob, /excitation (the first 50) plus
    one event and report."""
    out: list[tuple[str, float, dict[str, Any]]] = []
    for k in range(n):
        t = t0_s + 0.01 * k
        z = 1.5 + 0.01 * math.sin(k / 10)
        out.append(
            (
                "/pose",
                t,
                {
                    "t_s": t,
                    "seq": k,
                    "x_m": 0.0,
                    "y_m": 0.1,
                    "z_m": z,
                    "qw": 1.0,
                    "qx": 0.0,
                    "qy": 0.0,
                    "qz": 0.0,
                },
            )
        )
        out.append(
            (
                "/telemetry",
                t,
                {
                    "t_s": t,
                    "armed": True,
                    "flight_mode": "OFFBOARD",
                    "landed_state": "IN_AIR",
                    "x_ned_m": 0.1,
                    "y_ned_m": 0.0,
                    "z_ned_m": -z,
                    "vz_ned_m_s": 0.0,
                    "roll_deg": 0.1,
                    "pitch_deg": -0.1,
                    "yaw_deg": 90.0,
                },
            )
        )
        out.append(
            (
                "/setpoint",
                t,
                {
                    "t_s": t,
                    "mode": "thrust",
                    "thrust_norm": 0.55,
                    "roll_deg": 0.0,
                    "pitch_deg": 0.0,
                    "yaw_deg": 90.0,
                },
            )
        )
        out.append(
            (
                "/dob",
                t,
                {
                    "t_s": t,
                    "dob": "hybrid",
                    "mode": "thrust",
                    "z_m": z,
                    "z_ref_m": 1.5,
                    "u_a1": 0.01,
                    "d_hat_o": 0.001 * k,
                    "d_hat_l": 0.0,
                    "d_hat_a": 0.001 * k,
                    "u_a2": 0.01 - 0.001 * k,
                    "limited": False,
                },
            )
        )
        if k < 50:  # an identification excitation over the first 50 ticks
            r = 0.03 if (k // 7) % 2 else -0.03
            out.append(
                (
                    "/excitation",
                    t,
                    {"t_s": t, "seq": k, "r": r, "u": 0.01 + r, "z_m": z, "u_a1": 0.01},
                )
            )
        if k == n // 2:
            out.append(("/event", t, {"t_s": t, "kind": "drop_command", "mass_kg": 0.095}))
    out.append(
        (
            "/drop_report",
            t0_s + 0.01 * n,
            {"t_s": t0_s + 0.01 * n, "accepted": True, "code": "ok", "mass_kg": 0.095, "l2_m": 0.4},
        )
    )
    return out


def check_against_schema(schema: dict[str, Any], msg: dict[str, Any]) -> None:
    """Minimal JSON Schema check: required fields present, declared types and enums match."""
    types = {
        "number": (int, float),
        "integer": (int,),
        "string": (str,),
        "boolean": (bool,),
        "null": (type(None),),
        "object": (dict,),
    }
    for name in schema["required"]:
        assert name in msg, name
    for name, prop in schema["properties"].items():
        if name not in msg:
            continue
        allowed = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
        value = msg[name]
        ok = any(
            isinstance(value, types[t])
            and not (t in ("number", "integer") and isinstance(value, bool))
            for t in allowed
        )
        assert ok, (name, value, allowed)
        if "enum" in prop:
            assert value in prop["enum"]


def test_flightlog_schemas_valid() -> None:
    """Every architecture topic has a draft-07 object schema whose required fields exist."""
    assert TOPICS == (
        "/config",
        "/pose",
        "/telemetry",
        "/setpoint",
        "/dob",
        "/excitation",
        "/event",
        "/drop_report",
    )
    for topic, ts in TOPIC_SCHEMAS.items():
        doc = json.loads(ts.data())
        assert doc["$schema"].startswith("http://json-schema.org/draft-07")
        assert doc["type"] == "object"
        assert isinstance(doc["properties"], dict)
        assert set(doc["required"]) <= set(doc["properties"]), topic
        for prop in doc["properties"].values():
            assert "type" in prop


@pytest.mark.parametrize("background", [True, False])
def test_flightlog_round_trip_real_reader(tmp_path: Path, background: bool) -> None:
    """Messages read back with mcap's indexed reader equal what was written, record by record."""
    path = tmp_path / "flight.mcap"
    written = sample_messages(300)
    with FlightLogWriter(path, config_snapshot=CONFIG, background=background) as log:
        for topic, t, msg in written:
            log.write(topic, t, msg)
    assert log.paths == [path]
    assert log.messages_dropped == 0

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for topic, channel in channels.items():
            schema = summary.schemas[channel.schema_id]
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            assert json.loads(schema.data) == TOPIC_SCHEMAS[topic].schema
        records = [
            (ch.topic, m.log_time, json.loads(m.data))
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
    assert records[0][0] == "/config"
    assert records[0][2] == CONFIG
    expected = [(topic, int(t * 1e9), msg) for topic, t, msg in written]
    assert records[1:] == expected
    for topic, _, msg in records[1:]:
        check_against_schema(TOPIC_SCHEMAS[topic].schema, msg)
    assert summary.statistics is not None
    assert summary.statistics.message_count == len(written) + 1

    log2 = read_flight_log(path)
    assert not log2.truncated
    assert log2.config == CONFIG
    assert [(tp, t, m) for tp in TOPICS[1:] for t, m in log2.get(tp, [])] == sorted(
        ((tp, t, m) for tp, t, m in written), key=lambda r: TOPICS.index(r[0])
    )


def test_flightlog_write_details(tmp_path: Path) -> None:
    """t_s is added when missing; NaN becomes null; numpy scalars serialise."""
    path = tmp_path / "f.mcap"
    with FlightLogWriter(path, background=False) as log:
        log.write("/event", 5.0, {"kind": "limit", "value": np.float32(0.5), "n": np.int64(3)})
        log.write(
            "/pose",
            6.0,
            {"seq": 1, "x_m": math.nan, "y_m": 0, "z_m": 1, "qw": 1, "qx": 0, "qy": 0, "qz": 0},
        )
    read = read_flight_log(path)
    assert read["/event"] == [(5.0, {"t_s": 5.0, "kind": "limit", "value": 0.5, "n": 3})]
    assert read["/pose"][0][1]["x_m"] is None
    t, x = topic_array(read, "/pose", "x_m")
    assert t.tolist() == [6.0]
    assert math.isnan(x[0])
    assert read.schemas["/pose"]["title"] == "companion.Pose"


def test_flightlog_misuse_raises(tmp_path: Path) -> None:
    """Unknown topics, writes after close and overwriting an existing log are refused."""
    path = tmp_path / "f.mcap"
    log = FlightLogWriter(path, background=False)
    with pytest.raises(FlightLogError):
        log.write("/pose", 1.0, {})
    with log, pytest.raises(FlightLogError):
        log.write("/nope", 1.0, {})
    with pytest.raises(FlightLogError):
        log.write("/pose", 1.0, {})
    with pytest.raises(FlightLogError), FlightLogWriter(path):
        pass
    with FlightLogWriter(path, overwrite=True) as again:
        again.write("/event", 1.0, {"kind": "x"})
    assert len(read_flight_log(path)["/event"]) == 1


def test_flightlog_exception_in_block_finishes_file(tmp_path: Path) -> None:
    """An exception inside the with block still finishes the file (summary present)."""
    path = tmp_path / "f.mcap"

    def crash() -> None:
        with FlightLogWriter(path) as log:
            log.write("/event", 1.0, {"kind": "x"})
            raise RuntimeError("crash in the daemon")

    with pytest.raises(RuntimeError):
        crash()
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None


def test_flightlog_unfinished_copy_reads_complete_chunks(tmp_path: Path) -> None:
    """A copy of a file being written (no footer) reads back up to its last complete chunk."""
    path = tmp_path / "f.mcap"
    msgs = sample_messages(200)
    with FlightLogWriter(path, config_snapshot=CONFIG, background=False) as log:
        for topic, t, msg in msgs[:400]:
            log.write(topic, t, msg)
        log.flush()
        for topic, t, msg in msgs[400:600]:
            log.write(topic, t, msg)  # in the open chunk, not yet on disk
        crash = tmp_path / "crash.mcap"
        shutil.copyfile(path, crash)
        with open(crash, "rb") as f, pytest.raises(McapError):
            list(make_reader(f).iter_messages())  # the indexed reader needs the summary
        read = read_flight_log(crash)
        assert read.truncated
        assert read.config == CONFIG
        got = sorted((t, tp) for tp in TOPICS[1:] for t, _ in read.get(tp, []))
        assert got == sorted((t, tp) for tp, t, _ in msgs[:400])

        # cut the file at arbitrary offsets: always a clean prefix of chunks, never an error
        data = crash.read_bytes()
        counts = []
        for cut in range(0, len(data), max(1, len(data) // 37)):
            part = tmp_path / "part.mcap"
            part.write_bytes(data[:cut])
            r = read_flight_log(part)
            counts.append(sum(len(v) for v in r.values()))
            assert r.truncated
        assert counts == sorted(counts)
        assert counts[-1] <= 401


def test_flightlog_time_based_flush_without_messages(tmp_path: Path) -> None:
    """The writer thread closes the open chunk on time even when no message follows."""
    path = tmp_path / "f.mcap"
    with FlightLogWriter(path, flush_interval_s=0.1) as log:
        for k in range(10):
            log.write("/event", 1.0 + k, {"kind": "tick", "k": k})
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if len(read_flight_log(path).get("/event", [])) == 10:
                break
            time.sleep(0.02)
        assert len(read_flight_log(path)["/event"]) == 10


_CRASH_CHILD = textwrap.dedent(
    """
    import sys, time
    from companion.flightlog import FlightLogWriter
    with FlightLogWriter(sys.argv[1], config_snapshot={"child": True}) as log:
        k = 0
        next_s = time.monotonic()
        while True:
            t = time.monotonic()
            for topic in ("/pose", "/dob", "/setpoint"):
                log.write(topic, t, {"seq": k, "mode": "thrust", "dob": "hybrid"})
            if k % 10 == 0:
                print(k, t, flush=True)
            k += 1
            next_s += 0.01
            time.sleep(max(0.0, next_s - time.monotonic()))
    """
)


def test_flightlog_sigkill_loses_at_most_about_a_second(tmp_path: Path) -> None:
    """A writer killed with SIGKILL leaves a file readable up to its last chunk (≤ ~1 s lost)."""
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CRASH_CHILD, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    last_k, last_t = -1, 0.0
    try:
        for line in proc.stdout:
            k_str, t_str = line.split()
            last_k, last_t = int(k_str), float(t_str)
            if last_k >= 250:  # 2.5 s of 100 Hz ticks, 3 topics each
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    read = read_flight_log(path)
    assert read.truncated
    assert read.config == {"child": True}
    seqs = [m["seq"] for _, m in read["/pose"]]
    assert seqs == list(range(len(seqs)))  # a gapless prefix
    t_last_logged = read["/pose"][-1][0]
    assert last_t - t_last_logged <= 1.2, (last_t, t_last_logged)
    assert {len(read[t]) for t in ("/pose", "/dob", "/setpoint")} == {len(seqs)}


def test_flightlog_rotation(tmp_path: Path) -> None:
    """Past rotate_bytes the log continues in <stem>.<n>.mcap, each a complete, finished file."""
    path = tmp_path / "flight.mcap"
    now = [0.0]
    msgs = sample_messages(2000)
    with FlightLogWriter(
        path,
        config_snapshot=CONFIG,
        background=False,
        compression="none",
        rotate_bytes=100_000,
        flush_interval_s=0.5,
        clock=lambda: now[0],
    ) as log:
        for topic, t, msg in msgs:
            now[0] = t
            log.write(topic, t, msg)
    assert len(log.paths) >= 3
    assert log.paths == rotation_paths(path)
    assert log.paths[1] == rotated_path(path, 1) == tmp_path / "flight.1.mcap"
    for p in log.paths:
        with open(p, "rb") as f:
            reader = make_reader(f)
            first = next(iter(reader.iter_messages(log_time_order=False)))
            assert first[1].topic == "/config"
            assert json.loads(first[2].data) == CONFIG
            assert {c.topic for c in reader.get_summary().channels.values()} == set(TOPICS)
        assert p.stat().st_size < 100_000 + 60_000  # at most one interval past the limit
    merged = read_flight_log(path)
    assert not merged.truncated
    assert len(merged["/config"]) == len(log.paths)
    for topic in TOPICS[1:]:
        assert [m for _, m in merged[topic]] == [m for tp, _, m in msgs if tp == topic]
    only_first = read_flight_log(path, follow_rotation=False)
    assert len(only_first["/pose"]) < len(merged["/pose"])
