"""Test helper: in-process drop logs and a ``companion learn`` fit (tests/test_learn*.py)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from companion.cli import main as companion_main
from companion.config import CompanionConfig
from companion.control.design import builtin_thrust_design
from companion.control.law import ControlLaw
from companion.daemon.busy import CommandSlot
from companion.daemon.drop import DropSequence
from companion.daemon.state_store import PayloadState
from companion.flight.sim_drop import DropFlightConfig, fly_drop

__all__ = [
    "HOVER",
    "MASSES_KG",
    "RECORD_S",
    "StandInMocap",
    "drop_sequence",
    "fly_standard_drops",
    "learn_fit",
    "write_design_file",
]

#: What the daemon logs after the drop command before it replies: the 7.7 s window.
RECORD_S = 7.75
MASSES_KG = (0.06, 0.10, 0.16)
HOVER = 0.5  # the built-in SITL's MPC_THR_HOVER


def write_design_file(path: Path, mode: str = "thrust", hover_thrust: float = HOVER) -> Path:
    """The daemon's built-in thrust design as a design file (stand-in for identification)."""
    d = builtin_thrust_design(hover_thrust=hover_thrust)
    entry = {"P_hat": d.p_hat.to_json(), "Q": d.q.to_json(), "M": d.m.to_json()}
    path.write_text(
        json.dumps(
            {"sample_time_s": d.dt_s, "mode": mode, "hover_thrust": hover_thrust, mode: entry}
        )
    )
    return path


def fly_standard_drops(root: Path) -> list[Path]:
    """Standard-DOB drops at MASSES_KG, logs ending with the daemon's window."""
    logs = []
    for i, m in enumerate(MASSES_KG):
        p = root / f"standard_{m:.3f}.mcap"
        fly_drop(
            DropFlightConfig(mass_kg=m, seed=10 + i, settle_s=6.0, record_s=RECORD_S), log_path=p
        )
        logs.append(p)
    return logs


def learn_fit(root: Path, logs: list[Path]) -> Path:
    """``companion learn`` of ``logs`` with the built-in design file into ``root/fit``."""
    design = write_design_file(root / "design.json")
    out = root / "fit"
    rc = companion_main(
        ["learn", *map(str, logs), "--design", str(design), "--out", str(out),
         "--masses", "0.10:0.14:0.01,0.19"]
    )  # fmt: skip
    assert rc == 0
    return out


class StandInMocap:
    """Stands in for ``MocapInput``: only its measured rate."""

    def __init__(self, rate_hz: float) -> None:
        self._rate_hz = rate_hz

    def rate_hz(self) -> float:
        return self._rate_hz


def drop_sequence(
    cfg: CompanionConfig,
    design: Any,
    learning: Any,
    *,
    rate_hz: float | None = None,
    hover: Any = None,
    recorder: Any = None,
) -> DropSequence:
    """A DropSequence over stand-ins of a vehicle hovering in offboard with a payload (its
    log and state directories: the system's temporary directory, which exists and has room)."""
    tmp = Path(tempfile.gettempdir())
    cfg = cfg.model_copy(
        update={
            "log": cfg.log.model_copy(update={"directory": tmp}),
            "state": cfg.state.model_copy(update={"directory": tmp}),
        }
    )
    law = ControlLaw(cfg.law_config(), design, hover_thrust=HOVER)
    record = SimpleNamespace(payload=PayloadState.ATTACHED, drop_allowed=True, reason=None)
    return DropSequence(
        config=cfg,
        link=SimpleNamespace(state=SimpleNamespace(armed=True, flight_mode="OFFBOARD")),  # type: ignore[arg-type]
        vehicle=SimpleNamespace(),  # type: ignore[arg-type]
        sequencer=SimpleNamespace(law=law, controlling=True),  # type: ignore[arg-type]
        control=SimpleNamespace(),  # type: ignore[arg-type]
        failsafe=SimpleNamespace(reason=None),  # type: ignore[arg-type]
        hover=hover or SimpleNamespace(hovering=True),  # type: ignore[arg-type]
        payload=SimpleNamespace(released=False, record=record),  # type: ignore[arg-type]
        slot=CommandSlot(),
        recorder=recorder or SimpleNamespace(),  # type: ignore[arg-type]
        learning=learning,
        log_path=None,
        rate_hz=None if rate_hz is None else StandInMocap(rate_hz).rate_hz,
    )
