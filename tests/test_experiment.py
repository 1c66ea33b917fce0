"""``companion experiment``: artefact reuse, identification, the table, and a reduced
``--stack sim`` run checked against the report schema (docs/experiment-report-schema.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.experiment.artefacts import ArtefactStore, inputs_key
from companion.experiment.identify import ExcitationConfig, fly_excitation, identify
from companion.experiment.table import COMPARE_NOTE, markdown_table, ratios
from sitl.config import PlantConfig

REPO = Path(__file__).resolve().parent.parent


def test_experiment_inputs_key_is_order_free_and_exact() -> None:
    """The key ignores mapping order and distinguishes floats that differ in the last bit."""
    a = inputs_key({"x": 0.1, "y": [1, 2], "z": {"b": 1, "a": 2}})
    b = inputs_key({"z": {"a": 2, "b": 1}, "y": [1, 2], "x": 0.1})
    assert a == b
    assert inputs_key({"x": 0.1}) != inputs_key({"x": math.nextafter(0.1, 1.0)})


def test_experiment_artefacts_reuse_and_invalidation(tmp_path: Path) -> None:
    """A committed step is reused for the same inputs; new inputs or a changed file redo it."""
    store = ArtefactStore(tmp_path)
    st = store.step("s", {"a": 1})
    assert not st.reusable
    (st.path / "f.txt").write_text("x")
    st.commit({"v": 2})
    again = store.step("s", {"a": 1})
    assert again.reusable
    assert again.result == {"v": 2}
    assert not store.step("s", {"a": 2}).reusable  # inputs changed: directory emptied
    assert not (st.path / "f.txt").exists()
    st = store.step("s", {"a": 1})
    (st.path / "f.txt").write_text("x")
    st.commit()
    (st.path / "f.txt").write_text("tampered")
    assert not store.step("s", {"a": 1}).reusable


def test_experiment_identify_thrust_mode() -> None:
    """A 30 s PRBS on the thrust channel gives a P̂ with a held-out closed-loop VAF > 95 %, a
    double-integrator-like pair of poles near 1 and the thrust→acceleration gain within 15 %."""
    plant = PlantConfig(seed=3)
    rec = fly_excitation(plant, config=ExcitationConfig(duration_s=30.0, seed=3))
    idn = identify(rec)
    assert idn.vaf_percent > 95.0
    den = np.asarray(idn.p_hat.den)
    num = np.asarray(idn.p_hat.num)
    poles = np.roots(den)
    assert np.sum(np.abs(poles - 1.0) < 0.01) >= 2
    # high-frequency gain of the double integrator: Σb ≈ (T_max/m)·dt² per unit thrust
    # (reference: sitl/config.py max_thrust_n / drone mass, k = 0.3 curve at u = 0.5 → f' = 1)
    expected = plant.max_thrust_n / plant.drone_mass_kg * 0.01**2
    assert abs(float(np.sum(num)) / expected - 1.0) < 0.15


def _case(m: float, dob: str, method: str | None, l2: float, mx: float) -> dict[str, Any]:
    return {
        "mass_kg": m,
        "dob": dob,
        "method": method,
        "l2_m": l2,
        "max_dev_m": mx,
        "ss_err_m": 0.001,
    }


def test_experiment_table_ratios_and_note() -> None:
    """Ratios are hybrid/standard and standard/none, with the paper's beside; note printed."""
    cases = [
        _case(0.095, "none", None, 1.0, 0.1),
        _case(0.095, "standard", None, 0.2, 0.04),
        _case(0.095, "hybrid", "lifted", 0.05, 0.01),
    ]
    (row,) = ratios(cases, "lifted")
    assert row["hybrid_over_standard_l2_m"] == pytest.approx(0.25)
    assert row["standard_over_none_l2_m"] == pytest.approx(0.2)
    assert row["paper_hybrid_over_standard_l2_m"] == pytest.approx(0.1468 / 0.2574)
    report = {
        "stack": "sim",
        "mode": "thrust",
        "autopilot": "px4",
        "default_method": "lifted",
        "seed": 0,
        "cases": cases,
        "ratios": [row],
    }
    md = markdown_table(report)
    assert COMPARE_NOTE in md
    assert "0.8984" in md
    assert "0.250" in md


def _check_schema(report: dict[str, Any]) -> None:
    """The required part of docs/experiment-report-schema.md."""
    for key, typ in (
        ("schema_version", int),
        ("stack", str),
        ("default_method", str),
        ("plant", dict),
        ("design", dict),
        ("cases", list),
        ("ratios", list),
        ("steps", list),
        ("total_time_s", float),
        ("methods", list),
    ):
        assert isinstance(report[key], typ), key
    assert report["stack"] in ("full", "sim")
    for key in ("P_hat", "M", "Q", "identification", "learning_filters"):
        assert key in report["design"], key
    for c in report["cases"]:
        assert set(c) >= {"mass_kg", "dob", "method", "l2_m", "max_dev_m", "ss_err_m"}
        assert c["dob"] in ("none", "standard", "hybrid")
        assert (c["method"] is None) == (c["dob"] != "hybrid")
        assert c["l2_m"] > 0
        assert c["max_dev_m"] > 0
    for s in report["steps"]:
        assert set(s) >= {"step", "time_s", "reused"}


@pytest.mark.train
def test_experiment_sim_reduced_run_schema_and_reuse(tmp_path: Path) -> None:
    """A reduced sim run writes the report, table, figures and logs; a second run reuses
    steps 1–5; a new mass recomputes only the signals."""
    pytest.importorskip("torch")
    from companion.experiment.pipeline import ExperimentConfig, run_experiment

    cfg = ExperimentConfig(
        out_dir=tmp_path / "out",
        json_path=tmp_path / "copy.json",
        masses=[0.1],
        stack="sim",
        methods=["lifted"],
        n_dataset=12,
        train_iterations=30,
        excitation=ExcitationConfig(duration_s=30.0),
        progress=False,
    )
    rep = run_experiment(cfg)
    _check_schema(rep)
    assert json.loads((tmp_path / "copy.json").read_text())["cases"] == rep["cases"]
    assert rep["plant"] == PlantConfig().model_dump(mode="json")
    assert [c["dob"] for c in rep["cases"]] == ["none", "standard", "hybrid"]
    out = tmp_path / "out"
    for name in ("report.json", "table.md", "table.txt"):
        assert (out / name).stat().st_size > 0
    assert len(list((out / "logs").glob("*.mcap"))) == 3
    assert {"fig09_bode_M_Q.png", "fig12_training.png", "fig15_learning_signals.png"} <= set(
        rep["figures"]
    )
    assert all((out / "figures" / f).exists() for f in rep["figures"])
    none, std, hyb = (c["l2_m"] for c in rep["cases"])
    assert std < none  # even the reduced predictor keeps the standard DOB's gain
    again = run_experiment(cfg)
    assert [s["reused"] for s in again["steps"][:5]] == [True] * 5
    cfg.masses = [0.12]
    third = run_experiment(cfg)
    assert [s["reused"] for s in third["steps"][:5]] == [True, True, True, True, False]
    _ = hyb


def test_experiment_schema_doc_lists_the_required_keys() -> None:
    """The schema document names every required top-level and case key."""
    doc = (REPO / "docs" / "experiment-report-schema.md").read_text()
    for key in (
        "stack",
        "default_method",
        "plant",
        "design",
        "cases",
        "mass_kg",
        "dob",
        "method",
        "l2_m",
        "max_dev_m",
        "ss_err_m",
        "ratios",
        "steps",
    ):
        assert f"`{key}`" in doc, key


def test_experiment_full_stack_reflies_only_flights_the_stack_failed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A failsafe-aborted or crashed flight is flown again (at most twice in all, its files
    kept, ``attempts`` in the report and a table note); a completed flight is never re-flown,
    however bad, and a refusal that a second flight cannot change (invalid_mass) is not."""
    from companion.experiment import fullstack
    from companion.experiment.simstack import Case, CaseResult

    script = {
        "m0.095_none": ["failsafe", "ok"],
        "m0.095_standard": ["ok"],
        "m0.145_none": ["failed", "failed"],
        "m0.145_standard": ["invalid_mass"],
    }
    flown: list[str] = []

    def fake_fly(case: Case, opts: fullstack.FullStackOptions) -> CaseResult:
        flown.append(case.name)
        (opts.work_dir / case.name).mkdir(parents=True, exist_ok=True)
        code = script[case.name][flown.count(case.name) - 1]
        if code == "failed":
            raise fullstack.FullStackError("SITL did not start")
        l2 = 0.3 if code == "ok" else float("nan")
        return CaseResult(case, l2, 0.01, 0.001, log=None, health={"code": code})

    monkeypatch.setattr(fullstack, "fly_case_full", fake_fly)
    cases = [Case(m, d, None) for m in (0.095, 0.145) for d in ("none", "standard")]
    opts = fullstack.FullStackOptions(
        design_file=tmp_path / "design.json",
        plant=PlantConfig(),
        seeds={0.095: 1, 0.145: 2},
        mode="thrust",
        autopilot="px4",
        weights=tmp_path / "w.npz",
        work_dir=tmp_path / "work",
        log_dir=tmp_path / "logs",
        parallel=1,
    )
    res = {r.case.name: r for r in fullstack.fly_cases_full(cases, opts, say=lambda _m: None)}
    assert sorted(flown) == sorted(
        ["m0.095_none"] * 2 + ["m0.095_standard"] + ["m0.145_none"] * 2 + ["m0.145_standard"]
    )
    assert res["m0.095_none"].health == {"code": "ok", "attempts": 2}
    assert res["m0.095_none"].l2_m == 0.3
    assert res["m0.095_standard"].health["attempts"] == 1
    assert res["m0.145_none"].health == {"code": "failed", "attempts": 2}
    assert res["m0.145_standard"].health == {"code": "invalid_mass", "attempts": 1}
    assert (opts.work_dir / "m0.095_none-attempt1").is_dir()
    report = {
        "stack": "full",
        "mode": "thrust",
        "autopilot": "px4",
        "default_method": "lifted",
        "seed": 0,
        "cases": [r.to_json() for r in res.values()],
        "ratios": [],
    }
    md = markdown_table(report)
    assert "0.095 kg none was flown 2 times" in md
    assert "standard was flown" not in md


def test_experiment_identify_rejects_a_p_hat_the_dob_cannot_use() -> None:
    """An ARX fit of the position loop with a zero outside the unit circle (seen on the SITL,
    held-out VAF 99.77 %) gives an unstable nominal DOB loop with the paper's 17 Hz Q, so the
    order selection skips it; the position-mode Q of the experiment (1/(τs+1)³ at 2 Hz,
    ``control.position_q_cutoff_hz``) makes the same P̂ usable."""
    from companion.control.design import TfCoeffs, builtin_position_design
    from companion.control.lti import DiscreteTF
    from companion.experiment.identify import design_q, dob_loop_stable

    nmp = DiscreteTF.from_z_inverse(
        [0.0, 0.0, -0.00222808488180411, 0.0027773333149033095],
        [1.0, -1.9511963648491701, 0.9517643187162365, 0.0],
        0.01,
    )
    assert np.any(np.abs(nmp.zeros()) > 1.0)
    paper_q: TfCoeffs = builtin_position_design().q
    assert not dob_loop_stable(nmp, None, paper_q)
    q = design_q("position", 0.5, 0.01)
    assert dob_loop_stable(nmp, None, q)
    assert np.polyval(q.num[::-1], 1.0) / np.polyval(q.den[::-1], 1.0) == pytest.approx(1.0)


@pytest.mark.train
@pytest.mark.slow
def test_experiment_sim_position_mode(tmp_path: Path) -> None:
    """``--mode position`` end to end on the sim stack (identify, all three learning-filter
    designs, dataset, training, flights): the design is a stable DOB loop, the standard DOB
    is a fair one and the lifted hybrid beats it, with a reduced dataset and training."""
    pytest.importorskip("torch")
    from companion.experiment.pipeline import ExperimentConfig, run_experiment

    cfg = ExperimentConfig(
        out_dir=tmp_path / "out",
        masses=[0.145],
        stack="sim",
        mode="position",
        methods=["paper", "weighted", "lifted"],
        n_dataset=20,
        train_iterations=150,
        progress=False,
        figures=False,
    )
    rep = run_experiment(cfg)
    _check_schema(rep)
    assert rep["design"]["checks"]["nominal_stable"]
    l2 = {(c["dob"], c["method"]): c["l2_m"] for c in rep["cases"]}
    assert l2[("standard", None)] < 0.35 * l2[("none", None)]
    assert l2[("hybrid", "lifted")] < 0.5 * l2[("standard", None)]


@pytest.mark.train
def test_experiment_a_failing_method_is_reported_and_the_others_fly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A learning-filter method whose design fails (here ``paper``, made to raise the H∞
    reconstruction's DesignError) is reported failed in its cases and ratios; the run
    completes and flies the other method."""
    pytest.importorskip("torch")
    import companion.control.learning as learning
    from companion.errors import DesignError
    from companion.experiment.pipeline import ExperimentConfig, run_experiment

    real = learning.design_learning_filter

    def failing(method: str, *args: Any, **kwargs: Any) -> Any:
        if method == "paper":
            raise DesignError("no stabilising controller rebuilt from R, S: test")
        return real(method, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(learning, "design_learning_filter", failing)
    cfg = ExperimentConfig(
        out_dir=tmp_path / "out",
        masses=[0.1],
        stack="sim",
        methods=["paper", "lifted"],
        n_dataset=12,
        train_iterations=30,
        excitation=ExcitationConfig(duration_s=30.0),
        progress=False,
    )
    rep = run_experiment(cfg)
    assert list(rep["failed_methods"]) == ["paper"]
    assert "no stabilising controller" in rep["failed_methods"]["paper"]
    assert rep["methods"] == ["lifted"]
    by = {(c["dob"], c["method"]): c for c in rep["cases"]}
    assert by[("hybrid", "paper")]["failed"] is True
    assert by[("hybrid", "paper")]["l2_m"] is None
    assert by[("hybrid", "lifted")]["l2_m"] > 0
    assert rep["design"]["learning_filters"]["paper"]["failed"] is True
    ratios = {r["method"]: r for r in rep["ratios"]}
    assert ratios["paper"]["failed"] is True
    assert ratios["paper"]["hybrid_over_standard_l2_m"] is None
    assert ratios["lifted"]["hybrid_over_standard_l2_m"] > 0
    assert "hybrid (paper) FAILED" in (tmp_path / "out" / "table.txt").read_text()
