"""Cost of the daemon's two MAVSDK sends per pose, called directly on the event loop.

Run: ``.venv/bin/python benchmarks/bench_mavsdk_send.py [--n 500] [--period-s 0.01]``.

Connects MAVSDK (component COMPANION_COMPUTER, ``udpin``) to the pymavlink stand-in autopilot
of ``companion bench`` and times, ``--n`` times with ``--period-s`` of asyncio sleep between
(0.01 s: the 100 Hz hot path; 0: a tight loop with warm caches), the synchronous ctypes calls
``Offboard.set_attitude`` and ``Mocap.set_vision_position_estimate`` that
:class:`companion.daemon.vehicle_link.VehicleLink` uses. Prints one JSON line: median, p90
and max per call in microseconds.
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
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync

from companion.bench.hot_path import _free_port, _StandIn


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
        off, moc = offboard._plugin, mocap._plugin
        cov = Covariance([math.nan])
        t_att: list[float] = []
        t_vis: list[float] = []
        for i in range(n):
            t0 = time.perf_counter()
            off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5 + 1e-5 * i))
            t1 = time.perf_counter()
            moc.set_vision_position_estimate(
                VisionPositionEstimate(i, PositionBody(0.0, 0.0, -1.0), AngleBody(0, 0, 0), cov)
            )
            t2 = time.perf_counter()
            t_att.append(t1 - t0)
            t_vis.append(t2 - t1)
            await asyncio.sleep(period_s)
    finally:
        standin.stop.set()
        mavsdk.destroy()
        thread.join(timeout=2)
    return {
        "n": n,
        "period_s": period_s,
        "set_attitude_us": _stats_us(t_att),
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
