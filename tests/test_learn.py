"""``companion learn`` on in-process drops: labels through the given design from logs that end
with the daemon's 7.7 s window, a release model from three drops, cached signals, a manifest and
a config fragment; a hybrid drop at a mass not flown beats the standard DOB."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from learn_helpers import (
    HOVER,
    MASSES_KG,
    RECORD_S,
    fly_standard_drops,
    learn_fit,
    write_design_file,
)

from companion.cli import main as companion_main
from companion.config import load_config
from companion.control.design import load_design_file
from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.flightlog.trace import DropTrace, trace_from_log
from companion.predictor.cache import SignalCache
from companion.predictor.dataset import label_log
from companion.predictor.labels import LabelConfig, compute_label
from companion.predictor.learn import resample_trace
from companion.predictor.manifest import dob_design_hash, load_manifest
from companion.predictor.provider import DaemonLearningSource
from companion.predictor.release_model import ReleaseModel, fit_release_model, load_predictor
from companion.wire.mission import ActuationMode


@pytest.fixture(scope="module")
def drops(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    root = tmp_path_factory.mktemp("learn")
    return root, fly_standard_drops(root)


@pytest.fixture(scope="module")
def fit(drops: tuple[Path, list[Path]]) -> Path:
    return learn_fit(*drops)


def test_learn_labels_a_log_that_ends_with_the_drop_window(
    drops: tuple[Path, list[Path]],
) -> None:
    """A log that ends 7.75 s after the drop command (the daemon's window) is labelled; the
    margin beyond the window is used only where the log has it."""
    _, logs = drops
    row = label_log(logs[0], LabelConfig())
    assert row["label"].shape == (770,)
    assert np.all(np.isfinite(row["label"]))


def test_learn_writes_the_fit_directory(fit: Path, drops: tuple[Path, list[Path]]) -> None:
    """The output holds design, predictor, signals, labels, report, manifest and config
    fragment, and the manifest binds them: design hash, predictor hash, signal key."""
    for name in ("design.json", "predictor.npz", "labels.npz", "learn_report.json",
                 "manifest.json", "companion.toml"):  # fmt: skip
        assert (fit / name).is_file(), name
    man = load_manifest(fit / "manifest.json")
    design = load_design_file(fit / "design.json", "thrust")  # type: ignore[arg-type]
    assert design is not None
    assert man["mode"] == "thrust"
    assert man["design"]["hash"] == dob_design_hash(design)
    pred = load_predictor(fit / "predictor.npz")
    assert isinstance(pred, ReleaseModel)
    assert man["predictor"]["weights_sha256"] == pred.weights_hash
    assert man["predictor"]["kind"] == "release-model"
    assert sorted(man["signals"]["masses_kg"]) == pytest.approx(
        [0.10, 0.11, 0.12, 0.13, 0.14, 0.19]
    )
    assert [d["mass_kg"] for d in man["drops"]] == list(MASSES_KG)
    cache = SignalCache(fit / "signals")
    status, sig = cache.lookup(0.13, man["signals"]["key"], namespace=man["signals"]["namespace"])
    assert sig is not None, status


def test_learn_release_model_predicts_a_mass_not_flown(drops: tuple[Path, list[Path]]) -> None:
    """Leave-one-out over the three drops: each mass predicted from the other two (the error
    at a mass not flown, here including an extrapolation to 0.16 kg) within 10 %."""
    root, logs = drops
    design = load_design_file(write_design_file(root / "d2.json"), "thrust")  # type: ignore[arg-type]
    assert design is not None
    labels = [label_log(p, LabelConfig(), design.p_hat.to_json()) for p in logs]
    masses = np.array([r["mass_kg"] for r in labels])
    y = np.stack([r["label"] for r in labels])
    _, report = fit_release_model(masses, y, dt_s=0.01, mode="thrust", mass_range_kg=(0.03, 0.19))
    assert report["order"] == 1
    loo = report["orders"]["1"]["leave_one_out"]
    assert len(loo) == 3
    assert max(r["rel_err"] for r in loo) < 0.10, loo


def test_learn_fragment_merges_over_a_base_config(fit: Path, tmp_path: Path) -> None:
    """``--config base --config DIR/companion.toml``: later file wins key by key, the
    fragment's relative paths resolve to DIR, the base's other keys stay."""
    base = tmp_path / "base.toml"
    base.write_text('[vehicle]\nname = "drone7"\n[control]\nmode = "position"\ndob = "none"\n')
    cfg = load_config([base, fit / "companion.toml"])
    assert cfg.vehicle.name == "drone7"
    assert cfg.control.mode == "thrust"  # the fragment wins
    assert cfg.control.dob == "none"  # kept from the base
    assert cfg.control.design_file == (fit / "design.json").resolve()
    assert cfg.predictor.manifest == (fit / "manifest.json").resolve()
    assert cfg.predictor.cache_dir == (fit / "signals").resolve()


def test_learn_hybrid_beats_standard_at_a_mass_not_flown(fit: Path) -> None:
    """With the fit's design and the daemon's learning source (cache hit from the fit), the
    hybrid DOB at 0.13 kg (not flown) has under half the standard DOB's l2."""
    cfg = load_config([fit / "companion.toml"])
    src = DaemonLearningSource(cfg)
    design = load_design_file(fit / "design.json", "thrust")  # type: ignore[arg-type]
    assert design is not None
    src.bind(design, HOVER)
    assert src.refusal() is None
    l2 = {}
    for dob in ("standard", "hybrid"):
        f = fly_drop(
            DropFlightConfig(
                mass_kg=0.13,
                seed=77,
                dob=dob,  # type: ignore[arg-type]
                settle_s=6.0,
                record_s=RECORD_S,
                design=design,
                d_l=src.get(0.13, "lifted") if dob == "hybrid" else None,
                method="lifted",
            )
        )
        l2[dob] = f.report["l2_m"]
    assert l2["hybrid"] < 0.5 * l2["standard"], l2


def test_learn_refuses_a_log_at_the_wrong_rate(
    drops: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    """A design for Ts = 0.02 s (50 Hz) against 100 Hz logs: exit 2, nothing written."""
    _, logs = drops
    d = json.loads(write_design_file(tmp_path / "design.json").read_text())
    d["sample_time_s"] = 0.02
    bad = tmp_path / "design50.json"
    bad.write_text(json.dumps(d))
    out = tmp_path / "out"
    assert companion_main(["learn", str(logs[0]), "--design", str(bad), "--out", str(out)]) == 2
    assert not out.exists()


def test_learn_refuses_a_design_for_the_other_mode(
    drops: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    """A design file that declares position mode against thrust-mode logs: exit 2."""
    _, logs = drops
    bad = write_design_file(tmp_path / "pos.json", mode="position")
    assert (
        companion_main(["learn", str(logs[0]), "--design", str(bad), "--out", str(tmp_path / "o")])
        == 2
    )


def test_learn_resamples_a_log_with_lost_frames(
    drops: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    """Every 8th frame lost (87.5 Hz, as logged on a loaded machine): resampled onto the 10 ms
    grid, the label is within 3 % of the full-rate one; taken as if at 100 Hz, its 770
    samples would need 8.8 s of log (the window is 7.7 s of time) and it is refused."""
    _, logs = drops
    full = trace_from_log(logs[1])
    keep = np.arange(full.t_s.size) % 8 != 3
    lossy = DropTrace(
        t_s=full.t_s[keep], z_m=full.z_m[keep], u_a2=full.u_a2[keep],
        t_drop_s=full.t_drop_s, mode=full.mode, mass_kg=full.mass_kg,
    )  # fmt: skip
    design = load_design_file(write_design_file(tmp_path / "d.json"), ActuationMode.THRUST)
    assert design is not None
    num, den = list(design.p_hat.num), list(design.p_hat.den)
    ref = compute_label(full, num, den).d
    fixed = compute_label(resample_trace(lossy, 0.01), num, den).d
    rel = float(np.linalg.norm(fixed - ref) / np.linalg.norm(ref))
    assert rel < 0.03, rel
    with pytest.raises(ValueError, match="log too short"):
        compute_label(lossy, num, den)


def test_learn_predictor_scale_binds_the_scaled_model(
    fit: Path, drops: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    """``--predictor-scale 0.7``: the saved model predicts 0.7 × the fitted one and the
    manifest binds that model (its own hash and signal key)."""
    root, logs = drops
    out = tmp_path / "fit07"
    rc = companion_main(
        ["learn", *map(str, logs), "--design", str(root / "design.json"), "--out", str(out),
         "--masses", "0.13", "--predictor-scale", "0.7"]
    )  # fmt: skip
    assert rc == 0
    base = ReleaseModel.load(fit / "predictor.npz")
    scaled = ReleaseModel.load(out / "predictor.npz")
    np.testing.assert_allclose(scaled.predict(0.13), 0.7 * base.predict(0.13))
    man, man0 = load_manifest(out / "manifest.json"), load_manifest(fit / "manifest.json")
    assert man["predictor"]["weights_sha256"] == scaled.weights_hash
    assert man["signals"]["key"] != man0["signals"]["key"]
