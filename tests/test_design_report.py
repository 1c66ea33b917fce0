"""`companion design --preset paper`: the report's computed facts about eq. (34)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli import main
from companion.control.report import build_report


@pytest.fixture(scope="module")
def rep() -> dict[str, Any]:
    """Report with the two fast methods (the LMI ones are covered in test_learning)."""
    return build_report(methods=("paper", "lifted"))


def test_design_report_p_hat_facts(rep: dict[str, Any]) -> None:
    """P̂: poles 0.9762/0.4318 (roots of z² − 1.408z + 0.4215), zero 0.9736, DC 0.9704."""
    # Reference: numpy.roots([1, -1.408, 0.4215]) and 0.4827/0.4958.
    poles = sorted(complex(a, b).real for a, b in rep["p_hat"]["poles"])
    np.testing.assert_allclose(poles, sorted(np.roots([1, -1.408, 0.4215]).real), rtol=1e-9)
    assert rep["p_hat"]["zeros"][0][0] == pytest.approx(0.4827 / 0.4958, rel=1e-9)
    assert rep["p_hat"]["dc_gain"] == pytest.approx(0.0131 / 0.0135, rel=1e-6)
    assert rep["p_hat"]["minimum_phase"] is True


def test_design_report_q_and_m(rep: dict[str, Any]) -> None:
    """Q: DC 0.4425/0.6321, −3 dB at 17.40 Hz (closed form); printed M is P̂⁻¹, non-causal."""
    # Closed form: |Q|²/|Q(1)|² = 10^(−0.3) where cos ω = (1 + a² − k(1 − a)²)/(2a),
    # k = 10^0.3, a = 0.3679 (exactly −3 dB; the half-power point would be 17.45 Hz).
    a, k = 0.3679, 10**0.3
    f_ref = np.arccos((1 + a**2 - k * (1 - a) ** 2) / (2 * a)) / (2 * np.pi * 0.01)
    assert rep["q"]["cutoff_hz"] == pytest.approx(f_ref, rel=1e-6)
    assert rep["q"]["dc_gain"] == pytest.approx(0.4425 / (1 - a), rel=1e-9)
    assert rep["m_printed"] == {"causal": False, "equals": "p_hat_inverse", "preview_samples": 1}


def test_design_report_printed_t_and_l(rep: dict[str, Any]) -> None:
    """Printed T has a pole at 1.026 (unstable); printed L on F gives stable T, ‖T‖∞ ≈ 1.69."""
    t = rep["t_printed"]
    assert t["stable"] is False
    assert max(np.hypot(*p) for p in t["poles"]) == pytest.approx(1.0262, abs=1e-3)
    assert t["hinf_norm"] == pytest.approx(1.2965, abs=1e-3)
    pl = rep["learning_filter"]["printed_L_on_F"]
    assert pl["T_stable"] is True
    assert pl["hinf_norm_T"] == pytest.approx(1.6908, abs=1e-3)
    assert rep["learning_filter"]["paper"]["gamma"] == pytest.approx(1.0, abs=1e-3)
    assert rep["learning_filter"]["lifted"]["gamma"] == pytest.approx(1.0, abs=1e-9)


def test_design_report_lists_inconsistencies(rep: dict[str, Any]) -> None:
    """Each disagreement between printed numbers is named in plain words."""
    text = " | ".join(rep["inconsistencies"])
    for needle in (
        "10 Hz",
        "printed M equals P̂⁻¹",
        "printed T is unstable",
        "does not match",
        "6.4 Hz",
        "not the optimum of (27)",
    ):
        assert needle in text, needle
    assert rep["section_2_3"]["minimum_phase"] is True
    assert rep["section_2_3"]["nominal_stable"] is True


def test_design_report_cli_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`companion design --preset paper --json FILE --method lifted` writes the keys asked for."""
    out = tmp_path / "design.json"
    assert main(["design", "--preset", "paper", "--json", str(out), "--method", "lifted"]) == 0
    data = json.loads(out.read_text())
    for key in (
        "p_hat",
        "q",
        "m_printed",
        "t_printed",
        "learning_filter",
        "section_2_3",
        "inconsistencies",
    ):
        assert key in data
    assert set(data["p_hat"]) >= {"poles", "zeros", "dc_gain", "minimum_phase"}
    assert set(data["t_printed"]) >= {"poles", "stable", "hinf_norm", "below_one_up_to_hz"}
    assert "inconsistencies in the paper" in capsys.readouterr().out
