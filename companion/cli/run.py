"""``companion run [--config FILE ...]``: the daemon until SIGTERM/SIGINT.

``--config`` may be given more than once: the files are merged key by key, later files win
(``companion run --config base.toml --config fit/companion.toml`` flies what ``companion
learn`` fitted with the base config's links and directories).

On SIGTERM control goes back to the autopilot (offboard stop → hold), the flight log is
finished and the process exits, within 2 s. If a part of the daemon fails while it runs (the
control supervisor or the mission API ends), control is handed back the same way and the
exit status is 1 (``Restart=on-failure`` restarts it); a configuration error (a missing
token file included) exits 2. Under systemd (``Type=notify``) it sends
``READY=1`` once the control loop runs and ``STOPPING=1`` when SIGTERM arrives; the watchdog
is fed by the control loop (``companion.daemon.watchdog``).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
from pathlib import Path

from companion.config import CompanionConfig, load_config
from companion.daemon.drop import LearningSignalSource
from companion.errors import CompanionError

__all__ = ["add_arguments", "learning_source", "main_async", "run"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        action="append",
        default=None,
        help="TOML config (repeatable: merged key by key, later files win; default: SITL)",
    )


def learning_source(cfg: CompanionConfig) -> LearningSignalSource | None:
    """The predictor-backed learning-signal source
    (:func:`companion.predictor.provider.provider_for_daemon`: weights and cache from the
    config's ``[predictor]`` section), or ``None`` (hybrid drops then refused) if the
    predictor or its weights are unavailable. Never imports torch. The service binds it to
    its DOB design and the autopilot's hover thrust."""
    try:
        from companion.predictor.provider import provider_for_daemon

        return provider_for_daemon(cfg)
    except Exception as exc:
        log.warning("no learning-signal predictor (%s); hybrid drops will be refused", exc)
        return None


async def main_async(cfg: CompanionConfig, stop: asyncio.Event | None = None) -> None:
    from companion.daemon.service import CompanionService, ServiceFailedError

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
        try:
            await svc.run_until(stop)
        except ServiceFailedError:
            svc.notifier.stopping(status="a part failed: handing control back to the autopilot")
            raise
        svc.notifier.stopping(status="handing control back to the autopilot")
        log.info("stopping: handing control back to the autopilot")


def run(args: argparse.Namespace) -> int:
    from companion.daemon.service import ServiceFailedError

    try:
        cfg = load_config(args.config)
        asyncio.run(main_async(cfg))
    except ServiceFailedError as exc:
        log.error("exiting after a failure: %s", exc)
        return 1
    except CompanionError as exc:
        log.error("%s", exc)
        return 2
    return 0
