"""Start PX4 SITL with its SIH simulator, headless, from a build directory, and stop it.

The build directory is ``PX4_SITL_DIR`` (``build/px4_sitl_default`` of a PX4 v1.16 tree: it
holds ``bin/px4`` and ``etc``). Every start gets a fresh root file system (the working
directory ``-w``; PX4 keeps its parameters in ``<rootfs>/parameters.bson``, so a fresh one
means the airframe defaults), and parameters are set at start through PX4's environment
variables ``PX4_PARAM_<NAME>=<value>``.

PX4's console output goes to ``<rootfs>/px4-console.log``; a reader thread watches it for the
end of the start script. On Linux the child gets SIGKILL when the starting process dies
(``PR_SET_PDEATHSIG``), so a killed rig never leaves PX4 running.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from companion.errors import CompanionError

__all__ = [
    "PX4_SITL_DIR_ENV",
    "Px4Process",
    "Px4StartError",
    "px4_sitl_dir",
    "start_rig_command",
]

_log = logging.getLogger(__name__)

#: Environment variable naming the PX4 SITL build directory.
PX4_SITL_DIR_ENV = "PX4_SITL_DIR"
#: The airframe of PX4's SIH quadrotor X (``init.d-posix/airframes/10040_sihsim_quadx``).
SIH_QUADX_AUTOSTART = 10040
_STARTED_LINE = "Startup script returned successfully"
_PR_SET_PDEATHSIG = 1


class Px4StartError(CompanionError, RuntimeError):
    """PX4 could not be started (no build, it exited, or its start script did not end)."""


def px4_sitl_dir(env: Mapping[str, str] | None = None) -> Path | None:
    """The PX4 SITL build directory from ``PX4_SITL_DIR`` if it holds ``bin/px4``, else None."""
    value = (os.environ if env is None else env).get(PX4_SITL_DIR_ENV, "")
    if not value:
        return None
    path = Path(value)
    return path if (path / "bin" / "px4").is_file() else None


def start_rig_command(verbose: int) -> Path | None:
    """The common start of the rig's commands: logging at the ``-v`` level on stderr, and the
    PX4 build directory (``None``, with the error logged, if ``PX4_SITL_DIR`` names none)."""
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")  # fmt: skip
    sitl_dir = px4_sitl_dir()
    if sitl_dir is None:
        _log.error("%s must name a PX4 SITL build directory (with bin/px4)", PX4_SITL_DIR_ENV)
    return sitl_dir


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


class Px4Process:
    """One PX4 SITL process (SIH quadrotor X, headless) and its console log.

    ``sitl_dir``: the build directory. ``rootfs``: its working directory, emptied first.
    ``instance``: ``-i`` (PX4 then listens on UDP 18570+i for the GCS link and 14580+i for the
    API link). ``params``: parameter name → value, passed as ``PX4_PARAM_<NAME>``.
    """

    def __init__(
        self,
        *,
        sitl_dir: Path,
        rootfs: Path,
        instance: int = 0,
        params: Mapping[str, float | int] | None = None,
    ) -> None:
        if not (sitl_dir / "bin" / "px4").is_file():
            raise Px4StartError(f"{sitl_dir} has no bin/px4 (set {PX4_SITL_DIR_ENV})")
        if not 0 <= instance <= 9:
            raise Px4StartError(f"PX4 instance must be 0..9, got {instance}")
        self.sitl_dir = sitl_dir
        self.rootfs = rootfs
        self.instance = instance
        self.params = dict(params or {})
        self.console_path = rootfs / "px4-console.log"
        self._proc: subprocess.Popen[bytes] | None = None
        self._started = threading.Event()
        self._reader: threading.Thread | None = None
        self.lines_seen = 0

    @property
    def gcs_port(self) -> int:
        """PX4's local UDP port of the GCS link."""
        return 18570 + self.instance

    @property
    def api_port(self) -> int:
        """PX4's local UDP port of the onboard (API / offboard) link."""
        return 14580 + self.instance

    @property
    def sysid(self) -> int:
        """PX4's MAVLink system id: its start script sets MAV_SYS_ID to instance + 1."""
        return self.instance + 1

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def environment(self) -> dict[str, str]:
        """The environment PX4 is started with."""
        env = dict(os.environ)
        env.update(
            PX4_SYS_AUTOSTART=str(SIH_QUADX_AUTOSTART),
            PX4_SIMULATOR="sihsim",
            PX4_SIM_MODEL="sihsim_quadx",
            HEADLESS="1",
        )
        for name, value in self.params.items():
            env[f"PX4_PARAM_{name}"] = (
                repr(float(value)) if isinstance(value, float) else str(value)
            )
        return env

    def start(self, *, timeout_s: float = 60.0) -> None:
        """Start PX4 and wait (``timeout_s``, s) until its start script has returned."""
        if self.rootfs.exists():
            shutil.rmtree(self.rootfs)
        self.rootfs.mkdir(parents=True)
        cmd = [
            str(self.sitl_dir / "bin" / "px4"),
            "-d", str(self.sitl_dir / "etc"),
            "-w", str(self.rootfs),
            "-i", str(self.instance),
        ]  # fmt: skip
        _log.info("starting PX4: %s (params %s)", " ".join(cmd), self.params)
        self._proc = subprocess.Popen(
            cmd,
            cwd=self.rootfs,
            env=self.environment(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
        )
        self._reader = threading.Thread(target=self._read_console, name="px4-console", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + timeout_s
        while not self._started.wait(0.2):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                status = self._proc.poll()
                self.stop()
                raise Px4StartError(
                    f"PX4 start script did not finish within {timeout_s:.0f} s (exit status "
                    f"{status}); console:\n{self.console_tail()}"
                )
        _log.info("PX4 started (pid %s)", self._proc.pid)

    def _read_console(self) -> None:
        assert self._proc is not None
        assert self._proc.stdout is not None
        with self.console_path.open("wb") as fh:
            for raw in self._proc.stdout:
                fh.write(raw)
                fh.flush()
                self.lines_seen += 1
                if _STARTED_LINE.encode() in raw:
                    self._started.set()

    def console_tail(self, lines: int = 40) -> str:
        """The last ``lines`` lines PX4 printed."""
        try:
            text = self.console_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM PX4 (SIGKILL after ``timeout_s``, s); its exit status (None if not started)."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                _log.warning("PX4 did not stop on SIGTERM; killing it")
                proc.kill()
                proc.wait(5.0)
        if self._reader is not None:
            self._reader.join(2.0)
        if proc.stdout is not None:
            with contextlib.suppress(OSError):
                proc.stdout.close()
        return proc.returncode
