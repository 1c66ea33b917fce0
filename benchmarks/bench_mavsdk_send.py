"""Cost of the daemon's MAVSDK sends per pose, called directly on the event loop.

Run: ``.venv/bin/python benchmarks/bench_mavsdk_send.py [--n 500] [--period-s 0.01]``.

Connects MAVSDK (component COMPANION_COMPUTER, ``udpin``) to the pymavlink stand-in autopilot
of ``companion bench`` and times, ``--n`` times with ``--period-s`` of asyncio sleep between
(0.01 s: the 100 Hz hot path; 0: a tight loop with warm caches), the synchronous ctypes calls
``Mocap.set_vision_position_estimate`` and
:meth:`companion.daemon.vehicle_link.VehicleLink.send_attitude` (the quaternion, the JSON
fields and ``MavlinkDirect.send_message`` of a raw SET_ATTITUDE_TARGET: what the daemon sends),
next to ``Offboard.set_attitude`` (the offboard plugin, which the daemon no longer uses: it
re-sends on its own thread). Prints one JSON line: median, p90 and max per call in
microseconds.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import threading
import time
from typing import Any

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync

from companion.bench.hot_path import _free_port, _StandIn
from companion.config import load_config
from companion.daemon.vehicle_link import VehicleLink


def _stats_us(samples_s: list[float]) -> dict[str, float]:
    us = np.array(samples_s) * 1e6
    return {
        "median": round(float(np.median(us)), 1),
        "p90": round(float(np.percentile(us, 90)), 1),
        "max": round(float(np.max(us)), 1),
    }


async def measure(n: int, period_s: float) -> dict[str, Any]:
    """Time ``n`` pairs of sends ``period_s`` apart; return the statistics."""
    standin = _StandIn(port=_free_port(2))
    thread = threading.Thread(target=standin.run, daemon=True)
    thread.start()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{standin.port}")
        system = await mavsdk.first_autopilot(timeout_s=5.0)
        if system is None:
            raise RuntimeError("no stand-in autopilot")
        offboard, mocap = OffboardAsync(system), MocapAsync(system)  # kept alive: own plugins
        direct = MavlinkDirectAsync(system)
        off, moc = offboard._plugin, mocap._plugin
        link = VehicleLink(config=load_config(None))  # only its send path, on this system
        link._direct_sync, link.link_up = direct._plugin, True
        link._sysid = int(await system.get_system_id())
        cov = Covariance([math.nan])
        t_raw: list[float] = []
        t_vis: list[float] = []
        for i in range(n):
            t0 = time.perf_counter()
            link.send_attitude(roll_deg=1.0, pitch_deg=-2.0, yaw_deg=30.0, thrust=0.5 + 1e-5 * i)
            t1 = time.perf_counter()
            moc.set_vision_position_estimate(
                VisionPositionEstimate(i, PositionBody(0.0, 0.0, -1.0), AngleBody(0, 0, 0), cov)
            )
            t2 = time.perf_counter()
            t_raw.append(t1 - t0)
            t_vis.append(t2 - t1)
            await asyncio.sleep(period_s)
        t_att: list[float] = []
        for i in range(n):  # the offboard plugin afterwards: its re-sending starts here
            t0 = time.perf_counter()
            off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5 + 1e-5 * i))
            t_att.append(time.perf_counter() - t0)
            await asyncio.sleep(period_s)
    finally:
        standin.stop.set()
        mavsdk.destroy()
        thread.join(timeout=2)
    return {
        "n": n,
        "period_s": period_s,
        "raw_set_attitude_target_us": _stats_us(t_raw),
        "offboard_set_attitude_us": _stats_us(t_att),
        "set_vision_position_estimate_us": _stats_us(t_vis),
    }


def main() -> None:
    """CLI: print one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--period-s", type=float, default=0.01)
    args = ap.parse_args()
    print(json.dumps(asyncio.run(measure(args.n, args.period_s))))


if __name__ == "__main__":
    main()
