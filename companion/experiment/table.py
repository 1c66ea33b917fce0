"""The results table in the manner of the paper's section 4.2, with the paper's numbers beside.

The paper's 2-norms (0.8984 / 0.2574 / 0.1468 at 95 g; 1.3410 / 0.2742 / 0.1971 at 145 g) agree
with no single normalisation of ``√Σ e²`` over the 7.7 s window at 100 Hz (nor with a
``√(Ts·Σ e²)`` or RMS variant) given its own maximum deviations, and its drone and SITL
differ from ours, so absolute values are not comparable: **compare the ratios**
hybrid/standard and standard/none, which the table prints for both.
"""

from __future__ import annotations

import math
from typing import Any

from companion.control.preset import load_eq34

__all__ = ["COMPARE_NOTE", "markdown_table", "paper_results", "ratios", "text_table"]

COMPARE_NOTE = (
    "The paper's 2-norms agree with no single normalisation, so absolute values cannot be "
    "matched: compare the ratios hybrid/standard and standard/none."
)


def paper_results() -> dict[str, Any]:
    """``results`` of ``companion/data/eq34.json`` (keys "0.095", "0.145")."""
    res: dict[str, Any] = load_eq34()["results"]
    return res


def _paper(mass_kg: float, metric: str, dob: str) -> float | None:
    key = {"l2_m": "l2_norm", "max_dev_m": "max_deviation_m", "ss_err_m": "steady_state_error_m"}
    row = paper_results().get(f"{mass_kg:.3f}")
    if row is None:
        return None
    val = row[key[metric]].get(dob)
    return None if val is None else float(val)


def _find(
    cases: list[dict[str, Any]], mass: float, dob: str, method: str | None
) -> dict[str, Any] | None:
    for c in cases:
        if abs(c["mass_kg"] - mass) < 1e-9 and c["dob"] == dob and c.get("method") == method:
            return c
    return None


def ratios(cases: list[dict[str, Any]], default_method: str) -> list[dict[str, Any]]:
    """Per mass and hybrid method: hybrid/standard and standard/none of l2 and max deviation,
    ours and the paper's (the paper has one hybrid; it is compared with every method)."""
    out: list[dict[str, Any]] = []
    masses = sorted({float(c["mass_kg"]) for c in cases})
    methods = sorted({str(c["method"]) for c in cases if c["dob"] == "hybrid"})
    for m in masses:
        none, std = _find(cases, m, "none", None), _find(cases, m, "standard", None)
        for meth in methods:
            hyb = _find(cases, m, "hybrid", meth)
            row: dict[str, Any] = {"mass_kg": m, "method": meth, "default": meth == default_method}
            if hyb is not None and hyb.get("failed"):
                row["failed"] = True
            for metric in ("l2_m", "max_dev_m"):
                ps, pn, ph = (_paper(m, metric, d) for d in ("standard", "none", "hybrid"))
                row[f"hybrid_over_standard_{metric}"] = (
                    hyb[metric] / std[metric]
                    if hyb and hyb.get(metric) is not None and std and std[metric] > 0
                    else None
                )
                row[f"standard_over_none_{metric}"] = (
                    std[metric] / none[metric] if std and none and none[metric] > 0 else None
                )
                row[f"paper_hybrid_over_standard_{metric}"] = ph / ps if ph and ps else None
                row[f"paper_standard_over_none_{metric}"] = ps / pn if ps and pn else None
            out.append(row)
    return out


def _f(x: Any, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{nd}f}"


def _label(case: dict[str, Any]) -> str:
    label = str(case["dob"]) + (f" ({case['method']})" if case.get("method") else "")
    return label + (" FAILED" if case.get("failed") else "")


def _notes(report: dict[str, Any]) -> list[str]:
    """The report's notes, and one per case flown more than once (full stack)."""
    notes = list(report.get("notes", []))
    for c in report["cases"]:
        if c.get("attempts", 1) > 1:
            notes.append(
                f"{c['mass_kg']:.3f} kg {_label(c)} was flown {c['attempts']} times: an earlier "
                "flight did not complete (the stack, not the DOB, failed); its last flight is shown"
            )
    return notes


def _case_rows(report: dict[str, Any]) -> list[list[str]]:
    rows = []
    for c in report["cases"]:
        rows.append(
            [
                f"{c['mass_kg']:.3f}",
                _label(c),
                _f(c["l2_m"]),
                _f(_paper(c["mass_kg"], "l2_m", c["dob"])),
                _f(c["max_dev_m"]),
                _f(_paper(c["mass_kg"], "max_dev_m", c["dob"]), 3),
                _f(c["ss_err_m"]),
                _f(_paper(c["mass_kg"], "ss_err_m", c["dob"]), 2),
            ]
        )
    return rows


def _ratio_rows(report: dict[str, Any]) -> list[list[str]]:
    rows = []
    for r in report["ratios"]:
        rows.append(
            [
                f"{r['mass_kg']:.3f}",
                r["method"]
                + (" *" if r["default"] else "")
                + (" FAILED" if r.get("failed") else ""),
                _f(r["hybrid_over_standard_l2_m"], 3),
                _f(r["paper_hybrid_over_standard_l2_m"], 3),
                _f(r["standard_over_none_l2_m"], 3),
                _f(r["paper_standard_over_none_l2_m"], 3),
                _f(r["hybrid_over_standard_max_dev_m"], 3),
                _f(r["paper_hybrid_over_standard_max_dev_m"], 3),
            ]
        )
    return rows


_CASE_HEAD = ["mass kg", "DOB", "l2 m", "paper", "max dev m", "paper", "ss err m", "paper"]
_RATIO_HEAD = [
    "mass kg",
    "method",
    "hyb/std l2",
    "paper",
    "std/none l2",
    "paper",
    "hyb/std max",
    "paper",
]


def _header(report: dict[str, Any]) -> str:
    return (
        f"stack {report['stack']}, mode {report['mode']}, autopilot {report['autopilot']}, "
        f"default method {report['default_method']}, seed {report['seed']}"
    )


def markdown_table(report: dict[str, Any]) -> str:
    """Markdown: the cases, then the ratios, then the comparison note."""

    def md(head: list[str], rows: list[list[str]]) -> list[str]:
        return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
            "| " + " | ".join(r) + " |" for r in rows
        ]

    lines = [f"*{_header(report)}*", ""]
    lines += md(_CASE_HEAD, _case_rows(report))
    lines += ["", "Ratios (* = default method):", ""]
    lines += md(_RATIO_HEAD, _ratio_rows(report))
    lines += ["", COMPARE_NOTE, *("Note: " + n for n in _notes(report))]
    return "\n".join(lines) + "\n"


def text_table(report: dict[str, Any]) -> str:
    """Fixed-width text version of :func:`markdown_table`."""

    def fmt(head: list[str], rows: list[list[str]]) -> list[str]:
        w = [
            max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)
        ]
        return ["  ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in [head, *rows]]

    lines = [_header(report), ""]
    lines += fmt(_CASE_HEAD, _case_rows(report))
    lines += ["", "Ratios (* = default method):"]
    lines += fmt(_RATIO_HEAD, _ratio_rows(report))
    lines += ["", COMPARE_NOTE, *("Note: " + n for n in _notes(report))]
    return "\n".join(lines) + "\n"
