"""Learning signals: d_p → e_p → d_l → e_a per mass, provider with cache, range refusal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.control.augment import simulate_actual_system, simulate_simulated_system
from companion.errors import OutOfRangeError
from companion.predictor.cache import CacheStatus, SignalCache
from companion.predictor.inference import Predictor
from companion.predictor.provider import DaemonLearningSource, signal_design_for_config
from companion.predictor.signals import LearningSignalProvider, compute_learning_signal


@pytest.fixture(scope="module")
def predictor() -> Predictor:
    return Predictor.load()


def test_signals_convolution_equals_simulators(predictor: Predictor) -> None:
    """e_p and e_a by impulse-response convolution equal H1's eq. (19)/(20) simulators."""
    design = signal_design_for_config(CompanionConfig(), hover_thrust=0.5, method="lifted")
    sig = compute_learning_signal(design, predictor, 0.095)
    D = design
    ref_ep = simulate_simulated_system(D.p_hat, D.c, D.m, D.q, sig.d_p)["e_p"]
    ref_ea = simulate_actual_system(D.p_hat, D.c, D.m, D.q, sig.d_p, sig.d_l)["e_a"]
    np.testing.assert_allclose(sig.e_p, ref_ep, atol=1e-12)
    np.testing.assert_allclose(sig.e_a_pred, ref_ea, atol=1e-12)
    assert sig.d_l.shape == sig.e_p.shape == (770,)


def test_signals_lifted_reduces_predicted_error(predictor: Predictor) -> None:
    """The lifted learning filter makes the predicted ‖e_a‖₂ smaller than ‖e_p‖₂."""
    design = signal_design_for_config(CompanionConfig(), hover_thrust=0.5, method="lifted")
    for m in (0.095, 0.145):
        sig = compute_learning_signal(design, predictor, m)
        assert np.linalg.norm(sig.e_a_pred) < 0.5 * np.linalg.norm(sig.e_p)


def test_signals_provider_cache_hit_miss_stale(tmp_path: Path, predictor: Predictor) -> None:
    """First get computes and stores (miss), a new provider reads it (hit), a new design
    parameter makes it stale and it is rebuilt."""
    design = signal_design_for_config(CompanionConfig(), hover_thrust=0.5, method="lifted")
    cache = SignalCache(tmp_path)
    p1 = LearningSignalProvider(design, predictor, cache)
    s1 = p1.get(0.095)
    assert p1.last_status is CacheStatus.MISS
    p2 = LearningSignalProvider(design, predictor, cache)
    s2 = p2.get(0.0952)  # same 1 g cell
    assert p2.last_status is CacheStatus.HIT
    np.testing.assert_array_equal(s1.d_l, s2.d_l)
    design.params["rho"] = 2e-3
    p3 = LearningSignalProvider(design, predictor, cache)
    assert p3.key != p1.key
    p3.get(0.095)
    assert p3.last_status is CacheStatus.STALE


def test_signals_out_of_range_refused(tmp_path: Path, predictor: Predictor) -> None:
    """A mass outside the trained range is refused by the provider and the daemon source."""
    src = DaemonLearningSource(CompanionConfig(), predictor=predictor, cache=SignalCache(tmp_path))
    lo, hi = predictor.mass_range_kg
    with pytest.raises(OutOfRangeError):
        src.get(hi + 0.01, "lifted")
    with pytest.raises(OutOfRangeError):
        src.get(lo / 2, "lifted")
    assert not list(tmp_path.glob("*.npz"))
    d_l = src.get(0.145, "lifted")
    assert d_l.shape == (770,)
    assert np.all(np.isfinite(d_l))


def test_signals_daemon_source_warm_up_builds_the_design_not_signals(
    tmp_path: Path, predictor: Predictor
) -> None:
    """warm_up (service start) builds the configured method's provider and key, writes no
    signal; a later get uses that provider and a cache hit returns the stored d_l."""
    cfg = CompanionConfig.model_validate({"control": {"method": "weighted"}})
    src = DaemonLearningSource(cfg, predictor=predictor, cache=SignalCache(tmp_path))
    src.warm_up()
    assert list(src._providers) == ["weighted"]
    assert not list(tmp_path.glob("*.npz"))
    prov = src.provider()
    d_l = src.get(0.095)
    assert src.provider("weighted") is prov
    assert prov.last_status is CacheStatus.MISS
    src2 = DaemonLearningSource(cfg, predictor=predictor, cache=SignalCache(tmp_path))
    src2.warm_up(("weighted", "lifted"))
    assert sorted(src2._providers) == ["lifted", "weighted"]
    np.testing.assert_array_equal(src2.get(0.095, "weighted"), d_l)
    assert src2.provider("weighted").last_status is CacheStatus.HIT


def test_signals_precompute_cli_fills_cache(tmp_path: Path) -> None:
    """``companion precompute`` computes every mass once, then serves them from the cache."""
    import argparse

    from companion.cli import precompute as precompute_cli

    parser = argparse.ArgumentParser()
    precompute_cli.add_arguments(parser)
    argv = ["--masses", "0.05:0.07:0.01,0.145", "--method", "lifted", "--cache-dir",
            str(tmp_path), "--no-progress"]  # fmt: skip
    assert precompute_cli.run(parser.parse_args(argv)) == 0
    assert len(list(tmp_path.glob("thrust-lifted_*.npz"))) == 4
    argv[1] = "0.3"
    assert precompute_cli.run(parser.parse_args(argv)) == 2


def test_signals_daemon_source_uses_predictor_config_and_bind(tmp_path: Path) -> None:
    """The daemon source loads ``[predictor] weights`` and caches in ``cache_dir`` (relative
    paths from the config file); ``bind`` sets the control law's design and hover thrust."""
    from companion.config import load_config
    from companion.control.design import design_for_mode
    from companion.predictor.provider import provider_for_daemon
    from companion.predictor.weights_io import DEFAULT_WEIGHTS_PATH

    weights = tmp_path / "w" / "predictor.npz"
    weights.parent.mkdir()
    weights.write_bytes(DEFAULT_WEIGHTS_PATH.read_bytes())
    conf = tmp_path / "companion.toml"
    conf.write_text('[predictor]\nweights = "w/predictor.npz"\ncache_dir = "signals"\n')
    cfg = load_config(conf)
    assert cfg.predictor.weights == weights.resolve()
    src = provider_for_daemon(cfg)
    assert src.cache.directory == (tmp_path / "signals").resolve()
    design = design_for_mode("thrust", hover_thrust=0.55)
    src.bind(design, 0.55)
    assert src.hover_thrust == 0.55

    def key(hover: float) -> str:
        sd = signal_design_for_config(cfg, hover_thrust=hover, method="lifted")
        return LearningSignalProvider(sd, src.predictor).key

    assert src.provider("lifted").key == key(0.55) != key(0.5)
    src.get(0.1, "lifted")
    assert list((tmp_path / "signals").rglob("*.npz"))
