"""The soak benchmark's attribution of missed mocap frames (benchmarks/soak.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("soak", _PATH)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_seq_gaps_tells_dropouts_from_other_losses() -> None:
    """A 10-frame gap right after a dropout is the dropout's; a 2-frame gap elsewhere is not;
    gaps before the soak's start are left out; the seq counter's wrap is no gap."""
    seqs = [*range(1, 11), *range(21, 101), *range(103, 200)]  # gaps after 10 and 100
    t = [1.0 + 0.01 * (s - 1) for s in seqs]  # received on time, 100 Hz
    poses = [(ts, {"t_s": ts, "seq": s}) for ts, s in zip(t, seqs, strict=True)]
    gaps = _tool()._seq_gaps(poses, t0_s=1.0, dropouts_s=[1.09], span_s=0.6)
    assert gaps == [
        {"t_s": 0.2, "missed": 10, "rx_gap_s": 0.11, "in_dropout": True},
        {"t_s": 1.02, "missed": 2, "rx_gap_s": 0.03, "in_dropout": False},
    ]
    later = _tool()._seq_gaps(poses, t0_s=1.5, dropouts_s=[], span_s=0.6)
    assert later == [{**gaps[1], "t_s": 0.52}]  # times from the soak's start
    wrap = [(0.0, {"t_s": 0.0, "seq": 0xFFFFFFFF}), (0.01, {"t_s": 0.01, "seq": 0})]
    assert _tool()._seq_gaps(wrap, t0_s=0.0, dropouts_s=[], span_s=0.6) == []
