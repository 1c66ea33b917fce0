"""systemd notification (``sd_notify``) and the control-loop watchdog, without extra deps.

:class:`SystemdNotifier` sends ``READY=1``, ``STOPPING=1``, ``STATUS=...`` and ``WATCHDOG=1``
datagrams to ``$NOTIFY_SOCKET`` (a path, or ``@name`` for Linux's abstract namespace). When
``NOTIFY_SOCKET`` is unset (a shell, a test) every call is a no-op that returns ``False``.
Sending never raises: a daemon must not crash because its supervisor went away.

:class:`Watchdog` turns the control loop's liveness into systemd watchdog pings. The loop
calls :meth:`Watchdog.feed` once per sample; a task owned by the ``async with`` block sends
``WATCHDOG=1`` every half ``$WATCHDOG_USEC`` (systemd's recommendation), but only while the
loop has fed within ``stall_timeout_s``. A stalled loop therefore stops the pings, and systemd
(``WatchdogSec=`` in ``systemd/companion.service``) kills and restarts the daemon. A blocked
event loop stops the ping task as well, with the same result.

Usage in the daemon::

    notifier = SystemdNotifier.from_env()
    async with Watchdog(notifier=notifier) as watchdog:
        ...  # start the control loop, which calls watchdog.feed() every sample
        notifier.ready()
        ...
        notifier.stopping()

Send ``READY=1`` only once the control loop runs: systemd arms the watchdog at ``READY=1``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Self

from companion.tasks import AsyncResource, cancel_and_wait

__all__ = ["SystemdNotifier", "Watchdog", "watchdog_interval_s"]

logger = logging.getLogger(__name__)


def watchdog_interval_s(
    env: Mapping[str, str] | None = None, *, pid: int | None = None
) -> float | None:
    """The watchdog timeout systemd set for this process, in seconds, or ``None``.

    ``None`` when ``WATCHDOG_USEC`` is unset, not a positive integer, or when ``WATCHDOG_PID``
    names another process (the variables were inherited from a parent).

    >>> watchdog_interval_s({"WATCHDOG_USEC": "2000000"})
    2.0
    >>> watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, pid=42) is None
    True
    """
    env = os.environ if env is None else env
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    owner = env.get("WATCHDOG_PID")
    if owner:
        try:
            if int(owner) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            logger.warning("ignoring WATCHDOG_PID=%r: not an integer", owner)
            return None
    try:
        usec = int(raw)
    except ValueError:
        logger.warning("ignoring WATCHDOG_USEC=%r: not an integer", raw)
        return None
    if usec <= 0:
        return None
    return usec / 1e6


def _address(notify_socket: str) -> str | bytes:
    if notify_socket.startswith("@"):
        return b"\0" + notify_socket[1:].encode()  # abstract namespace
    return notify_socket


class SystemdNotifier:
    """Datagrams to systemd's notify socket (``sd_notify(3)`` protocol).

    socket_path: the notify socket; ``None`` means disabled (see :meth:`from_env`). Each
    method returns ``True`` when the datagram was handed to the kernel.
    """

    def __init__(self, *, socket_path: str | None) -> None:
        self._address = _address(socket_path) if socket_path else None
        self._socket_path = socket_path
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._warned = False

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> SystemdNotifier:
        """A notifier for ``$NOTIFY_SOCKET`` (disabled when it is unset or empty)."""
        env = os.environ if env is None else env
        return cls(socket_path=env.get("NOTIFY_SOCKET") or None)

    @property
    def enabled(self) -> bool:
        """Whether a notify socket is configured."""
        return self._address is not None

    def __repr__(self) -> str:
        return f"SystemdNotifier(socket_path={self._socket_path!r})"

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=value`` assignments in one datagram (newlines inside are not allowed)."""
        if self._address is None:
            return False
        for a in assignments:
            if "\n" in a or "=" not in a:
                raise ValueError(f"not a single KEY=value assignment: {a!r}")
        payload = "\n".join(assignments).encode()
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(
                        socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC
                    )
                    self._sock.setblocking(False)
                self._sock.sendto(payload, self._address)
            except OSError as exc:
                if not self._warned:
                    logger.warning("cannot notify systemd at %s: %s", self._socket_path, exc)
                    self._warned = True
                return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up is complete (systemd arms the watchdog now)."""
        extra = () if status is None else (f"STATUS={_one_line(status)}",)
        return self.notify("READY=1", *extra)

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        extra = () if status is None else (f"STATUS={_one_line(status)}",)
        return self.notify("STOPPING=1", *extra)

    def status(self, text: str) -> bool:
        """``STATUS=...``: one line shown by ``systemctl status``."""
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog_ping(self) -> bool:
        """``WATCHDOG=1``: keep-alive."""
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        """Close the socket (a later call opens a new one)."""
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


def _one_line(text: str) -> str:
    return " ".join(text.splitlines())


class Watchdog(AsyncResource):
    """Pings systemd's watchdog while the control loop keeps calling :meth:`feed`.

    notifier: where pings go (default :meth:`SystemdNotifier.from_env`). interval_s: seconds
    between pings; default half of ``$WATCHDOG_USEC`` (``None`` there and here: no pings).
    stall_timeout_s: the loop counts as stalled when it has not fed for this long, seconds;
    default ``interval_s``. clock: monotonic seconds.

    An async context manager that owns its ping task: ``__aexit__`` cancels and awaits it.
    Disabled (no task at all) when the notifier is disabled or there is no interval.
    :meth:`feed` is cheap and may be called from any thread.
    """

    def __init__(
        self,
        *,
        notifier: SystemdNotifier | None = None,
        interval_s: float | None = None,
        stall_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._notifier = SystemdNotifier.from_env() if notifier is None else notifier
        if interval_s is None:
            timeout_s = watchdog_interval_s()
            interval_s = None if timeout_s is None else timeout_s / 2.0
        if interval_s is not None and interval_s <= 0.0:
            raise ValueError("interval_s must be positive")
        self._interval_s = interval_s
        self._stall_timeout_s = interval_s if stall_timeout_s is None else stall_timeout_s
        if self._stall_timeout_s is not None and self._stall_timeout_s <= 0.0:
            raise ValueError("stall_timeout_s must be positive")
        self._clock = clock
        self._last_feed_s: float | None = None
        self._task: asyncio.Task[None] | None = None
        self.pings_sent = 0
        self.pings_withheld = 0

    @property
    def enabled(self) -> bool:
        """Whether pings will be sent (notify socket and interval both present)."""
        return self._notifier.enabled and self._interval_s is not None

    @property
    def interval_s(self) -> float | None:
        """Seconds between pings, or ``None`` when disabled."""
        return self._interval_s

    def feed(self) -> None:
        """Record that the control loop completed a sample (call once per sample)."""
        self._last_feed_s = self._clock()

    def fed_recently(self) -> bool:
        """Whether the loop has fed within ``stall_timeout_s``."""
        last = self._last_feed_s
        if last is None or self._stall_timeout_s is None:
            return False
        return self._clock() - last <= self._stall_timeout_s

    async def __aenter__(self) -> Self:
        if self.enabled and self._task is None:
            self._task = asyncio.create_task(self._ping_loop(), name="watchdog_ping_loop")
        return self

    async def aclose(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)

    async def _ping_loop(self) -> None:
        assert self._interval_s is not None
        stalled = False
        while True:
            await asyncio.sleep(self._interval_s)
            if self.fed_recently():
                if stalled:
                    logger.warning("control loop is feeding the watchdog again")
                    stalled = False
                if self._notifier.watchdog_ping():
                    self.pings_sent += 1
            elif self._last_feed_s is None:
                # Not started yet: systemd arms the watchdog only at READY=1, which the
                # daemon sends once the loop runs.
                self.pings_withheld += 1
            else:
                self.pings_withheld += 1
                if not stalled:
                    logger.error(
                        "control loop stalled (no sample for %.2f s); withholding systemd "
                        "watchdog pings",
                        self._clock() - self._last_feed_s,
                    )
                    stalled = True
