"""Mode authority (who set the flight mode) and the command slot's preemption, in-process."""

from __future__ import annotations

import asyncio

import pytest

from companion.daemon.authority import ModeAuthority
from companion.daemon.busy import CommandSlot, PreemptedError


def _flown_to_offboard() -> tuple[ModeAuthority, list[tuple[str, str | None]]]:
    """Booted in HOLD (not the daemon's), took off, entered offboard."""
    overrides: list[tuple[str, str | None]] = []
    a = ModeAuthority(on_override=lambda mode, was: overrides.append((mode, was)))
    a.observe("HOLD")
    assert not a.owned
    a.command("TAKEOFF")
    a.observe("TAKEOFF")
    a.observe("HOLD")  # the autopilot's own end of the take-off
    assert a.owned
    assert a.commanded == "HOLD"
    a.command("OFFBOARD")
    assert a.owned  # still in HOLD while the switch is under way
    a.observe("OFFBOARD")
    assert a.owned
    assert overrides == []
    return a, overrides


@pytest.mark.parametrize("mode", ["POSCTL", "ALTCTL", "LAND", "RETURN_TO_LAUNCH", "HOLD"])
def test_a_mode_the_daemon_did_not_command_is_an_override(mode: str) -> None:
    """In offboard, any other mode (an RC switch, a battery LAND/RTL, the offboard-loss
    hold) ends the daemon's ownership and names the mode it yielded to."""
    a, overrides = _flown_to_offboard()
    a.observe(mode)
    assert not a.owned
    assert a.overridden_by == mode
    assert overrides == [(mode, "OFFBOARD")]
    a.observe("OFFBOARD")  # even back in offboard by someone else's hand: not the daemon's
    assert not a.owned


def test_the_daemons_own_handback_keeps_ownership() -> None:
    """The daemon's hold after offboard is its own mode: owned, no override."""
    a, overrides = _flown_to_offboard()
    a.command("HOLD")
    a.observe("HOLD")
    assert a.owned
    assert a.overridden_by is None
    assert overrides == []


def test_a_refused_mode_command_restores_what_was_owned() -> None:
    a, _ = _flown_to_offboard()
    previous = a.commanded
    a.command("HOLD")
    a.refused(previous)
    assert a.commanded == "OFFBOARD"
    a.observe("POSCTL")
    assert a.overridden_by == "POSCTL"


def test_a_new_command_after_an_override_owns_again() -> None:
    a, _ = _flown_to_offboard()
    a.observe("POSCTL")
    a.command("LAND")  # the operator's explicit land
    assert a.overridden_by is None
    a.observe("LAND")
    a.observe("HOLD")  # landed and disarmed
    assert a.owned


async def _hold_for(slot: CommandSlot, command: str, *, cancellable: bool) -> str:
    try:
        async with slot.hold(command, cancellable=cancellable):
            for _ in range(100):
                if slot.preempted.is_set():
                    return "saw preemption"
                await asyncio.sleep(0.01)
            return "ran out"
    except PreemptedError as exc:
        return str(exc)


async def test_preempt_cancels_a_cancellable_command_at_once() -> None:
    slot = CommandSlot()
    task = asyncio.create_task(_hold_for(slot, "goto", cancellable=True))
    await asyncio.sleep(0.05)
    assert slot.busy == "goto"
    assert await slot.preempt("land") == "goto"
    assert task.done()
    assert task.result() == "goto preempted by land"
    assert slot.busy is None


async def test_preempt_tells_a_non_cancellable_command_and_waits_in_hold() -> None:
    slot = CommandSlot()
    task = asyncio.create_task(_hold_for(slot, "drop", cancellable=False))
    await asyncio.sleep(0.05)
    assert await slot.preempt("land") == "drop"
    with pytest.raises(RuntimeError, match="drop in progress"):
        async with slot.hold("land"):
            pass
    async with slot.hold("land", wait_s=1.0):
        assert slot.busy == "land"
    assert task.result() == "saw preemption"
    assert slot.preempted_by is None


async def test_a_cancellation_that_is_not_a_preemption_propagates() -> None:
    slot = CommandSlot()
    task = asyncio.create_task(_hold_for(slot, "takeoff", cancellable=True))
    await asyncio.sleep(0.05)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert slot.busy is None


def test_take_control_and_abort_on_the_wire() -> None:
    """``take_control`` is a strict boolean (default off); ``abort`` takes no arguments."""
    from companion.wire.mission import RequestRefusedError, validate_request

    body = {"v": 1, "cmd": "takeoff", "alt_m": 1.0}
    assert validate_request("takeoff", body).take_control is False  # type: ignore[attr-defined]
    on = validate_request("takeoff", {**body, "take_control": True})
    assert on.take_control is True  # type: ignore[attr-defined]
    with pytest.raises(RequestRefusedError):
        validate_request("takeoff", {**body, "take_control": "yes"})
    assert validate_request("abort", {"v": 1, "cmd": "abort"}).cmd == "abort"
    with pytest.raises(RequestRefusedError):
        validate_request("abort", {"v": 1, "cmd": "abort", "now": True})


def test_an_explicit_claim_settles_the_override() -> None:
    """``take_control`` from the autopilot's HOLD: the override no longer stops the daemon,
    and a later foreign mode is an override again."""
    a, _ = _flown_to_offboard()
    a.observe("HOLD")  # the offboard-loss failsafe
    assert a.overridden_by == "HOLD"
    a.claim()
    assert a.overridden_by is None
    assert a.owned
    a.command("OFFBOARD")
    a.observe("OFFBOARD")
    a.observe("LAND")
    assert a.overridden_by == "LAND"
