"""Hybrid drops refused when predictor, signals and design do not belong together (mode,
design, weights, signal key) or the mocap rate is off the design's 1/Ts; nothing moves."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from learn_helpers import HOVER, drop_sequence, fly_standard_drops, learn_fit

from companion.config import CompanionConfig, load_config
from companion.control.design import (
    builtin_position_design,
    builtin_thrust_design,
    load_design_file,
)
from companion.predictor.inference import Predictor
from companion.predictor.provider import DaemonLearningSource
from companion.wire.mission import ActuationMode


@pytest.fixture(scope="module")
def fit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fit")
    return learn_fit(root, fly_standard_drops(root))


def _config(mode: str, fit: Path | None = None) -> CompanionConfig:
    cfg = load_config([fit / "companion.toml"]) if fit is not None else CompanionConfig()
    return cfg.model_copy(
        update={"control": cfg.control.model_copy(update={"mode": ActuationMode(mode)})}
    )


def test_refusal_thrust_weights_in_position_mode() -> None:
    """The shipped weights (labels made in thrust mode) in a position-mode daemon: hybrid
    refused ``unsupported`` naming the mode mismatch (found on PX4: accepted, 3.4 cm signal)."""
    cfg = _config("position")
    src = DaemonLearningSource(cfg, predictor=Predictor.load())
    design = builtin_position_design()
    src.bind(design, HOVER)
    r = drop_sequence(cfg, design, src).validate(0.095, "hybrid", "lifted")
    assert r is not None
    assert r["code"] == "unsupported"
    assert "mode mismatch" in r["error"], r
    assert "thrust" in r["error"], r
    with pytest.raises(Exception, match="mode mismatch"):
        src.get(0.095, "lifted")
    # the standard DOB is not affected
    assert drop_sequence(cfg, design, src).validate(0.095, "standard", "lifted") is None


def test_refusal_manifest_mode_mismatch(fit: Path) -> None:
    """A thrust-mode fit used by a position-mode daemon: refused naming the mode."""
    cfg = _config("position", fit)
    design = builtin_position_design()
    src = DaemonLearningSource(cfg)
    src.bind(design, HOVER)
    r = drop_sequence(cfg, design, src).validate(0.13, "hybrid", "lifted")
    assert r is not None, r
    assert r["code"] == "unsupported", r
    assert "mode mismatch" in r["error"], r


def test_refusal_design_mismatch(fit: Path) -> None:
    """The fit's manifest with another P̂ (built-in design at hover thrust 0.45) running."""
    cfg = _config("thrust", fit)
    design = builtin_thrust_design(hover_thrust=0.45)
    src = DaemonLearningSource(cfg)
    src.bind(design, 0.45)
    r = drop_sequence(cfg, design, src).validate(0.13, "hybrid", "lifted")
    assert r is not None, r
    assert r["code"] == "unsupported", r
    assert "design mismatch" in r["error"], r


def test_refusal_weights_mismatch(fit: Path) -> None:
    """The fit's manifest and design with other weights (the shipped LSTM) loaded."""
    cfg = _config("thrust", fit)
    design = load_design_file(fit / "design.json", ActuationMode.THRUST)
    src = DaemonLearningSource(cfg, predictor=Predictor.load())
    src.bind(design, HOVER)
    r = drop_sequence(cfg, design, src).validate(0.13, "hybrid", "lifted")
    assert r is not None, r
    assert r["code"] == "unsupported", r
    assert "weights mismatch" in r["error"], r


def test_refusal_signals_mismatch(fit: Path) -> None:
    """Design and weights of the fit, but the autopilot reports another hover thrust: the
    thrust-mode C differs, so the cached signals were made for another loop."""
    cfg = _config("thrust", fit)
    design = load_design_file(fit / "design.json", ActuationMode.THRUST)
    src = DaemonLearningSource(cfg)
    src.bind(design, 0.42)
    assert src.refusal() is None  # design and weights agree …
    src.warm_up()
    r = drop_sequence(cfg, design, src).validate(0.13, "hybrid", "lifted")
    assert r is not None, r
    assert "signals mismatch" in r["error"], r  # … the loop does not


def test_refusal_fit_accepted_when_everything_belongs(fit: Path) -> None:
    """The control: the fit as written, 100 Hz mocap → no refusal; the signal is served."""
    cfg = _config("thrust", fit)
    design = load_design_file(fit / "design.json", ActuationMode.THRUST)
    src = DaemonLearningSource(cfg)
    src.bind(design, HOVER)
    src.warm_up()
    assert drop_sequence(cfg, design, src, rate_hz=100.0).validate(0.13, "hybrid", "lifted") is None
    assert src.get(0.13, "lifted").shape == (770,)


@pytest.mark.parametrize(
    ("rate_hz", "refused"),
    [(85.0, True), (94.0, True), (96.0, False), (104.5, False), (106.0, True), (math.nan, True)],
)
def test_refusal_rate_mismatch(fit: Path, rate_hz: float, refused: bool) -> None:
    """Hybrid refused ``rate_mismatch`` beyond 5 % of 1/Ts = 100 Hz, or with the rate not yet
    known; standard drops fly at any rate."""
    cfg = _config("thrust", fit)
    design = load_design_file(fit / "design.json", ActuationMode.THRUST)
    src = DaemonLearningSource(cfg)
    src.bind(design, HOVER)
    seq = drop_sequence(cfg, design, src, rate_hz=rate_hz)
    r = seq.validate(0.13, "hybrid", "lifted")
    if refused:
        assert r is not None, r
        assert r["code"] == "rate_mismatch", r
        assert "100 Hz" in r["error"]
    else:
        assert r is None, r
    assert seq.validate(0.13, "standard", "lifted") is None
