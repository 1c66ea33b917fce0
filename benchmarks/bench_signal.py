"""Benchmark: one mass's learning signal without torch, and the predictor's peak RSS.

Usage: ``.venv/bin/python benchmarks/bench_signal.py [--method lifted] [--repeat 50]``

1. Signal time: the design (P̂, C, M, Q of the daemon's default thrust config, learning filter,
   impulse responses) is built once, as at the daemon's start-up; then
   ``compute_learning_signal`` (d_p → e_p → d_l → e_a) is timed for ``--repeat`` masses
   (target ≤ 50 ms), plus a cold provider ``get`` (compute + atomic, fsynced cache write) and
   a warm ``get`` from a new provider (cache read + checksum).
2. Peak RSS (``VmHWM``) of fresh subprocesses: (a) importing only the inference path and
   predicting one mass (target ≤ 60 MB); (b) the whole learning-signal path (scipy, python-
   control via the control core). Both check that torch was never imported.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_RSS_CODE = {
    "inference_only": (
        "from companion.predictor.inference import Predictor\n"
        "p = Predictor.load(); p.predict(0.095)\n"
    ),
    "signal_path": (
        "from companion.config import CompanionConfig\n"
        "from companion.predictor.inference import Predictor\n"
        "from companion.predictor.provider import signal_design_for_config\n"
        "from companion.predictor.signals import compute_learning_signal\n"
        "d = signal_design_for_config(CompanionConfig(), hover_thrust=0.5, method='{method}')\n"
        "compute_learning_signal(d, Predictor.load(), 0.095)\n"
    ),
}
# VmHWM (peak resident set of this address space), not ru_maxrss: Linux carries ru_maxrss
# across fork+exec, so a child of a large parent would report the parent's peak.
_RSS_TAIL = (
    "import sys, json\n"
    "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
    "print(json.dumps({'rss_mb': int(hwm.split()[1]) / 1024,"
    " 'torch': 'torch' in sys.modules, 'scipy': 'scipy' in sys.modules}))\n"
)


def peak_rss(code: str) -> dict[str, float | bool]:
    """Run ``code`` in a fresh interpreter; its peak RSS (MB) and what it imported."""
    out = subprocess.run(
        [sys.executable, "-c", code + _RSS_TAIL],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    result: dict[str, float | bool] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--method", default="lifted", choices=("paper", "weighted", "lifted"))
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()

    from companion.config import CompanionConfig
    from companion.predictor.cache import SignalCache
    from companion.predictor.inference import Predictor
    from companion.predictor.provider import signal_design_for_config
    from companion.predictor.signals import LearningSignalProvider, compute_learning_signal

    t0 = time.perf_counter()
    design = signal_design_for_config(CompanionConfig(), hover_thrust=0.5, method=args.method)
    _ = design.learning, design.impulse_responses
    predictor = Predictor.load()
    setup_s = time.perf_counter() - t0
    lo, hi = predictor.mass_range_kg
    masses = [lo + (hi - lo) * (k + 0.5) / args.repeat for k in range(args.repeat)]
    compute_learning_signal(design, predictor, masses[0])  # warm-up
    times = []
    for m in masses:
        t = time.perf_counter()
        compute_learning_signal(design, predictor, m)
        times.append(time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as tmp:
        cache = SignalCache(Path(tmp))
        prov = LearningSignalProvider(design, predictor, cache)
        t = time.perf_counter()
        prov.get(0.095)
        cold_s = time.perf_counter() - t
        prov2 = LearningSignalProvider(design, predictor, cache)
        t = time.perf_counter()
        prov2.get(0.095)
        warm_s = time.perf_counter() - t
    result = {
        "method": args.method,
        "design_setup_s": round(setup_s, 3),
        "signal_ms": {
            "median": round(1e3 * statistics.median(times), 2),
            "max": round(1e3 * max(times), 2),
            "n": len(times),
        },
        "provider_cold_get_ms": round(1e3 * cold_s, 2),
        "provider_cached_get_ms": round(1e3 * warm_s, 2),
        "torch_imported": "torch" in sys.modules,
        "rss": {
            "inference_only": peak_rss(_RSS_CODE["inference_only"]),
            "signal_path": peak_rss(_RSS_CODE["signal_path"].format(method=args.method)),
        },
        "targets": {"signal_ms": 50, "inference_rss_mb": 60},
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
