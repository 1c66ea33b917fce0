"""``companion run [--config FILE]``: the daemon until SIGTERM/SIGINT.

On SIGTERM control goes back to the autopilot (offboard stop → hold), the flight log is
finished and the process exits, within 2 s. Under systemd (``Type=notify``) it sends
``READY=1`` once the control loop runs and ``STOPPING=1`` when SIGTERM arrives; the watchdog
is fed by the control loop (``companion.daemon.watchdog``).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.daemon.config import CompanionConfig, load_config
from companion.daemon.drop import LearningSignalSource
from companion.errors import CompanionError

__all__ = ["PredictorLearningSource", "add_arguments", "learning_source", "main_async", "run"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="TOML config (default: SITL)")


class PredictorLearningSource:
    """The hybrid DOB's learning signals from the predictor (torch-free numpy inference) and
    ``companion.predictor.signals.LearningSignalProvider`` with its on-disk cache, one
    provider per learning-filter method. :meth:`bind` is called by the service once the DOB
    design is known (it depends on the autopilot's hover thrust)."""

    def __init__(self, cfg: CompanionConfig, predictor: Any) -> None:
        self._cfg = cfg
        self._predictor = predictor
        self._design: Any = None
        self._hover = 0.5
        self._providers: dict[str, Any] = {}

    def bind(self, design: Any, hover_thrust: float) -> None:
        self._design, self._hover, self._providers = design, hover_thrust, {}

    def get(self, mass_kg: float, method: str) -> NDArray[np.float64]:
        from companion.predictor.cache import SignalCache
        from companion.predictor.signals import LearningSignalProvider, SignalDesign

        if self._design is None:
            raise RuntimeError("learning source not bound to a DOB design")
        prov = self._providers.get(method)
        if prov is None:
            lim = self._cfg.limits
            design = SignalDesign.for_daemon(
                self._design,
                hover_thrust=self._hover,
                thrust_min=lim.thrust_min,
                thrust_max=lim.thrust_max,
                method=method,
                n_steps=round(self._cfg.payload.window_s / self._design.dt_s),
            )
            prov = LearningSignalProvider(design, self._predictor, SignalCache())
            self._providers[method] = prov
        return np.asarray(prov.get(mass_kg).d_l, dtype=float)


def learning_source(cfg: CompanionConfig) -> LearningSignalSource | None:
    """The predictor-backed learning-signal source, or ``None`` (hybrid drops then refused)
    if the predictor or its weights are unavailable. Never imports torch."""
    try:
        from companion.predictor.inference import Predictor

        predictor = Predictor.load()
    except Exception as exc:
        log.warning("no learning-signal predictor (%s); hybrid drops will be refused", exc)
        return None
    return PredictorLearningSource(cfg, predictor)


async def main_async(cfg: CompanionConfig, stop: asyncio.Event | None = None) -> None:
    from companion.daemon.service import CompanionService

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with CompanionService(cfg, learning=learning_source(cfg)) as svc:
        if not await svc.wait_running():
            log.warning("control loop has not run within 5 s; reporting ready anyway")
        # systemd arms the watchdog at READY=1: only once the control loop feeds it.
        svc.notifier.ready(status=f"controlling {cfg.vehicle.name} ({cfg.control.mode})")
        print("companion ready", flush=True)
        await stop.wait()
        svc.notifier.stopping(status="handing control back to the autopilot")
        log.info("stopping: handing control back to the autopilot")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
        asyncio.run(main_async(cfg))
    except CompanionError as exc:
        log.error("%s", exc)
        return 2
    return 0
