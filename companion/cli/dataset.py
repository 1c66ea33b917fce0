"""``companion dataset``: fly the drop dataset in the in-process SITL, or label real logs.

``companion dataset [--n 85] [--out DIR] [--plant FILE] [--mode thrust|position] [--seed S]
[--dob standard|none] [--workers 2] [--masses SPEC]`` flies the drops faster than real time;
``companion dataset --from-logs DIR --out DIR [--design DESIGN.json --mode M]`` labels existing
MCAP drop logs (real flights) with the same code: through the P̂ of ``--design`` (for the
logs' mode ``--mode``) if given, else through the P̂ each log recorded (the model that flew).
``companion learn`` always labels through the design it is given.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    parser.add_argument("--n", type=int, default=85, help="number of drops")
    parser.add_argument("--out", type=Path, default=Path("dataset"), help="output directory")
    parser.add_argument("--plant", type=Path, default=None, help="SITL plant TOML")
    parser.add_argument("--mode", choices=("thrust", "position"), default="thrust")
    parser.add_argument(
        "--dob",
        choices=("standard", "none"),
        default="standard",
        help="DOB during the dataset flights (labels do not depend on it)",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed (flight i: 1000·S + i)")
    parser.add_argument("--mass-min", type=float, default=0.02, help="kg")
    parser.add_argument("--mass-max", type=float, default=0.19, help="kg")
    parser.add_argument("--masses", default=None, help="explicit masses, kg (a:b:s, lists)")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--from-logs", type=Path, default=None, help="label these MCAP logs")
    parser.add_argument(
        "--design", type=Path, default=None, help="label --from-logs through this design's P̂"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Build the dataset and print a summary."""
    import logging

    from companion.cli.precompute import parse_masses
    from companion.predictor.dataset import DatasetConfig, build_dataset, labels_from_logs
    from companion.wire.mission import ActuationMode, DobSetting

    # one "log opened" line per flight would scroll the progress bar away
    logging.getLogger("companion.flightlog.writer").setLevel(logging.WARNING)

    if args.from_logs is not None:
        p_hat = None
        if args.design is not None:
            from companion.control.design import load_design_file

            design = load_design_file(args.design, ActuationMode(args.mode))
            if design is None:
                print(f"{args.design} has no {args.mode} design")
                return 2
            p_hat = design.p_hat.to_json()
        ds = labels_from_logs(args.from_logs, args.out, p_hat=p_hat, progress=not args.no_progress)
    else:
        cfg = DatasetConfig(
            n=args.n,
            mass_min_kg=args.mass_min,
            mass_max_kg=args.mass_max,
            masses_kg=None if args.masses is None else tuple(parse_masses(args.masses)),
            mode=ActuationMode(args.mode),
            dob=DobSetting(args.dob),
            seed=args.seed,
            plant_path=args.plant,
            workers=args.workers,
        )
        ds = build_dataset(cfg, args.out, progress=not args.no_progress)
    m = ds.manifest
    print(
        f"{len(ds.masses_kg)} drops, masses {ds.masses_kg.min():.3f}–{ds.masses_kg.max():.3f} "
        f"kg, labels {ds.labels.shape}, wall {m.get('wall_time_s', 0.0):.1f} s → {args.out}"
    )
    return 0
