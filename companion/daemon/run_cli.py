"""``companion run [--config FILE]``: the daemon until SIGTERM/SIGINT.

On SIGTERM control goes back to the autopilot (offboard stop → hold), the flight log is
finished and the process exits, within 2 s.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import logging
import signal
from pathlib import Path

from companion.daemon.config import CompanionConfig, load_config
from companion.daemon.drop import LearningSignalSource
from companion.errors import CompanionError

__all__ = ["add_arguments", "learning_source", "main_async", "run"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="TOML config (default: SITL)")


def learning_source(cfg: CompanionConfig) -> LearningSignalSource | None:
    """The predictor's learning-signal provider (``companion.predictor.provider``), if
    installed; never imports torch (the provider uses the numpy inference path)."""
    try:
        mod = importlib.import_module("companion.predictor.provider")
    except ImportError:
        log.warning("no learning-signal provider; hybrid drops will be refused")
        return None
    factory = getattr(mod, "provider_for_daemon", None)
    if factory is None:
        log.warning("companion.predictor.provider has no provider_for_daemon(config)")
        return None
    try:
        source: LearningSignalSource = factory(cfg)
    except Exception as exc:
        log.warning("learning-signal provider unavailable: %s", exc)
        return None
    return source


async def main_async(cfg: CompanionConfig, stop: asyncio.Event | None = None) -> None:
    from companion.daemon.service import CompanionService

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with CompanionService(cfg, learning=learning_source(cfg)):
        print("companion ready", flush=True)
        await stop.wait()
        log.info("stopping: handing control back to the autopilot")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
        asyncio.run(main_async(cfg))
    except CompanionError as exc:
        log.error("%s", exc)
        return 2
    return 0
