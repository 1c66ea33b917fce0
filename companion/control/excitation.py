"""Identification excitations r(k) on the DOB channel: PRBS, multisine, logarithmic chirp.

numpy only (the daemon generates the excitation of ``identify`` without loading scipy).
Amplitudes are in DOB-channel units (normalised thrust deviation in thrust mode, metres of
altitude setpoint in position mode); every signal is bounded by ``±amplitude``.

* ``prbs``: random ±amplitude, each level held for 1..``prbs_max_hold`` samples (seeded).
* ``multisine``: a sum of equal-amplitude sines on a log-spaced grid from ``f0_hz`` to
  ``f1_hz`` with Schroeder phases (low crest factor), scaled to a peak of ``amplitude``.
* ``chirp``: a logarithmic sweep ``amplitude·cos(φ(t))`` from ``f0_hz`` to ``f1_hz``.

>>> r = excitation_signal(ExcitationConfig(duration_s=2.0, amplitude=0.03), "thrust", 0.01)
>>> r.size, float(abs(r).max())
(200, 0.03)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

__all__ = ["DEFAULT_AMPLITUDE", "ExcitationConfig", "excitation_signal"]

FloatArray = npt.NDArray[np.float64]

#: Default amplitude per actuation mode (thrust deviation, normalised; altitude setpoint, m).
DEFAULT_AMPLITUDE = {"thrust": 0.03, "position": 0.05}


@dataclass(frozen=True, slots=True)
class ExcitationConfig:
    """Excitation. signal: ``prbs``, ``multisine`` or ``chirp``. amplitude: DOB-channel units
    (``None``: :data:`DEFAULT_AMPLITUDE` of the mode). duration_s: s. prbs_max_hold: samples.
    chirp_f0_hz, chirp_f1_hz: band of the chirp and the multisine, Hz. multisine_lines: sines.
    takeoff_s, lead_s, hover_alt_m: the in-process flight's take-off time, hover before the
    excitation (s) and altitude (m). seed: PRBS seed."""

    signal: Literal["prbs", "multisine", "chirp"] = "prbs"
    amplitude: float | None = None
    duration_s: float = 60.0
    prbs_max_hold: int = 30
    chirp_f0_hz: float = 0.05
    chirp_f1_hz: float = 8.0
    multisine_lines: int = 40
    takeoff_s: float = 6.0
    lead_s: float = 3.0
    hover_alt_m: float = 1.0
    seed: int = 0


def _prbs(n: int, amp: float, max_hold: int, seed: int) -> FloatArray:
    rng = np.random.default_rng(seed)
    out = np.empty(n)
    k = 0
    while k < n:
        hold = int(rng.integers(1, max_hold + 1))
        out[k : k + hold] = amp * (1.0 if rng.random() < 0.5 else -1.0)
        k += hold
    return out


def _multisine(t: FloatArray, amp: float, f0: float, f1: float, lines: int) -> FloatArray:
    freqs = np.geomspace(f0, f1, lines)
    k = np.arange(1, lines + 1)
    phases = -math.pi * k * (k - 1) / lines  # Schroeder
    x = np.sum(np.cos(2.0 * math.pi * freqs[:, None] * t[None, :] + phases[:, None]), axis=0)
    peak = float(np.max(np.abs(x)))
    return np.asarray(amp * x / peak if peak > 0 else x, dtype=float)


def _log_chirp(t: FloatArray, amp: float, f0: float, f1: float) -> FloatArray:
    t1 = float(t[-1]) if t.size > 1 else 1.0
    beta = math.log(f1 / f0)
    phase = 2.0 * math.pi * f0 * t1 / beta * (np.exp(beta * t / t1) - 1.0)
    return np.asarray(amp * np.cos(phase), dtype=float)


def excitation_signal(cfg: ExcitationConfig, mode: str, dt_s: float) -> FloatArray:
    """The excitation r(k), DOB-channel units, ``round(duration_s/dt_s)`` samples."""
    n = round(cfg.duration_s / dt_s)
    if n < 1:
        raise ValueError(f"excitation of {cfg.duration_s} s is shorter than one sample")
    amp = cfg.amplitude if cfg.amplitude is not None else DEFAULT_AMPLITUDE[mode]
    if not (math.isfinite(amp) and amp > 0.0):
        raise ValueError(f"excitation amplitude {amp} must be finite and > 0")
    if cfg.signal == "prbs":
        return _prbs(n, amp, cfg.prbs_max_hold, cfg.seed)
    if not 0.0 < cfg.chirp_f0_hz < cfg.chirp_f1_hz <= 0.5 / dt_s:
        raise ValueError("need 0 < f0 < f1 ≤ Nyquist for a chirp or multisine")
    t: FloatArray = np.arange(n, dtype=np.float64) * dt_s
    if cfg.signal == "multisine":
        return _multisine(t, amp, cfg.chirp_f0_hz, cfg.chirp_f1_hz, cfg.multisine_lines)
    return _log_chirp(t, amp, cfg.chirp_f0_hz, cfg.chirp_f1_hz)
