"""Refinement after every drop: iterative learning of the learning signal across deliveries.

The paper's learning signal is fixed once trained: ``d_l = L{e_p}`` with e_p the simulated
error for the predicted disturbance. After a hybrid drop the daemon has what the prediction
could only guess, the measured tracking error ``e_j`` (``e = z_ref − z`` on the release grid,
the sign of :mod:`companion.control.augment`). One iterative-learning-control step::

    d_l,j+1 = d_l,j + γ · L{e_j}          (step bounded: |Δd_l(k)| ≤ max_step)

drives the error of the next drop at that mass to ``(I + γ G L) e_j``: with the lifted filter
``G L ≈ −I`` on the window, so each drop removes about a fraction γ of what remains (G: d_l →
e_a, :func:`companion.control.augment.learning_path`). The step is low-passed without phase
(forward-backward 2nd-order Butterworth at ``lowpass_hz``, the ILC's Q filter) so that mocap
noise in e_j does not accumulate in d_l from drop to drop. The correction ``Δ = d_l − d_l,base``
is stored per mass, beside the base signal of the cache; the base stays as the predictor made
it.

The vehicle is rarely exactly on its reference at the release (the hover is steady within
``hover.tolerance_m``): that offset e_0 decays under the loop whatever d_l does, and no
learning signal can cancel it (G is strictly proper). It is taken out of e_j first:
``e_j − e_0·s(k)``, with e_0 the error at the release sample and s the loop's response to a
unit initial offset (:func:`initial_offset_response`); otherwise the step spends itself on the
first samples (measured on a real-time SITL drop: a 4.5 mm offset at the release gave a
step of 0.061 thrust at k = 0; 0.009 with the offset taken out).

Guard: when the next drop at a mass is worse than the one before it beyond noise
(``l2 > revert_ratio · l2_prev + noise_m``; l2 of the error without the release offset),
the last step is reverted (the correction goes back to what it was before it) instead of
taking another step from the worse drop.

Neighbours: a mass with no refinement of its own takes the corrections of refined masses
within ``neighbour_kg``, each scaled by the mass ratio (the release disturbance scales with the
payload mass, :mod:`companion.predictor.release_model`) and weighted ``w = 1 − |Δm|/r``,
``Σ w c / max(1, Σ w)``.

Storage (:class:`RefinementStore`): one entry per namespace and grid mass in the cache
directory, ``<namespace>-refined_m000095x1000ug.npz`` (``delta``, ``prev_delta``) plus a
sidecar ``.json`` (SHA-256 of the ``.npz``, cache key, version, count, reverts, the l2 history),
both written atomically, the ``.npz`` first; an entry for another key or failing its checksum
is ignored (logged), never applied.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.atomic import atomic_write_bytes

__all__ = [
    "Refinement",
    "RefinementPolicy",
    "RefinementStore",
    "initial_offset_response",
    "measured_error",
    "neighbour_correction",
    "refine_after_drop",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RefinementPolicy:
    """gamma: learning gain γ. max_step: bound of one step per sample, DOB-channel units.
    max_abs: bound of the refined signal, DOB-channel units. revert_ratio, noise_m: the revert
    test. neighbour_kg: radius of the neighbour corrections, kg. lowpass_hz: the step's
    zero-phase low-pass, Hz (0: none). dt_s: sample time, s."""

    gamma: float = 0.5
    max_step: float = 0.04
    max_abs: float = 0.15
    revert_ratio: float = 1.1
    noise_m: float = 0.003
    neighbour_kg: float = 0.02
    lowpass_hz: float = 5.0
    dt_s: float = 0.01


@dataclass(slots=True)
class Refinement:
    """The refinement of one mass: ``delta`` added to the base d_l (DOB-channel units).

    version: writes so far (refinements and reverts). count: refinement steps in effect.
    reverts: steps undone. last_l2_m: l2 of the drop the current ``delta`` is judged by.
    history: per drop ``{"l2_m", "action"}`` (``refined``, ``reverted``)."""

    mass_kg: float
    key: str
    delta: FloatArray
    prev_delta: FloatArray
    version: int = 0
    count: int = 0
    reverts: int = 0
    last_l2_m: float | None = None
    history: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {
            "mass_kg": self.mass_kg,
            "version": self.version,
            "count": self.count,
            "reverts": self.reverts,
            "last_l2_m": self.last_l2_m,
            "max_abs_delta": float(np.max(np.abs(self.delta))) if self.delta.size else 0.0,
        }


class RefinementStore:
    """Per-mass refinements of one signal family (``namespace``) made for cache key ``key``."""

    def __init__(
        self, directory: Path, *, namespace: str, key: str, mass_resolution_kg: float = 0.001
    ) -> None:
        if not all(ch.isalnum() or ch in "-_." for ch in namespace):
            raise ValueError(f"namespace {namespace!r} must be [A-Za-z0-9._-]")
        self.directory = Path(directory)
        self.namespace = f"{namespace}-refined"
        self.key = key
        self.resolution_kg = mass_resolution_kg

    def quantise(self, mass_kg: float) -> float:
        return round(mass_kg / self.resolution_kg) * self.resolution_kg

    def _paths(self, mass_kg: float) -> tuple[Path, Path]:
        steps = round(mass_kg / self.resolution_kg)
        stem = f"{self.namespace}_m{steps:06d}x{round(self.resolution_kg * 1e6)}ug"
        return self.directory / f"{stem}.npz", self.directory / f"{stem}.json"

    def load(self, mass_kg: float) -> Refinement | None:
        npz_path, side_path = self._paths(self.quantise(mass_kg))
        if not side_path.exists():
            return None
        try:
            side = json.loads(side_path.read_text())
            blob = npz_path.read_bytes()
            if hashlib.sha256(blob).hexdigest() != side["sha256"]:
                raise ValueError("checksum mismatch")
            if side["key"] != self.key:
                _LOG.warning("refinement %s is for another design (key %s…); ignored",
                             npz_path, str(side["key"])[:12])  # fmt: skip
                return None
            with np.load(io.BytesIO(blob), allow_pickle=False) as data:
                delta = np.asarray(data["delta"], dtype=np.float64)
                prev = np.asarray(data["prev_delta"], dtype=np.float64)
            return Refinement(
                mass_kg=float(side["mass_kg"]),
                key=self.key,
                delta=delta,
                prev_delta=prev,
                version=int(side["version"]),
                count=int(side["count"]),
                reverts=int(side["reverts"]),
                last_l2_m=None if side.get("last_l2_m") is None else float(side["last_l2_m"]),
                history=list(side.get("history", [])),
            )
        except (OSError, ValueError, KeyError, TypeError, EOFError) as exc:
            _LOG.warning("unreadable refinement %s (%s); ignored", npz_path, exc)
            return None

    def save(self, ref: Refinement) -> Path:
        """Write ``ref`` atomically (``.npz`` then the sidecar that vouches for it)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        npz_path, side_path = self._paths(ref.mass_kg)
        buf = io.BytesIO()
        np.savez(buf, delta=ref.delta, prev_delta=ref.prev_delta)
        blob = buf.getvalue()
        atomic_write_bytes(npz_path, blob)
        side = {
            "sha256": hashlib.sha256(blob).hexdigest(),
            "key": ref.key,
            "mass_kg": ref.mass_kg,
            "version": ref.version,
            "count": ref.count,
            "reverts": ref.reverts,
            "last_l2_m": ref.last_l2_m,
            "history": ref.history,
            "format": 1,
        }
        atomic_write_bytes(side_path, (json.dumps(side, sort_keys=True) + "\n").encode())
        return npz_path

    def masses(self) -> list[float]:
        """Grid masses with an entry of this namespace (any key), kg."""
        pat = re.compile(re.escape(self.namespace) + r"_m(\d{6})x(\d+)ug\.json$")
        out = []
        if self.directory.is_dir():
            for p in self.directory.iterdir():
                m = pat.match(p.name)
                if m:
                    out.append(int(m.group(1)) * int(m.group(2)) * 1e-6)
        return sorted(out)

    def all(self) -> list[Refinement]:
        """Every readable refinement for this key, by mass."""
        refs = [self.load(m) for m in self.masses()]
        return [r for r in refs if r is not None]


def measured_error(
    t_s: FloatArray,
    z_m: FloatArray,
    z_ref_m: FloatArray,
    t_release_s: float,
    n_steps: int,
    dt_s: float,
) -> FloatArray:
    """``e = z_ref − z`` on the release grid ``t_release_s + k·dt_s``, k < n_steps (linear
    interpolation; the record must cover the grid)."""
    t = np.asarray(t_s, dtype=np.float64)
    grid = t_release_s + np.arange(n_steps) * dt_s
    if t.size < 2 or grid[0] < t[0] - 1e-6 or grid[-1] > t[-1] + 1e-6:
        raise ValueError("the record does not cover the drop window")
    e: FloatArray = np.interp(grid, t, np.asarray(z_ref_m, dtype=np.float64)) - np.interp(
        grid, t, np.asarray(z_m, dtype=np.float64)
    )
    return e


def initial_offset_response(p_hat: Any, c: Any, m: Any, q: Any, n_steps: int) -> FloatArray:
    """s(k): the tracking error after a unit offset from the reference at k = 0, the loop
    otherwise at rest. Thrust mode (C given): a unit reference step of the actual system with
    P = P̂ (eq. 20), which starts with the same unit error. Position mode (C absorbed in P̂, the
    reference fed forward): ``1 − (P̂ step response)``, the autopilot loop closing the offset
    (the DOB's share is left out: an approximation)."""
    if c is not None:
        from companion.control.augment import simulate_actual_system

        ones = np.ones(n_steps)
        e = simulate_actual_system(p_hat, c, m, q, np.zeros(n_steps), np.zeros(n_steps), ones)
        return np.asarray(e["e_a"], dtype=np.float64)
    step = np.asarray(p_hat.simulate(np.ones(n_steps)), dtype=np.float64).ravel()[:n_steps]
    out: FloatArray = 1.0 - step
    return out


def neighbour_correction(
    mass_kg: float, refinements: list[Refinement], radius_kg: float, n_steps: int
) -> tuple[FloatArray, list[float]]:
    """The correction a mass with no refinement of its own takes from its refined neighbours
    (module docstring) and the neighbours' masses."""
    total = np.zeros(n_steps)
    w_sum = 0.0
    used = []
    for r in refinements:
        dist = abs(r.mass_kg - mass_kg)
        if radius_kg <= 0.0 or dist >= radius_kg or r.count == 0 or r.delta.size != n_steps:
            continue
        w = 1.0 - dist / radius_kg
        total += w * (mass_kg / r.mass_kg) * r.delta
        w_sum += w
        used.append(r.mass_kg)
    return total / max(1.0, w_sum), used


def refine_after_drop(
    ref: Refinement,
    *,
    base_d_l: FloatArray,
    e_m: FloatArray,
    l2_m: float,
    learning_signal: Any,
    policy: RefinementPolicy,
) -> Refinement:
    """The refinement after a drop that flew ``base_d_l + ref.delta`` and measured ``e_m``
    (l2 ``l2_m``): a bounded ILC step, or the revert of the last step (module docstring).
    ``learning_signal``: the learning filter L (error → d_l). Returns the updated entry."""
    worse = (
        ref.count > 0
        and ref.last_l2_m is not None
        and l2_m > policy.revert_ratio * ref.last_l2_m + policy.noise_m
    )
    if worse:
        ref.delta = ref.prev_delta.copy()
        ref.count -= 1
        ref.reverts += 1
        ref.version += 1
        ref.history.append({"l2_m": l2_m, "action": "reverted"})
        _LOG.info("refinement of %.3f kg reverted (l2 %.4f > %.4f)", ref.mass_kg, l2_m,
                  ref.last_l2_m or 0.0)  # fmt: skip
        return ref
    step = policy.gamma * np.asarray(learning_signal(np.asarray(e_m, dtype=np.float64)))
    nyquist_hz = 0.5 / policy.dt_s
    if 0.0 < policy.lowpass_hz < nyquist_hz and step.size > 12:
        from scipy.signal import butter, filtfilt

        b, a = butter(2, policy.lowpass_hz / nyquist_hz)
        step = filtfilt(b, a, step)
    step = np.clip(step, -policy.max_step, policy.max_step)
    new = np.clip(base_d_l + ref.delta + step, -policy.max_abs, policy.max_abs) - base_d_l
    ref.prev_delta = ref.delta.copy()
    ref.delta = new
    ref.count += 1
    ref.version += 1
    ref.last_l2_m = l2_m
    ref.history.append({"l2_m": l2_m, "action": "refined"})
    _LOG.info("refined %.3f kg: step max %.4g (l2 %.4f)", ref.mass_kg,
              float(np.max(np.abs(step))), l2_m)  # fmt: skip
    return ref
