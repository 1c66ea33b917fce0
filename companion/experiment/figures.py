"""PNG figures in the manner of the paper's Figs. 9, 10, 12, 13–14, 15 and 16 (matplotlib, Agg).

- ``fig09_bode_M_Q.png``: Bode plots of M and Q;
- ``fig10_bode_P_L_T.png``: P̂, the LTI learning filters L (``paper``, ``weighted``) and their
  T = F ⋆ L (eq. 24); the ``lifted`` design is a finite-horizon non-causal operator, shown by
  its empirical gain |E_a(f)/E_p(f)| of the predicted e_a = T{e_p} for each mass;
- ``fig12_training.png``: training and validation RMSE per iteration;
- ``fig13_altitude_<mass>.png`` (Figs. 13–14): altitude against time for none, standard and
  hybrid (each method) after the release;
- ``fig15_learning_signals.png``: d̂_l per mass and method;
- ``fig16_disturbance_<mass>.png``: the predicted d_p, the simulated system's estimate d̂_p and
  the flight's d̂_a (hybrid, default method).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.control.design import DobDesign
from companion.control.lti import DiscreteLTI, DiscreteSS, DiscreteTF
from companion.experiment.simstack import CaseResult

__all__ = ["write_figures"]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


def _bode(
    ax_mag: Any, ax_ph: Any, sys: DiscreteLTI, label: str, f_hz: FloatArray, **kw: Any
) -> None:
    h = np.asarray(sys.freqresp(2 * np.pi * f_hz), dtype=complex).ravel()
    ax_mag.semilogx(f_hz, 20 * np.log10(np.maximum(np.abs(h), 1e-12)), label=label, **kw)
    ax_ph.semilogx(f_hz, np.degrees(np.unwrap(np.angle(h))), label=label, **kw)


def _tf(c: Any, dt: float) -> DiscreteTF:
    return DiscreteTF.from_z_inverse(list(c.num), list(c.den), dt)


def _finish(fig: Any, axes: Any, path: Path, title: str) -> None:
    for ax in np.ravel(axes):
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_figures(
    out_dir: Path,
    *,
    report: dict[str, Any],
    results: list[CaseResult],
    signals: dict[str, FloatArray],
    design_dir: Path,
    train_dir: Path,
    design: DobDesign,
    hover: float,
    companion: Any,
) -> list[str]:
    """Write every figure into ``out_dir``; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.control.augment import build_F, build_T
    from companion.experiment.identify import baseline_lti

    out_dir.mkdir(parents=True, exist_ok=True)
    dt = design.dt_s
    f_hz = np.geomspace(0.01, 0.5 / dt * 0.999, 600)
    written: list[str] = []
    p_hat, m, q = _tf(design.p_hat, dt), _tf(design.m, dt), _tf(design.q, dt)

    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    _bode(axes[0], axes[1], m, "M = Q·P̂⁻¹", f_hz)
    _bode(axes[0], axes[1], q, "Q", f_hz, ls="--")
    axes[0].set_ylabel("magnitude (dB)")
    axes[1].set_ylabel("phase (deg)")
    axes[1].set_xlabel("frequency (Hz)")
    _finish(fig, axes, out_dir / "fig09_bode_M_Q.png", "Fig. 9 — Bode plots of M and Q")
    plt.close(fig)
    written.append("fig09_bode_M_Q.png")

    c = baseline_lti(design.mode, hover, dt, companion)
    F = build_F(p_hat, m, q, c)
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    _bode(axes[0], axes[1], p_hat, "P̂", f_hz)
    with np.load(design_dir / "learning_filters.npz") as data:
        for meth in ("paper", "weighted"):
            if f"{meth}_A" not in data:
                continue
            L = DiscreteSS(
                data[f"{meth}_A"], data[f"{meth}_B"], data[f"{meth}_C"], data[f"{meth}_D"], dt
            )
            _bode(axes[0], axes[1], L, f"L ({meth})", f_hz, ls="--")
            _bode(axes[0], axes[1], build_T(F, L), f"T ({meth})", f_hz, ls=":")
    for key in sorted(k for k in signals if k.startswith("lifted_") and k.endswith("_e_p")):
        e_p, e_a = signals[key], signals[key.replace("_e_p", "_e_a_pred")]
        n = e_p.size
        fr = np.fft.rfftfreq(n, dt)[1:]
        g = np.abs(np.fft.rfft(e_a))[1:] / np.maximum(np.abs(np.fft.rfft(e_p))[1:], 1e-15)
        axes[0].semilogx(
            fr,
            20 * np.log10(np.maximum(g, 1e-12)),
            lw=0.8,
            label=f"|E_a/E_p| lifted, {key.split('_')[1]} kg",
        )
    axes[0].set_ylabel("magnitude (dB)")
    axes[1].set_ylabel("phase (deg)")
    axes[1].set_xlabel("frequency (Hz)")
    _finish(fig, axes, out_dir / "fig10_bode_P_L_T.png", "Fig. 10 — P̂, L and T")
    plt.close(fig)
    written.append("fig10_bode_P_L_T.png")

    rep_path = train_dir / "training_report.json"
    if rep_path.exists():
        hist = json.loads(rep_path.read_text())["history"]
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(hist["iteration"], hist["train_rmse"], label="training")
        ax.plot(hist["iteration"], hist["val_rmse"], "--", label="validation")
        ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_ylabel("RMSE (DOB-channel units)")
        _finish(fig, ax, out_dir / "fig12_training.png", "Fig. 12 — LSTM training")
        plt.close(fig)
        written.append("fig12_training.png")

    for mass in report["masses_kg"]:
        fig, ax = plt.subplots(figsize=(7, 3.8))
        for r in results:
            if abs(r.case.mass_kg - mass) > 1e-9 or "t_s" not in r.trace:
                continue
            label = r.case.dob + (f" ({r.case.method})" if r.case.method else "")
            ax.plot(r.trace["t_s"], r.trace["z_m"], lw=1.0, label=label)
        ax.axhline(1.0, color="k", lw=0.6, ls=":")
        ax.axvspan(0.0, 7.7, color="0.9", zorder=-1)
        ax.set_xlabel("time from the release command (s)")
        ax.set_ylabel("altitude (m)")
        name = f"fig13_altitude_{mass:.3f}kg.png"
        _finish(
            fig,
            ax,
            out_dir / name,
            f"Figs. 13–14 — altitude, payload {1000 * mass:.0f} g ({report['stack']} stack)",
        )
        plt.close(fig)
        written.append(name)

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for key in sorted(k for k in signals if k.endswith("_d_l")):
        meth, mass_s = key.split("_")[:2]
        t = np.arange(signals[key].size) * dt
        ax.plot(t, signals[key], lw=1.0, label=f"{meth}, {1000 * float(mass_s):.0f} g")
    ax.set_xlabel("time from the release command (s)")
    ax.set_ylabel("d̂_l (DOB-channel units)")
    _finish(fig, ax, out_dir / "fig15_learning_signals.png", "Fig. 15 — learning signals")
    plt.close(fig)
    written.append("fig15_learning_signals.png")

    meth = report["default_method"]
    for mass in report["masses_kg"]:
        key = f"{meth}_{mass:.4f}"
        if f"{key}_d_p" not in signals:
            continue
        fig, ax = plt.subplots(figsize=(7, 3.8))
        t = np.arange(signals[f"{key}_d_p"].size) * dt
        ax.plot(t, signals[f"{key}_d_p"], label="d_p (predicted)")
        ax.plot(t, signals[f"{key}_d_hat_p"], "--", label="d̂_p (simulated system)")
        for r in results:
            if (
                abs(r.case.mass_kg - mass) < 1e-9
                and r.case.dob == "hybrid"
                and r.case.method == meth
                and "t_s" in r.trace
            ):
                ax.plot(r.trace["t_s"], r.trace["d_hat_a"], lw=0.8, label="d̂_a (flight)")
        ax.set_xlim(-0.5, 7.7)
        ax.set_xlabel("time from the release command (s)")
        ax.set_ylabel("DOB-channel units")
        name = f"fig16_disturbance_{mass:.3f}kg.png"
        _finish(
            fig,
            ax,
            out_dir / name,
            f"Fig. 16 — predicted and estimated disturbance, {1000 * mass:.0f} g ({meth})",
        )
        plt.close(fig)
        written.append(name)
    _LOG.info("%d figures in %s", len(written), out_dir)
    return written
