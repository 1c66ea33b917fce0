"""The payload state on start: ``assume_attached_on_start`` resolves only a fresh state
directory; a corrupt, foreign or moved-aside file keeps drops refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import CompanionConfig
from companion.daemon.payload import PayloadTracker
from companion.daemon.state_store import PayloadState, StateStore


def _tracker(tmp_path: Path, vehicle: str = "drone1") -> PayloadTracker:
    cfg = CompanionConfig.model_validate(
        {"vehicle": {"name": vehicle}, "payload": {"assume_attached_on_start": True}}
    )
    return PayloadTracker(config=cfg, store=StateStore(state_dir=tmp_path, vehicle=vehicle))


def test_fresh_directory_on_the_ground_is_attached(tmp_path: Path) -> None:
    t = _tracker(tmp_path)
    t.reconcile(on_ground=True)
    assert t.record.payload is PayloadState.ATTACHED
    assert t.record.drop_allowed


@pytest.mark.parametrize("restarts", [1, 2])
def test_corrupt_state_with_assume_attached_is_not_attached(tmp_path: Path, restarts: int) -> None:
    """A released payload's state file gets corrupted: neither the start that finds it nor
    the next one (the file moved aside) reads it as attached."""
    StateStore(state_dir=tmp_path, vehicle="drone1").record_released(mass_kg=0.095)
    (tmp_path / "payload-state.json").write_text('{"payload": "attached"}')
    for _ in range(restarts):
        t = _tracker(tmp_path)
        t.reconcile(on_ground=True)
        assert t.record.payload is PayloadState.UNKNOWN
        assert not t.record.drop_allowed


def test_foreign_state_with_assume_attached_is_not_attached(tmp_path: Path) -> None:
    StateStore(state_dir=tmp_path, vehicle="drone9").record_released()
    t = _tracker(tmp_path)
    t.reconcile(on_ground=True)
    assert t.record.payload is PayloadState.UNKNOWN


def test_operator_confirmation_refused_while_a_daemon_holds_the_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``companion payload attached`` while the state directory is locked (a daemon runs and
    keeps the state in memory): refused, the file untouched; once free it records."""
    import argparse

    from companion.cli.payload import run
    from companion.daemon.state_store import lock_state_directory

    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[state]\ndirectory = "{tmp_path / "state"}"\n')
    args = argparse.Namespace(action="attached", config=cfg, mass_kg=0.095)
    with lock_state_directory(tmp_path / "state"):
        assert run(args) == 1
        assert "held by another companion process" in capsys.readouterr().out
        assert not (tmp_path / "state" / "payload-state.json").exists()
    assert run(args) == 0
    store = StateStore(state_dir=tmp_path / "state", vehicle="drone1")
    assert store.load().payload is PayloadState.ATTACHED
