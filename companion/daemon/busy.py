"""The one mission command that may run at a time."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["CommandSlot"]


class CommandSlot:
    """Which command holds the vehicle (``takeoff``, ``goto``, ``drop``, ``land``), if any."""

    def __init__(self) -> None:
        self.busy: str | None = None

    @contextmanager
    def hold(self, command: str) -> Iterator[None]:
        """Hold the slot for ``command`` until the block ends (check :attr:`busy` first)."""
        if self.busy is not None:
            raise RuntimeError(f"{self.busy} in progress")
        self.busy = command
        try:
            yield
        finally:
            self.busy = None
