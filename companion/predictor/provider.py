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

from companion.errors import DesignError
from companion.predictor.cache import SignalCache
from companion.predictor.inference import MassPredictor
from companion.predictor.refine import (
    Refinement,
    RefinementPolicy,
    RefinementStore,
    initial_offset_response,
    measured_error,
    neighbour_correction,
    refine_after_drop,
)

if TYPE_CHECKING:  # signals pulls in the learning-filter design (scipy, cvxpy): lazily
    from companion.predictor.signals import LearningSignalProvider, SignalDesign

__all__ = ["DaemonLearningSource", "provider_for_daemon", "signal_design_for_config"]

FloatArray = npt.NDArray[np.float64]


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
    ``predictor.weights`` (LSTM weights or a release model), else the shipped weights. cache:
    default the config's ``predictor.cache_dir``, else the XDG/systemd cache directory.
    hover_thrust: normalised 0..1 (default: the config's ``vehicle.fallback_hover_thrust``);
    setting it rebuilds the designs. With ``predictor.manifest`` (``companion learn``), the
    binding of predictor, signals and the running design is checked (:meth:`refusal`).
    """

    def __init__(
        self,
        config: Any,
        *,
        predictor: MassPredictor | None = None,
        cache: SignalCache | None = None,
        hover_thrust: float | None = None,
        weights_path: Path | None = None,
    ) -> None:
        from companion.predictor.release_model import load_predictor

        self.config = config
        pcfg = getattr(config, "predictor", None)
        weights = weights_path or getattr(pcfg, "weights", None)
        self.predictor: MassPredictor = predictor or load_predictor(weights)
        self.manifest: dict[str, Any] | None = None
        self._manifest_error: str | None = None
        manifest_path = getattr(pcfg, "manifest", None)
        if manifest_path is not None:
            from companion.predictor.manifest import load_manifest

            try:
                self.manifest = load_manifest(manifest_path)
            except ValueError as exc:
                self._manifest_error = f"learn manifest unusable: {exc}"
        cache_dir = getattr(pcfg, "cache_dir", None)
        resolution = 0.001
        if self.manifest is not None:
            resolution = float(self.manifest["signals"].get("resolution_kg", resolution))
        self.cache = (
            cache if cache is not None else SignalCache(cache_dir, mass_resolution_kg=resolution)
        )
        self._hover = float(hover_thrust or config.vehicle.fallback_hover_thrust)
        self._design: Any = None
        self._providers: dict[str, LearningSignalProvider] = {}
        self._mismatch: str | None = None
        #: What each mass last flew with: (base d_l, correction) — the refinement's start.
        self._served: dict[tuple[str, float], tuple[FloatArray, FloatArray]] = {}
        self._lock = threading.Lock()

    def bind(self, design: Any, hover_thrust: float) -> None:
        """Use the control law's DOB design (a :class:`~companion.control.design.DobDesign`)
        and the autopilot's hover thrust (normalised) the service read; called by the service
        once both are known. Rebuilds the designs and checks the binding (mode, design,
        weights; the signals' key is checked when the provider is built)."""
        from companion.predictor.manifest import binding_mismatch

        with self._lock:
            self._design, self._hover = design, float(hover_thrust)
            self._providers.clear()
            self._mismatch = self._manifest_error or binding_mismatch(
                self.manifest,
                design=design,
                predictor_mode=self.predictor.mode,
                predictor_hash=self.predictor.weights_hash,
            )

    def refusal(self) -> str | None:
        """Why a hybrid drop must be refused (``unsupported``), or ``None``: the predictor,
        the signals and the design do not belong together (see
        :func:`~companion.predictor.manifest.binding_mismatch`)."""
        return self._mismatch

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
                prov = LearningSignalProvider(design, self.predictor, self.cache)
                if self._mismatch is None and self._design is not None:
                    from companion.predictor.manifest import binding_mismatch

                    self._mismatch = binding_mismatch(
                        self.manifest,
                        design=self._design,
                        predictor_mode=self.predictor.mode,
                        predictor_hash=self.predictor.weights_hash,
                        signal_key=prov.key,
                        method=meth,
                    )
                self._providers[meth] = prov
            return self._providers[meth]

    def warm_up(self, methods: tuple[str, ...] = ()) -> None:
        """Build the providers of ``methods`` (default: the config's) now: the first one
        imports the learning-filter design (scipy, cvxpy) and hashes the design, about a second
        of CPU that holds the GIL in bursts. The service calls this at start, on the ground, so
        that a ``drop`` in flight is a cache read and never stalls the control loop. With
        refinement on, the learning filter itself is designed here too."""
        for meth in methods or (self.config.control.method,):
            prov = self.provider(meth)
            if self._refine_on():
                _ = prov.design.learning

    # ---------------------------------------------------------------- refinement
    def _refine_on(self) -> bool:
        return bool(getattr(getattr(self.config, "predictor", None), "refine_after_drop", False))

    def _policy(self) -> RefinementPolicy:
        pcfg, lim = self.config.predictor, self.config.limits
        mode = self._design.mode if self._design is not None else self.config.control.mode
        max_abs = lim.thrust_dob_max_abs if mode == "thrust" else lim.position_dob_max_abs_m
        return RefinementPolicy(
            gamma=pcfg.refine_gain,
            max_step=pcfg.refine_max_step * max_abs,
            max_abs=max_abs,
            revert_ratio=pcfg.refine_revert_ratio,
            noise_m=pcfg.refine_noise_m,
            neighbour_kg=pcfg.refine_neighbour_kg,
            lowpass_hz=pcfg.refine_lowpass_hz,
            dt_s=self._design.dt_s
            if self._design is not None
            else self.config.control.sample_time_s,
        )

    def _store(self, prov: LearningSignalProvider) -> RefinementStore:
        return RefinementStore(
            self.cache.directory,
            namespace=prov.namespace,
            key=prov.key,
            mass_resolution_kg=self.cache.mass_resolution_kg,
        )

    def _correction(self, prov: LearningSignalProvider, mass_kg: float, n: int) -> FloatArray:
        store = self._store(prov)
        own = store.load(mass_kg)
        if own is not None and own.delta.size == n:
            return own.delta
        corr, _ = neighbour_correction(
            store.quantise(mass_kg), store.all(), self.config.predictor.refine_neighbour_kg, n
        )
        return corr

    def get(self, mass_kg: float, method: str | None = None) -> npt.NDArray[np.float64]:
        """d_l (DOB-channel units, one value per sample from the release) for ``mass_kg``:
        the cached signal plus, with refinement on, that mass's refinement (or its refined
        neighbours'). Raises :class:`~companion.errors.OutOfRangeError` outside the
        predictor's mass range and :class:`~companion.errors.DesignError` when the binding
        does not hold."""
        prov = self.provider(method)
        with self._lock:
            if self._mismatch is not None:
                raise DesignError(self._mismatch)
            base = prov.get(mass_kg).d_l
            if not self._refine_on():
                return base
            corr = self._correction(prov, mass_kg, base.size)
            self._served[(prov.design.method, prov.cache_mass(mass_kg))] = (base, corr)
            out: FloatArray = base + corr
            return out

    def after_drop(
        self,
        mass_kg: float,
        method: str | None,
        *,
        t_s: FloatArray,
        z_m: FloatArray,
        z_ref_m: FloatArray,
        t_release_s: float,
        l2_m: float,
    ) -> dict[str, Any] | None:
        """After a completed hybrid drop (in a worker thread): refine that mass's signal from
        the logged tracking error (:func:`~companion.predictor.refine.refine_after_drop`).
        ``l2_m`` is the drop's reported l2; the refinement's own test uses the l2 of the error
        without the release offset. Returns the entry's summary, or ``None`` when refinement is
        off or the drop's signal was not served by this source."""
        if not self._refine_on():
            return None
        prov = self.provider(method)
        with self._lock:
            m = prov.cache_mass(mass_kg)
            served = self._served.pop((prov.design.method, m), None)
            if served is None:
                return None
            base, corr = served
            design = prov.design
            e = measured_error(t_s, z_m, z_ref_m, t_release_s, base.size, design.dt_s)
            # the offset at the release decays under the loop; no d_l can cancel it
            # (the last sample before the release and the release sample)
            t_arr = np.asarray(t_s)
            pre = (t_arr <= t_release_s + 0.5 * design.dt_s) & (
                t_arr >= t_release_s - 1.5 * design.dt_s
            )
            e0 = float(np.mean((np.asarray(z_ref_m) - np.asarray(z_m))[pre])) if pre.any() else 0.0
            if e0 != 0.0:
                e = e - e0 * initial_offset_response(
                    design.p_hat, design.c, design.m, design.q, base.size
                )
            store = self._store(prov)
            ref = store.load(m) or Refinement(
                mass_kg=m, key=prov.key, delta=corr.copy(), prev_delta=corr.copy()
            )
            # judged by the error the signal is responsible for (without the release offset)
            ref = refine_after_drop(
                ref,
                base_d_l=base,
                e_m=e,
                l2_m=float(np.linalg.norm(e)),
                learning_signal=design.learning.learning_signal,
                policy=self._policy(),
            )
            store.save(ref)
            return ref.summary()

    def refinements(self, method: str | None = None) -> list[dict[str, Any]]:
        """Per refined mass: version, count, reverts, last l2 (for ``status``); only the
        providers already built are read (never designs anything)."""
        meth = method or self.config.control.method
        prov = self._providers.get(meth)
        if prov is None:
            return []
        return [r.summary() for r in self._store(prov).all()]


def provider_for_daemon(config: Any) -> DaemonLearningSource:
    """Factory ``companion.cli.run.learning_source`` calls: weights and cache from the
    config's ``[predictor]`` section."""
    return DaemonLearningSource(config)
