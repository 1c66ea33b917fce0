"""DOB designs (P̂, M, Q) per actuation mode: built-in defaults and a JSON design file.

All transfer functions are coefficient lists in powers of z⁻¹ (highest power last), the
convention of ``companion/data/eq34.json`` and ``DiscreteTF.from_z_inverse``.

Built-in defaults, used until the experiment pipeline identifies P̂ and writes a design file:

* ``position``: the paper's eq. (34) P̂ and Q (section 4: PX4's closed loop z_ref → z,
  identified on the authors' drone), with M = Q·P̂⁻¹ (eq. 8), which is causal because Q and
  P̂ both have relative degree 1.
* ``thrust``: P̂(s) = (g/T_hover) / (s²(τs + 1)) from thrust deviation (normalised) to
  altitude (m): thrust = T_hover·(1 + a/g) and a first-order motor lag τ. It is discretised with
  a zero-order hold at Ts. That model has relative degree 3, so its ZOH discretisation has a
  sampling zero outside the unit circle; the stable inverse mirrors it (1/z_u, DC gain kept,
  as in ZPETC). Q is the ZOH discretisation of 1/(τ_q s + 1)³ (relative degree 3, unit DC
  gain), with a default cut-off f_q = 2 Hz: the noise gain of M is then small enough that
  0.5 mm RMS mocap noise gives well under 1 % thrust RMS in d̂ (checked in the tests).

Design files (JSON). The experiment writes per-mode entries::

    {"sample_time_s": 0.01,
     "thrust":   {"P_hat": {"num": [...], "den": [...]}, "Q": {...}, "M": {...}},
     "position": {"P_hat": {...}, "Q": {...}}}

Each mode is optional (a mode the file lacks falls back to the built-in design); ``M`` is
optional (then M = stable inverse of P̂ times Q). ``companion identify`` writes a design *for
one vehicle and one mode* (:func:`design_file_document`, format 2)::

    {"format": 2, "kind": "companion.dob_design", "mode": "thrust", "sample_time_s": 0.01,
     "hover_thrust": 0.5, "hover_thrust_measured": 0.512,
     "thrust": {"P_hat": {...}, "Q": {...}, "M": {...}},
     "content_hash": "<sha256 of DobDesign.hash_parts()>",
     "identification": {...}, "checks": {...}, "sources": [...], "created_by": "..."}

A format-2 file is refused (``ConfigError``) by a daemon running the other mode or another
sample time, and when its ``content_hash`` does not match its coefficients (edited by hand).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.dob import stable_inverse
from companion.control.lti import DiscreteTF
from companion.errors import ConfigError, DesignError
from companion.hashing import content_hash
from companion.wire.mission import ActuationMode

__all__ = [
    "DESIGN_FILE_FORMAT",
    "DobDesign",
    "TfCoeffs",
    "builtin_position_design",
    "builtin_thrust_design",
    "design_file_document",
    "design_for_mode",
    "inverse_with_q",
    "load_design_file",
]

G_M_S2 = 9.80665

# Paper eq. (34), powers of z^-1 (companion/data/eq34.json).
_PAPER_P_HAT = ([0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215])
_PAPER_Q = ([0.0, 0.4425], [1.0, -0.3679])


@dataclass(frozen=True)
class TfCoeffs:
    """A SISO discrete transfer function in powers of z⁻¹ (highest power last)."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @classmethod
    def of(cls, num: Any, den: Any) -> TfCoeffs:
        n = tuple(float(v) for v in np.atleast_1d(np.asarray(num, dtype=float)))
        d = tuple(float(v) for v in np.atleast_1d(np.asarray(den, dtype=float)))
        if not d or d[0] == 0.0:
            raise DesignError(f"denominator {d} must have a non-zero leading coefficient")
        if not all(math.isfinite(v) for v in n + d):
            raise DesignError("transfer function coefficients must be finite")
        return cls(n, d)

    def dcgain(self) -> float:
        den = sum(self.den)
        return math.inf if abs(den) < 1e-15 else float(sum(self.num) / den)

    def freqresp(self, omega_rad: NDArray[np.float64]) -> NDArray[np.complex128]:
        """Frequency response at normalised frequencies ω (rad/sample)."""
        zinv = np.exp(-1j * np.asarray(omega_rad))
        num = np.polyval(self.num[::-1], zinv)
        den = np.polyval(self.den[::-1], zinv)
        return np.asarray(num / den, dtype=np.complex128)

    def to_json(self) -> dict[str, list[float]]:
        return {"num": list(self.num), "den": list(self.den)}


@dataclass(frozen=True)
class DobDesign:
    """P̂, M and Q of one actuation mode, sample time ``dt_s`` (s)."""

    mode: ActuationMode
    dt_s: float
    p_hat: TfCoeffs
    q: TfCoeffs
    m: TfCoeffs
    source: str
    notes: tuple[str, ...] = field(default=())

    def hash_parts(self) -> dict[str, Any]:
        """What the design runs, for its content hash (:func:`companion.hashing.content_hash`):
        mode, sample time and the P̂, Q, M coefficients."""
        return {
            "mode": str(self.mode),
            "dt_s": float(self.dt_s),
            "P_hat": self.p_hat.to_json(),
            "Q": self.q.to_json(),
            "M": self.m.to_json(),
        }

    @property
    def content_hash(self) -> str:
        """SHA-256 of :meth:`hash_parts`."""
        return content_hash(self.hash_parts())

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "sample_time_s": self.dt_s,
            "source": self.source,
            "P_hat": self.p_hat.to_json(),
            "Q": self.q.to_json(),
            "M": self.m.to_json(),
            "notes": list(self.notes),
        }


def inverse_with_q(p_hat: TfCoeffs, q: TfCoeffs, dt_s: float = 0.01) -> tuple[TfCoeffs, list[str]]:
    """M = Q·P̂⁻¹ (eq. 8), causal and stable, via :func:`companion.control.dob.stable_inverse`
    (zeros outside the unit circle reflected to 1/z̄ with P̂(1) kept). Returns M and the list of
    what was done. Q must already have P̂'s relative degree (it is not extended here)."""
    inv = stable_inverse(
        DiscreteTF.from_z_inverse(list(p_hat.num), list(p_hat.den), dt_s),
        DiscreteTF.from_z_inverse(list(q.num), list(q.den), dt_s),
    )
    if not np.allclose(inv.q.num, DiscreteTF.from_z_inverse(list(q.num), list(q.den), dt_s).num):
        raise DesignError("Q's relative degree is below P̂'s; give a Q with enough relative degree")
    return TfCoeffs.of(inv.m.num, inv.m.den), list(inv.actions)


def _expm(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential by scaling and squaring with an 18-term Taylor series (numpy only,
    so the daemon does not load scipy; accurate to ~1e-15 for the small matrices here)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    k = max(0, int(np.ceil(np.log2(norm / 0.25))) if norm > 0.25 else 0)
    x = a / (2.0**k)
    term = np.eye(a.shape[0])
    out = term.copy()
    for i in range(1, 19):
        term = term @ x / i
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


def _zoh(num_s: list[float], den_s: list[float], dt_s: float) -> TfCoeffs:
    """Zero-order-hold discretisation of a strictly proper SISO ``num_s(s)/den_s(s)``
    (coefficients in descending powers of s), via the controllable canonical form."""
    den = np.asarray(den_s, dtype=float)
    num = np.asarray(num_s, dtype=float)
    den, num = den / den[0], num / den[0]
    n = den.size - 1
    b = np.concatenate([np.zeros(n - num.size), num])  # length n: s^(n-1) .. s^0
    a_c = np.zeros((n, n))
    a_c[0, :] = -den[1:]
    a_c[1:, :-1] = np.eye(n - 1)
    b_c = np.zeros((n, 1))
    b_c[0, 0] = 1.0
    c_c = b.reshape(1, n)
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = a_c * dt_s, b_c * dt_s
    e = _expm(aug)
    a_d, b_d = e[:n, :n], e[:n, n:]
    den_z = np.real(np.poly(a_d))
    num_z = np.real(np.poly(a_d - b_d @ c_c)) - den_z  # C adj(zI - A) B, SISO identity
    num_z[np.abs(num_z) < 1e-14 * max(float(np.max(np.abs(num_z))), 1e-300)] = 0.0
    return TfCoeffs.of(num_z, den_z)


def lowpass_q(cutoff_hz: float, dt_s: float = 0.01) -> TfCoeffs:
    """Q = 1/(τs+1)³ (τ = 1/(2π f_c)), ZOH at ``dt_s``: unit DC gain, relative degree 1
    after ZOH, so M = Q·P̂⁻¹ is causal for a P̂ of relative degree ≤ 3 (in samples, after the
    stable inverse)."""
    if cutoff_hz <= 0.0:
        raise DesignError(f"Q cutoff {cutoff_hz} Hz must be > 0")
    tq = 1.0 / (2.0 * math.pi * cutoff_hz)
    return _zoh([1.0], [tq**3, 3 * tq**2, 3 * tq, 1.0], dt_s)


def builtin_thrust_design(
    *,
    hover_thrust: float,
    dt_s: float = 0.01,
    motor_lag_s: float = 0.03,
    q_cutoff_hz: float = 2.0,
) -> DobDesign:
    """Thrust-mode default: P̂ = (g/T_h)/(s²(τs+1)) and Q = 1/(τ_q s+1)³, both ZOH at ``dt_s``.

    ``hover_thrust`` normalised 0..1 (MPC_THR_HOVER / MOT_THST_HOVER), ``motor_lag_s`` τ in s,
    ``q_cutoff_hz`` f_q in Hz (τ_q = 1/(2π f_q)).

    >>> d = builtin_thrust_design(hover_thrust=0.5)
    >>> round(d.q.dcgain(), 6)
    1.0
    """
    if not 0.0 < hover_thrust < 1.0:
        raise DesignError(f"hover thrust {hover_thrust} outside (0, 1)")
    k = G_M_S2 / hover_thrust
    p_hat = _zoh([k], [motor_lag_s, 1.0, 0.0, 0.0], dt_s)
    q = lowpass_q(q_cutoff_hz, dt_s)
    m, notes = inverse_with_q(p_hat, q, dt_s)
    notes = [
        f"P̂ = {k:.4g}/(s²({motor_lag_s:g}s+1)) ZOH at {dt_s:g} s (hover thrust {hover_thrust:.3f})",
        f"Q = 1/(τs+1)³, f_c = {q_cutoff_hz:g} Hz, ZOH",
        *notes,
    ]
    return DobDesign(ActuationMode.THRUST, dt_s, p_hat, q, m, "builtin-thrust", tuple(notes))


def builtin_position_design(*, dt_s: float = 0.01) -> DobDesign:
    """Position-mode default: the paper's eq. (34) P̂ and Q, M = Q·P̂⁻¹."""
    if abs(dt_s - 0.01) > 1e-9:
        raise DesignError("the paper's position-mode design is for Ts = 0.01 s")
    p_hat = TfCoeffs.of(*_PAPER_P_HAT)
    q = TfCoeffs.of(*_PAPER_Q)
    m, notes = inverse_with_q(p_hat, q)
    return DobDesign(
        ActuationMode.POSITION, dt_s, p_hat, q, m, "paper-eq34", ("paper eq. (34)", *notes)
    )


#: ``format`` of the files :func:`design_file_document` writes.
DESIGN_FILE_FORMAT = 2


def design_file_document(
    design: DobDesign,
    *,
    hover_thrust: float,
    hover_thrust_measured: float | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """A format-2 design file for ``design`` (module docstring); ``extra`` keys (the
    identification, the checks, the source logs) are stored as given."""
    doc: dict[str, Any] = {
        "format": DESIGN_FILE_FORMAT,
        "kind": "companion.dob_design",
        "mode": str(design.mode),
        "sample_time_s": design.dt_s,
        "hover_thrust": float(hover_thrust),
        "hover_thrust_measured": hover_thrust_measured,
        str(design.mode): {
            "P_hat": design.p_hat.to_json(),
            "Q": design.q.to_json(),
            "M": design.m.to_json(),
        },
        "content_hash": design.content_hash,
    }
    doc.update(extra)
    return doc


def load_design_file(
    path: Path, mode: ActuationMode, *, dt_s: float | None = None
) -> DobDesign | None:
    """The ``mode`` design from a JSON design file, or ``None`` if a per-mode file has none
    for it. A format-2 file made for another mode, or (``dt_s`` given) another sample time,
    or whose ``content_hash`` does not match is refused with :class:`ConfigError`."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read DOB design file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"DOB design file {path} is not a JSON object")
    made_for = data.get("mode")
    if made_for is not None and made_for != mode:
        raise ConfigError(
            f"DOB design file {path} was made for the {made_for} mode; the daemon runs "
            f"control.mode = {str(mode)!r} (identify the vehicle in this mode, or set "
            f"control.mode = {str(made_for)!r})"
        )
    entry = data.get(mode)
    if entry is None:
        if made_for is not None:
            raise ConfigError(f"DOB design file {path} has no {mode} design")
        return None
    try:
        file_dt_s = float(entry.get("sample_time_s", data.get("sample_time_s", 0.01)))
        p_hat = TfCoeffs.of(entry["P_hat"]["num"], entry["P_hat"]["den"])
        q = TfCoeffs.of(entry["Q"]["num"], entry["Q"]["den"])
        if "M" in entry:
            m = TfCoeffs.of(entry["M"]["num"], entry["M"]["den"])
            notes: list[str] = ["M from file"]
        else:
            m, notes = inverse_with_q(p_hat, q, file_dt_s)
    except (KeyError, TypeError, ValueError, DesignError) as exc:
        raise ConfigError(f"DOB design file {path}, mode {mode}: {exc}") from exc
    if dt_s is not None and abs(file_dt_s - dt_s) > 1e-9:
        raise ConfigError(
            f"DOB design file {path} is for a sample time of {file_dt_s:g} s; the daemon runs "
            f"control.sample_time_s = {dt_s:g} s"
        )
    design = DobDesign(mode, file_dt_s, p_hat, q, m, f"file:{path}", tuple(notes))
    want = data.get("content_hash")
    if want is not None and want != design.content_hash:
        raise ConfigError(
            f"DOB design file {path}: content_hash {str(want)[:12]}… does not match its "
            f"coefficients ({design.content_hash[:12]}…); the file was changed after it was made"
        )
    return design


def design_for_mode(
    mode: ActuationMode,
    *,
    hover_thrust: float,
    design_file: Path | None = None,
    dt_s: float = 0.01,
    motor_lag_s: float = 0.03,
    q_cutoff_hz: float = 2.0,
) -> DobDesign:
    """The design the daemon uses: from ``design_file`` if it has ``mode``, else built in."""
    if design_file is not None:
        loaded = load_design_file(design_file, mode, dt_s=dt_s)
        if loaded is not None:
            return loaded
    if mode == "position":
        return builtin_position_design(dt_s=dt_s)
    return builtin_thrust_design(
        hover_thrust=hover_thrust, dt_s=dt_s, motor_lag_s=motor_lag_s, q_cutoff_hz=q_cutoff_hz
    )
