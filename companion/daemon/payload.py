"""The payload as the daemon knows it: persisted (:mod:`companion.daemon.state_store`) and
reconciled with the vehicle at start."""

from __future__ import annotations

import logging

from companion.config import CompanionConfig
from companion.daemon.state_store import PayloadState, StateStore, StateStoreError
from companion.daemon.state_store import VehicleState as PayloadRecord

__all__ = ["PayloadTracker"]

log = logging.getLogger(__name__)


class PayloadTracker:
    """``record``: the persisted payload record; ``released``: it has gone (or may have: a
    release was pending when the daemon stopped) and is never released again."""

    def __init__(self, *, config: CompanionConfig, store: StateStore) -> None:
        self.config = config
        self.store = store
        self.record = PayloadRecord(
            payload=PayloadState.UNKNOWN, vehicle=config.vehicle.name, reason="not loaded"
        )
        self.released = False

    def reconcile(self, *, on_ground: bool) -> None:
        """The payload state on start, from the state file and the vehicle (conservative).

        * ``released`` / ``release_pending`` on disk → released: never released again
          (pending means a crash between persisting and the ack: it may have gone).
        * ``attached`` on disk → attached, drops allowed.
        * ``unknown`` (no file, corrupt, other vehicle) → drops refused ``payload_unknown``
          until the operator sets the payload state (``companion payload attached``).
          ``payload.assume_attached_on_start`` resolves only a *fresh* state directory (no
          file was ever written there) with the vehicle disarmed on the ground (``on_ground``:
          the operator loaded it before starting): then recorded ``attached``. A corrupt,
          unreadable or foreign file stays ``unknown`` — it may hide a ``released`` or
          ``release_pending`` record. MAVLink has no standard gripper-state report, so the
          vehicle cannot confirm more.
        """
        stored = self.store.load()
        assume = self.config.payload.assume_attached_on_start
        if stored.payload is PayloadState.UNKNOWN and assume and not stored.fresh:
            log.error(
                "payload state unknown (%s): assume_attached_on_start applies to a fresh state "
                "directory only; drops refused until the operator sets the payload state",
                stored.reason,
            )
        elif stored.payload is PayloadState.UNKNOWN and assume:
            if on_ground:
                try:
                    stored = self.store.record_attached(mass_kg=None, source="config")
                except StateStoreError as exc:
                    log.error("cannot persist the attached payload: %s", exc)
            else:
                log.warning("payload state unknown and the vehicle is in the air: drops refused")
        self.record = stored
        self.released = stored.payload in (PayloadState.RELEASED, PayloadState.RELEASE_PENDING)
        log.info(
            "payload state on start: %s (%s)", stored.payload.value, stored.reason or stored.source
        )
