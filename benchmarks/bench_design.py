"""Design timings: lifted learning signal for 770 samples (target ≤ 0.5 s) and LMI synthesis
(target ≤ 5 s), on the paper preset.  Run: ``.venv/bin/python benchmarks/bench_design.py``.
"""

from __future__ import annotations

import os

# Small dense problems (770×770): multithreaded OpenBLAS only adds sync cost and, on a busy
# 2-core host, spikes the Cholesky from ~5 ms to ~1 s. Override by exporting the variable.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import statistics
import time
from collections.abc import Callable

import numpy as np

from companion.control.learning import design_learning_filter
from companion.control.preset import paper_preset


def _time(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    pre = paper_preset()
    e_p = np.ones(770)

    def lifted() -> None:
        d = design_learning_filter("lifted", pre.F, dt_s=pre.dt_s, horizon=770, norms=False)
        d.learning_signal(e_p)

    print(f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    cases: tuple[tuple[str, Callable[[], object], int, float], ...] = (
        ("lifted design + signal, 770 samples", lifted, 10, 0.5),
        (
            "LMI synthesis 'paper' (n=5)",
            lambda: design_learning_filter("paper", pre.F, dt_s=pre.dt_s),
            3,
            5.0,
        ),
        (
            "LMI synthesis 'weighted' (n=6)",
            lambda: design_learning_filter("weighted", pre.F, dt_s=pre.dt_s),
            3,
            5.0,
        ),
    )
    for name, fn, rep, target in cases:
        ts = _time(fn, rep)
        med = statistics.median(ts)
        verdict = "OK" if med <= target else "SLOW"
        print(
            f"{name:40s} median {med:.3f} s  max {max(ts):.3f} s  (target ≤ {target} s) {verdict}"
        )


if __name__ == "__main__":
    main()
