"""``companion experiment``: reproduce the paper's section-4 experiment end to end.

Identification, design, the drop dataset, training, learning signals, then scenario 1
(0.095 kg) and 2 (0.145 kg) as none / standard / hybrid per learning-filter method, through
the whole product (``--stack full``: SITL process, daemon process, mission client), the same
with PX4 SITL/SIH as the vehicle (``--stack px4``, needs ``PX4_SITL_DIR``) or in-process
(``--stack sim``). Outputs under ``--out``: ``report.json``, ``table.md``,
``table.txt``, ``figures/*.png``, ``logs/*.mcap``; artefacts of steps 1–5 are reused while
their inputs are unchanged.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run"]

_METHODS = ("paper", "weighted", "lifted")


def _masses(text: str) -> list[float]:
    try:
        out = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bad mass list {text!r}: {exc}") from exc
    if not out or any(not 0.0 < m <= 1.0 for m in out):
        raise argparse.ArgumentTypeError(f"masses must be in (0, 1] kg, got {text!r}")
    return out


def _methods(text: str) -> list[str]:
    out = [v.strip() for v in text.split(",") if v.strip()]
    bad = [m for m in out if m not in _METHODS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"methods must be among {', '.join(_METHODS)}")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    a = parser.add_argument
    a("--out", type=Path, default=Path("experiment-out"), help="output directory")
    a("--json", type=Path, default=None, help="also write the JSON report here")
    a("--masses", type=_masses, default=[0.095, 0.145], help="kg, comma list")
    a("--plant", type=Path, default=None, help="SITL plant TOML (default: built-in)")
    a("--mode", choices=("thrust", "position"), default="thrust", help="DOB channel")
    a("--autopilot", choices=("px4", "ardupilot"), default="px4", help="full stack only")
    a("--seed", type=int, default=0, help="seed of every random choice")
    a(
        "--stack",
        choices=("full", "sim", "px4"),
        default="full",
        help="step 6 through the product (full), the same on PX4 SITL/SIH (px4, needs "
        "PX4_SITL_DIR) or in-process (sim)",
    )
    a("--trials", type=int, default=0, help="Monte-Carlo trials (with --stack sim)")
    a("--methods", type=_methods, default=list(_METHODS), help="learning-filter methods")
    a("--default-method", choices=_METHODS, default="lifted", help="the headline method")
    a("--dataset-size", type=int, default=85, help="drops in the dataset (paper: 85)")
    a("--iterations", type=int, default=400, help="training iterations (full-batch Adam)")
    a("--excitation", choices=("prbs", "multisine", "chirp"), default="prbs",
      help="identification input")  # fmt: skip
    a("--parallel", type=int, default=2, help="full stack: flights at a time")
    a("--no-figures", action="store_true", help="skip the PNG figures")
    a("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the experiment; print the step times and the table."""
    from companion.experiment.identify import ExcitationConfig
    from companion.experiment.pipeline import ExperimentConfig, run_experiment
    from companion.wire.mission import ActuationMode

    if args.trials and args.stack != "sim":
        print("--trials needs --stack sim", file=sys.stderr)
        return 2
    if args.stack == "px4":
        from sitl.px4sih.launcher import PX4_SITL_DIR_ENV, px4_sitl_dir

        if px4_sitl_dir() is None:
            print(f"--stack px4 needs {PX4_SITL_DIR_ENV} (a PX4 SITL build with bin/px4)",
                  file=sys.stderr)  # fmt: skip
            return 2
    if args.default_method not in args.methods:
        args.methods = [*args.methods, args.default_method]
    cfg = ExperimentConfig(
        out_dir=args.out,
        json_path=args.json,
        masses=args.masses,
        plant_path=args.plant,
        mode=ActuationMode(args.mode),
        autopilot=args.autopilot,
        seed=args.seed,
        stack=args.stack,
        trials=args.trials,
        methods=args.methods,
        default_method=args.default_method,
        n_dataset=args.dataset_size,
        train_iterations=args.iterations,
        excitation=ExcitationConfig(signal=args.excitation, seed=args.seed),
        parallel_flights=args.parallel,
        figures=not args.no_figures,
        progress=not args.no_progress,
    )
    if not getattr(args, "verbose", False):  # per-file "log opened" lines drown the progress
        logging.getLogger("companion.flightlog").setLevel(logging.WARNING)
    t0 = time.monotonic()

    def say(msg: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {msg}", flush=True)

    report = run_experiment(cfg, log=say)
    print()
    print("step times:")
    for s in report["steps"]:
        print(f"  {s['step']:<16} {s['time_s']:8.1f} s" + ("  (reused)" if s["reused"] else ""))
    print(f"  {'total':<16} {report['total_time_s']:8.1f} s")
    print()
    print((args.out / "table.txt").read_text())
    if "montecarlo" in report:
        mc = report["montecarlo"]
        print(f"Monte Carlo, {mc['trials']} trials ({mc['method']}):")
        for key, st in mc["summary"].items():
            print(
                f"  {key:<36} median {st['median']:.3f}  p10 {st['p10']:.3f}  "
                f"p90 {st['p90']:.3f}  min {st['min']:.3f}  max {st['max']:.3f}"
            )
    print(f"report: {args.out / 'report.json'}")
    return 0
