"""Per-mass learning signals (Algorithm 1, "payload not yet dropped" branch).

For a payload mass m:

1. ``d_p = predictor(m)`` — the LSTM's disturbance prediction (torch-free numpy inference);
2. the simulated system (eq. 19: P̂, C, M, Q from zero state, reference 0 — deviation
   variables about the hover) driven by d_p gives the tracking error ``e_p`` (computed as a
   convolution with its impulse response, which H1's simulator produces once per design);
3. the learning filter (``design_learning_filter(method, F)``, designed once per
   :class:`SignalDesign`) maps e_p to ``d_l``;
4. for the report, the actual system under Assumption 1 (P = P̂, d_a = d_p) with d_l added gives
   the predicted ``e_a`` (= T{e_p}).

:class:`LearningSignalProvider` serves signals from the
:class:`~companion.predictor.cache.SignalCache` and computes (and stores) a missing mass on
demand. The cache key is the SHA-256 of P̂, C, M, Q coefficients, the learning-filter method
and its parameters, the predictor weights hash, the sample time and the signal length.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from companion.control.augment import (
    AugmentedPlant,
    build_F,
    simulate_actual_system,
    simulate_simulated_system,
)
from companion.control.lti import DiscreteLTI, DiscreteTF
from companion.errors import DesignError
from companion.predictor.cache import CacheStatus, LearningSignal, SignalCache, design_hash
from companion.predictor.inference import MassPredictor

if TYPE_CHECKING:  # the design (scipy, cvxpy: ~90 MB) is imported on a cache miss only
    from companion.control.learning import LearningDesign

__all__ = [
    "LearningSignalProvider",
    "SignalDesign",
    "compute_learning_signal",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


def _coeffs(sys: DiscreteLTI | None) -> dict[str, Any] | None:
    if sys is None:
        return None
    tf = sys.to_tf()
    return {
        "num": np.asarray(tf.num, dtype=np.float64),
        "den": np.asarray(tf.den, dtype=np.float64),
    }


@dataclass
class SignalDesign:
    """Everything besides the predictor that determines a learning signal.

    p_hat, m, q: nominal plant, model inverse and Q filter (DOB-channel units → m etc.).
    c: baseline controller e → u (``None``: position mode, C absorbed in P̂). dt_s: sample
    time, s. method: ``paper``, ``weighted`` or ``lifted``. params: keyword arguments of
    ``design_learning_filter`` (rho, weight_hz, smooth, ...). n_steps: signal length (770).
    """

    p_hat: DiscreteLTI
    m: DiscreteLTI
    q: DiscreteLTI
    c: DiscreteLTI | None
    dt_s: float = 0.01
    mode: str = "thrust"
    method: str = "lifted"
    params: dict[str, Any] = field(default_factory=dict)
    n_steps: int = 770
    _F: AugmentedPlant | None = field(default=None, repr=False)
    _learning: LearningDesign | None = field(default=None, repr=False)
    _impulses: tuple[FloatArray, FloatArray] | None = field(default=None, repr=False)

    @classmethod
    def for_daemon(
        cls,
        design: Any,
        *,
        hover_thrust: float,
        thrust_min: float = 0.12,
        thrust_max: float = 0.9,
        method: str = "lifted",
        params: dict[str, Any] | None = None,
        n_steps: int = 770,
    ) -> SignalDesign:
        """From a daemon :class:`~companion.control.design.DobDesign`; C is the daemon's
        PX4-style altitude controller in its exact LTI form (thrust mode) or none (position)."""
        dt = float(design.dt_s)

        def tf(c: Any) -> DiscreteTF:
            return DiscreteTF.from_z_inverse(list(c.num), list(c.den), dt)

        c: DiscreteLTI | None = None
        if design.mode == "thrust":
            from companion.control.baseline import AltitudeController, AltitudeGains

            gains = AltitudeGains(
                MPC_THR_HOVER=hover_thrust, MPC_THR_MIN=thrust_min, MPC_THR_MAX=thrust_max
            )
            c = AltitudeController(gains, dt_s=dt).lti()
        return cls(
            p_hat=tf(design.p_hat),
            m=tf(design.m),
            q=tf(design.q),
            c=c,
            dt_s=dt,
            mode=str(design.mode),
            method=method,
            params=dict(params or {}),
            n_steps=n_steps,
        )

    @property
    def F(self) -> AugmentedPlant:
        """The augmented plant of eqs. (25)–(26)."""
        if self._F is None:
            self._F = build_F(self.p_hat, self.m, self.q, self.c)
        return self._F

    @property
    def learning(self) -> LearningDesign:
        """The learning filter, designed on first use (LMI or lifted solve)."""
        if self._learning is None:
            from companion.control.learning import design_learning_filter

            t0 = time.perf_counter()
            kwargs = dict(self.params)
            if self.method == "lifted":
                kwargs.setdefault("horizon", self.n_steps)
                kwargs.setdefault("norms", False)
            try:
                self._learning = design_learning_filter(
                    self.method,  # type: ignore[arg-type]  # str; unknown names raise there
                    self.F,
                    dt_s=self.dt_s,
                    **kwargs,
                )
            except DesignError:
                raise
            except Exception as exc:
                raise DesignError(f"learning filter {self.method!r} failed: {exc}") from exc
            _LOG.info(
                "learning filter %s designed in %.2f s", self.method, time.perf_counter() - t0
            )
        return self._learning

    @property
    def impulse_responses(self) -> tuple[FloatArray, FloatArray]:
        """(h_ep, h_ea): impulse responses over ``n_steps`` of d_p → e_p (simulated system,
        eq. 19) and d_l → e_a (G, actual system with P = P̂), from H1's simulators once.

        Both systems are LTI from zero state with reference 0, so ``e_p = h_ep * d_p`` and,
        under Assumption 1, ``e_a = e_p + h_ea * d_l`` (convolutions, truncated to n_steps).
        """
        if self._impulses is None:
            n = self.n_steps
            imp = np.zeros(n)
            imp[0] = 1.0
            h_ep = simulate_simulated_system(self.p_hat, self.c, self.m, self.q, imp)["e_p"]
            act = simulate_actual_system(self.p_hat, self.c, self.m, self.q, np.zeros(n), imp)
            self._impulses = (
                np.asarray(h_ep, dtype=np.float64),
                np.asarray(act["e_a"], dtype=np.float64),
            )
        return self._impulses

    def e_p(self, d_p: FloatArray) -> FloatArray:
        """Simulated tracking error (m) for the disturbance d_p (DOB-channel units)."""
        h_ep, _ = self.impulse_responses
        out: FloatArray = np.convolve(h_ep, d_p)[: d_p.size]
        return out

    def e_a(self, e_p: FloatArray, d_l: FloatArray) -> FloatArray:
        """Predicted actual tracking error (m) with the learning signal d_l added."""
        _, h_ea = self.impulse_responses
        out: FloatArray = e_p + np.convolve(h_ea, d_l)[: d_l.size]
        return out

    def hash_parts(self) -> dict[str, Any]:
        """What the cache key covers (all but the predictor)."""
        return {
            "P_hat": _coeffs(self.p_hat),
            "C": _coeffs(self.c),
            "M": _coeffs(self.m),
            "Q": _coeffs(self.q),
            "method": self.method,
            "params": {k: v for k, v in sorted(self.params.items()) if k != "norms"},
            "dt_s": self.dt_s,
            "n_steps": self.n_steps,
            "mode": self.mode,
            "format": 1,
        }


def compute_learning_signal(
    design: SignalDesign, predictor: MassPredictor, mass_kg: float, *, key: str = ""
) -> LearningSignal:
    """Steps 1–4 of the module docstring for one mass (refuses masses out of range)."""
    d_p = predictor.predict(mass_kg)
    n = design.n_steps
    if d_p.size != n:
        d_p = np.interp(np.arange(n), np.arange(d_p.size), d_p)
    e_p = design.e_p(d_p)
    d_l = np.asarray(design.learning.learning_signal(e_p), dtype=np.float64)
    return LearningSignal(
        mass_kg=mass_kg,
        d_l=d_l,
        e_p=e_p,
        e_a_pred=design.e_a(e_p, d_l),
        d_p=d_p,
        key=key,
        dt_s=design.dt_s,
    )


class LearningSignalProvider:
    """Cached learning signals for one design, predictor and method.

    design: the control design (its ``method`` is replaced by ``method`` if given).
    predictor: torch-free predictor. cache: where signals persist (``None``: memory only).
    """

    def __init__(
        self,
        design: SignalDesign,
        predictor: MassPredictor,
        cache: SignalCache | None = None,
        method: str | None = None,
    ) -> None:
        if method is not None and method != design.method:
            design = SignalDesign(
                p_hat=design.p_hat,
                m=design.m,
                q=design.q,
                c=design.c,
                dt_s=design.dt_s,
                mode=design.mode,
                method=method,
                params=design.params,
                n_steps=design.n_steps,
            )
        self.design = design
        self.predictor = predictor
        self.cache = cache
        self.key = design_hash({**design.hash_parts(), "predictor_sha256": predictor.weights_hash})
        self.namespace = f"{design.mode}-{design.method}"
        self.last_status: CacheStatus | None = None
        self._memory: dict[float, LearningSignal] = {}

    def cache_mass(self, mass_kg: float) -> float:
        """The grid mass a request for ``mass_kg`` is served at, kg."""
        return self.cache.quantise(mass_kg) if self.cache is not None else float(mass_kg)

    def get(self, mass_kg: float) -> LearningSignal:
        """The signal for ``mass_kg`` (quantised to the cache resolution): cache hit, or
        computed now and stored. Out-of-range masses raise OutOfRangeError."""
        self.predictor.check_mass(mass_kg)
        m = self.cache_mass(mass_kg)
        if m in self._memory:
            self.last_status = CacheStatus.HIT
            return self._memory[m]
        if self.cache is not None:
            status, sig = self.cache.lookup(m, self.key, namespace=self.namespace)
            self.last_status = status
            if sig is not None:
                self._memory[m] = sig
                return sig
        else:
            self.last_status = CacheStatus.MISS
        lo, hi = self.predictor.mass_range_kg
        sig = compute_learning_signal(
            self.design, self.predictor, min(max(m, lo), hi), key=self.key
        )
        sig = LearningSignal(
            mass_kg=m,
            d_l=sig.d_l,
            e_p=sig.e_p,
            e_a_pred=sig.e_a_pred,
            d_p=sig.d_p,
            key=self.key,
            dt_s=sig.dt_s,
        )
        if self.cache is not None:
            self.cache.put(sig, namespace=self.namespace)
        self._memory[m] = sig
        return sig
