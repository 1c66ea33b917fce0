"""Payload state persisted across daemon restarts, so a payload is never released twice.

One small JSON file, ``<state_dir>/payload-state.json`` (``state_dir`` is systemd's
``StateDirectory=``, i.e. ``$STATE_DIRECTORY`` = ``/var/lib/companion``), written atomically
(:func:`companion.atomic.atomic_write_bytes`): temporary file in the same directory →
``fsync`` → ``os.replace`` → ``fsync`` of the directory.
A crash or power cut at any point leaves either the old or the new file, never a torn one.
The file carries a SHA-256 of its own content, so a file that is still valid JSON but was
damaged (bit flip, hand edit) is detected too.

Payload states (:class:`PayloadState`):

===================  =========================================================  ============
state                meaning                                                    drop allowed
===================  =========================================================  ============
``attached``         confirmed attached (by the vehicle or the operator)        yes
``release_pending``  a release command was about to be sent (written *before*  no
                     the command, so a crash mid-release reads back as this)
``released``         the release was acknowledged                               no
``unknown``          no usable record: first start, corrupt or unreadable       no
                     file, or a file written for another vehicle
===================  =========================================================  ============

**Conservative rule.** Only ``attached`` allows a drop. Everything else — in particular
``unknown`` after a corrupt or missing file and ``release_pending`` after a crash — refuses
drops until the daemon confirms the vehicle state (the autopilot's gripper/payload report, or
an operator's explicit confirmation after loading a payload) and records it with
:meth:`StateStore.record_attached` or :meth:`StateStore.record_released`. :meth:`load` never
raises: a bad file is logged, moved aside as ``payload-state.json.corrupt`` for inspection,
and read as ``unknown``. :meth:`save` raises :class:`StateStoreError`; a caller that cannot
record ``release_pending`` must not send the release.

One daemon per state directory: :func:`lock_state_directory` takes an exclusive ``flock`` on
``<state_dir>/.lock`` (holding the holder's pid) for the daemon's lifetime; a second daemon, or
``companion payload attached`` while a daemon runs, fails at once with
:class:`StateDirectoryLockedError` naming the holder. The kernel drops the lock when its
process dies, so a crashed daemon never leaves a stale lock.

>>> import tempfile
>>> store = StateStore(state_dir=Path(tempfile.mkdtemp()), vehicle="drone1")
>>> store.load().payload, store.load().drop_allowed
(<PayloadState.UNKNOWN: 'unknown'>, False)
>>> store.record_attached(mass_kg=0.5, source="operator").drop_allowed
True
>>> _ = store.record_release_pending()
>>> StateStore(state_dir=store.path.parent, vehicle="drone1").load().payload
<PayloadState.RELEASE_PENDING: 'release_pending'>
"""

from __future__ import annotations

import contextlib
import enum
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from companion.atomic import atomic_write_bytes
from companion.errors import CompanionError

__all__ = [
    "LOCK_FILENAME",
    "STATE_FILENAME",
    "PayloadState",
    "StateDirectoryLockedError",
    "StateStore",
    "StateStoreError",
    "VehicleState",
    "lock_state_directory",
]

logger = logging.getLogger(__name__)

STATE_FILENAME: Final = "payload-state.json"
LOCK_FILENAME: Final = ".lock"
SCHEMA_VERSION: Final = 1
_MAX_FILE_BYTES: Final = 64 * 1024


class StateStoreError(CompanionError):
    """The state file could not be written (``path`` says which)."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"state file {path}: {message}")
        self.path = path


class StateDirectoryLockedError(StateStoreError):
    """Another process (a running daemon) holds the state directory."""


@contextlib.contextmanager
def lock_state_directory(state_dir: str | Path) -> Iterator[Path]:
    """Hold the state directory exclusively (see the module docstring); yields the lock
    file. Raises :class:`StateDirectoryLockedError` at once if it is held, or
    :class:`StateStoreError` if the directory or the lock file cannot be used."""
    directory = Path(state_dir)
    path = directory / LOCK_FILENAME
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        raise StateStoreError(path, f"cannot open the lock file: {exc}") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise StateDirectoryLockedError(
                path,
                f"held by another companion process (pid {holder}): one daemon per state "
                "directory — stop it first",
            ) from None
        except OSError as exc:
            raise StateStoreError(path, f"cannot lock: {exc}") from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock


class PayloadState(enum.Enum):
    """What is known about the payload (see the module docstring's table)."""

    ATTACHED = "attached"
    RELEASE_PENDING = "release_pending"
    RELEASED = "released"
    UNKNOWN = "unknown"


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The persisted state of one vehicle's payload.

    payload_mass_kg: kg, as confirmed with the payload (``None`` unknown).
    released_at_unix_s: Unix time of the release acknowledgement, s.
    updated_at_unix_s: Unix time of this record, s. source: who confirmed the last change
    (``"vehicle"``, ``"operator"``, ``"daemon"``). reason: why the state is ``unknown``
    (not persisted).
    """

    payload: PayloadState
    vehicle: str
    payload_mass_kg: float | None = None
    released_at_unix_s: float | None = None
    updated_at_unix_s: float | None = None
    source: str = "daemon"
    reason: str = ""
    #: ``unknown`` because no state was ever written here (no file, none moved aside as
    #: corrupt): the only ``unknown`` that ``payload.assume_attached_on_start`` may resolve.
    fresh: bool = False

    @property
    def drop_allowed(self) -> bool:
        """Only a confirmed attached payload may be released."""
        return self.payload is PayloadState.ATTACHED


class _Record(BaseModel):
    """The on-disk form (``sha256`` is over the canonical JSON of every other field)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: int = Field(SCHEMA_VERSION, ge=SCHEMA_VERSION, le=SCHEMA_VERSION)
    vehicle: str = Field(min_length=1, max_length=64)
    payload: PayloadState
    payload_mass_kg: float | None = Field(None, ge=0.0, le=100.0, allow_inf_nan=False)
    released_at_unix_s: float | None = Field(None, ge=0.0, allow_inf_nan=False)
    updated_at_unix_s: float = Field(ge=0.0, allow_inf_nan=False)
    source: str = Field(max_length=32)


def _digest(fields: Mapping[str, Any]) -> str:
    canonical = json.dumps(fields, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


class StateStore:
    """Load and atomically save one vehicle's :class:`VehicleState`.

    state_dir: directory of the file (created with mode 0700 if missing). vehicle: the
    vehicle name; a file written for another vehicle reads as ``unknown``. clock: Unix time in
    seconds. Not thread-safe: call it from the daemon's event loop only.
    """

    def __init__(
        self,
        *,
        state_dir: str | Path,
        vehicle: str,
        filename: str = STATE_FILENAME,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._dir = Path(state_dir)
        self._path = self._dir / filename
        self._vehicle = vehicle
        self._clock = clock

    @property
    def path(self) -> Path:
        """The state file."""
        return self._path

    def _unknown(self, reason: str) -> VehicleState:
        return VehicleState(payload=PayloadState.UNKNOWN, vehicle=self._vehicle, reason=reason)

    def load(self) -> VehicleState:
        """Read the state; never raises. Anything doubtful reads as ``unknown``."""
        try:
            with self._path.open("rb") as f:
                raw = f.read(_MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            aside = self._corrupt_path()
            if aside.exists():
                logger.error(
                    "no payload state at %s but a corrupt one was moved aside (%s): payload "
                    "unknown, drops refused until the operator sets the payload state",
                    self._path,
                    aside,
                )
                return self._unknown(f"no state file; a corrupt one is at {aside.name}")
            logger.info("no payload state at %s (first start?): payload unknown", self._path)
            return replace(self._unknown("no state file"), fresh=True)
        except OSError as exc:
            logger.error("cannot read %s (%s): payload unknown, drops refused", self._path, exc)
            return self._unknown(f"unreadable: {exc.strerror}")
        try:
            record = self._parse(raw)
        except ValueError as exc:
            logger.error(
                "corrupt payload state %s (%s): payload unknown, drops refused until the "
                "vehicle state is confirmed",
                self._path,
                exc,
            )
            self._quarantine()
            return self._unknown(f"corrupt: {exc}")
        if record.vehicle != self._vehicle:
            logger.error(
                "payload state %s belongs to vehicle %r, not %r: payload unknown",
                self._path,
                record.vehicle,
                self._vehicle,
            )
            return self._unknown(f"written for vehicle {record.vehicle!r}")
        return VehicleState(
            payload=record.payload,
            vehicle=record.vehicle,
            payload_mass_kg=record.payload_mass_kg,
            released_at_unix_s=record.released_at_unix_s,
            updated_at_unix_s=record.updated_at_unix_s,
            source=record.source,
        )

    @staticmethod
    def _parse(raw: bytes) -> _Record:
        if len(raw) > _MAX_FILE_BYTES:
            raise ValueError(f"larger than {_MAX_FILE_BYTES} bytes")
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"not JSON ({exc})") from exc
        if not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        digest = doc.pop("sha256", None)
        try:
            expected = _digest(doc)
        except ValueError as exc:
            raise ValueError("not canonical JSON") from exc
        if digest != expected:
            raise ValueError("checksum mismatch")
        try:
            return _Record.model_validate(doc)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "<root>"
            raise ValueError(f"{where}: {first['msg']}") from exc

    def _corrupt_path(self) -> Path:
        return self._path.with_name(self._path.name + ".corrupt")

    def _quarantine(self) -> None:
        aside = self._corrupt_path()
        try:
            os.replace(self._path, aside)
        except OSError as exc:
            logger.warning("could not move %s aside: %s", self._path, exc)
        else:
            logger.warning("moved the corrupt state file to %s", aside)

    def save(self, state: VehicleState) -> VehicleState:
        """Write ``state`` atomically and durably; returns it with ``updated_at_unix_s`` set.

        Raises :class:`StateStoreError` if the file cannot be written (the old file, if any,
        is then unchanged). ``unknown`` is not a state to save.
        """
        if state.payload is PayloadState.UNKNOWN:
            raise ValueError("'unknown' is not persisted; confirm the vehicle state instead")
        state = replace(state, vehicle=self._vehicle, updated_at_unix_s=self._clock(), reason="")
        try:
            record = _Record(
                vehicle=state.vehicle,
                payload=state.payload,
                payload_mass_kg=state.payload_mass_kg,
                released_at_unix_s=state.released_at_unix_s,
                updated_at_unix_s=state.updated_at_unix_s or 0.0,
                source=state.source,
            )
        except ValidationError as exc:
            raise ValueError(f"invalid state: {exc.errors()[0]['msg']}") from exc
        doc = record.model_dump(mode="json")
        doc["sha256"] = _digest(doc)
        self._write_atomic(json.dumps(doc, sort_keys=True, indent=2).encode() + b"\n")
        logger.info("payload state: %s (%s)", state.payload.value, state.source)
        return state

    def _write_atomic(self, data: bytes) -> None:
        try:
            self._dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as exc:
            raise StateStoreError(self._path, f"cannot create a temporary file: {exc}") from exc
        try:
            atomic_write_bytes(self._path, data)
        except OSError as exc:
            raise StateStoreError(self._path, f"write failed: {exc}") from exc

    def record_attached(self, *, mass_kg: float | None, source: str) -> VehicleState:
        """A payload is confirmed attached (``source``: ``"vehicle"`` or ``"operator"``)."""
        return self.save(
            VehicleState(
                payload=PayloadState.ATTACHED,
                vehicle=self._vehicle,
                payload_mass_kg=mass_kg,
                source=source,
            )
        )

    def record_release_pending(self, *, mass_kg: float | None = None) -> VehicleState:
        """Write *before* sending the release command; refuse the release if this raises."""
        return self.save(
            VehicleState(
                payload=PayloadState.RELEASE_PENDING,
                vehicle=self._vehicle,
                payload_mass_kg=mass_kg,
                source="daemon",
            )
        )

    def record_released(
        self,
        *,
        released_at_unix_s: float | None = None,
        mass_kg: float | None = None,
        source: str = "vehicle",
    ) -> VehicleState:
        """The release was acknowledged (default time: now)."""
        return self.save(
            VehicleState(
                payload=PayloadState.RELEASED,
                vehicle=self._vehicle,
                payload_mass_kg=mass_kg,
                released_at_unix_s=self._clock()
                if released_at_unix_s is None
                else released_at_unix_s,
                source=source,
            )
        )
