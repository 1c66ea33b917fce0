"""A flood of bad-token mission-API requests against a running daemon, with its loop health.

Usage::

    .venv/bin/python benchmarks/auth_flood.py [--connect tcp/127.0.0.1:7448] [--vehicle drone1]
        [--rate-hz 200] [--duration-s 60] [--keys drop,status] [--kind bad_token]
        [--token-file /path/mission.token] [--report-s 1]

Sends ``--rate-hz`` requests per second, spread round-robin over ``--keys``
(``companion/<vehicle>/<key>``), without waiting for the replies. ``--kind``: ``bad_token``
(a well-formed request signed with a random token, each with a fresh nonce), ``nested``
(4000 B of nested JSON arrays) or ``garbage`` (512 random bytes). Every ``--report-s`` it asks
the daemon for ``status`` (signed with ``--token-file`` when given: a daemon with a token
answers nothing else) and prints one line: requests sent, replies by code, and the loop's
health since the start — control samples, ``missed_samples`` (mocap frames lost or
superseded), ``caught_up_samples``, and ``max_sample_gap_s`` when the daemon's status
reports it (the drop reply always does, for its window). The last line is the summary.
A plain script: it prints figures and judges nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import secrets
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

_REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(_REPO))

from companion.wire.session import open_session  # noqa: E402
from companion.wire.signing import sign_request  # noqa: E402
from mission import client  # noqa: E402

_HEALTH = ("samples", "missed_samples", "caught_up_samples", "max_sample_gap_s")


def flood_payloads(
    kind: str, keys: list[str], vehicle: str, n: int = 2000
) -> list[tuple[str, bytes]]:
    """``n`` (key, payload) pairs of ``kind``, round-robin over the command ``keys``."""
    out = []
    for i in range(n):
        cmd = keys[i % len(keys)]
        if kind == "bad_token":
            body = {"v": 1, "cmd": cmd, "vehicle": vehicle}
            if cmd == "drop":
                body["mass_kg"] = 0.095
            data = json.dumps(sign_request(body, secrets.token_hex(16).encode())).encode()
        elif kind == "nested":
            data = b"[" * 2000 + b"]" * 2000
        else:
            data = secrets.token_bytes(512)
        out.append((f"companion/{vehicle}/{cmd}", data))
    return out


class Flood:
    """Sends the payloads at ``rate_hz`` from its own thread (its own zenoh client session);
    counts replies by code. Also used by ``flood_drop.py`` and ``soak.py``."""

    def __init__(self, connect: str, payloads: list[tuple[str, bytes]], rate_hz: float) -> None:
        self._session = open_session(connect=[connect], mode="client")
        self._payloads = payloads
        self._period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.sent = 0
        self.codes: Counter[str] = Counter()
        self._thread = threading.Thread(target=self._run, name="flood", daemon=True)

    def _on_reply(self, reply: Any) -> None:
        if reply.ok is None:
            code = "no_reply"
        else:
            try:
                code = str(json.loads(reply.ok.payload.to_bytes()).get("code"))
            except ValueError:
                code = "not_json"
        with self._lock:
            self.codes[code] += 1

    def _run(self) -> None:
        t_next = time.monotonic()
        i = 0
        while not self._stop.is_set():
            key, data = self._payloads[i % len(self._payloads)]
            self._session.get(key, self._on_reply, payload=data, timeout=5.0)
            i += 1
            self.sent = i
            t_next += self._period_s
            delay_s = t_next - time.monotonic()
            if delay_s > 0:
                time.sleep(delay_s)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        time.sleep(1.0)  # late replies
        self._session.close()  # type: ignore[no-untyped-call]  # zenoh stub

    def snapshot(self) -> tuple[int, dict[str, int]]:
        with self._lock:
            return self.sent, dict(self.codes)


def _status(args: argparse.Namespace, token: bytes | None) -> dict[str, Any]:
    try:
        return asyncio.run(
            client.request(
                "status", {}, vehicle=args.vehicle, connect=args.connect, timeout_s=3.0,
                token=token,
            )
        )  # fmt: skip
    except client.MissionError as exc:
        return {"code": str(exc.code), "error": str(exc)}


def _health(st: dict[str, Any], first: dict[str, Any]) -> str:
    parts = []
    for name in _HEALTH:
        value = st.get(name)
        if value is None:
            parts.append(f"{name}=n/a")
        elif name == "max_sample_gap_s":
            parts.append(f"{name}={float(value):.4f}")
        else:
            parts.append(f"{name}=+{int(value) - int(first.get(name) or 0)}")
    return " ".join(parts)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--connect", default=client.DEFAULT_CONNECT)
    p.add_argument("--vehicle", default=client.DEFAULT_VEHICLE)
    p.add_argument("--rate-hz", type=float, default=200.0)
    p.add_argument("--duration-s", type=float, default=60.0)
    p.add_argument("--keys", default="drop,status")
    p.add_argument("--kind", choices=("bad_token", "nested", "garbage"), default="bad_token")
    p.add_argument("--token-file", default=None, help="the vehicle token, to read status")
    p.add_argument("--report-s", type=float, default=1.0)
    args = p.parse_args(argv)
    token = client.read_token_file(args.token_file) if args.token_file else None
    first = _status(args, token)
    if first.get("code") != "ok":
        print(f"status not readable before the flood: {first}", flush=True)
        return 2
    payloads = flood_payloads(args.kind, args.keys.split(","), args.vehicle)
    flood = Flood(args.connect, payloads, args.rate_hz)
    print(
        f"flood: {args.kind} at {args.rate_hz:g}/s on {args.keys} for {args.duration_s:g} s; "
        f"before: {_health(first, first)}",
        flush=True,
    )
    t0 = time.monotonic()
    flood.start()
    st: dict[str, Any] = first
    status_latency_s: list[float] = []
    try:
        while (elapsed_s := time.monotonic() - t0) < args.duration_s:
            time.sleep(min(args.report_s, max(0.0, args.duration_s - elapsed_s)))
            ts = time.monotonic()
            st = _status(args, token)
            status_latency_s.append(time.monotonic() - ts)
            sent, codes = flood.snapshot()
            print(
                f"t={time.monotonic() - t0:6.1f}s sent={sent} replies={codes} "
                f"status={st.get('code')} ({status_latency_s[-1] * 1e3:.0f} ms) "
                f"{_health(st, first) if st.get('code') == 'ok' else st.get('error')}",
                flush=True,
            )
    finally:
        flood.stop()
    sent, codes = flood.snapshot()
    elapsed_s = time.monotonic() - t0
    worst_ms = max(status_latency_s, default=float("nan")) * 1e3
    print(
        f"summary: sent={sent} in {elapsed_s:.1f} s ({sent / elapsed_s:.0f}/s) replies={codes} "
        f"status worst {worst_ms:.0f} ms; "
        f"{_health(st, first) if st.get('code') == 'ok' else 'last status failed'}; "
        f"failsafe={st.get('failsafe')} controlling={st.get('controlling')}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
