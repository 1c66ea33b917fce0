"""``companion precompute --masses 0.05:0.19:0.005``: fill the learning-signal cache.

Masses: ``start:stop:step`` ranges (inclusive of ``stop``) and comma lists, combined freely
(``0.05:0.1:0.01,0.145``), in kg. The design is the daemon's for ``--config`` (mode, method,
limits) with the autopilot's hover thrust ``--hover-thrust`` (default: the config's
``vehicle.fallback_hover_thrust``). Torch is never imported.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

__all__ = ["add_arguments", "parse_masses", "run"]


def parse_masses(spec: str) -> list[float]:
    """Masses (kg) from ranges ``a:b:s`` (inclusive) and comma lists; sorted, unique.

    >>> parse_masses("0.05:0.07:0.01,0.145")
    [0.05, 0.06, 0.07, 0.145]
    """
    out: set[float] = set()
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        if ":" in part:
            fields = [float(v) for v in part.split(":")]
            if len(fields) != 3 or fields[2] <= 0:
                raise ValueError(f"bad mass range {part!r}: use start:stop:step, step > 0")
            a, b, s = fields
            n = int(np.floor((b - a) / s + 1e-9))
            out.update(round(a + k * s, 9) for k in range(n + 1))
        else:
            out.add(round(float(part), 9))
    return sorted(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    parser.add_argument("--masses", default="0.05:0.19:0.005", help="kg: a:b:step and lists")
    parser.add_argument("--config", type=Path, default=None, help="daemon TOML config")
    parser.add_argument("--method", default=None, help="learning-filter method override")
    parser.add_argument("--hover-thrust", type=float, default=None, help="normalised 0..1")
    parser.add_argument(
        "--weights", type=Path, default=None, help="predictor .npz (LSTM or release model)"
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help="cache directory")
    parser.add_argument("--resolution-kg", type=float, default=0.001, help="mass grid, kg")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Compute every missing mass; print hit/miss counts and timings."""
    from companion.config import load_config
    from companion.predictor.cache import SignalCache
    from companion.predictor.provider import signal_design_for_config
    from companion.predictor.release_model import load_predictor
    from companion.predictor.signals import LearningSignalProvider

    cfg = load_config(args.config)
    hover = args.hover_thrust or cfg.vehicle.fallback_hover_thrust
    design = signal_design_for_config(cfg, hover_thrust=hover, method=args.method)
    predictor = load_predictor(args.weights)
    cache = SignalCache(args.cache_dir, mass_resolution_kg=args.resolution_kg)
    provider = LearningSignalProvider(design, predictor, cache)
    masses = parse_masses(args.masses)
    lo, hi = predictor.mass_range_kg
    outside = [m for m in masses if not lo - 1e-9 <= m <= hi + 1e-9]
    if outside:
        print(
            f"refusing masses outside the predictor's trained range [{lo:g}, {hi:g}] kg: "
            + ", ".join(f"{m:g}" for m in outside)
        )
        return 2
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    for m in tqdm(masses, desc="signals", unit="mass", disable=args.no_progress):
        provider.get(m)
        status = provider.last_status.value if provider.last_status else "?"
        counts[status] = counts.get(status, 0) + 1
    wall = time.perf_counter() - t0
    print(
        f"{len(masses)} masses ({design.mode}, {design.method}) in {wall:.2f} s: "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    )
    print(f"cache: {cache.directory} (key {provider.key[:16]}…)")
    return 0
