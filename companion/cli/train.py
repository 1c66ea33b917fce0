"""``companion train``: fit the Fig. 11 LSTM to a drop dataset and export the weights.

Writes into ``--out``: ``predictor.npz`` (torch-free weights), ``predictor_state_dict.pt``,
``training_report.json`` (config, per-iteration train/validation RMSE, final RMSE, held-out
relative errors), ``training_curve.png`` (Fig. 12-style) and a copy of the dataset manifest
(``dataset_manifest.json``). With ``--holdout DIR`` (a dataset of masses absent from the training
set) the report adds ``‖d_p − label‖₂ / ‖label‖₂`` per held-out mass.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["add_arguments", "evaluate_holdout", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    parser.add_argument("--dataset", type=Path, required=True, help="dataset directory")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--iterations", type=int, default=1000, help="full-batch Adam steps")
    parser.add_argument("--seed", type=int, default=0, help="split and initialisation seed")
    parser.add_argument("--hidden", type=int, default=32, help="LSTM hidden size")
    parser.add_argument(
        "--decimation", type=int, default=10, help="LSTM every n-th sample (1 = 100 Hz)"
    )
    parser.add_argument("--holdout", type=Path, default=None, help="held-out dataset directory")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def evaluate_holdout(weights_path: Path, holdout_dir: Path) -> dict[str, Any]:
    """Relative L2 prediction error on every flight of a held-out dataset."""
    from companion.predictor.dataset import load_dataset
    from companion.predictor.inference import Predictor

    pred = Predictor.load(weights_path)
    ds = load_dataset(holdout_dir)
    rows = []
    for m, lab in zip(ds.masses_kg, ds.labels, strict=True):
        d_p = pred.predict(float(m))
        rel = float(np.linalg.norm(d_p - lab) / np.linalg.norm(lab))
        rows.append({"mass_kg": float(m), "relative_error": rel})
    rels = [r["relative_error"] for r in rows]
    return {
        "dataset": str(holdout_dir),
        "per_mass": rows,
        "max_relative_error": max(rels),
        "mean_relative_error": float(np.mean(rels)),
    }


def run(args: argparse.Namespace) -> int:
    """Train, write outputs, print a summary."""
    from companion.predictor.dataset import load_dataset
    from companion.predictor.train import TrainConfig, train_predictor, write_outputs

    ds = load_dataset(args.dataset)
    cfg = TrainConfig(
        hidden_size=args.hidden,
        iterations=args.iterations,
        seed=args.seed,
        decimation=args.decimation,
    )
    result = train_predictor(
        ds.masses_kg,
        ds.labels,
        dt_s=ds.dt_s,
        capacity_kg=ds.capacity_kg,
        mode=ds.mode,
        config=cfg,
        progress=not args.no_progress,
    )
    extra: dict[str, Any] = {"dataset": str(args.dataset), "dataset_sha256": ds.labels_sha256}
    paths = write_outputs(result, args.out, extra_report=extra)
    shutil.copyfile(Path(args.dataset) / "manifest.json", Path(args.out) / "dataset_manifest.json")
    print(
        f"train RMSE {result.report['final_train_rmse']:.4g}, "
        f"validation RMSE {result.report['final_val_rmse']:.4g} "
        f"(label RMS {result.report['label_rms']:.4g}) in {result.report['wall_time_s']:.1f} s"
    )
    if args.holdout is not None:
        hold = evaluate_holdout(paths["weights"], args.holdout)
        report = json.loads(paths["report"].read_text())
        report["holdout"] = hold
        paths["report"].write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
        for row in hold["per_mass"]:
            print(
                f"  held-out {row['mass_kg']:.3f} kg: relative error "
                f"{100 * row['relative_error']:.1f} %"
            )
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0
