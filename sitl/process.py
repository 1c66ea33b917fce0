"""Run the real-time SITL (``python -m sitl``) in a subprocess on free loopback ports.

Used by the experiment's full stack (:mod:`companion.experiment.fullstack`) and by the tests
and benchmarks that need a real-time vehicle::

    from sitl.process import running_sitl

    with running_sitl(autopilot="px4", events=True) as sitl:
        url = sitl.mavsdk_url                     # "udpin://127.0.0.1:<free port>"
        events = sitl.read_events()

Free ports are found by binding port 0 (UDP for the two MAVLink client ports, TCP for the
zenoh listen port) and releasing it; the SITL then *sends* to the UDP ports, so the client
(MAVSDK ``udpin://``, pymavlink ``udpin:``) binds them. The process's stderr goes to
``stderr_path`` (default ``<tmp>/sitl-stderr.log``, :attr:`SitlHandle.stderr_path`), shown in
the error if it fails to start. :func:`wait_for_line` and :func:`stop_process` are the two
pieces it is made of, for other processes started the same way (the daemon's
``companion ready``).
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
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.errors import CompanionError

__all__ = [
    "READY_PREFIX",
    "SitlHandle",
    "SitlStartError",
    "child_env",
    "free_tcp_port",
    "free_udp_port",
    "running_sitl",
    "stop_process",
    "vehicle_process",
    "wait_for_line",
]

#: The start of the one line ``python -m sitl`` prints on stdout once it is ready.
READY_PREFIX = "SITL ready"
#: The folder that holds the ``sitl`` package (the working directory and ``PYTHONPATH`` root).
_ROOT = Path(__file__).resolve().parent.parent


class SitlStartError(CompanionError, RuntimeError):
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


def wait_for_line(proc: subprocess.Popen[str], prefix: str, timeout_s: float) -> str | None:
    """The first stdout line of ``proc`` that starts with ``prefix`` (stripped), or ``None``
    if none came within ``timeout_s`` (s, > 0) or the process closed its stdout first.

    The lines are read by a daemon thread, so a silent process cannot block the caller.
    """
    got: list[str] = []

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(prefix):
                got.append(line.strip())
                return

    thread = threading.Thread(target=reader, name="wait-ready", daemon=True)
    thread.start()
    thread.join(timeout_s)
    return got[0] if got else None


def stop_process(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    """SIGTERM ``proc`` if it still runs, SIGKILL it after ``timeout_s`` (s); close its stdout."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    if proc.stdout is not None:
        proc.stdout.close()


def child_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) with the ``sitl`` package's root first on
    ``PYTHONPATH``, so ``python -m sitl`` / ``python -m companion`` run this checkout."""
    env = dict(os.environ if base is None else base)
    parts = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if not parts or parts[0] != str(_ROOT):
        env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), *parts])
    return env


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


@contextlib.contextmanager
def vehicle_process(
    cmd: list[str],
    *,
    what: str,
    stderr_path: Path,
    env: Mapping[str, str] | None,
    ready_timeout_s: float,
    stop_timeout_s: float,
    log_tail_chars: int = 6000,
) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """Run a vehicle process (``cmd``, stderr to ``stderr_path``) until its ``SITL ready``
    line, yield ``(process, ready line)``, then stop it (SIGTERM, SIGKILL after
    ``stop_timeout_s``). No ready line within ``ready_timeout_s`` (s): :class:`SitlStartError`
    with the end of its stderr, naming ``what``."""
    with stderr_path.open("w", encoding="utf-8") as stderr_fh:
        proc = subprocess.Popen(
            cmd, cwd=_ROOT, env=child_env(env), stdout=subprocess.PIPE, stderr=stderr_fh,
            text=True,
        )  # fmt: skip
    try:
        ready_line = wait_for_line(proc, READY_PREFIX, ready_timeout_s)
        if ready_line is None:
            log = stderr_path.read_text(encoding="utf-8", errors="replace")
            raise SitlStartError(
                f"{what} did not print its ready line within {ready_timeout_s:.0f} s; "
                f"exit status {proc.poll()}; stderr:\n{log[-log_tail_chars:]}"
            )
        yield proc, ready_line
    finally:
        stop_process(proc, stop_timeout_s)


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
    verbose: int = 1,
    stderr_path: Path | None = None,
    env: Mapping[str, str] | None = None,
    ready_timeout_s: float = 20.0,
    stop_timeout_s: float = 10.0,
) -> Iterator[SitlHandle]:
    """Start ``python -m sitl`` on free ports, yield a :class:`SitlHandle`, then stop it.

    ``plant``: plant TOML (default: the built-in plant). ``events=True`` writes the events
    file into a fresh temporary directory, a path writes it there, ``False`` writes none.
    ``verbose``: how many ``-v`` (0 warnings, 1 info, 2 debug). ``stderr_path``: where the
    process logs (default: the temporary directory). ``env``: the process's environment
    (default ``os.environ``; :func:`child_env` puts this checkout on ``PYTHONPATH``).
    ``ready_timeout_s`` (s): how long to wait for the ``SITL ready`` line, else
    :class:`SitlStartError` (with the process's stderr). On exit the process gets SIGTERM
    (SIGKILL after ``stop_timeout_s``, s).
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
        ]  # fmt: skip
        if verbose > 0:
            cmd.append("-" + "v" * verbose)
        if plant is not None:
            cmd += ["--plant", str(plant)]
        if events_path is not None:
            cmd += ["--events", str(events_path)]
        if hover_thrust_estimator:
            cmd.append("--hover-thrust-estimator")
        cmd += list(extra_args)
        err_path = tmp_dir / "sitl-stderr.log" if stderr_path is None else stderr_path
        with vehicle_process(
            cmd,
            what="SITL",
            stderr_path=err_path,
            env=env,
            ready_timeout_s=ready_timeout_s,
            stop_timeout_s=stop_timeout_s,
        ) as (proc, ready_line):
            yield SitlHandle(
                mavlink_api_port=api_port,
                gcs_port=gcs_port,
                zenoh_endpoint=zenoh_endpoint,
                events_path=events_path,
                process=proc,
                subject=subject,
                autopilot=autopilot,
                sysid=sysid,
                stderr_path=err_path,
                ready_line=ready_line,
            )
