"""``--trials N`` (with ``--stack sim``): robustness of the fixed design to plant variation.

The design (P̂, M, Q, L) and the learning signals stay those of the nominal run — as on a
real fleet, where one identification and one predictor serve vehicles that differ — while each
trial draws a plant (seeded, ``numpy.random.default_rng(seed·7919 + trial)``) uniformly within:

=============================  ==============================================
parameter                      bounds
=============================  ==============================================
``drone_mass_kg``              nominal ±10 %
``motor_time_constant_s``      nominal ×[0.6, 1.6]
``drag_coefficient``           nominal ×[0.5, 1.5] (linear rotor drag)
``drag_quadratic_coefficient`` nominal ×[0.5, 1.5]
``release_jitter_s``           [0, release_delay_s/2] (uniform ± jitter on the release delay)
``mocap_noise_m``              nominal ×[0.5, 2]
=============================  ==============================================

and a fresh plant seed (noise and release-delay draw). Each trial flies none, standard and
hybrid (the default method) at every mass in-process; the report gives the distribution
(median, 10th/90th percentile, min, max) of hybrid/standard and standard/none of l2 and of
the maximum deviation, per mass, and every trial's draw and metrics.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from companion.control.design import DobDesign
from companion.experiment.simstack import Case, fly_cases_sim
from companion.wire.mission import DobSetting
from sitl.config import PlantConfig

__all__ = ["BOUNDS", "draw_plant", "run_trials"]

_LOG = logging.getLogger(__name__)

#: Documented bounds (see the module docstring), as (kind, low, high).
BOUNDS: dict[str, tuple[str, float, float]] = {
    "drone_mass_kg": ("relative", 0.9, 1.1),
    "motor_time_constant_s": ("relative", 0.6, 1.6),
    "drag_coefficient": ("relative", 0.5, 1.5),
    "drag_quadratic_coefficient": ("relative", 0.5, 1.5),
    "release_jitter_s": ("fraction_of_release_delay", 0.0, 0.5),
    "mocap_noise_m": ("relative", 0.5, 2.0),
}


def draw_plant(nominal: PlantConfig, rng: np.random.Generator) -> PlantConfig:
    """One plant within :data:`BOUNDS` of ``nominal``."""
    upd: dict[str, Any] = {}
    base = nominal.model_dump()
    for name, (kind, lo, hi) in BOUNDS.items():
        u = float(rng.uniform(lo, hi))
        upd[name] = u * nominal.release_delay_s if kind != "relative" else u * float(base[name])
    upd["seed"] = int(rng.integers(0, 2**31 - 1))
    return PlantConfig.model_validate({**base, **upd})


def _stats(x: npt.NDArray[np.float64]) -> dict[str, float]:
    return {
        "median": float(np.median(x)),
        "p10": float(np.percentile(x, 10)),
        "p90": float(np.percentile(x, 90)),
        "min": float(np.min(x)),
        "max": float(np.max(x)),
        "mean": float(np.mean(x)),
    }


def run_trials(
    trials: int,
    *,
    design: DobDesign,
    signals: dict[str, npt.NDArray[np.float64]],
    plant: PlantConfig,
    masses: list[float],
    method: str,
    seed: int,
    companion: Any = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``trials`` trials (module docstring); the report's ``montecarlo`` entry."""
    rows: list[dict[str, Any]] = []
    for k in tqdm(range(trials), desc="monte carlo", unit="trial", disable=not progress):
        rng = np.random.default_rng(seed * 7919 + k)
        p = draw_plant(plant, rng)
        cases = [
            c
            for m in masses
            for c in (
                Case(m, DobSetting.NONE),
                Case(m, DobSetting.STANDARD),
                Case(m, DobSetting.HYBRID, method),
            )
        ]
        res = fly_cases_sim(
            cases,
            design=design,
            signals=signals,
            plant=p,
            seeds=dict.fromkeys(masses, p.seed),
            log_dir=None,
            companion=companion,
            progress=False,
        )
        draw = {name: float(getattr(p, name)) for name in BOUNDS}
        for m in masses:
            got = {r.case.dob: r for r in res if r.case.mass_kg == m}
            rows.append(
                {
                    "trial": k,
                    "mass_kg": m,
                    "plant": draw,
                    **{
                        f"{d}_{met}": getattr(got[d], met)
                        for d in DobSetting
                        for met in ("l2_m", "max_dev_m", "ss_err_m")
                    },
                }
            )
    summary: dict[str, Any] = {}
    for m in masses:
        sel = [r for r in rows if r["mass_kg"] == m]
        for met in ("l2_m", "max_dev_m"):
            h = np.array([r[f"hybrid_{met}"] for r in sel])
            s = np.array([r[f"standard_{met}"] for r in sel])
            n = np.array([r[f"none_{met}"] for r in sel])
            summary[f"{m:.3f} hybrid/standard {met}"] = _stats(h / s)
            summary[f"{m:.3f} standard/none {met}"] = _stats(s / n)
    _LOG.info("Monte Carlo: %d trials × %d masses", trials, len(masses))
    return {
        "trials": trials,
        "method": method,
        "bounds": {k: list(v) for k, v in BOUNDS.items()},
        "summary": summary,
        "rows": rows,
    }
