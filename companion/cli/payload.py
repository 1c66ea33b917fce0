"""``companion payload {status | attached [--mass-kg M]} [--config FILE]``: the persisted
payload state (``<state dir>/payload-state.json``, see :mod:`companion.daemon.state_store`).

``attached`` is the operator's confirmation after loading a payload: it records the payload
``attached`` so the next daemon start allows one drop. Run it while the daemon is stopped
(the daemon reads the file at start and keeps the state in memory while it runs): while a
daemon holds the state directory it is refused.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.config import load_config
from companion.daemon.state_store import StateStore, StateStoreError, lock_state_directory
from companion.errors import CompanionError

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("status", "attached"), help="show or confirm")
    parser.add_argument("--config", type=Path, default=None, help="TOML config (state dir)")
    parser.add_argument("--mass-kg", type=float, default=None, help="payload mass, kg")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except CompanionError as exc:
        print(f"error: {exc}")
        return 2
    store = StateStore(state_dir=cfg.state_directory, vehicle=cfg.vehicle.name)
    if args.action == "attached":
        try:
            # the daemon holds the lock while it runs (and keeps the state in memory)
            with lock_state_directory(cfg.state_directory):
                state = store.record_attached(mass_kg=args.mass_kg, source="operator")
        except (StateStoreError, ValueError) as exc:
            print(f"error: {exc}")
            return 1
    else:
        state = store.load()
    print(
        json.dumps(
            {
                "vehicle": state.vehicle,
                "payload": state.payload.value,
                "drop_allowed": state.drop_allowed,
                "payload_mass_kg": state.payload_mass_kg,
                "source": state.source,
                "reason": state.reason,
                "file": str(store.path),
            }
        )
    )
    return 0
