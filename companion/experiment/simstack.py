"""Step 6 in-process (``--stack sim``): the drops flown by
:func:`~companion.flight.sim_drop.fly_drop`.

The same :class:`~companion.control.law.ControlLaw`, design and learning signals as the
daemon, the SITL vehicle stepped in the same process, faster than real time; metrics by
:func:`companion.metrics.compute_drop_metrics` (the daemon's definitions). Every case of one
mass uses the same plant seed, so none, standard and hybrid see the same mocap noise and
release-delay draw. One MCAP log per case, in the daemon's schema.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from companion.control.design import DobDesign
from companion.wire.mission import DobSetting
from sitl.config import PlantConfig

__all__ = ["Case", "CaseResult", "case_trace", "fly_cases_sim", "make_cases"]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Case:
    """One drop of step 6: payload mass (kg), DOB setting and (hybrid only) method."""

    mass_kg: float
    dob: DobSetting
    method: str | None = None

    @property
    def name(self) -> str:
        """File-name tag, e.g. ``m0.095_hybrid_lifted``."""
        tail = f"_{self.method}" if self.method else ""
        return f"m{self.mass_kg:.3f}_{self.dob}{tail}"


@dataclass(slots=True)
class CaseResult:
    """Metrics (m) and the trace of one case (times from the release command, s)."""

    case: Case
    l2_m: float
    max_dev_m: float
    ss_err_m: float
    log: str | None
    trace: dict[str, FloatArray] = field(default_factory=dict)
    wall_time_s: float = 0.0
    #: full stack: the daemon's loop health over the window (``missed_samples``,
    #: ``max_sample_gap_s``), the reply ``code`` and the ``attempts`` flown
    health: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The report's ``cases`` entry."""
        return {
            "mass_kg": self.case.mass_kg,
            "dob": self.case.dob,
            "method": self.case.method,
            "l2_m": self.l2_m,
            "max_dev_m": self.max_dev_m,
            "ss_err_m": self.ss_err_m,
            "log": self.log,
            "wall_time_s": self.wall_time_s,
            **self.health,
        }


def make_cases(masses: list[float], methods: list[str]) -> list[Case]:
    """none, standard and hybrid-per-method for every mass."""
    out: list[Case] = []
    for m in masses:
        out += [Case(m, DobSetting.NONE), Case(m, DobSetting.STANDARD)]
        out += [Case(m, DobSetting.HYBRID, meth) for meth in methods]
    return out


def case_trace(dob: list[dict[str, Any]], events: list[dict[str, Any]]) -> dict[str, FloatArray]:
    """``t_s`` (from the drop command), ``z_m``, ``z_ref_m``, ``d_hat_a``, ``d_hat_l``,
    ``u_a2`` from ``/dob`` and ``/event`` message dicts, 1.5 s before to 8.5 s after the drop."""
    drops = [e for e in events if e.get("kind") == "drop_command"]
    if not drops or not dob:
        return {}
    t0 = float(drops[0]["t_s"])
    t = np.array([float(m["t_s"]) for m in dob]) - t0
    keep = (t >= -1.5) & (t <= 8.5)
    out = {"t_s": t[keep]}
    for name in ("z_m", "z_ref_m", "d_hat_a", "d_hat_l", "d_hat_o", "u_a2"):
        out[name] = np.array([float(m.get(name) or 0.0) for m in dob])[keep]
    return out


def fly_cases_sim(
    cases: list[Case],
    *,
    design: DobDesign,
    signals: dict[str, FloatArray],
    plant: PlantConfig,
    seeds: dict[float, int],
    log_dir: Path | None,
    companion: Any = None,
    progress: bool = True,
) -> list[CaseResult]:
    """Fly every case; ``signals[f"{method}_{mass:.4f}_d_l"]`` is the hybrid learning signal."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop

    results: list[CaseResult] = []
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    for case in tqdm(cases, desc="sim drops", unit="drop", disable=not progress):
        d_l = None
        if case.dob == "hybrid":
            d_l = signals[f"{case.method}_{case.mass_kg:.4f}_d_l"]
        cfg = DropFlightConfig(
            mass_kg=case.mass_kg,
            seed=seeds[case.mass_kg],
            mode=design.mode,
            dob=case.dob,
            plant=plant,
            design=design,
            d_l=d_l,
            method=case.method or "none",
            companion=companion,
        )
        path = None if log_dir is None else log_dir / f"{case.name}.mcap"
        f = fly_drop(cfg, log_path=path)
        rep = f.report
        results.append(
            CaseResult(
                case=case,
                l2_m=float(rep["l2_m"]),
                max_dev_m=float(rep["max_dev_m"]),
                ss_err_m=float(rep["ss_err_m"]),
                log=None if path is None else str(path),
                trace=case_trace(f.messages.get("/dob", []), f.messages.get("/event", [])),
                wall_time_s=f.wall_time_s,
            )
        )
        _LOG.info(
            "%s: l2 %.4f m, max %.4f m, ss %.4f m",
            case.name,
            rep["l2_m"],
            rep["max_dev_m"],
            rep["ss_err_m"],
        )
    return results
