"""Drop metrics with fixed definitions (paper section 4.2).

The window starts at the release command and lasts ``window_s = 7.7`` s, sampled at the
mocap rate ``rate_hz = 100`` Hz: ``N = round(window_s * rate_hz) = 770`` samples at
``t_k = t_release_s + k / rate_hz``, ``k = 0 .. N-1``. With ``e_k = z(t_k) − z_ref(t_k)``
in metres:

- ``l2_m = sqrt(Σ_k e_k²)`` (a plain sum over the samples, not scaled by the sample time);
- ``max_dev_m = max_k |e_k|``;
- ``ss_err_m`` = mean of ``|e_k|`` over the last 1 s of the window (the last
  ``round(rate_hz)`` samples).

A record whose timestamps jitter is resampled onto that exact grid by linear interpolation.
A record that does not cover the window, or has a gap longer than ``max_gap_s``, is refused.

>>> import numpy as np
>>> t = np.arange(0.0, 9.0, 0.01)
>>> m = compute_drop_metrics(t, np.full_like(t, 1.1), 1.0, t_release_s=0.5)
>>> round(m.max_dev_m, 6), round(m.ss_err_m, 6), round(m.l2_m, 6), m.n_samples
(0.1, 0.1, 2.774887, 770)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from companion.errors import CompanionError

__all__ = [
    "DROP_WINDOW_S",
    "MOCAP_RATE_HZ",
    "SS_WINDOW_S",
    "DropMetrics",
    "InsufficientDataError",
    "compute_drop_metrics",
]

#: Length of the metric window after the release command, s.
DROP_WINDOW_S = 7.7
#: Mocap (and metric) sample rate, Hz.
MOCAP_RATE_HZ = 100.0
#: Length of the steady-state part at the end of the window, s.
SS_WINDOW_S = 1.0


class InsufficientDataError(CompanionError, ValueError):
    """The altitude record does not support the metric (window not covered, gap, NaN)."""


@dataclass(frozen=True, slots=True)
class DropMetrics:
    """Metrics of one drop. Distances in metres, times in seconds, rate in hertz."""

    l2_m: float
    max_dev_m: float
    ss_err_m: float
    t_release_s: float
    window_s: float
    rate_hz: float
    n_samples: int
    t_max_dev_s: float

    def as_dict(self) -> dict[str, float | int]:
        """The fields as a plain dict (JSON-serialisable)."""
        return asdict(self)


def _as_1d(name: str, x: npt.ArrayLike) -> npt.NDArray[np.float64]:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    return arr


def compute_drop_metrics(
    t_s: npt.ArrayLike,
    z_m: npt.ArrayLike,
    z_ref_m: float | npt.ArrayLike,
    t_release_s: float,
    window_s: float = DROP_WINDOW_S,
    rate_hz: float = MOCAP_RATE_HZ,
    *,
    ss_window_s: float = SS_WINDOW_S,
    max_gap_s: float = 0.25,
) -> DropMetrics:
    """Compute the drop metrics of one release (definitions in the module docstring).

    :param t_s: sample times, s, strictly increasing.
    :param z_m: altitude (z up) at ``t_s``, m.
    :param z_ref_m: altitude reference, m: a constant or an array aligned with ``t_s``.
    :param t_release_s: time the release command was sent, s (same clock as ``t_s``).
    :param window_s: window length, s, in (0, inf).
    :param rate_hz: grid rate, Hz, in (0, inf).
    :param ss_window_s: steady-state part at the end of the window, s, in (0, window_s].
    :param max_gap_s: longest gap between samples inside the window that is interpolated, s.
    :raises InsufficientDataError: the record does not cover ``[t_release_s, t_release_s +
        (N-1)/rate_hz]``, has a longer gap, or has NaN inside the window.
    :raises ValueError: shapes or parameters are invalid.
    """
    if not (window_s > 0 and rate_hz > 0 and 0 < ss_window_s <= window_s):
        raise ValueError(
            f"need window_s > 0, rate_hz > 0 and 0 < ss_window_s <= window_s; got "
            f"{window_s}, {rate_hz}, {ss_window_s}"
        )
    t = _as_1d("t_s", t_s)
    z = _as_1d("z_m", z_m)
    ref = np.broadcast_to(np.asarray(z_ref_m, dtype=np.float64), t.shape).astype(np.float64)
    if z.shape != t.shape or ref.ndim != 1:
        raise ValueError(f"t_s {t.shape}, z_m {z.shape} and z_ref_m must have the same length")
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise InsufficientDataError("t_s must hold at least 2 strictly increasing samples")

    n = round(window_s * rate_hz)
    n_ss = round(ss_window_s * rate_hz)
    grid = t_release_s + np.arange(n, dtype=np.float64) / rate_hz
    tol_s = 1e-9
    if t[0] > grid[0] + tol_s or t[-1] < grid[-1] - tol_s:
        raise InsufficientDataError(
            f"record covers [{t[0]:.3f}, {t[-1]:.3f}] s but the {window_s} s window needs "
            f"[{grid[0]:.3f}, {grid[-1]:.3f}] s"
        )
    # samples that bracket the grid: the last one at or before its start, the first one at or
    # after its end (tolerance tol_s), and everything between
    lo = max(int(np.searchsorted(t, grid[0] + tol_s, side="right")) - 1, 0)
    hi = min(int(np.searchsorted(t, grid[-1] - tol_s, side="left")), t.size - 1)
    gaps = np.diff(t[lo : hi + 1])
    if gaps.size and gaps.max() > max_gap_s:
        k = int(np.argmax(gaps)) + lo
        raise InsufficientDataError(
            f"gap of {gaps.max():.3f} s at t = {t[k]:.3f} s inside the window "
            f"(max_gap_s = {max_gap_s} s)"
        )
    err_raw = z[lo : hi + 1] - ref[lo : hi + 1]
    if not np.all(np.isfinite(err_raw)):
        raise InsufficientDataError("z_m or z_ref_m is not finite inside the window")

    err = np.interp(grid, t[lo : hi + 1], err_raw)
    abs_err = np.abs(err)
    k_max = int(np.argmax(abs_err))
    return DropMetrics(
        l2_m=float(np.sqrt(np.sum(err**2))),
        max_dev_m=float(abs_err[k_max]),
        ss_err_m=float(np.mean(abs_err[-n_ss:])),
        t_release_s=float(t_release_s),
        window_s=float(window_s),
        rate_hz=float(rate_hz),
        n_samples=int(n),
        t_max_dev_s=float(grid[k_max] - t_release_s),
    )
