"""``companion learn LOG.mcap [...] --design DESIGN.json --out DIR``: fit the hybrid DOB to the
vehicle that flew these drops (:mod:`companion.predictor.learn`).

Options: ``--config FILE`` (repeatable, merged: the daemon config whose window, limits and
capacity apply), ``--method`` (learning filter of the cached signals, default the config's),
``--predictor auto|release|lstm``, ``--lstm-min-drops N`` (20), ``--masses SPEC`` (signal
grid, kg: ``a:b:step`` and lists), ``--mass-range LO:HI`` (kg served by the release model),
``--hover-thrust T`` (thrust-mode C; default the design file's, else the logs'),
``--predictor-scale F`` (experiments: a deliberately wrong release model), ``--json``
(print the report as JSON). Exit code 2 when the logs or the design cannot make a fit.
Torch is imported only when the LSTM is trained.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    parser.add_argument("logs", type=Path, nargs="+", help="MCAP drop logs (any DOB setting)")
    parser.add_argument("--design", type=Path, required=True, help="DOB design file (JSON)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--config", type=Path, action="append", default=None,
                        help="daemon TOML config (repeatable, merged)")  # fmt: skip
    parser.add_argument("--method", choices=("paper", "weighted", "lifted"), default=None)
    parser.add_argument("--predictor", choices=("auto", "release", "lstm"), default="auto")
    parser.add_argument("--lstm-min-drops", type=int, default=20)
    parser.add_argument("--masses", default=None, help="signal grid, kg (a:b:s, lists)")
    parser.add_argument("--mass-range", default=None, help="LO:HI kg served by the release model")
    parser.add_argument("--hover-thrust", type=float, default=None, help="normalised 0..1")
    parser.add_argument(
        "--predictor-scale",
        type=float,
        default=1.0,
        help="experiments: the release model's predictions times this (1 = as fitted)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    """Run the fit; print a summary (or the JSON report)."""
    import logging

    from companion.cli.precompute import parse_masses
    from companion.config import load_config
    from companion.errors import CompanionError
    from companion.predictor.learn import LearnError, LearnOptions, learn

    logging.getLogger("companion.flightlog.writer").setLevel(logging.WARNING)
    try:
        cfg = load_config(args.config)
        mass_range = None
        if args.mass_range is not None:
            lo, hi = (float(v) for v in args.mass_range.split(":"))
            if not 0.0 < lo < hi:
                raise LearnError(f"--mass-range {args.mass_range}: need 0 < LO < HI")
            mass_range = (lo, hi)
        opts = LearnOptions(
            method=args.method or cfg.control.method,
            predictor=args.predictor,
            lstm_min_drops=args.lstm_min_drops,
            masses_kg=None if args.masses is None else tuple(parse_masses(args.masses)),
            mass_range_kg=mass_range,
            hover_thrust=args.hover_thrust,
            predictor_scale=args.predictor_scale,
        )
        report = learn(list(args.logs), args.design, args.out, options=opts, config=cfg)
    except (LearnError, CompanionError, ValueError) as exc:
        print(f"companion learn: {exc}")
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    pred = report["predictor"]
    rm = pred["release_model"]
    print(
        f"{report['n_drops']} {report['mode']}-mode drops at "
        + ", ".join(f"{m:g}" for m in report["masses_kg"])
        + f" kg → predictor {pred['chosen']}"
    )
    for order, o in rm["orders"].items():
        loo = ", ".join(
            f"{r['mass_kg']:g} kg {100 * r['rel_err']:.1f} %" for r in o["leave_one_out"]
        )
        mean = 100 * o["mean_rel_err"]
        print(f"  release model order {order}: leave-one-out {loo} (mean {mean:.1f} %)")
    if "lstm" in pred:
        print(f"  LSTM validation mean {100 * pred['lstm']['mean_val_rel_err']:.1f} %")
    sig = report["signals"]
    print(
        f"  {len(sig)} learning signals {sig[0]['mass_kg']:g}–{sig[-1]['mass_kg']:g} kg in "
        f"{report['signals_wall_s']:.1f} s → {args.out}/ (config: {args.out}/companion.toml)"
    )
    return 0
