"""Refinement after every drop on the in-process plant: the figure and the numbers.

Three standard drops at 0.06, 0.10, 0.16 kg → ``companion learn`` (release model, thrust mode,
the built-in design as the design file) → the model scaled by ``--factor`` (0.7: each mass
gets the signal of a payload 30 % lighter) → ``--drops`` consecutive hybrid drops at
``--mass`` through the daemon's learning source with ``predictor.refine_after_drop`` on.

    PYTHONPATH=. python benchmarks/refine_sim.py --out /tmp/refine [--factor 0.7] [--mass 0.13]
    PYTHONPATH=. python benchmarks/refine_sim.py --out /tmp/refine_pos --mode position \
        --fit /tmp/learn_pos/fit      # a fit of benchmarks/learn_sim.py

Writes ``refine_sim.png`` (tracking error per drop; d_l per drop) and ``refine_sim.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from learn_helpers import HOVER, RECORD_S, fly_standard_drops, learn_fit

from companion.config import CompanionConfig
from companion.control.design import load_design_file
from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.predictor.cache import SignalCache
from companion.predictor.provider import DaemonLearningSource
from companion.predictor.release_model import ReleaseModel
from companion.wire.mission import ActuationMode, DobSetting


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--factor", type=float, default=0.7)
    ap.add_argument("--mass", type=float, default=0.13)
    ap.add_argument("--drops", type=int, default=3)
    ap.add_argument("--mode", choices=("thrust", "position"), default="thrust")
    ap.add_argument("--fit", type=Path, default=None, help="a learn output (default: made here)")
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    mode = ActuationMode(args.mode)
    fit = args.fit or learn_fit(out, fly_standard_drops(out))
    design = load_design_file(fit / "design.json", mode)
    cfg = CompanionConfig.model_validate(
        {"control": {"mode": mode}, "predictor": {"refine_after_drop": True}}
    )
    model = ReleaseModel.load(fit / "predictor.npz").scaled(args.factor)
    src = DaemonLearningSource(cfg, predictor=model, cache=SignalCache(out / "refine_cache"))
    src.bind(design, HOVER)
    std = fly_drop(
        DropFlightConfig(
            mass_kg=args.mass, seed=199, mode=mode, settle_s=6.0, record_s=RECORD_S, design=design
        )
    )
    rows = []
    traces = []
    for j in range(args.drops):
        d_l = src.get(args.mass, "lifted")
        f = fly_drop(
            DropFlightConfig(
                mass_kg=args.mass,
                seed=200 + j,
                mode=mode,
                dob=DobSetting.HYBRID,
                settle_s=6.0,
                record_s=RECORD_S,
                design=design,
                d_l=d_l,
                method="lifted",
            )
        )
        dob = f.messages["/dob"]
        t = np.array([m["t_s"] for m in dob])
        z = np.array([m["z_m"] for m in dob])
        zr = np.array([m["z_ref_m"] for m in dob])
        summary = src.after_drop(args.mass, "lifted", t_s=t, z_m=z, z_ref_m=zr,
                                 t_release_s=f.t_drop_s, l2_m=f.report["l2_m"])  # fmt: skip
        rows.append({"drop": j + 1, "l2_m": f.report["l2_m"], "max_dev_m": f.report["max_dev_m"],
                     "refinement": summary})  # fmt: skip
        traces.append((t - f.t_drop_s, z - zr, d_l))
        print(f"drop {j + 1}: l2 {f.report['l2_m']:.4f} m, max {f.report['max_dev_m']:.4f} m")
    ratio = rows[-1]["l2_m"] / rows[0]["l2_m"] if len(rows) >= 3 else None
    result = {
        "mass_kg": args.mass,
        "factor": args.factor,
        "standard_l2_m": std.report["l2_m"],
        "drops": rows,
        "third_over_first": rows[2]["l2_m"] / rows[0]["l2_m"] if len(rows) >= 3 else None,
    }
    print(f"standard l2 {std.report['l2_m']:.4f} m; last/first l2 {ratio}")
    (out / "refine_sim.json").write_text(json.dumps(result, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for (tt, e, d_l), r in zip(traces, rows, strict=True):
        sel = (tt >= -0.2) & (tt <= 7.7)
        ax1.plot(tt[sel], 1000 * e[sel], label=f"hybrid drop {r['drop']} (l2 {r['l2_m']:.3f} m)")
        ax2.plot(np.arange(d_l.size) * 0.01, d_l, label=f"d_l of drop {r['drop']}")
    ax1.set_ylabel("z − z_ref (mm)")
    ax1.set_title(
        f"{args.mass:g} kg, predictor ×{args.factor:g}: refinement after every drop "
        f"(standard DOB l2 {std.report['l2_m']:.3f} m)"
    )
    ax1.legend(fontsize=8)
    ax2.set_ylabel(f"d_l ({'thrust' if mode == 'thrust' else 'm'})")
    ax2.set_xlabel("time since the release command (s)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "refine_sim.png", dpi=110)
    print(f"wrote {out / 'refine_sim.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
