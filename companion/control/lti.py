"""Discrete-time LTI blocks with a fast streaming path.

Two representations share one interface (:class:`DiscreteLTI`):

- :class:`DiscreteTF` — SISO transfer function in powers of ``z`` (numerator and denominator
  padded to the same length, ``den[0] == 1``). Streaming uses a direct-form-II-transposed
  recursion on plain Python float lists; its state is exactly ``scipy.signal.lfilter``'s ``zi``.
- :class:`DiscreteSS` — state space ``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k) + D u(k)``,
  any shape for batch work and composition; streaming ``step`` is SISO on Python floats.

Streaming (the 100 Hz hot path): ``step(u) -> y`` advances one sample. Strictly proper blocks
also offer ``output()`` (this sample's output from the state alone) and ``update(u)`` (advance),
which the DOB's Q needs because its input depends on its own output (ARCHITECTURE.md).

Batch and analysis work goes through numpy/scipy/python-control: ``simulate`` (scipy
``lfilter``/``dlsim``, from zero state or a given state; it does not touch the streaming state),
``series``/``parallel``/``feedback``, ``freqresp``, ``hinf_norm`` (dense grid on [0, π/dt] plus
bounded scalar refinement around the best grid points — python-control's ``linfnorm`` needs
slycot, which is not a dependency), ``poles``, ``zeros``, ``dcgain``, ``is_stable``,
``minreal``, ``to_ss``, ``to_tf``, ``to_control``.

>>> p = DiscreteTF.from_z_inverse([0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215], 0.01)
>>> [round(p.step(1.0), 4) for _ in range(3)]
[0.0, 0.4958, 0.7112]
>>> round(p.dcgain(), 4)
0.9704
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["DiscreteLTI", "DiscreteSS", "DiscreteTF", "as_ss", "as_tf", "check_ss_shapes"]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]
ArrayLike = npt.ArrayLike


def check_ss_shapes(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return ``A, B, C, D`` as 2-D float arrays; raise ``ValueError`` naming a bad matrix.

    >>> check_ss_shapes([[0.5]], [[1.0]], [[1.0, 2.0]], [[0.0]])
    Traceback (most recent call last):
    ...
    ValueError: C has shape (1, 2); expected (p, n) = (p, 1)
    """
    mats = {}
    for name, value in (("A", A), ("B", B), ("C", C), ("D", D)):
        arr = np.asarray(value, dtype=float)
        if arr.ndim > 2:
            raise ValueError(f"{name} must be at most 2-D, got shape {arr.shape}")
        mats[name] = arr.reshape(1, -1) if arr.ndim == 1 else np.atleast_2d(arr)
    a, b, c, d = mats["A"], mats["B"], mats["C"], mats["D"]
    if a.size == 0:
        a = np.zeros((0, 0))
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"A has shape {a.shape}; expected square (n, n)")
    m, p = d.shape[1], d.shape[0]
    if b.size == 0:
        b = np.zeros((n, m))
    if c.size == 0:
        c = np.zeros((p, n))
    if b.shape[0] != n:
        raise ValueError(f"B has shape {b.shape}; expected (n, m) = ({n}, m)")
    if c.shape[1] != n:
        raise ValueError(f"C has shape {c.shape}; expected (p, n) = (p, {n})")
    if d.shape != (c.shape[0], b.shape[1]):
        raise ValueError(f"D has shape {d.shape}; expected (p, m) = {(c.shape[0], b.shape[1])}")
    return a, b, c, d


def _check_dt(dt_s: float) -> float:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a positive finite number of seconds, got {dt_s!r}")
    return float(dt_s)


def _same_dt(a: DiscreteLTI, b: DiscreteLTI) -> float:
    if not math.isclose(a.dt_s, b.dt_s, rel_tol=1e-12):
        raise ValueError(f"sample times differ: {a.dt_s} s vs {b.dt_s} s")
    return a.dt_s


class DiscreteLTI(abc.ABC):
    """Common interface of :class:`DiscreteTF` and :class:`DiscreteSS` (sample time ``dt_s``, s)."""

    dt_s: float

    # --- streaming -----------------------------------------------------------------------
    @abc.abstractmethod
    def step(self, u: float) -> float:
        """Advance one sample with input ``u``; return this sample's output (SISO)."""

    @abc.abstractmethod
    def output(self) -> float:
        """This sample's output before the input is known (strictly proper blocks only)."""

    @abc.abstractmethod
    def update(self, u: float) -> None:
        """Advance the state with input ``u`` after :meth:`output` (strictly proper only)."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Set the streaming state to zero."""

    @abc.abstractmethod
    def reset_steady_state(self, u0: float) -> None:
        """Set the state to the equilibrium for constant input ``u0`` (finite DC gain only)."""

    # --- conversions ---------------------------------------------------------------------
    @abc.abstractmethod
    def to_ss(self) -> DiscreteSS:
        """State-space form (controllable canonical form for a transfer function)."""

    @abc.abstractmethod
    def to_tf(self) -> DiscreteTF:
        """Transfer-function form (SISO only)."""

    @abc.abstractmethod
    def simulate(self, u: ArrayLike, x0: ArrayLike | None = None) -> FloatArray:
        """Batch response to samples ``u`` from state ``x0`` (zero by default)."""

    @abc.abstractmethod
    def poles(self) -> ComplexArray:
        """Poles (eigenvalues of A / roots of the denominator)."""

    @abc.abstractmethod
    def to_control(self) -> Any:
        """The equivalent python-control system (``control.ss`` or ``control.tf``)."""

    @property
    def is_siso(self) -> bool:
        """True when the block has one input and one output."""
        s = self.to_ss()
        return bool(s.B.shape[1] == 1 and s.C.shape[0] == 1)

    @property
    def strictly_proper(self) -> bool:
        """True when the feedthrough D is zero."""
        return not bool(np.any(self.to_ss().D))

    def zeros(self) -> ComplexArray:
        """Transmission zeros in the z-plane (SISO)."""
        return self.to_tf().zeros()

    def dcgain(self) -> float:
        """Gain at z = 1 (``inf`` with a pole at 1), SISO."""
        return self.to_tf().dcgain()

    def is_stable(self) -> bool:
        """True when every pole lies strictly inside the unit circle."""
        p = self.poles()
        return bool(p.size == 0 or np.max(np.abs(p)) < 1.0)

    def freqresp(self, omega_rad_s: ArrayLike) -> ComplexArray:
        """Frequency response at ``omega_rad_s`` (rad/s, in [0, π/dt_s]).

        Shape ``(len(omega),)`` for SISO, ``(len(omega), p, m)`` otherwise.
        """
        w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
        zs = np.exp(1j * w * self.dt_s)
        s = self.to_ss()
        n = s.A.shape[0]
        out = np.empty((w.size, s.C.shape[0], s.B.shape[1]), dtype=complex)
        eye = np.eye(n)
        for i, z in enumerate(zs):
            out[i] = s.D + (s.C @ np.linalg.solve(z * eye - s.A, s.B) if n else 0.0)
        if self.is_siso:
            return out[:, 0, 0]
        return out

    def _sigma_max(self, w: FloatArray) -> FloatArray:
        h = self.freqresp(w)
        if h.ndim == 1:
            return np.asarray(np.abs(h), dtype=float)
        return np.asarray([np.linalg.norm(hk, 2) for hk in h], dtype=float)

    def hinf_norm(self, n_grid: int = 4000) -> float:
        """Peak gain over the unit circle (``inf`` if unstable).

        Method: σ_max on a grid of ``n_grid`` linear plus ``n_grid`` log-spaced frequencies in
        [0, π/dt_s], then a bounded scalar maximisation between the neighbours of each of the
        five best grid points (relative accuracy ~1e-10 for smooth peaks).
        """
        import scipy.optimize  # lazy: the daemon's flying path never needs scipy
        if not self.is_stable():
            return math.inf
        nyq = math.pi / self.dt_s
        grid = np.unique(
            np.concatenate([np.linspace(0.0, nyq, n_grid), np.geomspace(nyq * 1e-6, nyq, n_grid)])
        )
        mag = self._sigma_max(grid)
        best = float(np.max(mag))
        for idx in np.argsort(mag)[-5:]:
            lo, hi = grid[max(idx - 1, 0)], grid[min(idx + 1, grid.size - 1)]
            if hi <= lo:
                continue
            res = scipy.optimize.minimize_scalar(
                lambda x: -float(self._sigma_max(np.array([x]))[0]),
                bounds=(lo, hi),
                method="bounded",
                options={"xatol": 1e-12 * nyq},
            )
            best = max(best, -float(res.fun))
        return best

    # --- composition ---------------------------------------------------------------------
    def series(self, other: DiscreteLTI) -> DiscreteLTI:
        """``self`` then ``other`` (the product ``other·self``); TF if both are TFs."""
        dt = _same_dt(self, other)
        if isinstance(self, DiscreteTF) and isinstance(other, DiscreteTF):
            return DiscreteTF(np.polymul(self.num, other.num), np.polymul(self.den, other.den), dt)
        a, b = self.to_ss(), other.to_ss()
        n1, n2 = a.A.shape[0], b.A.shape[0]
        A = np.block([[a.A, np.zeros((n1, n2))], [b.B @ a.C, b.A]])
        B = np.vstack([a.B, b.B @ a.D])
        C = np.hstack([b.D @ a.C, b.C])
        return DiscreteSS(A, B, C, b.D @ a.D, dt)

    def parallel(self, other: DiscreteLTI) -> DiscreteLTI:
        """Sum ``self + other`` of two blocks with the same input; TF if both are TFs."""
        import scipy.linalg  # lazy: the daemon's flying path never needs scipy
        dt = _same_dt(self, other)
        if isinstance(self, DiscreteTF) and isinstance(other, DiscreteTF):
            num = np.polyadd(np.polymul(self.num, other.den), np.polymul(other.num, self.den))
            return DiscreteTF(num, np.polymul(self.den, other.den), dt)
        a, b = self.to_ss(), other.to_ss()
        A = scipy.linalg.block_diag(a.A, b.A)
        return DiscreteSS(A, np.vstack([a.B, b.B]), np.hstack([a.C, b.C]), a.D + b.D, dt)

    def feedback(self, other: DiscreteLTI | float = 1.0, sign: int = -1) -> DiscreteLTI:
        """Close the loop ``y = self{u + sign·other{y}}`` (``sign=-1``: negative feedback)."""
        import scipy.linalg  # lazy: the daemon's flying path never needs scipy
        if isinstance(other, DiscreteLTI):
            h = other
        else:
            h = DiscreteTF([float(other)], [1.0], self.dt_s)
        dt = _same_dt(self, h)
        if isinstance(self, DiscreteTF) and isinstance(h, DiscreteTF):
            num = np.polymul(self.num, h.den)
            den = np.polysub(np.polymul(self.den, h.den), sign * np.polymul(self.num, h.num))
            return DiscreteTF(num, den, dt)
        g, k = self.to_ss(), h.to_ss()
        ng = g.A.shape[0]
        E = np.linalg.inv(np.eye(g.D.shape[0]) - sign * g.D @ k.D)
        Cy = E @ np.hstack([g.C, sign * g.D @ k.C])
        Dy = E @ g.D
        Ce = np.hstack([np.zeros((k.C.shape[0], ng)), sign * k.C]) + sign * k.D @ Cy
        De = np.eye(g.B.shape[1]) + sign * k.D @ Dy
        A = scipy.linalg.block_diag(g.A, k.A) + np.vstack([g.B @ Ce, k.B @ Cy])
        B = np.vstack([g.B @ De, k.B @ Dy])
        return DiscreteSS(A, B, Cy, Dy, dt)

    def minreal(self, tol: float = 1e-7) -> DiscreteLTI:
        """Cancel pole/zero pairs closer than ``tol`` (SISO; via the transfer function)."""
        return self.to_tf().minreal(tol)


def _poly_strip(c: FloatArray) -> FloatArray:
    nz = np.flatnonzero(np.abs(c) > 0.0)
    return c[nz[0] :] if nz.size else np.zeros(1)


class DiscreteTF(DiscreteLTI):
    """SISO transfer function ``num(z)/den(z)``, coefficients in descending powers of ``z``.

    ``num`` and ``den`` are stored padded to the same length with ``den[0] == 1``; the block
    must be proper (causal). ``dt_s`` is the sample time in seconds.

    >>> q = DiscreteTF([0.4425], [1.0, -0.3679], 0.01)
    >>> q.strictly_proper, round(q.dcgain(), 4)
    (True, 0.7)
    """

    def __init__(self, num: ArrayLike, den: ArrayLike, dt_s: float) -> None:
        self.dt_s = _check_dt(dt_s)
        n = _poly_strip(np.atleast_1d(np.asarray(num, dtype=float)).ravel())
        d = _poly_strip(np.atleast_1d(np.asarray(den, dtype=float)).ravel())
        if not np.any(d):
            raise ValueError("den is identically zero")
        if np.any(n) and n.size > d.size:
            raise ValueError(
                f"improper transfer function (numerator degree {n.size - 1} > denominator "
                f"degree {d.size - 1}): non-causal, needs a {n.size - d.size}-step preview"
            )
        n = np.concatenate([np.zeros(d.size - n.size), n]) if n.size < d.size else n
        self.num: FloatArray = n / d[0]
        self.den: FloatArray = d / d[0]
        self._n = d.size - 1
        self._b = [float(x) for x in self.num]
        self._a = [float(x) for x in self.den]
        self._b0 = self._b[0]
        self._z = [0.0] * self._n

    @classmethod
    def from_z_inverse(cls, num: Sequence[float], den: Sequence[float], dt_s: float) -> DiscreteTF:
        """Build from coefficient lists in powers of z⁻¹ (index i ↔ z⁻ⁱ), as ``eq34.json``.

        >>> q = DiscreteTF.from_z_inverse([0.0, 0.4425], [1.0, -0.3679], 0.01)
        >>> q.num.tolist(), q.den.tolist()
        ([0.0, 0.4425], [1.0, -0.3679])
        """
        length = max(len(num), len(den))
        b = list(num) + [0.0] * (length - len(num))
        a = list(den) + [0.0] * (length - len(den))
        return cls(b, a, dt_s)

    def __repr__(self) -> str:
        return f"DiscreteTF(num={self.num.tolist()}, den={self.den.tolist()}, dt_s={self.dt_s})"

    # --- streaming (direct form II transposed on Python floats) ---------------------------
    def step(self, u: float) -> float:
        """Advance one sample; return ``y(k) = b0·u(k) + z0(k)``."""
        z = self._z
        n = self._n
        if n == 0:
            return self._b0 * u
        b = self._b
        a = self._a
        y = b[0] * u + z[0]
        for i in range(1, n):
            z[i - 1] = z[i] + b[i] * u - a[i] * y
        z[n - 1] = b[n] * u - a[n] * y
        return y

    def output(self) -> float:
        """Output at this sample from the state alone (requires ``num[0] == 0``)."""
        if self._b0 != 0.0:
            raise ValueError("output() needs a strictly proper block (num[0] == 0)")
        return self._z[0] if self._n else 0.0

    def update(self, u: float) -> None:
        """Advance the state with input ``u`` (strictly proper: output was ``output()``)."""
        self.step(u)

    def reset(self) -> None:
        """Zero the state."""
        self._z[:] = [0.0] * self._n

    def reset_steady_state(self, u0: float) -> None:
        """Equilibrium state for constant input ``u0``; ``ValueError`` for infinite DC gain."""
        y0 = self.dcgain() * u0
        if not math.isfinite(y0):
            raise ValueError("infinite DC gain (pole at z = 1): no equilibrium for constant input")
        n = self._n
        acc = 0.0
        for i in range(n, 0, -1):
            acc += self._b[i] * u0 - self._a[i] * y0
            self._z[i - 1] = acc

    @property
    def state(self) -> FloatArray:
        """Copy of the DF-II-transposed state (equals ``scipy.signal.lfilter``'s ``zi``)."""
        return np.asarray(self._z, dtype=float)

    # --- batch / analysis ----------------------------------------------------------------
    def simulate(self, u: ArrayLike, x0: ArrayLike | None = None) -> FloatArray:
        """``scipy.signal.lfilter`` response to ``u``; ``x0`` is a DF-II-transposed state."""
        import scipy.signal  # lazy: the daemon's flying path never needs scipy
        uu = np.asarray(u, dtype=float).ravel()
        if self._n == 0:
            return self._b0 * uu
        zi = np.zeros(self._n) if x0 is None else np.asarray(x0, dtype=float).ravel()
        y, _ = scipy.signal.lfilter(self.num, self.den, uu, zi=zi)
        return np.asarray(y, dtype=float)

    def to_ss(self) -> DiscreteSS:
        """Controllable canonical form (``scipy.signal.tf2ss``)."""
        import scipy.signal  # lazy: the daemon's flying path never needs scipy
        if self._n == 0:
            return DiscreteSS(
                np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[self._b0]], self.dt_s
            )
        A, B, C, D = scipy.signal.tf2ss(_poly_strip(self.num), self.den)
        return DiscreteSS(A, B, C, D, self.dt_s)

    def to_tf(self) -> DiscreteTF:
        """A copy with zero state."""
        return DiscreteTF(self.num, self.den, self.dt_s)

    def to_control(self) -> Any:
        """``control.tf(num, den, dt_s)``."""
        import control

        return control.tf(self.num, self.den, self.dt_s)

    def poles(self) -> ComplexArray:
        """Roots of the denominator."""
        return np.asarray(np.roots(self.den), dtype=complex)

    def zeros(self) -> ComplexArray:
        """Roots of the numerator (leading zeros stripped)."""
        return np.asarray(np.roots(_poly_strip(self.num)), dtype=complex)

    def dcgain(self) -> float:
        """``num(1)/den(1)``; ``inf`` (signed) with a pole at 1, ``nan`` if 0/0."""
        n, d = float(np.sum(self.num)), float(np.sum(self.den))
        if d == 0.0:
            return math.nan if n == 0.0 else math.copysign(math.inf, n)
        return n / d

    @property
    def is_siso(self) -> bool:
        """Always True."""
        return True

    @property
    def strictly_proper(self) -> bool:
        """True when ``num[0] == 0``."""
        return self._b0 == 0.0

    @property
    def relative_degree(self) -> int:
        """Denominator degree minus numerator degree (∞ → order+1 for a zero block)."""
        nz = np.flatnonzero(self.num)
        return self._n + 1 if nz.size == 0 else int(nz[0])

    def freqresp(self, omega_rad_s: ArrayLike) -> ComplexArray:
        """``num(e^{jωT})/den(e^{jωT})`` at ``omega_rad_s`` (rad/s)."""
        z = np.exp(1j * np.atleast_1d(np.asarray(omega_rad_s, dtype=float)) * self.dt_s)
        return np.asarray(np.polyval(self.num, z) / np.polyval(self.den, z), dtype=complex)

    def minreal(self, tol: float = 1e-7) -> DiscreteTF:
        """Cancel zero/pole pairs closer than ``tol`` (by polynomial division; gain kept)."""
        num = _poly_strip(self.num)
        zs = list(np.roots(num))
        common: list[complex] = []
        for p in np.roots(self.den):
            dist = [abs(p - z) for z in zs]
            if dist and min(dist) < tol:
                common.append(zs.pop(int(np.argmin(dist))))
        if not common:
            return self.to_tf()
        factor = np.real(np.poly(common))
        new_num = np.polydiv(num, factor)[0]
        new_den = np.polydiv(self.den, factor)[0]
        return DiscreteTF(new_num, new_den, self.dt_s)


class DiscreteSS(DiscreteLTI):
    """State space ``x(k+1) = A x + B u``, ``y = C x + D u`` with sample time ``dt_s`` (s).

    >>> g = DiscreteSS([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01)
    >>> [g.step(1.0) for _ in range(3)], g.dcgain()
    ([0.0, 1.0, 1.5], 2.0)
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike, dt_s: float) -> None:
        self.dt_s = _check_dt(dt_s)
        self.A, self.B, self.C, self.D = check_ss_shapes(A, B, C, D)
        self._n = self.A.shape[0]
        self._siso = self.B.shape[1] == 1 and self.C.shape[0] == 1
        self._Al = [[float(v) for v in row] for row in self.A]
        self._Bl = [float(v) for v in self.B[:, 0]] if self._siso else []
        self._Cl = [float(v) for v in self.C[0]] if self._siso else []
        self._D0 = float(self.D[0, 0]) if self._siso else 0.0
        self._x = [0.0] * self._n

    def __repr__(self) -> str:
        m, p = self.B.shape[1], self.C.shape[0]
        return f"DiscreteSS(n={self._n}, m={m}, p={p}, dt_s={self.dt_s})"

    def _need_siso(self) -> None:
        if not self._siso:
            raise ValueError(f"SISO operation on a {self.C.shape[0]}x{self.B.shape[1]} system")

    # --- streaming ------------------------------------------------------------------------
    def step(self, u: float) -> float:
        """Advance one sample (SISO); return ``y(k)``."""
        self._need_siso()
        x = self._x
        y = self._D0 * u
        for c, xi in zip(self._Cl, x, strict=True):
            y += c * xi
        self._x = [
            sum([a * xi for a, xi in zip(row, x, strict=True)], b * u)
            for row, b in zip(self._Al, self._Bl, strict=True)
        ]
        return y

    def output(self) -> float:
        """``C x(k)`` (strictly proper SISO only)."""
        self._need_siso()
        if self._D0 != 0.0:
            raise ValueError("output() needs a strictly proper block (D == 0)")
        return sum([c * xi for c, xi in zip(self._Cl, self._x, strict=True)], 0.0)

    def update(self, u: float) -> None:
        """Advance the state with input ``u``."""
        self.step(u)

    def reset(self) -> None:
        """Zero the state."""
        self._x = [0.0] * self._n

    def reset_steady_state(self, u0: float) -> None:
        """``x = (I − A)⁻¹ B u0``; ``ValueError`` with an eigenvalue at 1."""
        self._need_siso()
        if self._n == 0:
            return
        M = np.eye(self._n) - self.A
        if abs(np.linalg.det(M)) < 1e-14:
            raise ValueError("eigenvalue at z = 1: no equilibrium for constant input")
        self._x = [float(v) for v in np.linalg.solve(M, self.B[:, 0] * u0)]

    @property
    def state(self) -> FloatArray:
        """Copy of the state vector."""
        return np.asarray(self._x, dtype=float)

    # --- batch / analysis -----------------------------------------------------------------
    def simulate(self, u: ArrayLike, x0: ArrayLike | None = None) -> FloatArray:
        """``scipy.signal.dlsim`` response; ``u`` is ``(N,)`` (SISO) or ``(N, m)``.

        Returns ``(N,)`` for single-output systems, else ``(N, p)``.
        """
        import scipy.signal  # lazy: the daemon's flying path never needs scipy
        uu = np.asarray(u, dtype=float)
        uu = uu.reshape(-1, 1) if uu.ndim == 1 else uu
        if self._n == 0:
            y = uu @ self.D.T
        else:
            sys = scipy.signal.dlti(self.A, self.B, self.C, self.D, dt=self.dt_s)
            _, y, _ = scipy.signal.dlsim(sys, uu, x0=None if x0 is None else np.ravel(x0))
        y = np.asarray(y, dtype=float)
        return y[:, 0] if self.C.shape[0] == 1 else y

    def to_ss(self) -> DiscreteSS:
        """Itself (same object; state shared)."""
        return self

    def to_tf(self) -> DiscreteTF:
        """SISO transfer function via ``scipy.signal.ss2tf``."""
        import scipy.signal  # lazy: the daemon's flying path never needs scipy
        self._need_siso()
        if self._n == 0:
            return DiscreteTF([self._D0], [1.0], self.dt_s)
        num, den = scipy.signal.ss2tf(self.A, self.B, self.C, self.D)
        return DiscreteTF(num[0], den, self.dt_s)

    def to_control(self) -> Any:
        """``control.ss(A, B, C, D, dt_s)``."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.dt_s)

    def poles(self) -> ComplexArray:
        """Eigenvalues of A."""
        return np.asarray(np.linalg.eigvals(self.A), dtype=complex)

    @property
    def is_siso(self) -> bool:
        """True for one input and one output."""
        return bool(self._siso)


def as_tf(sys: DiscreteLTI) -> DiscreteTF:
    """Fresh :class:`DiscreteTF` copy (zero state) of a SISO block."""
    return sys.to_tf().to_tf()


def as_ss(sys: DiscreteLTI) -> DiscreteSS:
    """Fresh :class:`DiscreteSS` copy (zero state) of a block."""
    s = sys.to_ss()
    return DiscreteSS(s.A, s.B, s.C, s.D, s.dt_s)
