"""Drop metrics (companion.metrics) against hand-computed numpy references."""

from __future__ import annotations

import numpy as np
import pytest

from companion.metrics import DropMetrics, InsufficientDataError, compute_drop_metrics


def damped(t_rel: np.ndarray) -> np.ndarray:
    """A post-drop altitude error: 0 before the release, a damped 1.2 Hz oscillation after."""
    e = 0.08 * np.exp(-0.6 * t_rel) * np.sin(2 * np.pi * 1.2 * t_rel) + 0.004
    return np.where(t_rel >= 0, e, 0.0)


def reference(err: np.ndarray) -> tuple[float, float, float]:
    """Hand computation on 770 grid samples: (l2, max |e|, mean |e| of the last 100)."""
    assert err.shape == (770,)
    return (
        float(np.sqrt(np.sum(err**2))),
        float(np.max(np.abs(err))),
        float(np.mean(np.abs(err[-100:]))),
    )


def test_metrics_on_grid_matches_reference() -> None:
    """Samples exactly on the 100 Hz grid: metrics equal the direct numpy formulas."""
    t_rel_s = 3.0
    t = np.arange(0, 1200) / 100.0
    z_ref = 1.5
    z = z_ref + damped(t - t_rel_s)
    m = compute_drop_metrics(t, z, z_ref, t_release_s=t_rel_s)
    k0 = 300  # index of t = 3.00 s
    l2, mx, ss = reference(z[k0 : k0 + 770] - z_ref)
    # reference: np.sqrt(np.sum(e**2)), np.max(np.abs(e)), np.mean(np.abs(e[-100:])) on the
    # 770 samples t = 3.00 .. 10.69 s; interpolation is exact on the grid (tolerance 1e-12)
    np.testing.assert_allclose([m.l2_m, m.max_dev_m, m.ss_err_m], [l2, mx, ss], rtol=1e-12)
    assert isinstance(m, DropMetrics)
    assert m.n_samples == 770
    assert m.window_s == 7.7
    assert m.as_dict()["l2_m"] == m.l2_m


def test_metrics_jittered_timestamps_resampled() -> None:
    """Jittered mocap timestamps are interpolated onto the exact grid (within 1e-4 m)."""
    rng = np.random.default_rng(1)
    t_rel_s = 2.005
    t = np.arange(0, 1100) / 100.0 + rng.uniform(-0.002, 0.002, 1100)
    z = 1.0 + damped(t - t_rel_s)
    m = compute_drop_metrics(t, z, np.full_like(t, 1.0), t_release_s=t_rel_s)
    grid = t_rel_s + np.arange(770) / 100.0
    l2, mx, ss = reference(damped(grid - t_rel_s))
    # linear interpolation of a smooth signal sampled at ~100 Hz: error ~ (dt²/8)·|e''| ≈ 1e-5 m
    assert m.l2_m == pytest.approx(l2, abs=1e-3)
    assert m.max_dev_m == pytest.approx(mx, abs=1e-4)
    assert m.ss_err_m == pytest.approx(ss, abs=1e-4)


def test_metrics_array_reference() -> None:
    """A time-varying reference is subtracted sample by sample."""
    t = np.arange(0, 1000) / 100.0
    z_ref = 1.0 + 0.1 * t
    z = z_ref + 0.02
    m = compute_drop_metrics(t, z, z_ref, t_release_s=1.0)
    assert m.max_dev_m == pytest.approx(0.02, abs=1e-12)
    assert m.ss_err_m == pytest.approx(0.02, abs=1e-12)
    assert m.l2_m == pytest.approx(0.02 * np.sqrt(770), abs=1e-12)


def test_metrics_window_not_covered_refused() -> None:
    """A record ending before the window ends (or starting after the release) is refused."""
    t = np.arange(0, 800) / 100.0
    z = np.ones_like(t)
    with pytest.raises(InsufficientDataError, match="window needs"):
        compute_drop_metrics(t, z, 1.0, t_release_s=1.0)  # ends at 7.99 < 8.69
    with pytest.raises(InsufficientDataError, match="window needs"):
        compute_drop_metrics(t + 1.5, z, 1.0, t_release_s=1.0)  # starts after the release
    m = compute_drop_metrics(t, z, 1.0, t_release_s=0.3)  # 0.30 .. 7.99: just covered
    assert m.l2_m == 0.0


def test_metrics_gap_and_nan_refused() -> None:
    """A long gap or a NaN inside the window is refused; a NaN outside it is ignored."""
    t = np.arange(0, 1000) / 100.0
    z = np.ones_like(t)
    keep = (t < 4.0) | (t > 4.5)
    with pytest.raises(InsufficientDataError, match="gap"):
        compute_drop_metrics(t[keep], z[keep], 1.0, t_release_s=1.0)
    z_nan = z.copy()
    z_nan[500] = np.nan
    with pytest.raises(InsufficientDataError, match="finite"):
        compute_drop_metrics(t, z_nan, 1.0, t_release_s=1.0)
    z_nan_out = z.copy()
    z_nan_out[10] = np.nan
    assert compute_drop_metrics(t, z_nan_out, 1.0, t_release_s=1.0).l2_m == 0.0


def test_metrics_bad_input_raises() -> None:
    """Mismatched lengths, non-increasing time and bad parameters raise ValueError."""
    t = np.arange(0, 1000) / 100.0
    with pytest.raises(ValueError):
        compute_drop_metrics(t, np.ones(999), 1.0, t_release_s=1.0)
    with pytest.raises(InsufficientDataError):
        compute_drop_metrics(t[::-1], np.ones(1000), 1.0, t_release_s=1.0)
    with pytest.raises(ValueError):
        compute_drop_metrics(t, np.ones(1000), 1.0, t_release_s=1.0, window_s=0.0)
