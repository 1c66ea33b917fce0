"""Drop labels: deconvolution recovers a known input disturbance; log == memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.flightlog.trace import DropTrace
from companion.predictor.labels import LabelConfig, compute_label, lifted_model
from companion.wire.mission import DobSetting

# Thrust-mode P̂ as the daemon builds it (companion.control.design.builtin_thrust_design,
# hover thrust 0.5, motor lag 30 ms, ZOH at 10 ms), copied so this test has no dependency.
P_NUM = [0.0, 0.00010045580168949186, 0.0003704792850398597, 8.504055790303777e-05]
P_DEN = [1.0, -2.716531310573789, 2.4330626211475783, -0.7165313105737892]


def _closed_loop_drop(noise_m: float, seed: int = 0) -> tuple[DropTrace, np.ndarray]:
    """Linear sim of P̂ under a PID with a known drop disturbance (rise 30 ms, 3-sample lag)."""
    from companion.predictor.labels import _as_ss

    A, B, C, _ = _as_ss(P_NUM, P_DEN)
    rng = np.random.default_rng(seed)
    n, k0 = 1200, 300
    d = np.zeros(n)
    kk = np.arange(n - k0 - 3)
    d[k0 + 3 :] = 0.04 * (1 - np.exp(-kk * 0.01 / 0.03)) + 0.01 * np.sin(kk * 0.05) * np.exp(
        -kk / 200
    )
    x = np.zeros((A.shape[0], 1))
    zs, us = np.zeros(n), np.zeros(n)
    integ, z_prev = 0.0, 0.0
    for k in range(n):
        zm = float((C @ x)[0, 0]) + rng.normal(0.0, noise_m) + 1.0
        v = (zm - z_prev) / 0.01 if k else 0.0
        z_prev = zm
        integ += -(zm - 1.0) * 0.01
        u = -0.5 * (zm - 1.0) - 0.2 * v + 0.2 * integ
        zs[k], us[k] = zm, u
        x = A @ x + B * (u + d[k])
    t = np.arange(n) * 0.01 + 12.345
    return DropTrace(t_s=t, z_m=zs, u_a2=us, t_drop_s=float(t[k0]), mode="thrust"), d[k0 : k0 + 770]


def test_labels_lifted_model_matches_recursion() -> None:
    """G u equals the z⁻¹ difference equation (reference: scipy.signal.lfilter)."""
    from scipy.signal import lfilter

    _, G = lifted_model(P_NUM, P_DEN, 200)
    u = np.random.default_rng(0).normal(size=200)
    np.testing.assert_allclose(G @ u, lfilter(P_NUM, P_DEN, u), atol=1e-12)


def test_labels_recover_known_disturbance_noise_free() -> None:
    """Without noise the label equals the true input disturbance within 1 % (relative L2)."""
    trace, truth = _closed_loop_drop(noise_m=0.0)
    lab = compute_label(trace, P_NUM, P_DEN, LabelConfig(smoothness=1e-7))
    assert lab.d.shape == (770,)
    assert np.linalg.norm(lab.d - truth) / np.linalg.norm(truth) < 0.01


def test_labels_recover_known_disturbance_with_mocap_noise() -> None:
    """With 0.5 mm RMS altitude noise the default label is within 6 % (relative L2)."""
    trace, truth = _closed_loop_drop(noise_m=5e-4)
    lab = compute_label(trace, P_NUM, P_DEN)
    assert np.linalg.norm(lab.d - truth) / np.linalg.norm(truth) < 0.06
    assert lab.fit_rms_m < 1e-3


def test_labels_independent_of_pre_release_offset() -> None:
    """A constant hover-thrust mismatch before the drop goes to ``offset``, not the label."""
    trace, _truth = _closed_loop_drop(noise_m=0.0)
    lab = compute_label(trace, P_NUM, P_DEN, LabelConfig(smoothness=1e-7))
    shifted = DropTrace(
        t_s=trace.t_s,
        z_m=trace.z_m,
        u_a2=trace.u_a2 + 0.03,
        t_drop_s=trace.t_drop_s,
        mode="thrust",
    )
    lab2 = compute_label(shifted, P_NUM, P_DEN, LabelConfig(smoothness=1e-7))
    np.testing.assert_allclose(lab2.d, lab.d, atol=1e-6)
    assert lab2.offset == pytest.approx(lab.offset - 0.03, abs=1e-6)


def test_labels_short_log_rejected() -> None:
    """A log that does not cover pre_s before and window_s + margin_s after is refused."""
    trace, _ = _closed_loop_drop(noise_m=0.0)
    short = DropTrace(
        t_s=trace.t_s[:900],
        z_m=trace.z_m[:900],
        u_a2=trace.u_a2[:900],
        t_drop_s=trace.t_drop_s,
        mode="thrust",
    )
    with pytest.raises(ValueError, match="too short"):
        compute_label(short, P_NUM, P_DEN)


def test_labels_from_log_equal_labels_in_memory(tmp_path: Path) -> None:
    """A simulated drop's label from its MCAP file equals the one from the in-memory flight."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop
    from companion.flightlog.trace import trace_from_log

    path = tmp_path / "drop.mcap"
    flight = fly_drop(DropFlightConfig(mass_kg=0.095, seed=2), log_path=path)
    assert flight.design is not None
    num, den = flight.design.p_hat.num, flight.design.p_hat.den
    mem = compute_label(flight.trace(), num, den)
    disk = compute_label(trace_from_log(path), num, den)
    np.testing.assert_array_equal(mem.d, disk.d)
    assert mem.offset == disk.offset
    assert trace_from_log(path).mass_kg == 0.095


def test_labels_independent_of_dob_setting() -> None:
    """The same drop flown without DOB and with the standard DOB gives labels within 5 %."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop

    labs = []
    for dob in ("none", "standard"):
        f = fly_drop(DropFlightConfig(mass_kg=0.145, seed=3, dob=DobSetting(dob)))
        assert f.design is not None
        labs.append(compute_label(f.trace(), f.design.p_hat.num, f.design.p_hat.den).d)
    assert np.linalg.norm(labs[0] - labs[1]) / np.linalg.norm(labs[1]) < 0.05
