"""Release model against the LSTM by number of drops, on held-out masses (in-process, thrust).

    PYTHONPATH=. python benchmarks/learn_compare.py [--out /tmp/learn_compare.json]

24 training drops at 0.02…0.19 kg (seeds 1000+i) and 6 held-out drops at 0.035…0.175 kg
(seeds 7000+i), labels through the built-in thrust P̂ at hover 0.5 (the shipped weights'
P̂). For 3, 6, 12 and 24 evenly spread training drops: the release model and an LSTM (shipped
hyper-parameters, decimation 10) are fitted; their ‖d_p − label‖₂/‖label‖₂ on the held-out
drops is printed, and that of the shipped LSTM (85 drops).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt

from companion.control.design import builtin_thrust_design
from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.predictor.inference import Predictor, lstm_forward
from companion.predictor.labels import compute_label
from companion.predictor.release_model import fit_release_model

FloatArray = npt.NDArray[np.float64]


def main() -> int:
    from companion.predictor.train import TrainConfig, train_predictor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/learn_compare.json"))
    args = ap.parse_args()
    d = builtin_thrust_design(hover_thrust=0.5)
    num, den = list(d.p_hat.num), list(d.p_hat.den)

    def labels(masses: FloatArray, seed0: int) -> FloatArray:
        out = []
        for i, m in enumerate(masses):
            f = fly_drop(DropFlightConfig(mass_kg=float(m), seed=seed0 + i, settle_s=6.0,
                                          record_s=7.75))  # fmt: skip
            out.append(compute_label(f.trace(), num, den).d)
        return np.stack(out)

    train_m = np.round(np.linspace(0.02, 0.19, 24), 4)
    hold_m = np.array([0.035, 0.065, 0.095, 0.125, 0.145, 0.175])
    y_train, y_hold = labels(train_m, 1000), labels(hold_m, 7000)

    def errors(predict: object) -> list[float]:
        return [
            float(np.linalg.norm(predict(m) - y_hold[i]) / np.linalg.norm(y_hold[i]))  # type: ignore[operator]
            for i, m in enumerate(hold_m)
        ]

    rows: dict[str, dict[str, object]] = {}
    for n in (3, 6, 12, 24):
        idx = np.unique(np.round(np.linspace(0, 23, n)).astype(int))
        model, rep = fit_release_model(train_m[idx], y_train[idx], dt_s=0.01, mode="thrust",
                                       mass_range_kg=(0.01, 0.19))  # fmt: skip
        e_rm = errors(model.predict_unchecked)
        t0 = time.monotonic()
        res = train_predictor(train_m[idx], y_train[idx], dt_s=0.01, capacity_kg=0.19,
                              mode="thrust", config=TrainConfig(decimation=10, threads=1),
                              progress=False)  # fmt: skip
        p = Predictor(res.weights)
        e_l = errors(lambda m, p=p: p.upsample(lstm_forward(p.weights, p.encode(np.array([m]))))[0])
        rows[str(n)] = {"release_order": rep["order"], "release": e_rm, "lstm": e_l,
                        "lstm_train_s": time.monotonic() - t0}  # fmt: skip
        print(
            f"{n} drops: release (order {rep['order']}) mean {np.mean(e_rm):.3f} max "
            f"{np.max(e_rm):.3f} | LSTM mean {np.mean(e_l):.3f} max {np.max(e_l):.3f}"
        )
    e_s = errors(Predictor.load().predict)
    rows["shipped85"] = {"lstm": e_s}
    print(f"shipped LSTM (85 drops) mean {np.mean(e_s):.3f} max {np.max(e_s):.3f}")
    args.out.write_text(json.dumps({"hold_m": hold_m.tolist(), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
