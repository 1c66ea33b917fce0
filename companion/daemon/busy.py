"""The one mission command that may run at a time, and its preemption by ``land``/``abort``.

``takeoff``, ``goto`` and ``drop`` hold the slot while they run; a second one is refused
``busy``. ``land`` and ``abort`` are never refused: they call :meth:`CommandSlot.preempt`
first, which ends the running command at once:

* a *cancellable* holder (``takeoff``, ``goto``: nothing of theirs must outlive them) has its
  task cancelled; it replies ``aborted`` (:meth:`CommandSlot.hold` turns the cancellation into
  :class:`PreemptedError`, which the handler answers);
* the ``drop`` holds the slot non-cancellably (its payload-state writes and the release ack
  must finish): it sees :attr:`CommandSlot.preempted` set, stops waiting for its window and
  replies ``aborted``.

Whoever preempts commands the autopilot itself (land, hold); a preempted command sends no mode
command on its way out.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

__all__ = ["CommandSlot", "PreemptedError"]


class PreemptedError(Exception):
    """The command holding the slot was preempted by ``by`` (``land``, ``abort``)."""

    def __init__(self, command: str, by: str) -> None:
        super().__init__(f"{command} preempted by {by}")
        self.command = command
        self.by = by


class CommandSlot:
    """Which command holds the vehicle (``takeoff``, ``goto``, ``drop``, ``land``), if any."""

    def __init__(self) -> None:
        self.busy: str | None = None
        #: Set when the current holder has been preempted (cleared for the next holder).
        self.preempted = asyncio.Event()
        #: Which command preempted the current holder (``land``, ``abort``), if any.
        self.preempted_by: str | None = None
        self._task: asyncio.Task[object] | None = None
        self._cancellable = False
        self._released = asyncio.Event()
        self._released.set()

    @asynccontextmanager
    async def hold(
        self, command: str, *, cancellable: bool = True, wait_s: float = 0.0
    ) -> AsyncIterator[None]:
        """Hold the slot for ``command`` until the block ends (check :attr:`busy` first).

        ``cancellable``: a preemption cancels this task; the block then raises
        :class:`PreemptedError` out of this context manager. ``wait_s``: how long to wait
        for a preempted holder to finish (a drop winding down) before giving up with
        :class:`RuntimeError`."""
        if self.busy is not None and self.preempted.is_set() and wait_s > 0.0:
            try:
                async with asyncio.timeout(wait_s):
                    await self._released.wait()
            except TimeoutError:
                pass
        if self.busy is not None:
            raise RuntimeError(f"{self.busy} in progress")
        task = asyncio.current_task()
        self.busy, self._task, self._cancellable = command, task, cancellable
        self.preempted.clear()
        self.preempted_by = None
        self._released.clear()
        try:
            yield
        except asyncio.CancelledError:
            by = self.preempted_by
            if by is None or not cancellable or task is None or task.uncancel() > 0:
                raise  # cancelled by someone else (shutdown): keep cancelling
            raise PreemptedError(command, by) from None
        finally:
            self.busy, self._task = None, None
            self._released.set()

    async def preempt(self, by: str, *, wait_s: float = 1.0) -> str | None:
        """End the running command (if any) for ``by``; returns its name. A cancellable holder
        is cancelled and waited for (at most ``wait_s``); a non-cancellable one is told
        through :attr:`preempted` and left to finish on its own."""
        command = self.busy
        if command is None:
            return None
        self.preempted_by = by
        self.preempted.set()
        task = self._task
        if self._cancellable and task is not None and task is not asyncio.current_task():
            task.cancel(f"preempted by {by}")
            try:
                async with asyncio.timeout(wait_s):
                    await self._released.wait()
            except TimeoutError:
                pass
        return command
