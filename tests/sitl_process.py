"""Test helper: run ``python -m sitl`` in a subprocess on free loopback ports.

Reusable by any test that needs a real-time vehicle (the SITL's own tests, the daemon's)::

    from tests.sitl_process import running_sitl, sitl_zenoh_session, query_json

    with running_sitl(autopilot="px4", events=True) as sitl:
        url = sitl.mavsdk_url                     # "udpin://127.0.0.1:<free port>"
        with sitl_zenoh_session(sitl) as session:
            state = query_json(session, sitl.state_key)
        events = sitl.read_events()

Free ports are found by binding port 0 (UDP for the two MAVLink client ports, TCP for the
zenoh listen port) and releasing it; the SITL then *sends* to the UDP ports, so the test's
client (MAVSDK ``udpin://``, pymavlink ``udpin:``) binds them. The process's stderr goes to
``<tmp>/sitl-stderr.log`` (``SitlHandle.stderr_path``), shown in the error if it fails to start.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "READY_PREFIX",
    "SitlHandle",
    "SitlStartError",
    "free_tcp_port",
    "free_udp_port",
    "query_json",
    "running_sitl",
    "sitl_zenoh_session",
]

READY_PREFIX = "SITL ready"
_REPO_ROOT = Path(__file__).resolve().parent.parent


class SitlStartError(RuntimeError):
    """The SITL process exited or did not print its ready line in time."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class SitlHandle:
    """A running SITL: where to reach it and what it writes."""

    mavlink_api_port: int
    gcs_port: int
    zenoh_endpoint: str
    events_path: Path | None
    process: subprocess.Popen[str]
    subject: str
    autopilot: str
    sysid: int
    stderr_path: Path
    ready_line: str

    @property
    def mavsdk_url(self) -> str:
        """MAVSDK connection URL of the API link."""
        return f"udpin://127.0.0.1:{self.mavlink_api_port}"

    @property
    def pymavlink_url(self) -> str:
        """pymavlink connection string of the API link."""
        return f"udpin:127.0.0.1:{self.mavlink_api_port}"

    @property
    def pymavlink_gcs_url(self) -> str:
        """pymavlink connection string of the GCS link."""
        return f"udpin:127.0.0.1:{self.gcs_port}"

    @property
    def pose_key(self) -> str:
        """zenoh key of the mocap poses."""
        return f"vicon/{self.subject}/pose"

    @property
    def fault_key(self) -> str:
        """zenoh key of the fault queryable."""
        return f"sitl/{self.subject}/fault"

    @property
    def state_key(self) -> str:
        """zenoh key of the truth-state queryable."""
        return f"sitl/{self.subject}/state"

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.process.poll() is None

    def read_events(self) -> list[dict[str, Any]]:
        """All events written so far (empty without an events file)."""
        if self.events_path is None or not self.events_path.exists():
            return []
        lines = self.events_path.read_text(encoding="utf-8").splitlines()
        return [json.loads(line) for line in lines if line.strip()]

    def stderr_text(self) -> str:
        """What the process logged so far."""
        return self.stderr_path.read_text(encoding="utf-8", errors="replace")


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    result: list[str] = []

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(READY_PREFIX):
                result.append(line.strip())
                return

    thread = threading.Thread(target=reader, name="sitl-ready", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if not result:
        raise SitlStartError(f"SITL did not print its ready line within {timeout_s:.0f} s")
    return result[0]


@contextlib.contextmanager
def running_sitl(
    *,
    autopilot: str = "px4",
    plant: Path | None = None,
    events: bool | Path = True,
    subject: str = "drone1",
    sysid: int = 1,
    hover_thrust_estimator: bool = False,
    extra_args: tuple[str, ...] = (),
    ready_timeout_s: float = 20.0,
    stop_timeout_s: float = 10.0,
) -> Iterator[SitlHandle]:
    """Start ``python -m sitl`` on free ports, yield a :class:`SitlHandle`, then stop it.

    ``events=True`` writes the events file into a fresh temporary directory, a path writes it
    there, ``False`` writes none. On exit the process gets SIGTERM (SIGKILL after
    ``stop_timeout_s``).
    """
    with tempfile.TemporaryDirectory(prefix="sitl-") as tmp:
        tmp_dir = Path(tmp)
        events_path: Path | None
        if events is True:
            events_path = tmp_dir / "events.jsonl"
        elif events is False:
            events_path = None
        else:
            events_path = Path(events)
        api_port, gcs_port = free_udp_port(), free_udp_port()
        zenoh_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        cmd = [
            sys.executable, "-m", "sitl",
            "--autopilot", autopilot,
            "--api-port", str(api_port),
            "--gcs-port", str(gcs_port),
            "--zenoh-listen", zenoh_endpoint,
            "--subject", subject,
            "--sysid", str(sysid),
            "-v",
        ]
        if plant is not None:
            cmd += ["--plant", str(plant)]
        if events_path is not None:
            cmd += ["--events", str(events_path)]
        if hover_thrust_estimator:
            cmd.append("--hover-thrust-estimator")
        cmd += list(extra_args)
        stderr_path = tmp_dir / "sitl-stderr.log"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(_REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])]
        )
        with stderr_path.open("w", encoding="utf-8") as stderr_fh:
            proc = subprocess.Popen(
                cmd, cwd=_REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=stderr_fh,
                text=True,
            )
        try:
            try:
                ready_line = _wait_ready(proc, ready_timeout_s)
            except SitlStartError as exc:
                log = stderr_path.read_text(encoding="utf-8", errors="replace")
                raise SitlStartError(f"{exc}; exit status {proc.poll()}; stderr:\n{log}") from exc
            yield SitlHandle(
                mavlink_api_port=api_port,
                gcs_port=gcs_port,
                zenoh_endpoint=zenoh_endpoint,
                events_path=events_path,
                process=proc,
                subject=subject,
                autopilot=autopilot,
                sysid=sysid,
                stderr_path=stderr_path,
                ready_line=ready_line,
            )
        finally:
            _stop(proc, stop_timeout_s)


def _stop(proc: subprocess.Popen[str], timeout_s: float) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    if proc.stdout is not None:
        proc.stdout.close()


@contextlib.contextmanager
def sitl_zenoh_session(handle: SitlHandle) -> Iterator[Any]:
    """A zenoh session connected to the SITL (closed on exit)."""
    from companion.zenoh_session import open_session

    session = open_session(connect=[handle.zenoh_endpoint])
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def query_json(session: Any, key: str, payload: Any = None, timeout_s: float = 5.0) -> Any:
    """Send one zenoh query (``payload`` JSON-encoded unless bytes) and decode the reply."""
    body = payload if isinstance(payload, bytes | None) else json.dumps(payload).encode()
    deadline = time.monotonic() + timeout_s
    while True:
        kwargs: dict[str, Any] = {"timeout": timeout_s}
        if body is not None:
            kwargs["payload"] = body
        for reply in session.get(key, **kwargs):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        if time.monotonic() > deadline:  # queryable not routed yet: retry briefly
            raise TimeoutError(f"no reply on {key}")
        time.sleep(0.1)
