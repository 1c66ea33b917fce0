"""Stopping the task an async context manager owns.

>>> import asyncio
>>> async def main() -> bool:
...     task = asyncio.create_task(asyncio.sleep(10))
...     await cancel_and_wait(task)
...     return task.cancelled()
>>> asyncio.run(main())
True
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from types import TracebackType
from typing import Any

__all__ = ["AsyncResource", "cancel_and_wait", "wait_until"]


async def cancel_and_wait(task: asyncio.Task[Any] | None) -> None:
    """Cancel ``task`` and wait until it has finished.

    The task's own ``CancelledError`` is absorbed; a cancellation of the caller while it
    waits is not (it propagates, as ``asyncio`` requires). Any other exception the task ended
    with is raised. ``None`` is a no-op, so ``__aexit__`` can call it unconditionally.
    """
    if task is None:
        return
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        current = asyncio.current_task()
        if current is not None and current.cancelling():
            raise


async def wait_until(predicate: Callable[[], bool], poll_s: float = 0.02) -> None:
    """Return once ``predicate()`` holds, polling every ``poll_s`` seconds: for state that
    other loops update with no event to wait on (telemetry snapshots). The caller bounds the
    wait with ``asyncio.timeout``."""
    while not predicate():  # noqa: ASYNC110 -- polled snapshot, no event to wait on
        await asyncio.sleep(poll_s)


class AsyncResource:
    """Base of the async context managers that own tasks or handles: ``async with`` enters
    with :meth:`__aenter__` (the subclass's) and always leaves through :meth:`aclose`, so
    closing is one method whether the block ends normally or by an exception."""

    async def aclose(self) -> None:
        """Release what the resource owns (cancel its tasks, undeclare its handles)."""
        raise NotImplementedError

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()
