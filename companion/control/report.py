"""Design report for the paper preset: computed facts about eq. (34) and our learning filters.

Everything is computed here, nothing copied from the paper: poles/zeros (``[re, im]`` lists),
DC gains, Q's −3 dB cutoff relative to DC, what the printed M equals, the printed T's poles and
unit-circle peak, the printed L evaluated on our F, our learning-filter designs, the section-2.3
checks, and an ``inconsistencies`` list of plain sentences where printed numbers disagree.

Frequency responses of the printed blocks are evaluated as polynomials in z⁻¹ so that the
non-causal printed M needs no realisation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .analysis import check_design, cutoff_hz
from .augment import build_T
from .learning import Method, design_learning_filter
from .lmi import hinf_norm_grid
from .lti import DiscreteLTI
from .preset import PaperPreset, paper_preset

__all__ = ["build_report", "format_report"]

_N_GRID = 20001
PAPER_T_BELOW_ONE_HZ = 6.4
PAPER_Q_CUTOFF_HZ = 10.0
_M_NAMES = {"p_hat_inverse": "P̂⁻¹", "q_p_hat_inverse": "Q·P̂⁻¹", "neither": "neither P̂⁻¹ nor Q·P̂⁻¹"}


def _pts(z: Sequence[complex] | NDArray[np.complex128]) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in sorted(z, key=lambda c: (-abs(c),
            np.real(c), np.imag(c)))]  # fmt: skip


def _resp(num: Sequence[float], den: Sequence[float], w: NDArray[np.float64], dt: float
          ) -> NDArray[np.complex128]:  # fmt: skip
    zi = np.exp(-1j * w * dt)
    n = np.polyval(np.asarray(num, dtype=float)[::-1], zi)
    d = np.polyval(np.asarray(den, dtype=float)[::-1], zi)
    return np.asarray(n / d, dtype=complex)


def _below_one_up_to_hz(mag: NDArray[np.float64], w: NDArray[np.float64]) -> float | None:
    """Highest f such that |T| < 1 on [0, f) (None if |T(1)| ≥ 1, Nyquist if always)."""
    idx = np.flatnonzero(mag >= 1.0)
    if idx.size == 0:
        return float(w[-1] / (2 * math.pi))
    if idx[0] == 0:
        return None
    return float(w[idx[0]] / (2 * math.pi))


def _rational_equal(
    n1: ArrayLike,
    d1: ArrayLike,
    n2: ArrayLike,
    d2: ArrayLike,
    tol: float = 1e-3,
) -> bool:
    """n1/d1 == n2/d2 (z⁻¹ polynomials) by cross-multiplication, relative tolerance ``tol``."""
    a = np.convolve(np.asarray(n1, dtype=float), np.asarray(d2, dtype=float))
    b = np.convolve(np.asarray(n2, dtype=float), np.asarray(d1, dtype=float))
    size = max(a.size, b.size)
    a, b = np.pad(a, (0, size - a.size)), np.pad(b, (0, size - b.size))
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), 1e-300)
    return bool(np.max(np.abs(a - b)) <= tol * scale)


def _lead(c: ArrayLike) -> int:
    """Index of the first non-zero coefficient (the z⁻ᵏ delay of a z⁻¹ polynomial)."""
    return int(np.flatnonzero(np.abs(np.asarray(c, dtype=float)) > 0)[0])


def _block(sys: DiscreteLTI) -> dict[str, Any]:
    return {"poles": _pts(sys.poles()), "zeros": _pts(sys.zeros()), "dc_gain": sys.dcgain()}


def build_report(
    methods: Sequence[Method] = ("paper", "weighted", "lifted"),
    preset: PaperPreset | None = None,
) -> dict[str, Any]:
    """The whole report as a JSON-friendly dict (see module docstring)."""
    pre = paper_preset() if preset is None else preset
    raw, dt = pre.raw, pre.dt_s
    w = np.linspace(0.0, math.pi / dt, _N_GRID)
    inc: list[str] = []
    out: dict[str, Any] = {"preset": "paper", "dt_s": dt}

    p = pre.p_hat
    zeros = p.zeros()
    out["p_hat"] = {**_block(p), "minimum_phase": bool(np.all(np.abs(zeros) < 1.0))}

    q_cut = cutoff_hz(pre.q)
    out["q"] = {**_block(pre.q), "cutoff_hz": q_cut,
                "dc_gain_db": 20 * math.log10(abs(pre.q.dcgain()))}  # fmt: skip
    if abs(q_cut - PAPER_Q_CUTOFF_HZ) > 0.5:
        inc.append(
            f"Q = 0.4425/(z − 0.3679) has its −3 dB point (relative to its DC gain "
            f"{pre.q.dcgain():.4f}) at {q_cut:.2f} Hz, not the 10 Hz stated in section 4.1"
        )

    # Printed M: compare with P̂⁻¹ and with Q·P̂⁻¹ (eq. 8), as polynomials in z⁻¹.
    pn, pd = raw["P_hat"]["num"], raw["P_hat"]["den"]
    qn, qd = raw["Q"]["num"], raw["Q"]["den"]
    mn, md = pre.m_printed_num_z_inv, pre.m_printed_den_z_inv
    is_pinv = _rational_equal(mn, md, pd, pn)
    is_qpinv = _rational_equal(mn, md, np.convolve(qn, pd), np.convolve(qd, pn))
    causal = _lead(md) <= _lead(mn)
    equals = "p_hat_inverse" if is_pinv else "q_p_hat_inverse" if is_qpinv else "neither"
    out["m_printed"] = {"causal": bool(causal), "equals": equals,
                        "preview_samples": max(0, _lead(md) - _lead(mn))}  # fmt: skip
    out["m_designed"] = {**_block(pre.m), "actions": list(pre.inverse.actions),
                         "num_z": pre.m.num.tolist(), "den_z": pre.m.den.tolist()}  # fmt: skip
    if equals != "q_p_hat_inverse":
        inc.append(
            f"printed M equals {_M_NAMES[equals]} (causal: {causal}), not "
            "M = Q·P̂⁻¹ of eq. (8); the design here uses the causal Q·P̂⁻¹"
        )

    # Printed T: poles, stability, unit-circle peak, where |T| < 1.
    tp = pre.t_printed
    tss = tp.to_ss()
    t_mag = np.abs(_resp(raw["T"]["num"], raw["T"]["den"], w, dt))
    t_poles = tp.poles()
    t_stable = bool(np.all(np.abs(t_poles) < 1.0))
    t_peak = hinf_norm_grid(tss.A, tss.B, tss.C, tss.D)
    t_below = _below_one_up_to_hz(t_mag, w)
    out["t_printed"] = {"poles": _pts(t_poles), "zeros": _pts(tp.zeros()), "stable": t_stable,
                        "hinf_norm": t_peak, "below_one_up_to_hz": t_below,
                        "dc_gain": tp.dcgain()}  # fmt: skip
    if not t_stable:
        bad = [f"{abs(z):.4f}" for z in t_poles if abs(z) >= 1.0]
        inc.append(f"printed T is unstable (pole moduli {', '.join(bad)} ≥ 1), although (27) "
                   "requires |λ_i(A_T)| < 1")  # fmt: skip

    # T rebuilt from the printed P̂, M, Q, L (nominal, C = 0): T = 1 + P̂L/(1 − Q + M P̂).
    P = _resp(pn, pd, w, dt)
    Q = _resp(qn, qd, w, dt)
    Lp = _resp(raw["L"]["num"], raw["L"]["den"], w, dt)
    rebuilt: dict[str, Any] = {}
    for name, M in (("m_printed", _resp(mn, md, w, dt)), ("m_q_p_hat_inverse", Q / P)):
        T = 1.0 + P * Lp / (1.0 - Q + M * P)
        rebuilt[name] = {
            "hinf_norm": float(np.max(np.abs(T))),
            "below_one_up_to_hz": _below_one_up_to_hz(np.abs(T), w),
            "max_abs_diff_to_printed": float(np.max(np.abs(T - _resp(raw["T"]["num"],
                                                                     raw["T"]["den"], w, dt)))),
            "max_mag_diff_to_printed": float(np.max(np.abs(np.abs(T) - t_mag))),
        }  # fmt: skip
    out["t_rebuilt"] = rebuilt
    d_pr = rebuilt["m_printed"]["max_abs_diff_to_printed"]
    d_qp = rebuilt["m_q_p_hat_inverse"]["max_abs_diff_to_printed"]
    if min(d_pr, d_qp) > 0.05:
        inc.append(
            f"printed T does not match T = 1 + P̂L/(1 − Q + M P̂) rebuilt from the printed P̂, Q, "
            f"L (C = 0): max |ΔT(e^jω)| = {d_pr:.3f} with the printed M and {d_qp:.3f} with "
            f"M = Q·P̂⁻¹ (magnitudes differ by up to "
            f"{rebuilt['m_printed']['max_mag_diff_to_printed']:.3f} with the printed M)"
        )
    claims = {"printed T": t_below, **{f"T rebuilt ({k})": v["below_one_up_to_hz"]
                                       for k, v in rebuilt.items()}}  # fmt: skip
    if all(v is None or abs(v - PAPER_T_BELOW_ONE_HZ) > 0.5 for v in claims.values()):
        txt = ", ".join(f"{k}: {'never' if v is None else f'{v:.2f} Hz'}" for k, v in
                        claims.items())  # fmt: skip
        inc.append(f"the claim '|T| < 1 below 6.4 Hz' is not reproduced; |T| < 1 holds up to "
                   f"{txt}")  # fmt: skip

    # Printed L on our F, beside our designs.
    T_pl = build_T(pre.F, pre.l_printed)
    pl_mag = np.abs(T_pl.freqresp(w))
    pl_norm = hinf_norm_grid(T_pl.A, T_pl.B, T_pl.C, T_pl.D)
    lf: dict[str, Any] = {
        "printed_L_on_F": {
            "hinf_norm_T": pl_norm,
            "T_stable": bool(T_pl.is_stable()),
            "below_one_up_to_hz": _below_one_up_to_hz(pl_mag, w),
            "L_dc_gain": pre.l_printed.dcgain(),
            "L_poles": _pts(pre.l_printed.poles()),
            "L_zeros": _pts(pre.l_printed.zeros()),
        }
    }
    for meth in methods:
        lf[meth] = design_learning_filter(meth, pre.F, dt_s=dt).report()
    out["learning_filter"] = lf
    if "paper" in lf and pl_norm > lf["paper"]["gamma"] * 1.01:
        inc.append(
            f"the printed L is not the optimum of (27) as stated: with it ‖T‖∞ = {pl_norm:.3f}, "
            f"while γ = {lf['paper']['gamma']:.4f} (L ≈ 0) is optimal because G is strictly "
            "proper and T(∞) = D_T = 1"
        )
    n_T = T_pl.A.shape[0]
    if n_T != 12:
        inc.append(f"with C = 0 (section 4) T of eq. (24) has {n_T} states ({pre.F.A.shape[0]} "
                   f"from F + {n_T - pre.F.A.shape[0]} from L), not the 12 stated")  # fmt: skip

    checks = check_design(pre.p_hat, None, pre.m, pre.q, inverse_actions=pre.inverse.actions)
    out["section_2_3"] = checks.to_dict()
    out["inconsistencies"] = inc
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list) and v and isinstance(v[0], list):
        return ", ".join(f"{a:.4g}{b:+.4g}j" if abs(b) > 1e-12 else f"{a:.4g}" for a, b in v)
    return str(v)


def format_report(rep: dict[str, Any]) -> str:
    """Readable text version of :func:`build_report`'s dict."""
    lines = [f"companion design report — preset {rep['preset']}, Ts = {rep['dt_s']} s", ""]
    for key in ("p_hat", "q", "m_printed", "t_printed"):
        lines.append(f"[{key}]")
        lines += [f"  {k}: {_fmt(v)}" for k, v in rep[key].items()]
    lines.append("[t_rebuilt from printed P̂, M, Q, L]")
    for name, r in rep["t_rebuilt"].items():
        lines.append(f"  {name}: " + ", ".join(f"{k}={_fmt(v)}" for k, v in r.items()))
    lines.append("[learning_filter]")
    for name, r in rep["learning_filter"].items():
        keys = (
            "gamma",
            "hinf_norm_T",
            "hinf_norm_1_plus_GL",
            "hinf_norm_weighted",
            "T_stable",
            "below_one_up_to_hz",
            "lifted_T_norm_after_first_sample",
            "design_time_s",
        )
        lines.append(f"  {name}: " + ", ".join(f"{k}={_fmt(r[k])}" for k in keys if k in r))
    sec = rep["section_2_3"]
    lines.append("[section 2.3]")
    lines.append(f"  minimum_phase={sec['minimum_phase']} original_stable="
                 f"{sec['original_stable']} nominal_stable={sec['nominal_stable']} "
                 f"‖H‖∞={_fmt(sec['h_inf_norm'])} small_gain_ok={sec['small_gain_ok']}"
                 )  # fmt: skip
    lines.append("[inconsistencies in the paper's printed numbers]")
    lines += [f"  - {s}" for s in rep["inconsistencies"]] or ["  (none)"]
    return "\n".join(lines)
