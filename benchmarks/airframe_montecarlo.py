"""Monte Carlo over airframes: the whole ``companion experiment --stack sim --plant FILE`` on
airframes drawn across the built-in SITL's parameter ranges.

Each airframe is a plant TOML drawn uniformly (time constants log-uniformly) within
:data:`AIRFRAME_BOUNDS` (inside ``sitl.config.PlantConfig``'s validated bounds), and the
experiment runs end to end on it as a separate process — identification, design of every
learning-filter method, dataset, training, signals, flights — exactly the command a user
types. Printed: one row per airframe (its draw, the exit status, the methods that failed,
hybrid/standard l2 per method) and the distribution (median, worst) of the lifted
hybrid/standard l2 over the airframes that completed.

::

    python benchmarks/airframe_montecarlo.py --n 20 --out /tmp/airframes \\
        --dataset-size 12 --iterations 60

Small ``--dataset-size`` / ``--iterations`` keep one airframe at ~1–2 min on two cores; an
airframe whose ``report.json`` exists in ``--out`` is not rerun (``--fresh`` reruns all).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

#: name -> (low, high, "lin" | "log"): drawn per airframe. Everything else stays the default.
AIRFRAME_BOUNDS: dict[str, tuple[float, float, str]] = {
    "drone_mass_kg": (0.9, 2.4, "lin"),
    "thrust_to_weight": (1.6, 3.0, "lin"),
    "thrust_curve_quadratic": (0.0, 0.6, "lin"),
    "motor_time_constant_s": (0.02, 0.15, "log"),
    "attitude_time_constant_s": (0.04, 0.15, "log"),
    "drag_coefficient": (0.1, 0.5, "lin"),
    "drag_quadratic_coefficient": (0.02, 0.1, "lin"),
    "mocap_noise_m": (0.0002, 0.0015, "log"),
}
METHODS = ("paper", "weighted", "lifted")


def draw_airframe(rng: np.random.Generator) -> dict[str, float]:
    """One airframe within :data:`AIRFRAME_BOUNDS`."""
    out: dict[str, float] = {}
    for name, (lo, hi, kind) in AIRFRAME_BOUNDS.items():
        if kind == "log":
            out[name] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        else:
            out[name] = float(rng.uniform(lo, hi))
    return out


def _run_one(i: int, draw: dict[str, float], args: argparse.Namespace) -> dict[str, Any]:
    d = args.out / f"airframe_{i:02d}"
    d.mkdir(parents=True, exist_ok=True)
    plant = d / "plant.toml"
    plant.write_text("".join(f"{k} = {v!r}\n" for k, v in draw.items()))
    report_path = d / "out" / "report.json"
    t0 = time.monotonic()
    rc = 0
    if args.fresh or not report_path.exists():
        cmd = [
            sys.executable, "-m", "companion", "experiment", "--stack", "sim",
            "--plant", str(plant), "--out", str(d / "out"),
            "--dataset-size", str(args.dataset_size), "--iterations", str(args.iterations),
            "--masses", args.masses, "--seed", str(args.seed), "--no-figures", "--no-progress",
        ]  # fmt: skip
        with open(d / "experiment.log", "w") as logf:
            rc = subprocess.run(cmd, stdout=logf, stderr=subprocess.STDOUT, check=False).returncode
    row: dict[str, Any] = {"airframe": i, "draw": draw, "rc": rc, "wall_s": time.monotonic() - t0}
    if rc != 0 or not report_path.exists():
        tail = (d / "experiment.log").read_text().strip().splitlines()[-1:] or [""]
        row["error"] = tail[0][:200]
        return row
    rep = json.loads(report_path.read_text())
    row["failed_methods"] = sorted(rep.get("failed_methods", {}))
    row["ident_order"] = rep["design"]["identification"]["order"]
    row["ident_vaf"] = rep["design"]["identification"]["holdout_vaf_percent"]
    row["dob_loop_stable"] = rep["design"]["identification"].get("dob_loop_stable")
    ratios: dict[str, list[float | None]] = {}
    for r in rep["ratios"]:
        ratios.setdefault(r["method"], []).append(r["hybrid_over_standard_l2_m"])
    row["hyb_std_l2"] = {m: _worst(v) for m, v in ratios.items()}
    row["std_none_l2"] = _worst([r["standard_over_none_l2_m"] for r in rep["ratios"]])
    row["reported_methods"] = sorted(
        {str(c["method"]) for c in rep["cases"] if c["dob"] == "hybrid"}
    )
    return row


def _worst(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return max(vals) if vals else None


def _f(x: Any, nd: int = 3) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=20, help="airframes")
    p.add_argument("--seed", type=int, default=0, help="draw seed (and the experiment's)")
    p.add_argument("--out", type=Path, default=Path("airframe-montecarlo"))
    p.add_argument("--dataset-size", type=int, default=12)
    p.add_argument("--iterations", type=int, default=60)
    p.add_argument("--masses", default="0.095", help="kg, comma list (per experiment)")
    p.add_argument("--fresh", action="store_true", help="rerun airframes already done")
    args = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rng = np.random.default_rng(args.seed)
    draws = [draw_airframe(rng) for _ in range(args.n)]
    rows = []
    for i, draw in enumerate(draws):
        row = _run_one(i, draw, args)
        rows.append(row)
        print(
            f"airframe {i:2d}: rc {row['rc']}, {row['wall_s']:.0f} s, lifted hyb/std l2 "
            f"{_f(row.get('hyb_std_l2', {}).get('lifted'))}, failed {row.get('failed_methods')}",
            flush=True,
        )
    (args.out / "montecarlo.json").write_text(json.dumps(rows, indent=1) + "\n")
    head = (
        f"{'#':>2} {'mass kg':>7} {'T/W':>5} {'tau_m s':>7} {'tau_att':>7} {'rc':>2} "
        f"{'order':>7} {'VAF %':>6} {'std/none':>8} "
        + " ".join(f"{m:>8}" for m in METHODS)
        + "  failed"
    )
    print()
    print("hybrid/standard l2 per method (worst over masses); failed: methods whose design failed")
    print(head)
    for r in rows:
        d = r["draw"]
        o = r.get("ident_order")
        order = "—" if o is None else f"{o['na']},{o['nb']},{o['nk']}"
        hs = r.get("hyb_std_l2", {})
        print(
            f"{r['airframe']:>2} {d['drone_mass_kg']:7.3f} {d['thrust_to_weight']:5.2f} "
            f"{d['motor_time_constant_s']:7.3f} {d['attitude_time_constant_s']:7.3f} "
            f"{r['rc']:>2} {order:>7} "
            f"{_f(r.get('ident_vaf'), 1):>6} {_f(r.get('std_none_l2')):>8} "
            + " ".join(
                f"{'FAILED' if m in r.get('failed_methods', []) else _f(hs.get(m)):>8}"
                for m in METHODS
            )
            + f"  {','.join(r.get('failed_methods', [])) or '-'}"
            + (f"  error: {r['error']}" if "error" in r else "")
        )
    done = [r for r in rows if r["rc"] == 0 and "error" not in r]
    every = [
        r for r in done if set(r["reported_methods"]) | set(r["failed_methods"]) >= set(METHODS)
    ]
    lifted = np.array([r["hyb_std_l2"]["lifted"] for r in done if r["hyb_std_l2"].get("lifted")])
    print()
    print(f"completed {len(done)}/{len(rows)}; every method reported in {len(every)}/{len(done)}")
    for m in ("paper", "weighted"):
        print(f"  {m} failed on {sum(m in r['failed_methods'] for r in done)} airframes")
    if lifted.size:
        print(
            f"lifted hybrid/standard l2 over {lifted.size} airframes: median "
            f"{np.median(lifted):.3f}, worst {np.max(lifted):.3f}, best {np.min(lifted):.3f}, "
            f"p90 {np.percentile(lifted, 90):.3f}"
        )
    return 0 if len(done) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
