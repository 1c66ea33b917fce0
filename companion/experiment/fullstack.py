"""Step 6 through the whole product (``--stack full``): SITL process, daemon process, mission API.

Per case, in real time:

1. a plant file with the case's payload hooked (``payload_mass_kg``) and its seed is written
   and a fresh ``python -m sitl --plant FILE`` started on free loopback ports (UDP for the two
   MAVLink clients, TCP for zenoh) — a fresh SITL is how the payload is attached again;
2. ``python -m companion run --config FILE`` is started with a config pointing at that SITL,
   the experiment's design file (``control.design_file``: P̂, M, Q), the actuation mode, the
   default method and a per-case log directory; torch is never loaded in it;
3. the mission client (:mod:`mission.client`) sends ``takeoff(1.0)``, then
   ``drop(mass, dob=…, method=…)`` — the daemon validates, releases, records the 7.7 s window
   and replies with the metrics — and, with ``land=True``, ``land()``; every request is signed
   with a token made for the case (``<case>/mission.token``, mode 0600, the daemon's
   ``auth.token_file``), as on a vehicle;
   Before the daemon starts, the hooked payload is recorded in its state file
   (:meth:`~companion.daemon.state_store.StateStore.record_attached`, ``source="operator"``:
   the operator's confirmation after loading a payload), as the daemon refuses drops of a
   payload it does not know to be attached;
4. the daemon gets SIGTERM (control back to the autopilot, log finished), then the SITL.

With ``vehicle="px4"`` (``companion experiment --stack px4``) the vehicle of every case is
PX4 v1.16 SITL with its SIH simulator (:mod:`sitl.px4sih`, needs ``PX4_SITL_DIR``) instead of
``python -m sitl``: a fresh PX4 per case with ``SIH_MASS`` = vehicle + payload, which the rig
lowers by the payload when it sees the daemon's release command; the mission waits for PX4's
pre-arm checks (its EKF fuses the mocap the daemon forwards) before the take-off. The rig's
ground-truth log gives each case's peak rise after the release
(:func:`sitl.px4sih.peak.release_peak`).

The metrics are the daemon's own reply; the trace for the figures is read back from the
daemon's MCAP log. ``parallel`` cases run at once, each on its own ports (as many as there
are cores keeps every 100 Hz loop on time).

Each case's daemon runs its case's DOB setting (``control.dob``) from offboard entry, through
the hover and the drop, as an operator would configure it: the hybrid DOB hovers as the
standard one (same M, Q) and at the release keeps its state and starts d̂_l.

The hybrid DOB's learning signal comes from the daemon's own provider
(:mod:`companion.predictor.provider`) with the experiment's design file and step 4's predictor
(the config's ``predictor.weights``). Its cache is the run's
``<work_dir>/shared-state/learning_signals`` (``predictor.cache_dir`` of every daemon), filled
before the flights by :func:`prefill_signals` with the same design, predictor and the SITL's
hover thrust (what the daemon reads from the autopilot), so the keys match. Without a provider
the daemon refuses hybrid drops (``unsupported``) and the case is reported with that refusal.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.experiment.simstack import Case, CaseResult, case_trace
from sitl.config import PlantConfig
from sitl.process import (
    SitlHandle,
    SitlStartError,
    child_env,
    free_tcp_port,
    running_sitl,
    stop_process,
    wait_for_line,
)

__all__ = [
    "RETRY_CODES",
    "FullStackError",
    "FullStackOptions",
    "fly_case_full",
    "fly_cases_full",
]

#: Outcomes of a flight that say nothing about the DOB (the stack was not ready, a process
#: did not start, or the loop lost mocap and the failsafe ended the window): such a case is
#: flown again, up to ``FullStackOptions.max_attempts`` times, and ``attempts`` says so in
#: the report. A completed flight is never re-flown, whatever its metrics.
RETRY_CODES = frozenset({"failed", "not_hovering", "not_offboard", "failsafe", "aborted", "busy"})

_LOG = logging.getLogger(__name__)
_REPO = Path(__file__).resolve().parents[2]


class FullStackError(RuntimeError):
    """A process did not start or a mission command failed."""


@dataclass(frozen=True, slots=True)
class FullStackOptions:
    """design_file: the daemon design JSON. plant: base plant (payload and seed set per case).
    seeds: plant seed per mass. weights: predictor ``.npz`` (the daemons'
    ``predictor.weights``). hover_thrust: the SITL's ``MPC_THR_HOVER`` (normalised; what the
    daemons read, used to pre-fill their cache). work_dir: per-case files.
    log_dir: where the case logs are copied. parallel: cases at a time. land: land after the
    drop. takeoff_alt_m: m. timeout_s: per mission command, s. settle_s, steady_s: the
    daemon's ``hover.settle_s`` / ``hover.steady_s`` (s): the hover after offboard entry must
    have settled before the drop (the payload's weight makes the entry transient last
    several seconds; the daemon's 2 s default drops in it). max_attempts: flights per case
    when the outcome is one of :data:`RETRY_CODES`. vehicle: ``builtin`` (``python -m sitl``)
    or ``px4`` (the PX4 SIH rig, :mod:`sitl.px4sih`; its ``autopilot`` is px4). rig_args: more
    arguments of ``python -m sitl.px4sih`` (e.g. ``--ulog``, ``--instance``)."""

    design_file: Path
    plant: PlantConfig
    seeds: dict[float, int]
    mode: str
    autopilot: str
    weights: Path
    work_dir: Path
    log_dir: Path
    hover_thrust: float = 0.5
    parallel: int = 2
    signals: dict[str, npt.NDArray[np.float64]] | None = None
    land: bool = False
    takeoff_alt_m: float = 1.0
    timeout_s: float = 90.0
    settle_s: float = 8.0
    steady_s: float = 2.0
    max_attempts: int = 2
    vehicle: str = "builtin"
    rig_args: tuple[str, ...] = ()


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def _env() -> dict[str, str]:
    env = child_env()
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _cache_dir(opts: FullStackOptions) -> Path:
    """The learning-signal cache all daemons of the run share."""
    return opts.work_dir.resolve() / "shared-state" / "learning_signals"


def _write_token(path: Path) -> bytes:
    """A fresh random token in ``path`` (mode 0600, replaced if present)."""
    token = secrets.token_hex(16).encode()
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, token + b"\n")
    finally:
        os.close(fd)
    return token


async def _mission(
    case: Case, connect: str, opts: FullStackOptions, token: bytes
) -> dict[str, Any]:
    from mission import client

    r = await client.takeoff(
        opts.takeoff_alt_m, connect=connect, timeout_s=opts.timeout_s, token=token
    )
    if not r.accepted:
        raise FullStackError(f"takeoff refused: {r.code} {r.error}")
    rep = await client.drop(
        case.mass_kg,
        dob=case.dob,
        method=case.method,
        connect=connect,
        timeout_s=opts.timeout_s,
        token=token,
    )
    out = rep.model_dump(mode="json")
    if opts.land and rep.accepted:
        await client.land(connect=connect, timeout_s=opts.timeout_s, token=token)
    return out


def _fly_daemon(
    case: Case, sitl: SitlHandle, listen: str, env: dict[str, str], opts: FullStackOptions
) -> dict[str, Any]:
    """Start the case's daemon against ``sitl``, fly the mission, SIGTERM the daemon."""
    d = opts.work_dir / case.name
    method = case.method or "lifted"
    token = _write_token(d / "mission.token")
    (d / "daemon.toml").write_text(
        f'[vehicle]\nmavlink_url = "{sitl.mavsdk_url}"\nautopilot = "{opts.autopilot}"\n'
        f'[zenoh]\nconnect = ["{sitl.zenoh_endpoint}"]\nlisten = ["{listen}"]\n'
        f'[control]\nmode = "{opts.mode}"\nmethod = "{method}"\ndob = "{case.dob}"\n'
        f'design_file = "{opts.design_file.resolve()}"\n'
        f'[predictor]\nweights = "{opts.weights.resolve()}"\n'
        f'cache_dir = "{_cache_dir(opts)}"\n'
        f'[log]\ndirectory = "{(d / "logs").resolve()}"\n'
        f"[hover]\nsettle_s = {opts.settle_s!r}\nsteady_s = {opts.steady_s!r}\n"
        f'[state]\ndirectory = "{(d / "state").resolve()}"\n'
        f'[auth]\ntoken_file = "{(d / "mission.token").resolve()}"\n'
    )
    with (d / "daemon.log").open("w") as err:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(d / "daemon.toml")],
            cwd=_REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    try:
        if wait_for_line(daemon, "companion ready", 60.0) is None:
            raise FullStackError(f"{case.name}: daemon did not start; see {d / 'daemon.log'}")
        if opts.vehicle == "px4":
            from sitl.px4sih.process import wait_px4_ready

            try:  # PX4's EKF needs the mocap the daemon now forwards before it can arm
                wait_px4_ready(sitl, timeout_s=60.0)
            except TimeoutError as exc:
                raise FullStackError(f"{case.name}: {exc}") from exc
        return asyncio.run(_mission(case, listen, opts, token))
    finally:
        stop_process(daemon)


def fly_case_full(case: Case, opts: FullStackOptions) -> CaseResult:
    """One case (module docstring); raises :class:`FullStackError` if the stack fails."""
    from companion.flightlog import read_flight_log

    t0 = time.monotonic()
    d = opts.work_dir / case.name
    if d.exists():
        shutil.rmtree(d)
    (d / "logs").mkdir(parents=True)
    plant = opts.plant.model_copy(
        update={"payload_mass_kg": case.mass_kg, "seed": opts.seeds[case.mass_kg]}
    )
    plant = PlantConfig.model_validate(plant.model_dump())
    plant_file = d / "plant.toml"
    plant_file.write_text(
        "".join(f"{k} = {_toml_value(v)}\n" for k, v in plant.model_dump(mode="json").items())
    )
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    state_dir = (d / "state").resolve()
    from companion.daemon.state_store import StateStore

    # the operator's confirmation after hooking the payload (docs of state_store)
    StateStore(state_dir=state_dir, vehicle="drone1").record_attached(
        mass_kg=case.mass_kg, source="operator"
    )
    env = _env()
    sitl_log = d / "sitl.log"
    sitl_process: contextlib.AbstractContextManager[SitlHandle]
    if opts.vehicle == "px4":
        from sitl.px4sih.process import running_px4_sih

        sitl_process = running_px4_sih(
            payload_kg=case.mass_kg,
            events=d / "events.jsonl",
            truth_log=d / "truth.jsonl",
            rootfs=d / "px4-rootfs",
            stderr_path=sitl_log,
            env=env,
            extra_args=("--seed", str(opts.seeds[case.mass_kg]), *opts.rig_args),
        )
    else:
        sitl_process = running_sitl(
            autopilot=opts.autopilot,
            plant=plant_file,
            events=d / "events.jsonl",
            verbose=0,
            stderr_path=sitl_log,
            env=env,
            ready_timeout_s=30.0,
        )
    try:
        with sitl_process as sitl:
            rep = _fly_daemon(case, sitl, listen, env, opts)
    except SitlStartError as exc:
        raise FullStackError(f"{case.name}: SITL did not start; see {sitl_log}") from exc
    logs = sorted((d / "logs").glob("*.mcap"))
    log_path: Path | None = None
    trace: dict[str, npt.NDArray[np.float64]] = {}
    if logs:
        opts.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = opts.log_dir / f"{case.name}.mcap"
        shutil.copyfile(logs[-1], log_path)
        lg = read_flight_log(logs[-1])
        trace = case_trace([m for _, m in lg.get("/dob", [])], [m for _, m in lg.get("/event", [])])
    if not rep.get("accepted"):
        _LOG.error("%s refused: %s %s", case.name, rep.get("code"), rep.get("error"))
    nan = float("nan")

    def val(key: str) -> float:
        v = rep.get(key)
        return nan if v is None else float(v)

    res = CaseResult(
        case=case,
        l2_m=val("l2_m"),
        max_dev_m=val("max_dev_m"),
        ss_err_m=val("ss_err_m"),
        log=None if log_path is None else str(log_path),
        trace=trace,
        wall_time_s=time.monotonic() - t0,
        health={
            "code": rep.get("code"),
            "missed_samples": rep.get("missed_samples"),
            "max_sample_gap_s": rep.get("max_sample_gap_s"),
        },
    )
    if opts.vehicle == "px4" and (d / "truth.jsonl").exists():
        from sitl.px4sih.peak import release_peak

        res.health.update(release_peak(d / "truth.jsonl", d / "events.jsonl"))
    if not rep.get("accepted"):
        res.trace["refused"] = np.array([0.0])
        res.log = f"refused: {rep.get('code')}: {rep.get('error')}"
    return res


def prefill_signals(cases: list[Case], opts: FullStackOptions) -> dict[str, float]:
    """Fill the daemons' shared learning-signal cache (``<work_dir>/shared-state``) for every
    hybrid case with the daemon's own provider and config (what ``companion precompute``
    does), so no daemon solves an LMI while another vehicle flies in real time. Returns the
    seconds per ``method@mass``."""
    from companion.config import CompanionConfig
    from companion.predictor.cache import SignalCache
    from companion.predictor.provider import DaemonLearningSource

    times: dict[str, float] = {}
    cache = SignalCache(_cache_dir(opts))
    sources: dict[str, DaemonLearningSource] = {}
    for case in cases:
        if case.dob != "hybrid" or case.method is None:
            continue
        if case.method not in sources:
            cfg = CompanionConfig.model_validate(
                {
                    "control": {
                        "mode": opts.mode,
                        "method": case.method,
                        "design_file": str(opts.design_file.resolve()),
                    },
                    "predictor": {"weights": str(opts.weights.resolve())},
                }
            )
            sources[case.method] = DaemonLearningSource(
                cfg, cache=cache, hover_thrust=opts.hover_thrust
            )
        t0 = time.monotonic()
        sources[case.method].get(case.mass_kg, case.method)
        times[f"{case.method}@{case.mass_kg:g}"] = time.monotonic() - t0
    return times


def fly_cases_full(
    cases: list[Case], opts: FullStackOptions, *, say: Callable[[str], None] | None = None
) -> list[CaseResult]:
    """Fly every case, ``opts.parallel`` at a time; results in the order of ``cases``."""
    say = say or (lambda m: _LOG.info("%s", m))
    t0 = time.monotonic()
    done = [0]
    lock = threading.Lock()

    def attempt(case: Case) -> CaseResult:
        try:
            return fly_case_full(case, opts)
        except Exception as exc:  # one failed case must not lose the others
            _LOG.error("%s failed: %s", case.name, exc)
            nan = float("nan")
            return CaseResult(
                case=case,
                l2_m=nan,
                max_dev_m=nan,
                ss_err_m=nan,
                log=f"failed: {exc}",
                health={"code": "failed"},
            )

    def one(case: Case) -> CaseResult:
        res = attempt(case)
        n = 1
        while n < opts.max_attempts and res.health.get("code") in RETRY_CODES:
            _LOG.warning("%s: %s (%s); flying it again", case.name, res.health["code"], res.log)
            kept = opts.work_dir / f"{case.name}-attempt{n}"  # its files stay for inspection
            shutil.rmtree(kept, ignore_errors=True)
            with contextlib.suppress(OSError):
                (opts.work_dir / case.name).rename(kept)
            res = attempt(case)
            n += 1
        res.health["attempts"] = n
        with lock:
            done[0] += 1
            say(
                f"  full stack {done[0]}/{len(cases)}: {case.name}: l2 {res.l2_m:.4f} m, "
                f"max {res.max_dev_m:.4f} m ({res.wall_time_s:.0f} s; "
                f"{time.monotonic() - t0:.0f} s elapsed)"
            )
        return res

    if any(c.dob == "hybrid" for c in cases):
        try:
            pre = prefill_signals(cases, opts)
            say(f"  learning signals for the daemons: {sum(pre.values()):.1f} s")
        except Exception as exc:  # the daemon will then compute (or refuse) on its own
            _LOG.warning("could not pre-fill the daemons' learning-signal cache: %s", exc)
    with ThreadPoolExecutor(max_workers=max(1, opts.parallel)) as pool:
        return list(pool.map(one, cases))
