"""Median time of one ``HybridDOB.step()`` (M, Q, limits, learning signal playing).

Run: ``.venv/bin/python benchmarks/bench_dob_step.py [--steps 100000]``. Target ≤ 20 µs.
Cases: the paper preset (eq. 34 P̂ and Q, M = Q·P̂⁻¹) and a thrust-mode-like third-order
P̂ (ZOH of 19.6/(s²(0.1 s + 1)), sampling zero reflected by ``stable_inverse``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from importlib import resources

import numpy as np
import scipy.signal

from companion.control import DiscreteTF, DobLimits, HybridDOB, stable_inverse

DT_S = 0.01


def _paper() -> tuple[DiscreteTF, DiscreteTF]:
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())
    p = DiscreteTF.from_z_inverse(e["P_hat"]["num"], e["P_hat"]["den"], DT_S)
    q = DiscreteTF.from_z_inverse(e["Q"]["num"], e["Q"]["den"], DT_S)
    return p, q


def _thrust() -> tuple[DiscreteTF, DiscreteTF]:
    num, den, _ = scipy.signal.cont2discrete(([19.6], [0.1, 1.0, 0.0, 0.0]), DT_S, method="zoh")
    return DiscreteTF(np.ravel(num), den, DT_S), _paper()[1]


def bench(name: str, p: DiscreteTF, q: DiscreteTF, steps: int) -> float:
    """Return the median step time in µs (timed one call at a time with perf_counter_ns)."""
    inv = stable_inverse(p, q)
    dob = HybridDOB(m=inv.m, q=inv.q, limits=DobLimits(max_abs=0.3, max_rate_per_s=5.0))
    rng = np.random.default_rng(0)
    z = [float(v) for v in 1.0 + 1e-3 * rng.standard_normal(steps)]
    dob.load_learning_signal(0.01 * np.sin(np.arange(steps) * 0.05))
    dob.reset_steady_state(1.0, 0.0)
    dob.start_learning_signal()
    times = [0] * steps
    clock = time.perf_counter_ns
    for k in range(steps):
        t0 = clock()
        dob.step(z[k], 0.0)
        times[k] = clock() - t0
    med_us = statistics.median(times) / 1e3
    p95_us = sorted(times)[int(0.95 * steps)] / 1e3
    print(
        f"{name:>14}: M order {inv.m.den.size - 1}, Q order {inv.q.den.size - 1}: "
        f"median {med_us:.2f} µs, p95 {p95_us:.2f} µs over {steps} steps"
    )
    return med_us


def main() -> None:
    """CLI entry point."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=100_000)
    args = ap.parse_args()
    worst = max(
        bench("paper preset", *_paper(), args.steps),
        bench("thrust 3rd-ord", *_thrust(), args.steps),
    )
    print(f"worst median {worst:.2f} µs (target ≤ 20 µs): {'OK' if worst <= 20 else 'SLOW'}")


if __name__ == "__main__":
    main()
