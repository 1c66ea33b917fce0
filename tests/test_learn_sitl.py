"""The fit-your-vehicle workflow on the built-in SITL, every part in its own process: three
standard drops at three masses through the daemon → ``companion learn`` on their logs with a
design file → ``companion run --config base --config DIR/companion.toml`` → a hybrid drop at a
mass not flown beats the standard one (same SITL, same daemon config); and refinement after
every drop: three hybrid drops at one mass from a fit 30 % off, through the daemon."""

from __future__ import annotations

import json
import subprocess
import sys
import time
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
    tmp: Path,
    mass_kg: float,
    dob: str,
    configs: tuple[Path, ...] = (),
    attempts: int = 3,
    extra: str = "",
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
            sitl, work, extra=_ATTACHED + extra, configs=configs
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
            if "refine_after_drop = true" in extra and reply.get("completed"):
                deadline = time.monotonic() + 20.0  # the refinement runs after the reply
                while not status["learning"]["last_refinements"] and time.monotonic() < deadline:
                    time.sleep(0.2)
                    status = d.status()
            d.sigterm()
        if reply.get("completed"):
            return reply, status, d.log_files()
        assert reply.get("code") in _RETRY_CODES, f"{reply}"
    raise AssertionError(f"{mass_kg} kg {dob}: no complete drop in {attempts} flights: {reply}")


def _tail(d: DaemonHandle) -> str:
    return d.stderr_text()[-2000:]


@pytest.fixture(scope="module")
def standard_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path], Path]:
    """Three standard drops through the daemon; (work dir, logs, design file)."""
    tmp = tmp_path_factory.mktemp("learn_sitl")
    logs = []
    for m in TRAIN_MASSES_KG:
        reply, _, files = _fly_drop(tmp / f"std_{m:.2f}", m, "standard")
        assert reply["dob"] == "standard"
        logs.append(files[-1])
    events = [m for _, m in read_flight_log(logs[0]).get("/event", [])]
    start = next(e for e in events if e.get("kind") == "start")
    design = write_design_file(tmp / "design.json", hover_thrust=float(start["hover_thrust"]))
    return tmp, logs, design


def _learn(logs: list[Path], design: Path, out: Path, *extra: str) -> dict[str, Any]:
    """``companion learn`` in its own process; the JSON report."""
    p = subprocess.run(
        [sys.executable, "-m", "companion", "learn", *map(str, logs), "--design", str(design),
         "--out", str(out), "--masses", "0.12:0.14:0.005", "--json", *extra],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    return dict(json.loads(p.stdout.strip().splitlines()[-1]))


def test_learn_sitl_three_drops_then_hybrid_at_a_mass_not_flown(
    standard_logs: tuple[Path, list[Path], Path],
) -> None:
    """Three standard drops → learn → hybrid at 0.13 kg (not flown) under 0.6 × standard."""
    tmp, logs, design = standard_logs
    fit = tmp / "fit"
    report = _learn(logs, design, fit)
    assert report["n_drops"] == 3
    assert report["predictor"]["chosen"] == "release-model"
    fragment = fit / "companion.toml"
    std, _, _ = _fly_drop(tmp / "std_new", NEW_MASS_KG, "standard", (fragment,))
    hyb, status, _ = _fly_drop(tmp / "hyb_new", NEW_MASS_KG, "hybrid", (fragment,))
    assert status["learning"]["available"], status["learning"]
    assert hyb["dob"] == "hybrid"
    assert hyb["l2_m"] < 0.6 * std["l2_m"], (hyb, std)
    assert hyb["max_dev_m"] < std["max_dev_m"], (hyb, std)
    print(
        f"standard l2 {std['l2_m']:.4f} m, max {std['max_dev_m']:.4f} m; hybrid l2 "
        f"{hyb['l2_m']:.4f} m, max {hyb['max_dev_m']:.4f} m; ratio {hyb['l2_m'] / std['l2_m']:.3f}"
    )


def test_learn_sitl_refinement_from_a_fit_30_percent_off(
    standard_logs: tuple[Path, list[Path], Path],
) -> None:
    """A fit whose release model predicts 0.7 × the disturbance; three hybrid drops at 0.13 kg
    with ``predictor.refine_after_drop``: the third drop's l2 ≤ 0.6 × the first's, and the
    daemon's status shows that mass's refinements."""
    tmp, logs, design = standard_logs
    fit = tmp / "fit07"
    _learn(logs, design, fit, "--predictor-scale", "0.7")
    # released only once the vehicle sits within 1 cm of its reference: an offset at the release
    # decays whatever the learning signal does, and would blur three single drops' l2
    refine = (
        "[predictor]\nrefine_after_drop = true\n[hover]\ntolerance_m = 0.01\nmax_speed_m_s = 0.05\n"
    )
    l2 = []
    for j in range(3):
        r, status, _ = _fly_drop(
            tmp / f"refine_{j}", NEW_MASS_KG, "hybrid", (fit / "companion.toml",), extra=refine
        )
        l2.append(r["l2_m"])
        (entry,) = status["learning"]["refinements"]
        assert entry["mass_kg"] == pytest.approx(NEW_MASS_KG)
        assert entry["version"] == j + 1
    print(
        "refinement l2 per drop:", ", ".join(f"{v:.4f}" for v in l2), f"ratio {l2[2] / l2[0]:.3f}"
    )
    assert l2[2] <= 0.6 * l2[0], l2
