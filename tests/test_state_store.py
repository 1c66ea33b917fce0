"""Persisted payload state: atomic writes, corruption handled conservatively, never a crash."""

from __future__ import annotations

import json
import logging
import os
import stat
from pathlib import Path

import pytest

from companion.config import default_state_directory
from companion.daemon.state_store import (
    STATE_FILENAME,
    PayloadState,
    StateStore,
    StateStoreError,
    VehicleState,
)

NOW_S = 1_767_225_600.0


def _store(d: Path, vehicle: str = "drone1") -> StateStore:
    return StateStore(state_dir=d, vehicle=vehicle, clock=lambda: NOW_S)


def test_state_store_missing_file_is_unknown(tmp_path: Path) -> None:
    """First start (no file): payload unknown, drops refused."""
    state = _store(tmp_path).load()
    assert state.payload is PayloadState.UNKNOWN
    assert not state.drop_allowed
    assert "no state file" in state.reason


def test_state_store_roundtrip_each_state(tmp_path: Path) -> None:
    """attached → release_pending → released survive a 'restart' (a new store object)."""
    store = _store(tmp_path)
    saved = store.record_attached(mass_kg=0.75, source="operator")
    assert saved.drop_allowed
    assert _store(tmp_path).load() == saved
    pending = store.record_release_pending(mass_kg=0.75)
    loaded = _store(tmp_path).load()
    assert loaded == pending
    assert loaded.payload is PayloadState.RELEASE_PENDING
    assert not loaded.drop_allowed
    released = store.record_released(mass_kg=0.75)
    loaded = _store(tmp_path).load()
    assert loaded == released
    assert loaded.payload is PayloadState.RELEASED
    assert loaded.released_at_unix_s == NOW_S
    assert loaded.payload_mass_kg == 0.75
    assert not loaded.drop_allowed


def test_state_store_file_is_private_json(tmp_path: Path) -> None:
    """The file is mode 0600 JSON with a checksum, and no temporary file is left behind."""
    store = _store(tmp_path)
    store.record_released(released_at_unix_s=NOW_S - 10.0)
    assert stat.S_IMODE(store.path.stat().st_mode) == 0o600
    doc = json.loads(store.path.read_text())
    assert doc["payload"] == "released"
    assert doc["vehicle"] == "drone1"
    assert len(doc["sha256"]) == 64
    assert sorted(p.name for p in tmp_path.iterdir()) == [STATE_FILENAME]


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"{not json",
        b"\xff\xfe\x00garbage",
        b"[]",
        b'"released"',
        b"{}",
        b"x" * (70 * 1024),
    ],
)
def test_state_store_corrupt_file_is_unknown(
    tmp_path: Path, content: bytes, caplog: pytest.LogCaptureFixture
) -> None:
    """Any unreadable content reads as unknown (no exception), is logged and moved aside."""
    store = _store(tmp_path)
    store.path.write_bytes(content)
    with caplog.at_level(logging.ERROR):
        state = store.load()
    assert state.payload is PayloadState.UNKNOWN
    assert not state.drop_allowed
    assert state.reason.startswith("corrupt")
    assert any("corrupt" in r.message for r in caplog.records)
    assert not store.path.exists()
    assert store.path.with_name(STATE_FILENAME + ".corrupt").read_bytes() == content


def test_state_store_bit_flip_detected(tmp_path: Path) -> None:
    """Valid JSON whose content no longer matches its checksum is corrupt (released→attached)."""
    store = _store(tmp_path)
    store.record_released()
    doc = json.loads(store.path.read_text())
    doc["payload"] = "attached"  # what a dangerous corruption would look like
    store.path.write_text(json.dumps(doc))
    state = store.load()
    assert state.payload is PayloadState.UNKNOWN
    assert "checksum" in state.reason
    assert not state.drop_allowed


def test_state_store_invalid_fields_detected(tmp_path: Path) -> None:
    """A well-checksummed file with an impossible value or unknown field is still refused."""
    from companion.daemon import state_store as mod

    store = _store(tmp_path)
    for doc in (
        {"schema_version": 1, "vehicle": "drone1", "payload": "exploded",
         "updated_at_unix_s": NOW_S, "source": "daemon"},
        {"schema_version": 2, "vehicle": "drone1", "payload": "attached",
         "updated_at_unix_s": NOW_S, "source": "daemon"},
        {"schema_version": 1, "vehicle": "drone1", "payload": "attached",
         "updated_at_unix_s": NOW_S, "source": "daemon", "surprise": 1},
    ):  # fmt: skip
        doc = {**doc, "sha256": mod._digest(doc)}
        store.path.write_text(json.dumps(doc))
        state = store.load()
        assert state.payload is PayloadState.UNKNOWN, doc
        assert state.reason.startswith("corrupt")


def test_state_store_other_vehicle_is_unknown(tmp_path: Path) -> None:
    """A file written for another vehicle is not trusted."""
    _store(tmp_path, vehicle="drone2").record_attached(mass_kg=0.5, source="operator")
    state = _store(tmp_path, vehicle="drone1").load()
    assert state.payload is PayloadState.UNKNOWN
    assert "drone2" in state.reason


def test_state_store_recovers_after_confirmation(tmp_path: Path) -> None:
    """After a corrupt file, confirming the vehicle state writes a good file again."""
    store = _store(tmp_path)
    store.path.write_bytes(b"garbage")
    assert store.load().payload is PayloadState.UNKNOWN
    store.record_attached(mass_kg=0.5, source="vehicle")
    assert _store(tmp_path).load().drop_allowed


def test_state_store_unknown_is_not_saved(tmp_path: Path) -> None:
    """'unknown' is a reading, not something to persist."""
    with pytest.raises(ValueError):
        _store(tmp_path).save(VehicleState(payload=PayloadState.UNKNOWN, vehicle="drone1"))


def test_state_store_invalid_mass_refused(tmp_path: Path) -> None:
    """A negative or NaN mass is refused before anything is written."""
    store = _store(tmp_path)
    for mass in (-1.0, float("nan")):
        with pytest.raises(ValueError):
            store.record_attached(mass_kg=mass, source="operator")
    assert not store.path.exists()


def test_state_store_failed_write_keeps_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """If the atomic replace fails, StateStoreError is raised, the old state is intact and no
    temporary file is left."""
    store = _store(tmp_path)
    store.record_attached(mass_kg=0.5, source="operator")

    def broken_replace(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(StateStoreError, match="No space left"):
        store.record_release_pending()
    monkeypatch.undo()
    assert _store(tmp_path).load().payload is PayloadState.ATTACHED
    assert sorted(p.name for p in tmp_path.iterdir()) == [STATE_FILENAME]


def test_state_store_unwritable_directory_raises(tmp_path: Path) -> None:
    """A state directory that cannot be created raises StateStoreError, not OSError."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    store = StateStore(state_dir=blocker / "state", vehicle="drone1")
    with pytest.raises(StateStoreError):
        store.record_attached(mass_kg=None, source="operator")
    assert store.load().payload is PayloadState.UNKNOWN


def test_state_store_creates_private_directory(tmp_path: Path) -> None:
    """A missing state directory is created with mode 0700."""
    d = tmp_path / "a" / "state"
    _store(d).record_attached(mass_kg=None, source="operator")
    assert stat.S_IMODE(d.stat().st_mode) == 0o700


def test_default_state_directory_prefers_systemd() -> None:
    """$STATE_DIRECTORY (first entry) wins; otherwise XDG_STATE_HOME/companion."""
    assert default_state_directory({"STATE_DIRECTORY": "/var/lib/companion:/x"}) == Path(
        "/var/lib/companion"
    )
    assert default_state_directory({"XDG_STATE_HOME": "/s"}) == Path("/s/companion")


def test_state_directory_lock_refuses_a_second_holder(tmp_path: Path) -> None:
    """One daemon per state directory: a second lock fails at once naming the holder's pid;
    the lock is free again once released."""
    from companion.daemon.state_store import StateDirectoryLockedError, lock_state_directory

    with lock_state_directory(tmp_path) as path:
        with (
            pytest.raises(StateDirectoryLockedError, match=f"pid {os.getpid()}"),
            lock_state_directory(tmp_path),
        ):
            pass
        assert path.read_text().strip() == str(os.getpid())
    with lock_state_directory(tmp_path):
        pass


def test_corrupt_file_is_not_a_fresh_start(tmp_path: Path) -> None:
    """A corrupt file reads unknown and not fresh; so does the next start, after the corrupt
    file was moved aside (no file, but not a first start)."""
    store = _store(tmp_path)
    store.record_released(mass_kg=0.1)
    store.path.write_text("{not json")
    first = _store(tmp_path).load()
    assert first.payload is PayloadState.UNKNOWN
    assert not first.fresh
    second = _store(tmp_path).load()
    assert second.payload is PayloadState.UNKNOWN
    assert not second.fresh
    assert "corrupt" in second.reason
    assert _store(tmp_path / "new").load().fresh
