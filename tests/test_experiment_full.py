"""The default ``companion experiment`` run through the whole product (``@pytest.mark.slow``):
SITL, daemon and mission client in their own processes, both masses, and the issue's must-show
conditions. Its wall time (target ≤ 10 minutes) is measured and printed by the experiment
itself (per-step times in report.json), not asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.train]

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(900)
def test_experiment_full_default_run(tmp_path: Path) -> None:
    """Fresh --out: per mass hybrid < standard < none (l2 and max
    deviation), a fair standard DOB (standard/none ≤ 0.35) and hybrid/standard l2 ≤ 0.5."""
    pytest.importorskip("torch")
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "companion", "experiment", "--out", str(out), "--no-progress"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    print(f"companion experiment (full stack, fresh --out): {time.monotonic() - t0:.0f} s wall")
    assert p.returncode == 0, p.stderr[-4000:]
    rep = json.loads((out / "report.json").read_text())
    table = _cases_table(rep["cases"])
    print(table)
    assert rep["stack"] == "full"
    assert len(rep["cases"]) == 10
    for c in rep["cases"]:
        assert c["code"] == "ok", table
        assert c["attempts"] in (1, 2), table
        assert c["missed_samples"] is not None, table
        assert c["max_sample_gap_s"] is not None, table
    assert set(rep["checks"]) == {"0.095", "0.145"}
    for mass, chk in rep["checks"].items():
        assert chk["hybrid_lt_standard_lt_none_l2"], f"{mass}\n{table}"
        assert chk["hybrid_lt_standard_lt_none_max_dev"], f"{mass}\n{table}"
        assert chk["hybrid_over_standard_l2_le_0_5"], f"{mass}\n{table}"
    for r in rep["ratios"]:
        assert r["standard_over_none_l2_m"] <= 0.35
    assert len(list((out / "logs").glob("*.mcap"))) == 10


def _cases_table(cases: list[dict[str, object]]) -> str:
    """One line per case, all of it: a failure shows the whole run, not a truncated repr."""
    keys = ("mass_kg", "dob", "method", "l2_m", "max_dev_m", "ss_err_m", "code")
    keys += ("missed_samples", "max_sample_gap_s", "attempts")
    return "\n".join(" ".join(f"{k}={c.get(k)}" for k in keys) for c in cases)
