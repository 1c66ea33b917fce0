"""The daemon-drop calibration tool's measurement (benchmarks/calibrate_daemon_drop.py)."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path
from types import ModuleType

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "calibrate_daemon_drop.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("calibrate_daemon_drop", _PATH)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_peak_is_the_max_within_the_window_above_the_second_before() -> None:
    """Peak rise = max within 4 s of the command minus the mean of the second before; a
    higher point after the window does not count."""
    tool = _tool()
    t = [k * 0.01 for k in range(1000)]  # 0..10 s, command at 2 s
    z = [1.0 + (0.2 if 4.0 <= tk < 4.5 else 0.0) + (0.5 if tk >= 7.0 else 0.0) for tk in t]
    rise, tp = tool.peak_after(t, z, 2.0)
    assert rise == pytest.approx(0.2)
    assert tp == pytest.approx(2.0, abs=0.011)
    assert all(math.isnan(v) for v in tool.peak_after(t, z, 20.0))


def test_results_count_per_metric(tmp_path: Path) -> None:
    """An aborted flight (no l2) still counts for the peak if its mocap had no long gap in
    the peak window; a failed one counts for neither; a gap over 0.25 s drops the peak."""
    tool = _tool()
    rows = [
        {"mass_kg": 0.095, "dob": "none", "l2_m": 2.0, "rise_m": 0.15, "peak_window_gap_s": 0.02},
        {
            "mass_kg": 0.095,
            "dob": "none",
            "l2_m": math.nan,
            "rise_m": 0.2,
            "peak_window_gap_s": 0.03,
            "code": "aborted",
        },
        {"mass_kg": 0.095, "dob": "none", "l2_m": 2.1, "rise_m": 0.3, "peak_window_gap_s": 0.4},
        {"mass_kg": 0.095, "dob": "none", "error": "failed"},
    ]
    for k, r in enumerate(rows):
        (tmp_path / f"m0.095_none_s{k}.json").write_text(json.dumps(r))
    peak = tool.load_results(tmp_path, "rise_m")[(0.095, "none")]
    l2 = tool.load_results(tmp_path, "l2_m")[(0.095, "none")]
    assert sorted(r["rise_m"] for r in peak) == [0.15, 0.2]
    assert sorted(r["l2_m"] for r in l2) == [2.0, 2.1]


def test_in_process_flight_is_measured_from_its_log(tmp_path: Path) -> None:
    """One in-process no-DOB drop of the vision preset: the log gives a rise of centimetres
    within the window and the hover's wander before it."""
    tool = _tool()
    args = tool.main.__globals__["argparse"].Namespace(
        mode="position", plant="px4-sih-quadx-vision", design=None, settle_s=8.0
    )
    rec = tool.fly_sim(args, 0.145, "none", 0, tmp_path)
    assert 0.05 < rec["rise_m"] < 0.5
    assert 0.0 <= rec["t_peak_s"] <= tool.WINDOW_S
    assert 0.0 < rec["hover_sd_m"] < 0.2
    assert rec["peak_window_gap_s"] <= 0.011
    assert rec["l2_m"] > 0.0
