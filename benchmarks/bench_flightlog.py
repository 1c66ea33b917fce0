"""Per-message cost of FlightLogWriter.write() (json.dumps + enqueue) on the daemon's topics.

Run: .venv/bin/python benchmarks/bench_flightlog.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from companion.flightlog import FlightLogWriter


def main() -> None:
    msgs = []
    for k in range(5000):
        t = k * 0.01
        msgs.append(("/pose", t, {"t_s": t, "seq": k, "x_m": 0.0, "y_m": 0.0, "z_m": 1.0,
                                   "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}))
        msgs.append(("/dob", t, {"t_s": t, "dob": "standard", "mode": "thrust", "z_m": 1.0,
                                  "z_ref_m": 1.0, "u_a1": 0.0, "d_hat_o": 0.0, "d_hat_l": 0.0,
                                  "d_hat_a": 0.0, "u_a2": 0.0, "limited": False}))
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(5):
            with FlightLogWriter(Path(tmp) / f"cost{r}.mcap") as log:
                t0 = time.perf_counter()
                for topic, t, msg in msgs:
                    log.write(topic, t, msg)
                runs.append((time.perf_counter() - t0) / len(msgs) * 1e6)
    print(f"flight log write(): median {statistics.median(runs):.1f} us/message "
          f"over {len(runs)} runs of {len(msgs)} messages")


if __name__ == "__main__":
    main()
