"""The daemon's learning-signal source (``companion run`` calls ``provider_for_daemon``).

:class:`DaemonLearningSource` implements the daemon's ``LearningSignalSource`` protocol
(``get(mass_kg, method) -> d_l``, see ``companion/daemon/drop.py``) on top of one
:class:`~companion.predictor.signals.LearningSignalProvider` per learning-filter method, all
sharing one predictor and the on-disk cache: the config's ``[predictor]`` section
(``weights``, default the shipped weights; ``cache_dir``, default
:func:`~companion.predictor.cache.default_cache_dir`). The DOB design is the daemon's for its
mode (``design_for_mode``) with the hover thrust in :attr:`DaemonLearningSource.hover_thrust`;
the service calls :meth:`DaemonLearningSource.bind` with the design its control law runs and
the autopilot's hover thrust it read, so the learning signal is designed for that very loop.
Torch is never imported.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from companion.predictor.cache import SignalCache
from companion.predictor.inference import Predictor

if TYPE_CHECKING:  # signals pulls in the learning-filter design (scipy, cvxpy): lazily
    from companion.predictor.signals import LearningSignalProvider, SignalDesign

__all__ = ["DaemonLearningSource", "provider_for_daemon", "signal_design_for_config"]


def signal_design_for_config(
    cfg: Any, *, hover_thrust: float, method: str | None = None
) -> SignalDesign:
    """The :class:`SignalDesign` the daemon's ControlLaw runs with for ``cfg``
    (a :class:`~companion.config.CompanionConfig`)."""
    from companion.control.design import design_for_mode
    from companion.predictor.signals import SignalDesign

    c = cfg.control
    design = design_for_mode(
        c.mode,
        hover_thrust=hover_thrust,
        design_file=c.design_file,
        dt_s=c.sample_time_s,
        motor_lag_s=c.motor_lag_s,
        q_cutoff_hz=c.thrust_q_cutoff_hz,
    )
    return SignalDesign.for_daemon(
        design,
        hover_thrust=hover_thrust,
        thrust_min=cfg.limits.thrust_min,
        thrust_max=cfg.limits.thrust_max,
        method=method or c.method,
        n_steps=round(cfg.payload.window_s / c.sample_time_s),
    )


class DaemonLearningSource:
    """``get(mass_kg, method) -> d_l`` for the daemon; thread-safe (runs in an executor).

    config: the daemon config. predictor: default ``weights_path``, else the config's
    ``predictor.weights``, else the shipped weights. cache: default the config's
    ``predictor.cache_dir``, else the XDG/systemd cache directory. hover_thrust: normalised
    0..1 (default: the config's ``vehicle.fallback_hover_thrust``); setting it rebuilds the
    designs.
    """

    def __init__(
        self,
        config: Any,
        *,
        predictor: Predictor | None = None,
        cache: SignalCache | None = None,
        hover_thrust: float | None = None,
        weights_path: Path | None = None,
    ) -> None:
        self.config = config
        pcfg = getattr(config, "predictor", None)
        weights = weights_path or getattr(pcfg, "weights", None)
        self.predictor = predictor or Predictor.load(weights)
        cache_dir = getattr(pcfg, "cache_dir", None)
        self.cache = cache if cache is not None else SignalCache(cache_dir)
        self._hover = float(hover_thrust or config.vehicle.fallback_hover_thrust)
        self._design: Any = None
        self._providers: dict[str, LearningSignalProvider] = {}
        self._lock = threading.Lock()

    def bind(self, design: Any, hover_thrust: float) -> None:
        """Use the control law's DOB design (a :class:`~companion.control.design.DobDesign`)
        and the autopilot's hover thrust (normalised) the service read; called by the service
        once both are known. Rebuilds the designs."""
        with self._lock:
            self._design, self._hover = design, float(hover_thrust)
            self._providers.clear()

    @property
    def hover_thrust(self) -> float:
        """Hover thrust the thrust-mode P̂ and C are built with (normalised)."""
        return self._hover

    @hover_thrust.setter
    def hover_thrust(self, value: float) -> None:
        with self._lock:
            if float(value) != self._hover:
                self._hover = float(value)
                self._providers.clear()

    def provider(self, method: str | None = None) -> LearningSignalProvider:
        """The provider of ``method`` (default: the config's)."""
        from companion.predictor.signals import LearningSignalProvider, SignalDesign

        meth = method or self.config.control.method
        with self._lock:
            if meth not in self._providers:
                if self._design is not None:
                    cfg = self.config
                    design = SignalDesign.for_daemon(
                        self._design,
                        hover_thrust=self._hover,
                        thrust_min=cfg.limits.thrust_min,
                        thrust_max=cfg.limits.thrust_max,
                        method=meth,
                        n_steps=round(cfg.payload.window_s / self._design.dt_s),
                    )
                else:
                    design = signal_design_for_config(
                        self.config, hover_thrust=self._hover, method=meth
                    )
                self._providers[meth] = LearningSignalProvider(design, self.predictor, self.cache)
            return self._providers[meth]

    def warm_up(self, methods: tuple[str, ...] = ()) -> None:
        """Build the providers of ``methods`` (default: the config's) now: the first one
        imports the learning-filter design (scipy, cvxpy) and hashes the design, about a second
        of CPU that holds the GIL in bursts. The service calls this at start, on the ground, so
        that a ``drop`` in flight is a cache read and never stalls the control loop."""
        for meth in methods or (self.config.control.method,):
            self.provider(meth)

    def get(self, mass_kg: float, method: str | None = None) -> npt.NDArray[np.float64]:
        """d_l (DOB-channel units, one value per sample from the release) for ``mass_kg``;
        raises :class:`~companion.errors.OutOfRangeError` outside the trained mass range."""
        prov = self.provider(method)
        with self._lock:
            return prov.get(mass_kg).d_l


def provider_for_daemon(config: Any) -> DaemonLearningSource:
    """Factory ``companion.cli.run.learning_source`` calls: weights and cache from the
    config's ``[predictor]`` section."""
    return DaemonLearningSource(config)
