"""``companion learn`` on the in-process plant: three standard drops → fit → none / standard /
hybrid at masses not flown; the numbers of docs/fit-your-vehicle.md.

    PYTHONPATH=. python benchmarks/learn_sim.py --mode thrust --out /tmp/learn_thrust
    PYTHONPATH=. python benchmarks/learn_sim.py --mode position --identify --out /tmp/learn_pos

``--identify``: the design file comes from an identification flight of the empty vehicle
(``companion.experiment.identify``) instead of the built-in design of the mode.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from companion.cli import main as companion_main
from companion.config import CompanionConfig
from companion.control.design import design_for_mode, load_design_file
from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.predictor.provider import DaemonLearningSource
from companion.wire.mission import ActuationMode, DobSetting
from sitl.config import PlantConfig
from sitl.vehicle import SimVehicle

TRAIN_KG = (0.06, 0.10, 0.16)
RECORD_S = 7.75


def _design_file(mode: ActuationMode, identify: bool, out: Path, hover: float) -> Path:
    path = out / "design.json"
    if identify:
        from companion.control.design import TfCoeffs
        from companion.experiment.identify import fly_excitation
        from companion.experiment.identify import identify as fit_p_hat
        from companion.experiment.steps import design_step

        comp = CompanionConfig.model_validate({"control": {"mode": mode}})
        rec = fly_excitation(PlantConfig(payload_mass_kg=0.0, seed=0), mode=mode, companion=comp)
        ident = fit_p_hat(rec, companion=comp).to_json()
        p_hat = TfCoeffs.of(ident["P_hat"]["num"], ident["P_hat"]["den"])
        tmp = out / "design_step"
        design_step(p_hat, mode=mode, hover_thrust=hover, methods=["lifted"], companion=comp,
                    out_dir=tmp)  # fmt: skip
        data = json.loads((tmp / "design.json").read_text())
    else:
        d = design_for_mode(mode, hover_thrust=hover)
        data = {
            "sample_time_s": d.dt_s,
            mode: {"P_hat": d.p_hat.to_json(), "Q": d.q.to_json(), "M": d.m.to_json()},
        }
    data.update(mode=str(mode), hover_thrust=hover)
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("thrust", "position"), default="thrust")
    ap.add_argument("--identify", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--masses", default="0.13,0.19,0.04", help="masses to fly, kg")
    args = ap.parse_args()
    mode = ActuationMode(args.mode)
    out: Path = args.out
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    hover = float(SimVehicle(PlantConfig(), autopilot="px4").params.get("MPC_THR_HOVER"))
    design_path = _design_file(mode, args.identify, out, hover)
    logs = []
    for i, m in enumerate(TRAIN_KG):  # standard drops with the mode's built-in design
        p = out / f"standard_{m:.3f}.mcap"
        fly_drop(DropFlightConfig(mass_kg=m, seed=10 + i, mode=mode, settle_s=6.0,
                                  record_s=RECORD_S), log_path=p)  # fmt: skip
        logs.append(str(p))
    fit = out / "fit"
    if companion_main(["learn", *logs, "--design", str(design_path), "--out", str(fit)]) != 0:
        return 1
    design = load_design_file(fit / "design.json", mode)
    src = DaemonLearningSource(
        CompanionConfig.model_validate(
            {
                "control": {"mode": mode},
                "predictor": {
                    "manifest": str(fit / "manifest.json"),
                    "weights": str(fit / "predictor.npz"),
                    "cache_dir": str(fit / "signals"),
                },
            }
        )
    )
    src.bind(design, hover)
    rows = []
    for m in (float(v) for v in args.masses.split(",")):
        r: dict[str, float] = {"mass_kg": m}
        for dob in (DobSetting.NONE, DobSetting.STANDARD, DobSetting.HYBRID):
            f = fly_drop(
                DropFlightConfig(
                    mass_kg=m, seed=77, mode=mode, dob=dob, settle_s=6.0, record_s=RECORD_S,
                    design=design, method="lifted",
                    d_l=src.get(m, "lifted") if dob == "hybrid" else None,
                )
            )  # fmt: skip
            r[f"{dob}_l2_m"] = f.report["l2_m"]
            r[f"{dob}_max_dev_m"] = f.report["max_dev_m"]
        r["hybrid_over_standard"] = r["hybrid_l2_m"] / r["standard_l2_m"]
        rows.append(r)
        print(
            f"{m:g} kg: none {r['none_l2_m']:.3f}, standard {r['standard_l2_m']:.3f}, hybrid "
            f"{r['hybrid_l2_m']:.3f} m l2; hybrid/standard {r['hybrid_over_standard']:.2f}"
        )
    (out / "learn_sim.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
