"""sd_notify and the control-loop watchdog, against a real AF_UNIX datagram socket."""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.daemon.watchdog import SystemdNotifier, Watchdog, watchdog_interval_s


class FakeSystemd:
    """A bound datagram socket standing in for systemd's notify socket."""

    def __init__(self, address: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.setblocking(False)

    async def recv(self, timeout_s: float = 2.0) -> str:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(timeout_s):
            return (await loop.sock_recv(self.sock, 4096)).decode()

    def drain(self) -> list[str]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def fake_systemd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeSystemd]:
    path = tmp_path / "notify"
    fake = FakeSystemd(str(path))
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # 0.2 s -> a ping every 0.1 s
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    yield fake
    fake.close()


async def test_notifier_ready_status_stopping(fake_systemd: FakeSystemd) -> None:
    """READY=1, STATUS= and STOPPING=1 arrive as sd_notify datagrams."""
    n = SystemdNotifier.from_env()
    assert n.enabled
    assert n.ready()
    assert await fake_systemd.recv() == "READY=1"
    assert n.status("hovering\nalt 1.5 m")
    assert await fake_systemd.recv() == "STATUS=hovering alt 1.5 m"
    assert n.ready(status="up")
    assert await fake_systemd.recv() == "READY=1\nSTATUS=up"
    assert n.stopping()
    assert await fake_systemd.recv() == "STOPPING=1"
    assert n.watchdog_ping()
    assert await fake_systemd.recv() == "WATCHDOG=1"
    n.close()


async def test_notifier_abstract_namespace(monkeypatch: pytest.MonkeyPatch) -> None:
    """NOTIFY_SOCKET=@name addresses Linux's abstract socket namespace."""
    name = f"companion-test-{uuid.uuid4().hex}"
    fake = FakeSystemd(b"\0" + name.encode())
    try:
        monkeypatch.setenv("NOTIFY_SOCKET", f"@{name}")
        n = SystemdNotifier.from_env()
        assert n.ready()
        assert await fake.recv() == "READY=1"
        n.close()
    finally:
        fake.close()


async def test_notifier_noop_without_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without NOTIFY_SOCKET every call is a harmless no-op returning False."""
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = SystemdNotifier.from_env()
    assert not n.enabled
    assert not n.ready()
    assert not n.watchdog_ping()
    assert not n.stopping()
    assert not n.status("x")


async def test_notifier_never_raises_when_systemd_gone(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A vanished notify socket is logged once; sending returns False instead of raising."""
    n = SystemdNotifier(socket_path=str(tmp_path / "gone"))
    with caplog.at_level(logging.WARNING):
        assert not n.ready()
        assert not n.watchdog_ping()
    assert len([r for r in caplog.records if "cannot notify" in r.message]) == 1


async def test_notifier_refuses_injected_assignments(fake_systemd: FakeSystemd) -> None:
    """A raw assignment with a newline is refused (it would smuggle another assignment)."""
    n = SystemdNotifier.from_env()
    with pytest.raises(ValueError):
        n.notify("STATUS=ok\nREADY=1")
    with pytest.raises(ValueError):
        n.notify("READY")


def test_watchdog_interval_from_env() -> None:
    """WATCHDOG_USEC is read only for our PID, and only when it is a positive integer."""
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "7"}, pid=7) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "7"}, pid=8) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "zero"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None


async def _feed_for(watchdog: Watchdog, duration_s: float, period_s: float = 0.01) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + duration_s
    while loop.time() < end:
        watchdog.feed()
        await asyncio.sleep(period_s)


async def test_watchdog_pings_while_fed_and_stops_on_stall(
    fake_systemd: FakeSystemd, caplog: pytest.LogCaptureFixture
) -> None:
    """WATCHDOG=1 arrives every ~0.1 s while the loop feeds, and stops when it stalls."""
    async with Watchdog() as watchdog:
        assert watchdog.enabled
        assert watchdog.interval_s == pytest.approx(0.1)
        await _feed_for(watchdog, 0.6)
        fed = fake_systemd.drain()
        assert fed.count("WATCHDOG=1") >= 3, fed
        assert set(fed) == {"WATCHDOG=1"}
        # Stall: nothing feeds. Allow one in-flight ping, then silence.
        with caplog.at_level(logging.ERROR):
            await asyncio.sleep(0.25)
            fake_systemd.drain()
            await asyncio.sleep(0.5)
        assert fake_systemd.drain() == []
        assert watchdog.pings_withheld >= 3
        assert any("stalled" in r.message for r in caplog.records)
        # The loop recovers: pings resume.
        await _feed_for(watchdog, 0.35)
        assert "WATCHDOG=1" in fake_systemd.drain()


async def test_watchdog_no_pings_before_first_feed(fake_systemd: FakeSystemd) -> None:
    """Before the control loop has fed once, nothing is sent."""
    async with Watchdog() as watchdog:
        await asyncio.sleep(0.35)
        assert fake_systemd.drain() == []
        assert watchdog.pings_sent == 0


async def test_watchdog_task_cancelled_on_exit(fake_systemd: FakeSystemd) -> None:
    """Leaving the context cancels the ping task: no pings afterwards, no task left behind."""
    async with Watchdog() as watchdog:
        await _feed_for(watchdog, 0.3)
    before = {t.get_name() for t in asyncio.all_tasks()}
    assert "watchdog_ping_loop" not in before
    fake_systemd.drain()
    watchdog.feed()
    await asyncio.sleep(0.3)
    assert fake_systemd.drain() == []


async def test_watchdog_noop_without_notify_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    """No NOTIFY_SOCKET: the watchdog is disabled and starts no task; feed() still works."""
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.setenv("WATCHDOG_USEC", "200000")
    async with Watchdog() as watchdog:
        assert not watchdog.enabled
        assert "watchdog_ping_loop" not in {t.get_name() for t in asyncio.all_tasks()}
        watchdog.feed()
        assert watchdog.fed_recently()


async def test_watchdog_noop_without_watchdog_usec(
    fake_systemd: FakeSystemd, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Type=notify without WatchdogSec=: READY works, the watchdog sends nothing."""
    monkeypatch.delenv("WATCHDOG_USEC")
    async with Watchdog() as watchdog:
        assert not watchdog.enabled
        await _feed_for(watchdog, 0.2)
    assert fake_systemd.drain() == []


async def test_watchdog_stall_timeout_with_fake_clock(fake_systemd: FakeSystemd) -> None:
    """fed_recently follows stall_timeout_s on the injected monotonic clock."""
    now = [100.0]
    watchdog = Watchdog(interval_s=0.05, stall_timeout_s=0.5, clock=lambda: now[0])
    assert not watchdog.fed_recently()
    watchdog.feed()
    now[0] += 0.5
    assert watchdog.fed_recently()
    now[0] += 0.01
    assert not watchdog.fed_recently()
    with pytest.raises(ValueError):
        Watchdog(interval_s=0.0)
    with pytest.raises(ValueError):
        Watchdog(interval_s=1.0, stall_timeout_s=-1.0)
