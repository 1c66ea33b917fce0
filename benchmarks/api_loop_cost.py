"""What a bad-token mission-API request costs the event loop that runs the control loop.

Usage::

    PYTHONPATH=<tree> .venv/bin/python benchmarks/api_loop_cost.py [--n 2000] [--rate-hz 400]

Runs the mission API server of the tree on ``PYTHONPATH`` (with a token, so every request is
authenticated) on a real zenoh session on loopback, inside an asyncio loop that also runs a
10 ms probe (the control loop's stand-in: it records how late each wake-up is). Another
process sends ``--n`` requests signed with a wrong token at ``--rate-hz``; then the same
time passes idle. Prints the event-loop thread's CPU time per request (flood minus idle,
``time.thread_time`` on the loop thread), the whole process's CPU per request, and the probe's
lateness (median, p99, max) idle and under the flood. Logging goes to a file, as the daemon's
goes to the journal. The server's rate limit (when the tree has one) is raised so that every
request is parsed and checked, unless ``--keep-limits``.
"""

from __future__ import annotations

import argparse
import asyncio
import inspect
import logging
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_SENDER = r"""
import json, secrets, sys, time
from companion.wire.session import open_session
from companion.wire.signing import sign_request
connect, n, rate_hz = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
bodies = [json.dumps(sign_request({"v": 1, "cmd": "drop", "vehicle": "drone1",
          "mass_kg": 0.095}, secrets.token_hex(16).encode())).encode() for _ in range(n)]
s = open_session(connect=[connect], mode="client")
got = []
t_next = time.monotonic()
for b in bodies:
    s.get("companion/drone1/drop", lambda r: got.append(r.ok is not None), payload=b, timeout=5)
    t_next += 1.0 / rate_hz
    d = t_next - time.monotonic()
    if d > 0:
        time.sleep(d)
time.sleep(2.0)
print(json.dumps({"sent": n, "replies": sum(got)}))
s.close()
"""


class _Handler:
    async def takeoff(self, req: Any) -> dict[str, Any]:
        return {"accepted": True, "code": "ok"}

    drop = land = status = takeoff


async def _probe(samples: list[float], stop: asyncio.Event, period_s: float = 0.01) -> None:
    loop = asyncio.get_running_loop()
    t_next = loop.time() + period_s
    while not stop.is_set():
        await asyncio.sleep(max(0.0, t_next - loop.time()))
        samples.append(loop.time() - t_next)
        t_next += period_s


def _lateness(samples: list[float]) -> str:
    q = sorted(samples)
    p99 = q[int(0.99 * (len(q) - 1))]
    med_ms, p99_ms, max_ms = statistics.median(q) * 1e3, p99 * 1e3, q[-1] * 1e3
    return f"median {med_ms:.3f} ms, p99 {p99_ms:.3f} ms, max {max_ms:.3f} ms"


async def _main(n: int, rate_hz: float, keep_limits: bool) -> None:
    import socket

    from companion.daemon.auth import RequestAuthenticator
    from companion.daemon.mission_api import MissionApiServer
    from companion.wire.session import open_session

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    session = open_session(listen=[endpoint])
    kwargs: dict[str, Any] = {
        "session": session,
        "vehicle": "drone1",
        "handler": _Handler(),
        "authenticator": RequestAuthenticator(
            b"0123456789abcdef0123456789abcdef", vehicle="drone1"
        ),
    }
    params = inspect.signature(MissionApiServer).parameters
    if "rate_per_key_hz" in params and not keep_limits:
        kwargs.update(rate_per_key_hz=1e6, burst_per_key=10**6, max_in_flight=1024)
    if "max_pending" in params:
        kwargs.update(max_pending=10**6)
    try:
        async with MissionApiServer(**kwargs):
            phases: dict[str, tuple[float, float, list[float]]] = {}
            for phase in ("idle", "flood"):
                samples: list[float] = []
                stop = asyncio.Event()
                probe = asyncio.create_task(_probe(samples, stop))
                t_cpu, p_cpu, t0 = time.thread_time(), time.process_time(), time.monotonic()
                if phase == "flood":
                    out = await asyncio.to_thread(
                        subprocess.run,
                        [sys.executable, "-c", _SENDER, endpoint, str(n), str(rate_hz)],
                        capture_output=True, text=True, timeout=600,
                    )  # fmt: skip
                    print("sender:", out.stdout.strip() or out.stderr[-500:])
                else:
                    await asyncio.sleep(n / rate_hz + 2.0)
                stop.set()
                await probe
                phases[phase] = (
                    time.thread_time() - t_cpu,
                    time.process_time() - p_cpu,
                    samples,
                )
                print(f"{phase}: {time.monotonic() - t0:.1f} s, loop thread CPU "
                      f"{phases[phase][0]:.3f} s, process CPU {phases[phase][1]:.3f} s; probe "
                      f"lateness {_lateness(samples)}")  # fmt: skip
    finally:
        session.close()
    loop_us = (phases["flood"][0] - phases["idle"][0]) / n * 1e6
    proc_us = (phases["flood"][1] - phases["idle"][1]) / n * 1e6
    print(
        f"per bad-token request: event-loop thread {loop_us:.1f} µs, whole process {proc_us:.1f} µs"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--rate-hz", type=float, default=400.0)
    p.add_argument(
        "--keep-limits", action="store_true", help="the server's default rate limit and bounds"
    )
    args = p.parse_args()
    log_file = Path(tempfile.mkdtemp()) / "api.log"
    logging.basicConfig(filename=log_file, level=logging.INFO)
    import companion.daemon.mission_api as api

    print(f"server: {api.__file__}; log lines: {log_file}")
    asyncio.run(_main(args.n, args.rate_hz, args.keep_limits))
    print(f"log lines written: {sum(1 for _ in log_file.open())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
