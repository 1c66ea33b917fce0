"""Test helper: run ``companion run`` in its own process against a running SITL.

Used by the fault-injection and restart tests (and ``benchmarks/soak.py``)::

    with running_sitl(plant=plant) as sitl:
        with running_daemon(sitl, tmp_path) as d:
            rc, reply = d.mission("takeoff", "1.0")
            d.fault({"fault": "mocap_dropout", "duration_s": 1.0})
            state = d.sitl_state()

The daemon's config is written to ``<tmp>/daemon.toml`` (MAVLink URL and zenoh endpoints of
the SITL, a free mission-API listen port, logs in ``<tmp>/logs``, state in ``<tmp>/state``)
plus ``extra`` TOML appended verbatim. Its stderr goes to ``<tmp>/daemon-stderr.log``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_process import SitlHandle, free_tcp_port, query_json

__all__ = ["DaemonHandle", "running_daemon", "start_daemon"]

REPO = Path(__file__).resolve().parent.parent


@dataclass
class DaemonHandle:
    """A running daemon process and how to talk to it."""

    sitl: SitlHandle
    process: subprocess.Popen[str]
    connect: str
    tmp: Path
    err_path: Path
    config_path: Path
    _session: Any = field(default=None, repr=False)

    @property
    def log_dir(self) -> Path:
        return self.tmp / "logs"

    @property
    def state_dir(self) -> Path:
        return self.tmp / "state"

    def session(self) -> Any:
        """One zenoh client session connected to the daemon and the SITL (reused)."""
        if self._session is None:
            from companion.wire.session import open_session

            self._session = open_session(connect=[self.connect, self.sitl.zenoh_endpoint])
        return self._session

    def close_session(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    def mission(self, *args: str, timeout_s: float = 60.0) -> tuple[int, dict[str, Any]]:
        """``python -m mission ARGS --json`` in its own process; (exit code, reply)."""
        cmd = [sys.executable, "-m", "mission", *args, "--connect", self.connect, "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=REPO)
        lines = p.stdout.strip().splitlines()
        if not lines:
            raise AssertionError(f"mission {args}: no output; stderr: {p.stderr[-2000:]}")
        return p.returncode, json.loads(lines[-1])

    def query(self, cmd: str, body: Mapping[str, Any], timeout_s: float = 30.0) -> dict[str, Any]:
        """A raw mission-API request body (e.g. signed, replayed) from a zenoh client."""
        s = self.session()
        for reply in s.get(
            f"companion/drone1/{cmd}", payload=json.dumps(dict(body)), timeout=timeout_s
        ):
            if reply.ok is not None:
                return dict(json.loads(reply.ok.payload.to_bytes()))
        raise AssertionError(f"no reply to {cmd}")

    def status(self) -> dict[str, Any]:
        return self.query("status", {"v": 1, "cmd": "status"}, timeout_s=5.0)

    def fault(self, request: Mapping[str, Any]) -> dict[str, Any]:
        """Inject a SITL fault (``sitl/<subject>/fault``)."""
        reply = query_json(self.session(), self.sitl.fault_key, dict(request))
        assert reply["accepted"], reply
        return dict(reply)

    def sitl_state(self) -> dict[str, Any]:
        """The SITL's truth state (``sitl/<subject>/state``)."""
        return dict(query_json(self.session(), self.sitl.state_key))

    def sigterm(self, timeout_s: float = 10.0) -> float:
        """SIGTERM the daemon; seconds until it exited."""
        t0 = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=timeout_s)
        return time.monotonic() - t0

    def sigkill(self) -> None:
        self.process.kill()
        self.process.wait(timeout=10)

    def log_files(self) -> list[Path]:
        return sorted(self.log_dir.glob("*.mcap"))

    def log(self) -> Any:
        """The newest MCAP flight log, read back (tolerant of a truncated file)."""
        from companion.flightlog import read_flight_log

        files = self.log_files()
        assert files, "no flight log"
        return read_flight_log(files[-1])

    def stderr_text(self) -> str:
        return self.err_path.read_text(encoding="utf-8", errors="replace")


def _config_text(sitl: SitlHandle, tmp: Path, listen: str, mode: str, extra: str) -> str:
    return (
        f'[vehicle]\nmavlink_url = "{sitl.mavsdk_url}"\n'
        f'[zenoh]\nconnect = ["{sitl.zenoh_endpoint}"]\nlisten = ["{listen}"]\n'
        f'[control]\nmode = "{mode}"\n[log]\ndirectory = "{tmp / "logs"}"\n'
        f'[state]\ndirectory = "{tmp / "state"}"\n{extra}'
    )


def start_daemon(
    sitl: SitlHandle,
    tmp: Path,
    *,
    mode: str = "thrust",
    extra: str = "",
    env: Mapping[str, str] | None = None,
    ready_timeout_s: float = 30.0,
    configs: Sequence[Path] = (),
) -> DaemonHandle:
    """Start ``python -m companion run`` and wait for its ``companion ready`` line.
    ``configs``: further config files, merged over the generated one (``--config`` again)."""
    tmp.mkdir(parents=True, exist_ok=True)
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp / "daemon.toml"
    cfg.write_text(_config_text(sitl, tmp, listen, mode, extra), encoding="utf-8")
    err = tmp / "daemon-stderr.log"
    penv = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    with err.open("a", encoding="utf-8") as err_fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(cfg)]
            + [a for c in configs for a in ("--config", str(c))],
            stdout=subprocess.PIPE,
            stderr=err_fh,
            text=True,
            cwd=REPO,
            env=penv,
        )
    assert proc.stdout is not None
    deadline = time.monotonic() + ready_timeout_s
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line or "companion ready" in line:
            break
    if "companion ready" not in line:
        proc.kill()
        proc.wait()
        raise AssertionError(f"daemon did not start: {err.read_text()[-3000:]}")
    return DaemonHandle(sitl, proc, listen, tmp, err, cfg)


@contextlib.contextmanager
def running_daemon(
    sitl: SitlHandle,
    tmp: Path,
    *,
    mode: str = "thrust",
    extra: str = "",
    env: Mapping[str, str] | None = None,
    configs: Sequence[Path] = (),
) -> Iterator[DaemonHandle]:
    """:func:`start_daemon`, killed (if still running) and its zenoh session closed on exit."""
    d = start_daemon(sitl, tmp, mode=mode, extra=extra, env=env, configs=configs)
    try:
        yield d
    finally:
        d.close_session()
        if d.process.poll() is None:
            d.process.kill()
            d.process.wait()
        if d.process.stdout is not None:
            d.process.stdout.close()
