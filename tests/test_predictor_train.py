"""Torch training (Fig. 12) and numpy/torch parity of the exported weights."""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from companion.predictor.inference import Predictor  # noqa: E402
from companion.predictor.train import TrainConfig, split_indices, train_predictor  # noqa: E402
from companion.predictor.weights_io import DEFAULT_WEIGHTS_PATH, weights_hash  # noqa: E402

pytestmark = pytest.mark.train


def _synthetic(n_masses: int = 20, n_steps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    m = np.linspace(0.02, 0.19, n_masses)
    t = np.arange(n_steps) * 0.01
    labels = np.stack([0.4 * mm * (1 - np.exp(-t / 0.05)) for mm in m])
    return m, labels


def _small_cfg(seed: int = 0, decimation: int = 1) -> TrainConfig:
    return TrainConfig(hidden_size=8, iterations=40, seed=seed, decimation=decimation, threads=1)


def test_train_small_run_reduces_rmse_and_is_reproducible() -> None:
    """A seconds-long full-batch run lowers the RMSE; the same seed gives the same weights."""
    m, y = _synthetic()
    r1 = train_predictor(
        m, y, dt_s=0.01, capacity_kg=0.19, mode="thrust", config=_small_cfg(), progress=False
    )
    h = r1.history
    assert len(h["train_rmse"]) == len(h["val_rmse"]) == 40
    assert h["train_rmse"][-1] < 0.5 * h["train_rmse"][0]
    r2 = train_predictor(
        m, y, dt_s=0.01, capacity_kg=0.19, mode="thrust", config=_small_cfg(), progress=False
    )
    assert weights_hash(r1.weights) == weights_hash(r2.weights)
    r3 = train_predictor(
        m, y, dt_s=0.01, capacity_kg=0.19, mode="thrust", config=_small_cfg(seed=1), progress=False
    )
    assert weights_hash(r3.weights) != weights_hash(r1.weights)
    assert len(r1.val_idx) == 4
    assert len(r1.train_idx) == 16
    assert set(r1.val_idx).isdisjoint(r1.train_idx)


def test_train_leaves_no_flush_to_zero_behind() -> None:
    """Training switches flush-to-zero on for speed and off again: afterwards a float32
    denormal (PX4's byte-wise INT32 parameter encoding of 1) still packs intact."""
    m, y = _synthetic(n_masses=10, n_steps=20)
    threads = torch.get_num_threads()
    train_predictor(m, y, dt_s=0.01, capacity_kg=0.19, mode="thrust",
                    config=_small_cfg(), progress=False)
    one_as_float = struct.unpack("<f", struct.pack("<i", 1))[0]
    assert struct.unpack("<i", struct.pack("<f", one_as_float))[0] == 1
    assert np.float32(one_as_float) != 0.0
    assert torch.get_num_threads() == threads


def test_train_split_is_seeded_80_20() -> None:
    """85 samples split 68/17, reproducibly per seed."""
    tr, va = split_indices(85, 0.2, 0)
    assert (len(tr), len(va)) == (68, 17)
    _tr2, va2 = split_indices(85, 0.2, 0)
    np.testing.assert_array_equal(va, va2)


def test_train_parity_small_model_every_validation_input() -> None:
    """Exported numpy inference equals the torch model (≤ 1e-5) on every validation input,
    full rate and decimated."""
    m, y = _synthetic(n_steps=95)
    for dec in (1, 10):
        r = train_predictor(
            m,
            y,
            dt_s=0.01,
            capacity_kg=0.19,
            mode="thrust",
            config=_small_cfg(decimation=dec),
            progress=False,
        )
        pred = Predictor(r.weights)
        x = np.ascontiguousarray(pred.encode(m[r.val_idx]))
        with torch.no_grad():
            y_t = r.model(torch.from_numpy(x).float()).double().numpy()
        np_out = pred.predict_batch(m[r.val_idx])
        assert np.abs(pred.upsample(y_t) - np_out).max() <= 1e-5


def test_train_parity_shipped_weights_every_validation_mass() -> None:
    """The shipped state_dict (torch) and predictor.npz (numpy) agree to ≤ 1e-5 on every
    validation mass of the shipped training report."""
    from companion.predictor.torch_model import DisturbanceLSTM

    report = json.loads((DEFAULT_WEIGHTS_PATH.parent / "training_report.json").read_text())
    pred = Predictor.load()
    model = DisturbanceLSTM(hidden_size=pred.weights.hidden_size)
    state = torch.load(DEFAULT_WEIGHTS_PATH.parent / "predictor_state_dict.pt", weights_only=True)
    model.load_state_dict(state)
    model.eval()
    val = np.array(report["val_masses_kg"])
    assert len(val) == 17
    x = np.ascontiguousarray(pred.encode(val))
    with torch.no_grad():
        y_t = model(torch.from_numpy(x).float()).double().numpy()
    err = np.abs(pred.upsample(y_t) - pred.predict_batch(val)).max()
    assert err <= 1e-5
    assert report["weights_sha256"] == pred.weights_hash


def test_train_cli_writes_weights_report_plot(tmp_path: Path) -> None:
    """``companion train`` on a tiny dataset directory writes weights, report, PNG, manifest."""
    from companion.cli import train as train_cli

    m, y = _synthetic()
    ds = tmp_path / "ds"
    ds.mkdir()
    np.savez(ds / "labels.npz", masses_kg=m, labels=y, dt_s=np.array(0.01))
    (ds / "manifest.json").write_text(json.dumps({"mode": "thrust", "capacity_kg": 0.19}))
    out = tmp_path / "out"
    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)
    args = parser.parse_args(
        [
            "--dataset",
            str(ds),
            "--out",
            str(out),
            "--iterations",
            "5",
            "--hidden",
            "4",
            "--decimation",
            "1",
            "--holdout",
            str(ds),
            "--no-progress",
        ]
    )
    assert train_cli.run(args) == 0
    for name in (
        "predictor.npz",
        "predictor_state_dict.pt",
        "training_report.json",
        "training_curve.png",
        "dataset_manifest.json",
    ):
        assert (out / name).stat().st_size > 0
    rep = json.loads((out / "training_report.json").read_text())
    assert len(rep["history"]["val_rmse"]) == 5
    assert "holdout" in rep
    assert len(rep["holdout"]["per_mass"]) == 20
