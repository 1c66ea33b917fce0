"""CPU use of the real-time SITL process (``python -m sitl``) in a hover.

Run: ``.venv/bin/python benchmarks/bench_sitl_realtime.py [--hover-s 20] [--autopilot px4]``.

Starts the SITL on free ports (``tests/sitl_process.py``), connects a pymavlink client on the
API link and a zenoh subscriber on the pose key (so every stream has a reader), arms, takes off
to 1 m with NAV_TAKEOFF, waits for the hover, then samples the SITL process's CPU time
(user + system, all threads, via psutil) over ``--hover-s`` seconds. Prints one JSON line:
CPU % of one core, poses received, the SITL's tick count. Target: < 20 % of one core.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil
from pymavlink import mavutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from sitl_process import running_sitl, sitl_zenoh_session

mavlink = mavutil.mavlink


def _command(conn: Any, command: int, *params: float) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if ack is not None and ack.command == command:
            return int(ack.result)
    return None


def _wait_alt(conn: Any, alt_m: float, timeout_s: float) -> float:
    deadline = time.monotonic() + timeout_s
    z = 0.0
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.2)
        if msg is not None:
            z = -float(msg.z)
            if abs(z - alt_m) < 0.05:
                return z
    raise RuntimeError(f"no hover at {alt_m} m (last {z:.3f} m)")


def measure(hover_s: float, autopilot: str) -> dict[str, Any]:
    """Fly to a 1 m hover and return the SITL's CPU figures over ``hover_s`` seconds."""
    with running_sitl(autopilot=autopilot, events=False) as sitl, \
            sitl_zenoh_session(sitl) as session:
        poses = [0]
        lock = threading.Lock()

        def on_pose(_sample: Any) -> None:
            with lock:
                poses[0] += 1

        subscriber = session.declare_subscriber(sitl.pose_key, on_pose)
        conn = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=250)
        try:
            conn.wait_heartbeat(timeout=5)
            if autopilot == "ardupilot":
                _command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
            assert _command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            alt_param = 1.0 if autopilot == "ardupilot" else math.nan
            if autopilot == "px4":
                conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.0,
                                        mavlink.MAV_PARAM_TYPE_REAL32)
                time.sleep(0.2)
            assert _command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                            math.nan, alt_param) == 0
            _wait_alt(conn, 1.0, 20.0)
            proc = psutil.Process(sitl.process.pid)
            cpu0, t0 = proc.cpu_times(), time.monotonic()
            with lock:
                poses0 = poses[0]
            end = t0 + hover_s
            while time.monotonic() < end:  # keep draining the link like a real client
                conn.recv_match(blocking=True, timeout=0.1)
            cpu1, t1 = proc.cpu_times(), time.monotonic()
            with lock:
                poses1 = poses[0]
        finally:
            conn.close()
            subscriber.undeclare()
    busy_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    return {
        "autopilot": autopilot,
        "hover_s": round(t1 - t0, 2),
        "cpu_percent_of_one_core": round(100.0 * busy_s / (t1 - t0), 1),
        "user_s": round(cpu1.user - cpu0.user, 2),
        "system_s": round(cpu1.system - cpu0.system, 2),
        "pose_rate_hz": round((poses1 - poses0) / (t1 - t0), 1),
        "target_percent": 20.0,
    }


def main() -> None:
    """CLI: print one JSON line with the measurement."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--hover-s", type=float, default=20.0)
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    args = ap.parse_args()
    print(json.dumps(measure(args.hover_s, args.autopilot)))


if __name__ == "__main__":
    main()
