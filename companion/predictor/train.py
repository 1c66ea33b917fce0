"""Training of the Fig. 11 LSTM as in section 4.1 (needs the ``train`` extra: torch).

- 80/20 train/validation split by a seeded permutation (the lightest and heaviest drops stay
  in training, so the validated range is the trained range);
- full-batch gradient descent (one iteration = one Adam step on the mean loss over the whole
  training set), Adam with learning rate 0.01 and no decay;
- gradient clipping at 1 (global L2 norm, ``clip_grad_norm_``);
- train and validation RMSE (label units, i.e. DOB-channel units) recorded every iteration;
- a seed fixes the split, the initial weights and hence the whole run.

The targets are the labels divided by ``output_scale`` (max |label| over the training set) so
the network regresses values in [-1, 1]; the exported weights carry the scale.

Sequence length. The label window is 7.7 s at 100 Hz = 770 samples. The default runs the LSTM
on every 10th sample (77 steps at 10 Hz, ``decimation=10``; the numpy inference interpolates
linearly back to 100 Hz). Measured on the 85-drop SITL dataset, hidden 32, 1000 iterations, 2
CPU threads: decimation 10 — 5–18 s, validation RMSE 8.1e-4, held-out relative error
1.6–8.8 %; full rate (770 steps) — 178–255 s, validation RMSE 1.6e-3, held-out 4.1–9.1 %
(slower and not yet converged at 1000 iterations: a constant input must drive 770 recurrent
steps). ``torch.set_flush_denormal(True)`` matters: saturated gates otherwise produce denormal
floats that made full-rate iterations ~10× slower late in training.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from tqdm import tqdm

from companion.predictor.torch_model import DisturbanceLSTM, export_weights
from companion.predictor.weights_io import (
    PredictorMeta,
    PredictorWeights,
    save_weights,
    weights_hash,
)

__all__ = ["TrainConfig", "TrainResult", "split_indices", "train_predictor", "write_outputs"]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Hyper-parameters (paper values as defaults where the paper gives them).

    hidden_size: LSTM hidden size. iterations: full-batch Adam steps. learning_rate: Adam step
    size. grad_clip_norm: global gradient-norm threshold. val_fraction: in (0, 1).
    decimation: run the LSTM on every n-th sample (1 = 100 Hz, 770 steps).
    """

    hidden_size: int = 32
    iterations: int = 1000
    learning_rate: float = 0.01
    grad_clip_norm: float = 1.0
    val_fraction: float = 0.2
    decimation: int = 1
    seed: int = 0
    threads: int = 2


@dataclass(slots=True)
class TrainResult:
    """Weights, the torch model, per-iteration RMSE history and the report dict."""

    weights: PredictorWeights
    model: DisturbanceLSTM
    train_idx: npt.NDArray[np.int64]
    val_idx: npt.NDArray[np.int64]
    history: dict[str, list[float]] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)


def split_indices(
    n: int, val_fraction: float, seed: int, masses_kg: FloatArray | None = None
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Seeded random split of ``range(n)`` into (train, validation), both sorted.

    With ``masses_kg`` the lightest and heaviest samples always stay in the training set, so
    the trained mass range is the dataset's and validation is interpolation, never
    extrapolation (the predictor refuses masses outside the trained range).
    """
    candidates = np.arange(n)
    if masses_kg is not None and n > 2:
        ends = {int(np.argmin(masses_kg)), int(np.argmax(masses_kg))}
        candidates = np.array([i for i in range(n) if i not in ends])
    n_val = max(1, round(val_fraction * n)) if n > 1 else 0
    perm = np.random.default_rng(seed).permutation(candidates)
    val = np.sort(perm[:n_val])
    train = np.setdiff1d(np.arange(n), val)
    return train, val


def train_predictor(
    masses_kg: FloatArray,
    labels: FloatArray,
    *,
    dt_s: float,
    capacity_kg: float,
    mode: str,
    config: TrainConfig | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train on ``labels`` (N, n_steps) for ``masses_kg`` (N,) and export the weights."""
    cfg = config or TrainConfig()
    masses = np.asarray(masses_kg, dtype=np.float64).reshape(-1)
    y_full = np.asarray(labels, dtype=np.float64)
    if y_full.shape[0] != masses.shape[0] or y_full.ndim != 2:
        raise ValueError(f"labels {y_full.shape} do not match masses {masses.shape}")
    threads_before = torch.get_num_threads()
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    # Saturated gates otherwise slow CPU training ~10x. Flush-to-zero is a process-wide CPU
    # mode (it would also zero every float32 denormal that struct, numpy or pymavlink write
    # later in this process), so it is switched off again when training ends.
    torch.set_flush_denormal(True)
    try:
        return _train(masses, y_full, cfg, dt_s=dt_s, capacity_kg=capacity_kg, mode=mode,
                      progress=progress)
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(threads_before)


def _train(
    masses: FloatArray,
    y_full: FloatArray,
    cfg: TrainConfig,
    *,
    dt_s: float,
    capacity_kg: float,
    mode: str,
    progress: bool,
) -> TrainResult:
    train_idx, val_idx = split_indices(masses.shape[0], cfg.val_fraction, cfg.seed, masses)
    y_dec = y_full[:, :: cfg.decimation]
    scale = float(np.abs(y_dec[train_idx]).max()) or 1.0
    n_lstm = y_dec.shape[1]
    x = torch.from_numpy((masses / capacity_kg).reshape(-1, 1, 1).repeat(n_lstm, axis=1)).float()
    y = torch.from_numpy(y_dec / scale).float()
    model = DisturbanceLSTM(input_size=1, hidden_size=cfg.hidden_size)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    tr, va = torch.from_numpy(train_idx), torch.from_numpy(val_idx)
    history: dict[str, list[float]] = {"iteration": [], "train_rmse": [], "val_rmse": []}
    t0 = time.monotonic()
    bar = tqdm(range(1, cfg.iterations + 1), desc="train", disable=not progress, unit="it")
    for it in bar:
        model.train()
        opt.zero_grad()
        out = model(x[tr])
        loss = torch.mean((out - y[tr]) ** 2)
        loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip_norm)
        opt.step()
        with torch.no_grad():
            train_rmse = float(torch.sqrt(loss)) * scale
            val_rmse = (
                float(torch.sqrt(torch.mean((model(x[va]) - y[va]) ** 2))) * scale
                if len(val_idx)
                else float("nan")
            )
        history["iteration"].append(float(it))
        history["train_rmse"].append(train_rmse)
        history["val_rmse"].append(val_rmse)
        bar.set_postfix(train=f"{train_rmse:.3g}", val=f"{val_rmse:.3g}")
    wall_s = time.monotonic() - t0
    meta = PredictorMeta(
        mass_min_kg=float(masses[train_idx].min()),
        mass_max_kg=float(masses[train_idx].max()),
        capacity_kg=capacity_kg,
        output_scale=scale,
        n_steps=int(y_full.shape[1]),
        dt_s=dt_s,
        decimation=cfg.decimation,
        mode=mode,
    )
    model.eval()
    weights = export_weights(model, meta)
    report: dict[str, Any] = {
        "config": asdict(cfg),
        "n_samples": int(masses.shape[0]),
        "train_masses_kg": masses[train_idx].tolist(),
        "val_masses_kg": masses[val_idx].tolist(),
        "final_train_rmse": history["train_rmse"][-1],
        "final_val_rmse": history["val_rmse"][-1],
        "min_val_rmse": float(np.nanmin(history["val_rmse"])),
        "label_rms": float(np.sqrt(np.mean(y_full**2))),
        "output_scale": scale,
        "lstm_steps": n_lstm,
        "wall_time_s": wall_s,
        "weights_sha256": weights_hash(weights),
        "torch_version": torch.__version__,
        "history": history,
    }
    _LOG.info(
        "trained %d iterations in %.1f s: train RMSE %.4g, validation RMSE %.4g",
        cfg.iterations,
        wall_s,
        report["final_train_rmse"],
        report["final_val_rmse"],
    )
    return TrainResult(weights, model, train_idx, val_idx, history, report)


def plot_history(history: dict[str, list[float]], path: Path) -> None:
    """Fig. 12-style plot: RMSE vs iteration for training and validation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(history["iteration"], history["train_rmse"], label="training")
    ax.plot(history["iteration"], history["val_rmse"], "--", label="validation")
    ax.set_xlabel("iteration")
    ax.set_ylabel("RMSE (DOB-channel units)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("LSTM training (full-batch Adam, lr 0.01, clip 1)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(
    result: TrainResult, out_dir: Path, *, extra_report: dict[str, Any] | None = None
) -> dict[str, Path]:
    """Write ``predictor.npz``, ``predictor_state_dict.pt``, ``training_report.json`` and
    ``training_curve.png`` into ``out_dir``; return the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "weights": out_dir / "predictor.npz",
        "state_dict": out_dir / "predictor_state_dict.pt",
        "report": out_dir / "training_report.json",
        "plot": out_dir / "training_curve.png",
    }
    save_weights(result.weights, paths["weights"])
    torch.save(result.model.state_dict(), paths["state_dict"])
    report = dict(result.report)
    if extra_report:
        report.update(extra_report)
    paths["report"].write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    plot_history(result.history, paths["plot"])
    return paths
