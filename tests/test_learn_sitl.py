"""The fit-your-vehicle workflow on the built-in SITL, every part in its own process: three
standard drops at three masses through the daemon → ``companion learn`` on their logs with a
design file → ``companion run --config base --config DIR/companion.toml`` → a hybrid drop at a
mass not flown beats the standard one (same SITL, same daemon config)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from daemon_process import REPO, DaemonHandle, running_daemon
from learn_helpers import write_design_file
from sitl_process import running_sitl

from companion.flightlog import read_flight_log

pytestmark = pytest.mark.slow

TRAIN_MASSES_KG = (0.06, 0.10, 0.16)
NEW_MASS_KG = 0.13
_ATTACHED = "[payload]\nassume_attached_on_start = true\n"


#: Outcomes of a loaded machine (the stale-mocap failsafe fired): the flight is flown again.
_RETRY_CODES = frozenset({"failsafe", "aborted", "not_hovering", "not_offboard"})


def _fly_drop(
    tmp: Path, mass_kg: float, dob: str, configs: tuple[Path, ...] = (), attempts: int = 3
) -> tuple[dict[str, Any], dict[str, Any], list[Path]]:
    """SITL with a payload of ``mass_kg``, a daemon, takeoff, one drop; (reply, status, logs).
    A flight cut short by the failsafe (CPU contention) is flown again, up to ``attempts``."""
    reply: dict[str, Any] = {}
    for attempt in range(attempts):
        work = tmp / f"try{attempt}"
        work.mkdir(parents=True, exist_ok=True)
        plant = work / "plant.toml"
        plant.write_text(f"payload_mass_kg = {mass_kg}\n")
        with running_sitl(plant=plant) as sitl, running_daemon(
            sitl, work, extra=_ATTACHED, configs=configs
        ) as d:  # fmt: skip
            rc, r = d.mission("takeoff", "1.0", "--timeout", "60", timeout_s=90)
            if rc != 0:
                assert r.get("code") in _RETRY_CODES, (r, _tail(d))
                reply = r
                continue
            rc, reply = d.mission(
                "drop", str(mass_kg), "--dob", dob, "--timeout", "60", timeout_s=90
            )
            status = d.status()
            d.sigterm()
        if reply.get("completed"):
            return reply, status, d.log_files()
        assert reply.get("code") in _RETRY_CODES, f"{reply}"
    raise AssertionError(f"{mass_kg} kg {dob}: no complete drop in {attempts} flights: {reply}")


def _tail(d: DaemonHandle) -> str:
    return d.stderr_text()[-2000:]


def test_learn_sitl_three_drops_then_hybrid_at_a_mass_not_flown(tmp_path: Path) -> None:
    """Three standard drops → learn → hybrid at 0.13 kg (not flown) under 0.6 × standard."""
    logs = []
    for m in TRAIN_MASSES_KG:
        reply, _, files = _fly_drop(tmp_path / f"std_{m:.2f}", m, "standard")
        assert reply["dob"] == "standard"
        logs.append(files[-1])
    events = [m for _, m in read_flight_log(logs[0]).get("/event", [])]
    start = next(e for e in events if e.get("kind") == "start")
    design = write_design_file(tmp_path / "design.json", hover_thrust=float(start["hover_thrust"]))
    fit = tmp_path / "fit"
    p = subprocess.run(
        [sys.executable, "-m", "companion", "learn", *map(str, logs), "--design", str(design),
         "--out", str(fit), "--masses", "0.12:0.14:0.005", "--json"],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    report = json.loads(p.stdout.strip().splitlines()[-1])
    assert report["n_drops"] == 3
    assert report["predictor"]["chosen"] == "release-model"
    fragment = fit / "companion.toml"
    std, _, _ = _fly_drop(tmp_path / "std_new", NEW_MASS_KG, "standard", (fragment,))
    hyb, status, _ = _fly_drop(tmp_path / "hyb_new", NEW_MASS_KG, "hybrid", (fragment,))
    assert status["learning"]["available"], status["learning"]
    assert hyb["dob"] == "hybrid"
    assert hyb["l2_m"] < 0.6 * std["l2_m"], (hyb, std)
    assert hyb["max_dev_m"] < std["max_dev_m"], (hyb, std)
    print(
        f"standard l2 {std['l2_m']:.4f} m, max {std['max_dev_m']:.4f} m; hybrid l2 "
        f"{hyb['l2_m']:.4f} m, max {hyb['max_dev_m']:.4f} m; ratio {hyb['l2_m'] / std['l2_m']:.3f}"
    )
