"""Linear simulation on the paper preset: step input disturbance, ‖e‖₂ hybrid < standard < none."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.augment import simulate_actual_system, simulate_simulated_system
from companion.control.learning import Method, design_learning_filter
from companion.control.preset import paper_preset

N = 770  # 7.7 s at 0.01 s, as recorded after the drop


def _errors() -> dict[str, float]:
    pre = paper_preset()
    d = np.ones(N) * 0.1  # step input disturbance (DOB-channel units) at the drop instant
    none = -pre.p_hat.simulate(d)  # no DOB, C = 0: e = −P̂ d
    std = simulate_simulated_system(pre.p_hat, None, pre.m, pre.q, d)["e_p"]
    out = {"none": float(np.linalg.norm(none)), "standard": float(np.linalg.norm(std))}
    methods: tuple[Method, ...] = ("paper", "weighted", "lifted")
    for meth in methods:
        des = design_learning_filter(meth, pre.F, dt_s=pre.dt_s, horizon=N, norms=False)
        d_l = des.learning_signal(std)
        e_a = simulate_actual_system(pre.p_hat, None, pre.m, pre.q, d, d_l)["e_a"]
        out[meth] = float(np.linalg.norm(e_a))
    d_l = pre.l_printed.simulate(std)
    out["printed_L"] = float(
        np.linalg.norm(simulate_actual_system(pre.p_hat, None, pre.m, pre.q, d, d_l)["e_a"])
    )
    return out


@pytest.fixture(scope="module")
def errors() -> dict[str, float]:
    """‖e‖₂ (m) of each configuration, computed once."""
    return _errors()


def test_linear_sim_standard_beats_none(errors: dict[str, float]) -> None:
    """The standard DOB reduces ‖e‖₂ well below no DOB."""
    assert errors["standard"] < 0.5 * errors["none"]


def test_linear_sim_hybrid_weighted_lifted_beat_standard(errors: dict[str, float]) -> None:
    """Weighted, lifted and the printed L all reduce ‖e‖₂ below the standard DOB."""
    for meth in ("weighted", "lifted", "printed_L"):
        assert errors[meth] < 0.7 * errors["standard"], meth
    assert errors["lifted"] < errors["weighted"]  # preview beats causal


def test_linear_sim_paper_method_equals_standard(errors: dict[str, float]) -> None:
    """(27) as stated gives L ≈ 0, so hybrid-'paper' is the standard DOB to within 1 %."""
    assert errors["paper"] == pytest.approx(errors["standard"], rel=0.01)
    assert errors["paper"] < errors["none"]
