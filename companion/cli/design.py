"""``companion design``: build the paper preset's design and print/write the report.

>>> import argparse
>>> p = argparse.ArgumentParser()
>>> add_arguments(p)
>>> p.parse_args(["--preset", "paper", "--method", "lifted"]).method
['lifted']
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

__all__ = ["add_arguments", "run"]

_METHODS = ("paper", "weighted", "lifted")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the sub-command's options."""
    parser.add_argument("--preset", choices=["paper"], default="paper", help="design preset")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write the report as JSON to FILE")  # fmt: skip
    parser.add_argument("--method", action="append", choices=_METHODS, default=None,
                        help="learning-filter method (repeatable; default: all three)")  # fmt: skip


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, complex):
        return [v.real, v.imag]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if hasattr(v, "item"):
        return _jsonable(v.item())
    return v


def run(args: argparse.Namespace) -> int:
    """Print the report; write JSON if asked. Returns the process exit code."""
    from companion.control.report import build_report, format_report

    methods = tuple(args.method) if args.method else _METHODS
    rep = build_report(methods=methods)
    print(format_report(rep))
    if args.json is not None:
        args.json.write_text(json.dumps(_jsonable(rep), indent=2) + "\n", encoding="utf-8")
        print(f"\nwrote {args.json}")
    return 0
