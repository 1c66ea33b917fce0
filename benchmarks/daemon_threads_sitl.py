"""The daemon's CPU per thread in a hover on the built-in SITL (real telemetry streams).

Usage::

    .venv/bin/python benchmarks/daemon_threads_sitl.py [--duration-s 20] [--json FILE]

``companion bench`` stands in for the autopilot with a pymavlink endpoint that streams almost
no telemetry; the SITL (``python -m sitl``) streams what PX4 does on its API link
(LOCAL_POSITION_NED, ATTITUDE_QUATERNION and ATTITUDE_TARGET at 50 Hz, ...), which is where
MAVSDK's threads and the event loop's telemetry hand-offs cost. This starts the SITL and
``companion run`` in their own processes (``tests/sitl_process.py``,
``tests/daemon_process.py``), takes off to 1 m, waits 3 s, then measures for ``--duration-s``:
the daemon's CPU per thread name (``/proc/<pid>/task/*/stat``, the main thread is ``main``),
its total CPU and RSS (psutil), the SITL's CPU and the machine's load. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

_REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(_REPO / "tests"))

from daemon_process import running_daemon  # noqa: E402
from sitl_process import running_sitl  # noqa: E402

from companion.bench.hot_path import thread_cpu_s, threads_breakdown  # noqa: E402


def measure(duration_s: float) -> dict[str, Any]:
    """Hover on the SITL and return the daemon's per-thread CPU over ``duration_s``."""
    tmp = Path(tempfile.mkdtemp(prefix="daemon-threads-"))
    with running_sitl() as sitl, running_daemon(sitl, tmp / "daemon") as d:
        rc, reply = d.mission("takeoff", "1.0", timeout_s=90)
        if rc != 0:
            raise RuntimeError(f"takeoff failed: {reply}")
        time.sleep(3.0)
        proc, sim = psutil.Process(d.process.pid), psutil.Process(sitl.process.pid)
        load_1min = os.getloadavg()[0]
        proc.cpu_percent(None)
        sim.cpu_percent(None)
        psutil.cpu_percent(None)
        before = thread_cpu_s(d.process.pid)
        t0 = time.perf_counter()
        time.sleep(duration_s)
        window_s = time.perf_counter() - t0
        after = thread_cpu_s(d.process.pid)
        return {
            "duration_s": round(window_s, 2),
            "daemon_cpu_percent": proc.cpu_percent(None),
            "daemon_rss_mb": round(proc.memory_info().rss / 1e6, 1),
            "sitl_cpu_percent": sim.cpu_percent(None),
            "machine_cpu_percent_of_one_core": psutil.cpu_percent(None) * (psutil.cpu_count() or 1),
            "load_1min_at_start": load_1min,
            "threads": threads_breakdown(before, after, window_s),
            "status": d.status(),
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--duration-s", type=float, default=20.0, help="measurement window, s")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    res = measure(args.duration_s)
    text = json.dumps(res, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
