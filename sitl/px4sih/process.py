"""Run ``python -m sitl.px4sih`` in a subprocess on free loopback ports.

The counterpart of :func:`sitl.process.running_sitl` for the PX4 SIH rig, built from the
same pieces (:func:`~sitl.process.wait_for_line`, :func:`~sitl.process.stop_process`, free
ports, :func:`~sitl.process.child_env`) and yielding the same
:class:`~sitl.process.SitlHandle`, so whatever drives the built-in SITL (the daemon's
config, the mission client, ``tests/daemon_process.py``) drives PX4 unchanged::

    from sitl.px4sih.process import running_px4_sih

    with running_px4_sih(payload_kg=0.145) as sitl:
        url = sitl.mavsdk_url        # the daemon binds it; the rig's proxy sends to it
        wait_px4_ready(sitl)         # PX4's pre-arm checks pass (needs the vision forward)

``gcs_port`` of the handle receives PX4's GCS link (the rig forwards it). Instance ``i``
makes PX4 use UDP 14580+i and 18570+i; two rigs at once need different instances.
"""

from __future__ import annotations

import contextlib
import json
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from sitl.process import SitlHandle, free_tcp_port, free_udp_port, vehicle_process

__all__ = ["query_state", "running_px4_sih", "wait_px4_ready"]



@contextlib.contextmanager
def running_px4_sih(
    *,
    instance: int = 0,
    payload_kg: float = 0.0,
    vehicle_mass_kg: float = 1.0,
    estimator: str = "vision",
    params: Mapping[str, float | int] | None = None,
    events: bool | Path = True,
    truth_log: Path | None = None,
    subject: str = "drone1",
    rootfs: Path | None = None,
    extra_args: Sequence[str] = (),
    verbose: int = 1,
    stderr_path: Path | None = None,
    env: Mapping[str, str] | None = None,
    ready_timeout_s: float = 90.0,
    stop_timeout_s: float = 20.0,
) -> Iterator[SitlHandle]:
    """Start the rig on free ports, yield a :class:`SitlHandle`, then SIGTERM it.

    ``events=True`` writes the events file into a fresh temporary directory (as
    :func:`sitl.process.running_sitl`); ``rootfs`` defaults to ``<that dir>/rootfs``.
    ``params``: PX4 parameters at start. ``env`` must carry ``PX4_SITL_DIR`` (default: this
    process's environment). Raises :class:`SitlStartError` with the rig's stderr if no ready
    line comes within ``ready_timeout_s`` (s).
    """
    with tempfile.TemporaryDirectory(prefix=f"px4sih-{instance}-") as tmp:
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
            sys.executable, "-m", "sitl.px4sih",
            "--instance", str(instance),
            "--rootfs", str(rootfs or tmp_dir / "rootfs"),
            "--api-port", str(api_port),
            "--gcs-port", str(gcs_port),
            "--zenoh-listen", zenoh_endpoint,
            "--subject", subject,
            "--payload-kg", repr(payload_kg),
            "--vehicle-mass-kg", repr(vehicle_mass_kg),
            "--estimator", estimator,
        ]  # fmt: skip
        for name, value in (params or {}).items():
            cmd += ["--param", f"{name}={value}"]
        if verbose > 0:
            cmd.append("-" + "v" * verbose)
        if events_path is not None:
            cmd += ["--events", str(events_path)]
        if truth_log is not None:
            cmd += ["--truth-log", str(truth_log)]
        cmd += list(extra_args)
        err_path = tmp_dir / "px4sih-stderr.log" if stderr_path is None else stderr_path
        with vehicle_process(
            cmd,
            what="PX4 SIH rig",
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
                autopilot="px4",
                sysid=instance + 1,  # PX4's start script: MAV_SYS_ID = instance + 1
                stderr_path=err_path,
                ready_line=ready_line,
            )


def query_state(session: Any, handle: SitlHandle, timeout_s: float = 5.0) -> dict[str, Any]:
    """The rig's ``sitl/<subject>/state`` reply (retried while the queryable is not routed)."""
    deadline = time.monotonic() + timeout_s
    while True:
        for reply in session.get(handle.state_key, timeout=timeout_s):
            if reply.ok is not None:
                return dict(json.loads(reply.ok.payload.to_bytes()))
        if time.monotonic() > deadline:
            raise TimeoutError(f"no reply on {handle.state_key}")
        time.sleep(0.1)


def wait_px4_ready(handle: SitlHandle, *, timeout_s: float = 60.0) -> dict[str, Any]:
    """Wait until the rig reports ``px4_ready`` (pre-arm checks pass, local position); the
    state then. Raises :class:`TimeoutError` with the last state otherwise."""
    from companion.wire.session import open_session

    session = open_session(connect=[handle.zenoh_endpoint])
    try:
        deadline = time.monotonic() + timeout_s
        state: dict[str, Any] = {}
        while time.monotonic() < deadline:
            state = query_state(session, handle)
            if state.get("px4_ready"):
                return state
            time.sleep(0.5)
        raise TimeoutError(f"PX4 not ready after {timeout_s:.0f} s: {state}")
    finally:
        session.close()  # type: ignore[no-untyped-call]
