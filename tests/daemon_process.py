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

Authentication: with ``token`` the daemon gets it as ``<tmp>/mission.token`` (mode 0600,
``[auth] token_file``, plus ``auth_toml`` lines in that table), :meth:`DaemonHandle.mission`
passes ``--token-file`` and :meth:`DaemonHandle.status` / :meth:`DaemonHandle.query` sign
(``sign=False`` for a raw body).
Without a token (and no ``[auth]`` table in ``extra``) the config says ``[auth] required =
false``, as a developer on loopback would.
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
    token: bytes | None = field(default=None, repr=False)
    _session: Any = field(default=None, repr=False)

    @property
    def token_file(self) -> Path | None:
        return self.tmp / "mission.token" if self.token is not None else None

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
        """``python -m mission ARGS --json`` in its own process; (exit code, reply). With the
        handle's token and no ``--token-file`` in ``args``, the token file is passed."""
        cmd = [sys.executable, "-m", "mission", *args, "--connect", self.connect, "--json"]
        if self.token_file is not None and "--token-file" not in args:
            cmd += ["--token-file", str(self.token_file)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=REPO)
        lines = p.stdout.strip().splitlines()
        if not lines:
            raise AssertionError(f"mission {args}: no output; stderr: {p.stderr[-2000:]}")
        return p.returncode, json.loads(lines[-1])

    def query(
        self,
        cmd: str,
        body: Mapping[str, Any],
        timeout_s: float = 30.0,
        *,
        sign: bool | None = None,
    ) -> dict[str, Any]:
        """A mission-API request body from a zenoh client; signed with the handle's token
        when ``sign`` (default: when the handle has a token and the body no ``auth``)."""
        if sign is None:
            sign = self.token is not None and "auth" not in body
        if sign:
            from companion.wire.signing import sign_request

            assert self.token is not None, "no token to sign with"
            body = sign_request(body, self.token, vehicle="drone1")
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


def _config_text(
    sitl: SitlHandle,
    tmp: Path,
    listen: str,
    mode: str,
    extra: str,
    token: bytes | None,
    auth_toml: str = "",
    control: str = "",
) -> str:
    if token is not None:
        token_file = tmp / "mission.token"
        token_file.unlink(missing_ok=True)
        fd = os.open(token_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.write(fd, token + b"\n")
        os.close(fd)
        extra = f'[auth]\ntoken_file = "{token_file}"\n{auth_toml}{extra}'
    elif "[auth]" not in extra:
        extra = f"[auth]\nrequired = false\n{extra}"
    return (
        f'[vehicle]\nmavlink_url = "{sitl.mavsdk_url}"\n'
        f'[zenoh]\nconnect = ["{sitl.zenoh_endpoint}"]\nlisten = ["{listen}"]\n'
        f'[control]\nmode = "{mode}"\n{control}[log]\ndirectory = "{tmp / "logs"}"\n'
        f'[state]\ndirectory = "{tmp / "state"}"\n{extra}'
    )


def start_daemon(
    sitl: SitlHandle,
    tmp: Path,
    *,
    mode: str = "thrust",
    extra: str = "",
    control: str = "",
    env: Mapping[str, str] | None = None,
    ready_timeout_s: float = 30.0,
    token: bytes | None = None,
    argv: list[str] | None = None,
    auth_toml: str = "",
    configs: Sequence[Path] = (),
) -> DaemonHandle:
    """Start ``python -m companion run`` (or ``argv`` + ``--config FILE``) and wait for its
    ``companion ready`` line (``control``: more ``[control]`` keys, TOML lines; ``configs``:
    further config files, merged over the generated one, ``--config`` again)."""
    tmp.mkdir(parents=True, exist_ok=True)
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp / "daemon.toml"
    cfg.write_text(
        _config_text(sitl, tmp, listen, mode, extra, token, auth_toml, control), encoding="utf-8"
    )
    err = tmp / "daemon-stderr.log"
    penv = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    with err.open("a", encoding="utf-8") as err_fh:
        proc = subprocess.Popen(
            [*(argv or [sys.executable, "-m", "companion", "run"]), "--config", str(cfg)]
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
    return DaemonHandle(sitl, proc, listen, tmp, err, cfg, token)


@contextlib.contextmanager
def running_daemon(
    sitl: SitlHandle,
    tmp: Path,
    *,
    mode: str = "thrust",
    extra: str = "",
    control: str = "",
    env: Mapping[str, str] | None = None,
    token: bytes | None = None,
    argv: list[str] | None = None,
    auth_toml: str = "",
    configs: Sequence[Path] = (),
) -> Iterator[DaemonHandle]:
    """:func:`start_daemon`, killed (if still running) and its zenoh session closed on exit."""
    d = start_daemon(
        sitl,
        tmp,
        mode=mode,
        extra=extra,
        control=control,
        env=env,
        token=token,
        argv=argv,
        auth_toml=auth_toml,
        configs=configs,
    )
    try:
        yield d
    finally:
        d.close_session()
        if d.process.poll() is None:
            d.process.kill()
            d.process.wait()
        if d.process.stdout is not None:
            d.process.stdout.close()
