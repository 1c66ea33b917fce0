"""The minimal pose → setpoint loop that ``companion bench`` compares the daemon against.

``python -m companion.bench.minimal_loop --connect ENDPOINT --key KEY --mavlink URL
--trace FILE``: a zenoh subscriber on the mocap key whose callback decodes each pose and sends
one pymavlink SET_ATTITUDE_TARGET (level attitude, hover thrust 0.5) to the autopilot, on the
zenoh callback thread. Nothing else: no event loop, no telemetry, no log, no heartbeat of its
own. It is the floor for what a Python companion using these two libraries can cost; the bench
runs it against the same stand-in autopilot and pose stream as the daemon, right after it.

It waits for the autopilot's first HEARTBEAT (a ``udpin`` link learns where to send from it),
prints ``baseline ready`` and runs until SIGTERM or SIGINT. It then writes ``--trace``: one
row per pose, ``(seq, t_rx_s, t_sent_s)``, float64, ``t_rx_s`` taken on entry to the callback
and ``t_sent_s`` when the send call has returned (``time.monotonic``, the clock of
``time.perf_counter`` on Linux, so the bench can compare them with its own times).

Imports only zenoh, pymavlink, numpy and :mod:`companion.wire.pose`, so its RSS is that of the
libraries.
"""

from __future__ import annotations

import argparse
import signal
import threading
import time
from array import array
from pathlib import Path
from typing import Any

__all__ = ["main"]

_MAX_ROWS = 3 * 1_000_000  # 10⁶ poses: 2.8 h at 100 Hz


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--connect", required=True, help="zenoh endpoint of the pose publisher")
    ap.add_argument("--key", required=True, help="mocap key, e.g. vicon/bench/pose")
    ap.add_argument("--mavlink", required=True, help="pymavlink URL, e.g. udpin:127.0.0.1:14540")
    ap.add_argument("--trace", type=Path, required=True, help="write the timing rows here")
    ap.add_argument("--heartbeat-timeout-s", type=float, default=10.0)
    args = ap.parse_args(argv)

    from pymavlink import mavutil

    from companion.wire.pose import decode_pose
    from companion.wire.session import open_session

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    m = mavutil.mavlink_connection(args.mavlink, source_system=1, source_component=191)
    if m.wait_heartbeat(timeout=args.heartbeat_timeout_s) is None:
        print("baseline: no heartbeat", flush=True)
        return 2
    mav = m.mav
    q_level = [1.0, 0.0, 0.0, 0.0]
    rows = array("d")
    monotonic = time.monotonic

    def on_pose(sample: Any) -> None:
        t_rx = monotonic()
        pose = decode_pose(sample.payload.to_bytes())
        mav.set_attitude_target_send(
            pose.t_us // 1000 & 0xFFFFFFFF, 1, 1, 0b00000111, q_level, 0.0, 0.0, 0.0, 0.5
        )
        if len(rows) < _MAX_ROWS:
            rows.extend((pose.seq, t_rx, monotonic()))

    session = open_session(connect=[args.connect])
    sub = session.declare_subscriber(args.key, on_pose)
    print("baseline ready", flush=True)
    while not stop.wait(0.5):
        pass
    sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub
    session.close()  # type: ignore[no-untyped-call]  # zenoh stub
    with args.trace.open("wb") as f:
        rows.tofile(f)
    m.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
