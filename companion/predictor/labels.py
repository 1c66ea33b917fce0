"""Training labels: the equivalent input disturbance after a drop, from logged signals only.

What the label is
-----------------
The DOB's model of the vehicle is ``z = P̂{u + d}`` (eq. 2 with P = P̂), where ``u`` is the
input the DOB channel actually sent (``u_a2``: the baseline command minus the DOB estimate,
whatever DOB was active) and ``d`` lumps everything else that moved the vehicle — for a drop,
the lost payload weight, the changed thrust-to-acceleration gain and the model mismatch. The
*equivalent input disturbance* is therefore the input-side signal that, added to the logged
``u_a2`` and passed through P̂, reproduces the measured altitude. This is what an ideal DOB
(``M = P̂⁻¹``, ``Q = 1``, eq. 8 with Q = 1) would estimate, ``d = P̂⁻¹{z} − u_a2``; it is the
signal the simulated system must be driven with (``d_p``, Assumption 1) to reproduce the flight.

How it is computed
------------------
``P̂⁻¹`` is improper and amplifies mocap noise, so instead of inverting we solve a regularised
deconvolution over the lifted (Toeplitz) model on a window that starts ``pre_s`` before the drop
command and ends ``window_s + margin_s`` after it (non-causal, offline)::

    d(k) = c                for k < k0   (steady pre-release hover)
    d(k) = c + δ(k − k0)    for k ≥ k0   (k0: the drop command)
    minimise over x0, c, δ:   ‖O x0 + G (u + d) − z‖² + λ ‖Δδ‖²

with ``O`` the observability matrix of a state-space realisation of P̂ (the unknown state at
the window start is estimated jointly from the pre-release hover), ``G`` the lower triangular
Toeplitz matrix of P̂'s Markov parameters, ``Δ`` the first difference and
``λ = smoothness · ‖G‖²_F / N`` (dimensionless ``smoothness``). Holding d constant before the
drop pins the initial state: without it, an input along a zero of P̂ (eq. 34 has one at 0.974)
plus a matching initial state would leave z unchanged and the split between them would be
arbitrary. ``c`` is the equivalent disturbance the hover already carried (e.g. a hover-thrust
mismatch the DOB absorbed); the label is ``δ`` — the *change* the drop caused — indexed from the
drop command (k = 0 at the first DOB sample at or after the ``drop_command`` event),
``n_steps = round(window_s / dt_s)`` samples long. The step at the release is not penalised,
so it is not smeared; the margin keeps the last samples of the label observable.

The inputs are only logged quantities: ``z_m`` and ``u_a2`` of ``/dob`` and the drop command's
time from ``/event``. Because ``u_a2`` is the input actually applied, the label does not depend on
which DOB (none / standard / hybrid) flew the drop. Simulator truth is never read.

>>> import numpy as np
>>> num, den = [0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215]   # eq. (34) P̂
>>> from scipy.signal import lfilter
>>> n = 300; d = np.r_[np.zeros(100), 0.2 * np.ones(200)]; u = np.ones(n)
>>> z = lfilter(num, den, u + d)
>>> tr = DropTrace(t_s=np.arange(n) * 0.01, z_m=z, u_a2=u, t_drop_s=1.0, mode="position")
>>> lab = compute_label(tr, num, den, LabelConfig(window_s=1.5, pre_s=0.8, margin_s=0.2))
>>> bool(np.abs(lab.d - 0.2).max() < 1e-3)
True
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import linalg

from companion.flightlog.trace import DropTrace

__all__ = [
    "Label",
    "LabelConfig",
    "compute_label",
    "lifted_model",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LabelConfig:
    """window_s: label length after the drop command, s (7.7 as the paper).
    pre_s: pre-release hover included for the initial state, s. dt_s: sample time, s.
    smoothness: dimensionless weight of the ‖Δd‖² penalty (see module docstring).
    margin_s: samples after the window that enter the fit but not the label, s (as many as the
    log has, up to this)."""

    window_s: float = 7.7
    pre_s: float = 1.0
    dt_s: float = 0.01
    smoothness: float = 1e-3
    margin_s: float = 0.3

    @property
    def n_steps(self) -> int:
        """Samples in the label."""
        return round(self.window_s / self.dt_s)

    @property
    def n_margin(self) -> int:
        """Samples after the label window used by the fit (reduces end effects)."""
        return round(self.margin_s / self.dt_s)

    @property
    def n_pre(self) -> int:
        """Samples before the drop command used by the fit."""
        return round(self.pre_s / self.dt_s)


@dataclass(frozen=True, slots=True)
class Label:
    """d: the label (n_steps,), DOB-channel units, k = 0 at the drop command.
    offset: the pre-release (constant) equivalent disturbance, DOB-channel units.
    fit_rms_m: RMS of the altitude residual of the fit, m. drop_index: k of the drop command
    in the trace."""

    d: FloatArray
    offset: float
    fit_rms_m: float
    drop_index: int


def _as_ss(
    num: FloatArray | list[float], den: FloatArray | list[float]
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Observer canonical state space of ``num(z⁻¹)/den(z⁻¹)`` (powers of z⁻¹)."""
    b = np.atleast_1d(np.asarray(num, dtype=np.float64))
    a = np.atleast_1d(np.asarray(den, dtype=np.float64))
    if a[0] == 0.0:
        raise ValueError("P̂ denominator must have a non-zero leading coefficient")
    b, a = b / a[0], a / a[0]
    n = max(len(a), len(b)) - 1
    b = np.r_[b, np.zeros(n + 1 - len(b))]
    a = np.r_[a, np.zeros(n + 1 - len(a))]
    A = np.zeros((n, n))
    A[:, 0] = -a[1:]
    A[: n - 1, 1:] = np.eye(n - 1)
    B = (b[1:] - a[1:] * b[0]).reshape(n, 1)
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, B, C, float(b[0])


def lifted_model(
    num: FloatArray | list[float], den: FloatArray | list[float], n: int
) -> tuple[FloatArray, FloatArray]:
    """(O, G): ``z = O x0 + G u`` over n samples for P̂ = num/den (powers of z⁻¹).

    O: (n, nx) observability matrix; G: (n, n) lower-triangular Toeplitz of Markov parameters.
    """
    A, B, C, D = _as_ss(num, den)
    nx = A.shape[0]
    O = np.empty((n, nx))
    markov = np.empty(n)
    markov[0] = D
    row = C.copy()
    for k in range(n):
        O[k] = row[0]
        if k + 1 < n:
            markov[k + 1] = (row @ B)[0, 0]
        row = row @ A
    G = linalg.toeplitz(markov, np.zeros(n))
    return O, G


def compute_label(
    trace: DropTrace,
    p_num: FloatArray | list[float],
    p_den: FloatArray | list[float],
    config: LabelConfig | None = None,
) -> Label:
    """Equivalent input disturbance after the drop (see module docstring)."""
    cfg = config or LabelConfig()
    t = np.asarray(trace.t_s, dtype=np.float64)
    if t.size > 2:
        dt_med = float(np.median(np.diff(t)))
        if abs(dt_med - cfg.dt_s) > 0.1 * cfg.dt_s:
            _LOG.warning("log sample time %.4f s differs from dt_s %.4f s", dt_med, cfg.dt_s)
    k0 = int(np.searchsorted(t, trace.t_drop_s - 1e-9))
    # The margin is used where the log has it: a log that ends with the daemon's drop window
    # (7.7 s) is labelled, with the end effects of a fit without margin.
    n_post = cfg.n_steps + max(0, min(cfg.n_margin, t.size - k0 - cfg.n_steps))
    start, stop = k0 - cfg.n_pre, k0 + n_post
    if start < 0 or stop > t.size:
        raise ValueError(
            f"log too short for the label: need {cfg.pre_s} s before and "
            f"{cfg.window_s} s after the drop command, have samples "
            f"[{-k0}, {t.size - k0}) around it"
        )
    z = np.asarray(trace.z_m, dtype=np.float64)[start:stop]
    u = np.asarray(trace.u_a2, dtype=np.float64)[start:stop]
    z_off, u_off = float(z[: cfg.n_pre].mean()), float(u[: cfg.n_pre].mean())
    z, u = z - z_off, u - u_off
    n = z.size
    O, G = lifted_model(p_num, p_den, n)
    # θ = [x0; c; δ]: d(k) = c before the drop command, c + δ(k) after it
    Phi = np.hstack([O, G.sum(axis=1, keepdims=True), G[:, cfg.n_pre :]])
    nx = O.shape[1]
    H = Phi.T @ Phi
    lam = cfg.smoothness * float(np.sum(G * G)) / n
    Dm = np.diff(np.eye(n_post), axis=0)
    H[nx + 1 :, nx + 1 :] += lam * (Dm.T @ Dm)
    H += 1e-12 * np.trace(H) / H.shape[0] * np.eye(H.shape[0])
    r = z - G @ u
    theta = linalg.solve(H, Phi.T @ r, assume_a="sym")
    resid = Phi @ theta - r
    c = float(theta[nx])
    delta = theta[nx + 1 :]
    # absolute pre-release equivalent disturbance: undo the offsets removed above
    den_sum, num_sum = float(np.sum(p_den)), float(np.sum(p_num))
    z_equiv = z_off * den_sum / num_sum if abs(den_sum) > 1e-9 and num_sum != 0.0 else 0.0
    return Label(
        d=delta[: cfg.n_steps].copy(),
        offset=c - u_off + z_equiv,
        fit_rms_m=float(np.sqrt(np.mean(resid**2))),
        drop_index=k0,
    )
