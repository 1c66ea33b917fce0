"""``companion identify LOG.mcap [LOG2.mcap ...] --out DESIGN.json [--json REPORT]``: P̂ of
this vehicle from its identification flights (``python -m mission identify``), Q and M for it,
the section-2.3 checks, and a design file the daemon flies with ``control.design_file``.

Identification (:func:`companion.experiment.identify.identify`): Steiglitz–McBride
pre-filtered ARX fitted by RLS over every log's excitation at once, on the grid of
:data:`~companion.experiment.identify.ORDER_GRID` (1–4 poles, 1–4 zeros + gain, 1–2 samples of
input delay); each candidate is validated by a closed-loop simulation on the held-out last
30 % of every excitation, only candidates whose nominal DOB loop is stable compete, and the
smallest model within ``--vaf-tolerance`` VAF points of the best is taken (the parsimony
penalty). Q and M: :func:`companion.experiment.steps.dob_design` (the daemon's Q of the mode,
M = Q·P̂⁻¹ stable and causal). Exit status: 0 written; 1 no candidate gives a stable DOB loop
or a check of section 2.3 fails (nothing written unless ``--force``); 2 unusable input.

>>> import argparse
>>> p = argparse.ArgumentParser()
>>> add_arguments(p)
>>> p.parse_args(["a.mcap", "b.mcap", "--out", "d.json"]).logs
[PosixPath('a.mcap'), PosixPath('b.mcap')]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any, Literal

__all__ = ["add_arguments", "identify_logs", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    a = parser.add_argument
    a("logs", type=Path, nargs="+", metavar="LOG.mcap", help="identification flight logs")
    a("--out", type=Path, required=True, metavar="DESIGN.json", help="design file to write")
    a("--json", type=Path, default=None, metavar="REPORT", help="also write the report here")
    a("--config", type=Path, default=None,
      help="the daemon's config (Q cut-off, limits; default: built-in defaults)")  # fmt: skip
    a("--vaf-tolerance", type=float, default=0.1,
      help="parsimony: the smallest model within this many VAF points of the best")  # fmt: skip
    a("--force", action="store_true",
      help="write the design even when a section-2.3 check fails")  # fmt: skip


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def identify_logs(
    logs: list[Path],
    *,
    config: Any = None,
    vaf_tolerance: float = 0.1,
    validate_on: Literal["z", "dz"] = "dz",
) -> tuple[dict[str, Any], Any]:
    """Identify and design from ``logs``; returns (the design file document, the design).

    Raises ``ValueError`` for unusable input (no excitation, mixed modes or sample times)."""
    from companion.config import CompanionConfig
    from companion.control.design import design_file_document
    from companion.experiment.identify import (
        MIN_RECORD_SAMPLES,
        ORDER_GRID,
        excitations_from_log,
        identify,
    )
    from companion.experiment.steps import _json_safe, dob_design
    from companion.wire.mission import ActuationMode

    found = [x for p in logs for x in excitations_from_log(p)]
    used = [x for x in found if x.record.u.size >= MIN_RECORD_SAMPLES]
    if not used:
        raise ValueError(
            f"no excitation of at least {MIN_RECORD_SAMPLES} samples in {[str(p) for p in logs]}"
        )
    mode = used[0].record.mode
    comp = config or CompanionConfig()
    comp = comp.model_copy(
        update={"control": comp.control.model_copy(update={"mode": ActuationMode(mode)})}
    )
    if any(abs(x.record.dt_s - comp.control.sample_time_s) > 1e-9 for x in used):
        raise ValueError(
            f"the logs' sample time differs from control.sample_time_s = "
            f"{comp.control.sample_time_s:g} s"
        )
    t0 = time.monotonic()
    ident = identify([x.record for x in used], orders=ORDER_GRID, companion=comp,
                     vaf_tolerance=vaf_tolerance, validate_on=validate_on)  # fmt: skip
    hover = float(sum(x.record.hover_thrust for x in used) / len(used))
    measured = [x.hover_thrust_measured for x in used if x.hover_thrust_measured is not None]
    design, checks, _ = dob_design(
        ident.p_hat, mode=mode, hover_thrust=hover, companion=comp, source="companion identify"
    )
    sources = [
        {
            "path": x.path,
            "sha256": _sha256(Path(x.path)),
            "samples": int(x.record.u.size),
            "missed_samples": x.missed_samples,
            "signal": x.start.get("signal"),
            "amplitude": x.start.get("amplitude"),
            "dob": x.start.get("dob"),
            "stopped_early": x.end.get("aborted"),
            "used": x.record.u.size >= MIN_RECORD_SAMPLES,
        }
        for x in found
    ]
    doc = design_file_document(
        design,
        hover_thrust=hover,
        hover_thrust_measured=float(sum(measured) / len(measured)) if measured else None,
        identification={**ident.to_json(), "time_s": round(time.monotonic() - t0, 2)},
        checks=_json_safe(checks.to_dict()),
        sources=sources,
        created_by="companion identify",
    )
    return doc, (design, checks, ident)


def run(args: argparse.Namespace) -> int:
    """Identify, check, write; print a summary. Returns the exit status."""
    from companion.atomic import atomic_write_bytes
    from companion.config import load_config
    from companion.errors import CompanionError

    try:
        cfg = load_config(args.config) if args.config is not None else None
        doc, (design, checks, ident) = identify_logs(
            list(args.logs), config=cfg, vaf_tolerance=args.vaf_tolerance
        )
    except (ValueError, OSError, CompanionError) as exc:
        print(f"companion identify: {exc}", file=sys.stderr)
        return 2
    idn = doc["identification"]
    o = idn["order"]
    print(
        f"P̂ ({design.mode} mode, Ts {design.dt_s:g} s): order na={o['na']} nb={o['nb']} "
        f"nk={o['nk']}, held-out VAF {idn['holdout_vaf_percent']:.2f} % "
        f"({len(idn['candidates_vaf_percent'])} candidates, {idn['time_s']:.1f} s)"
    )
    print(f"  num {list(design.p_hat.num)}\n  den {list(design.p_hat.den)}")
    print(f"hover thrust {doc['hover_thrust']:.4f} (measured {doc['hover_thrust_measured']})")
    ok_checks = {
        "nominal DOB loop stable (eq. 9 roots inside |z| = 1)": checks.nominal_stable,
        "M = Q·P̂⁻¹ stable": checks.m_stable,
        "Q strictly proper, unit DC gain": checks.q_strictly_proper
        and abs(checks.q_dc_gain - 1.0) < 1e-6,
    }
    for name, ok in ok_checks.items():
        print(f"  {'ok  ' if ok else 'FAIL'} {name}")
    print(f"  minimum phase P̂: {checks.minimum_phase} (M mirrors any zero outside |z| = 1)")
    h = checks.h_inf_norm
    margin = 1.0 / h if h > 0 else float("inf")
    print(
        f"  small gain: ‖H‖∞ = {h:.3g}, robust to a multiplicative uncertainty below {margin:.3g}"
    )
    for note in ident.notes:
        print(f"  note: {note}")
    report = {**doc, "checks_summary": ok_checks, "design_file": str(args.out)}
    if args.json is not None:
        atomic_write_bytes(args.json, (json.dumps(report, indent=1) + "\n").encode())
    if (not ident.dob_loop_stable or not all(ok_checks.values())) and not args.force:
        print("not written: a check failed (--force writes it anyway)", file=sys.stderr)
        return 1
    atomic_write_bytes(args.out, (json.dumps(doc, indent=1) + "\n").encode())
    print(f"wrote {args.out} (content hash {doc['content_hash'][:16]}…)")
    return 0
