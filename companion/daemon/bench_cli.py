"""``companion bench [--json FILE]``: the daemon's hot path, measured over real sockets.

The daemon runs in its own process (``companion run``) with a config that points it at this
bench: the bench publishes 100 Hz mocap poses on zenoh (subject ``bench``, its own listen
port) and stands in for the autopilot with a pymavlink endpoint (PX4 HEARTBEATs, already
armed and in the air, ACKs every command, answers MPC_THR_HOVER). After ``takeoff`` (which then
only enters offboard), it measures for ``--duration-s``:

* latency from a pose published to the SET_ATTITUDE_TARGET it causes arriving at the stand-in
  autopilot (same host, one ``perf_counter`` clock): the first setpoint after each pose and
  before the next one (MAVSDK's own 20 Hz re-sends are thereby ignored); p50, p99, max;
* jitter of the setpoint stream: standard deviation and p99 of |Δt − 10 ms| of those arrivals;
* the daemon's CPU use (% of one core) and RSS (MB), via psutil.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.wire.pose import Pose, encode_pose
from companion.wire.session import open_session

__all__ = ["add_arguments", "run", "run_bench"]

_RATE_HZ = 100.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--duration-s", type=float, default=20.0, help="measurement time, s")


def _free_port(kind: int) -> int:
    import socket

    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _StandIn:
    """pymavlink stand-in autopilot: heartbeats, command ACKs, param answers, setpoint times."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
        )
        self.custom_mode = (4 << 16) | (3 << 24)  # PX4 auto.loiter (hold)
        self.arrivals: list[float] = []
        self.stop = threading.Event()

    def run(self) -> None:
        mav = self.m.mav
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.perf_counter()
            if now >= next_hb:
                mav.heartbeat_send(2, 12, 1 | 128, self.custom_mode, 4)
                mav.extended_sys_state_send(0, 2)
                mav.local_position_ned_send(0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
                next_hb = now + 0.2
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                self.arrivals.append(time.perf_counter())
            elif kind == "COMMAND_LONG":
                if int(msg.command) == 176:
                    self.custom_mode = int(msg.param2) << 16
                mav.command_ack_send(msg.command, 0)
            elif kind == "PARAM_REQUEST_READ":
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                if name.startswith("MPC_THR_HOVER"):
                    mav.param_value_send(b"MPC_THR_HOVER", 0.5, 9, 1, 0)


def run_bench(duration_s: float) -> dict[str, Any]:
    """Start the daemon against the bench, measure for ``duration_s``, return the results."""
    import psutil

    api_port = _free_port(2)  # SOCK_DGRAM
    z_listen = f"tcp/127.0.0.1:{_free_port(1)}"
    mission_listen = f"tcp/127.0.0.1:{_free_port(1)}"
    tmp = Path(tempfile.mkdtemp(prefix="companion-bench-"))
    cfg = tmp / "bench.toml"
    cfg.write_text(
        f'[vehicle]\nname = "bench"\nmavlink_url = "udpin://127.0.0.1:{api_port}"\n'
        f'[zenoh]\nconnect = ["{z_listen}"]\nlisten = ["{mission_listen}"]\n'
        f'[hover]\nsettle_s = 0.5\n[log]\ndirectory = "{tmp / "logs"}"\n'
    )
    session = open_session(listen=[z_listen])
    pub = session.declare_publisher("vicon/bench/pose")
    standin = _StandIn(api_port)
    t_stand = threading.Thread(target=standin.run, name="standin", daemon=True)
    t_stand.start()
    published: list[float] = []
    pub_stop = threading.Event()

    def publish() -> None:
        seq, t_next = 0, time.perf_counter()
        rng = np.random.default_rng(0)
        while not pub_stop.is_set():
            t_next += 1.0 / _RATE_HZ
            time.sleep(max(0.0, t_next - time.perf_counter()))
            seq += 1
            z = 1.0 + float(rng.normal(0.0, 0.0005))
            payload = encode_pose(
                Pose(seq=seq, t_us=time.time_ns() // 1000, x_m=0.0, y_m=0.0, z_m=z)
            )
            published.append(time.perf_counter())
            pub.put(payload)

    t_pub = threading.Thread(target=publish, name="publisher", daemon=True)
    t_pub.start()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=(tmp / "daemon-stderr.log").open("w"),
        text=True,
        env=env,
    )
    try:
        assert daemon.stdout is not None
        if "companion ready" not in daemon.stdout.readline():
            raise RuntimeError(f"daemon did not start; see {tmp / 'daemon-stderr.log'}")
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "mission",
                "takeoff",
                "1.0",
                "--vehicle",
                "bench",
                "--connect",
                mission_listen,
                "--json",
                "--timeout",
                "30",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        if out.returncode != 0:
            raise RuntimeError(f"takeoff failed: {out.stdout} {out.stderr}")
        proc = psutil.Process(daemon.pid)
        proc.cpu_percent(None)
        n_pub0, n_arr0 = len(published), len(standin.arrivals)
        time.sleep(duration_s)
        cpu = proc.cpu_percent(None)
        rss_mb = proc.memory_info().rss / 1e6
        pubs = np.array(published[n_pub0:])
        arrs = np.array(standin.arrivals[n_arr0:])
    finally:
        daemon.terminate()
        daemon.wait(timeout=10)
        pub_stop.set()
        standin.stop.set()
        t_pub.join(timeout=2)
        t_stand.join(timeout=2)
        pub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
    lat, resp = [], []
    idx = np.searchsorted(arrs, pubs, side="right")
    for k in range(len(pubs) - 1):
        i = idx[k]
        if i < len(arrs) and arrs[i] < pubs[k + 1]:
            lat.append(arrs[i] - pubs[k])
            resp.append(arrs[i])
    lat_ms = np.array(lat) * 1e3
    dev_ms = np.abs(np.diff(np.array(resp)) * 1e3 - 1e3 / _RATE_HZ)
    return {
        "duration_s": duration_s,
        "poses_published": len(pubs),
        "setpoints_matched": len(lat_ms),
        "latency_ms": {
            "p50": float(np.percentile(lat_ms, 50)),
            "p99": float(np.percentile(lat_ms, 99)),
            "max": float(np.max(lat_ms)),
        },
        "setpoint_jitter_ms": {
            "std": float(np.std(np.diff(np.array(resp)) * 1e3)),
            "p99_abs_dev": float(np.percentile(dev_ms, 99)),
        },
        "daemon_cpu_percent": float(cpu),
        "daemon_rss_mb": float(rss_mb),
        "targets": {"latency_p99_ms": 2.0, "cpu_percent": 10.0, "rss_mb": 120.0},
    }


def run(args: argparse.Namespace) -> int:
    res = run_bench(args.duration_s)
    text = json.dumps(res, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n", encoding="utf-8")
    return 0
