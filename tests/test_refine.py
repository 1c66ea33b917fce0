"""Refinement after every hybrid drop: three consecutive drops at one mass from a predictor
30 % off in mass, on the in-process plant; revert, neighbours, storage, off the control loop."""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from learn_helpers import HOVER, RECORD_S, fly_standard_drops, learn_fit

from companion.config import CompanionConfig
from companion.control.design import load_design_file
from companion.daemon.drop import DropSequence
from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.predictor.cache import SignalCache
from companion.predictor.provider import DaemonLearningSource
from companion.predictor.refine import (
    Refinement,
    RefinementPolicy,
    RefinementStore,
    refine_after_drop,
)
from companion.predictor.release_model import ReleaseModel
from companion.wire.mission import ActuationMode

MASS_KG = 0.13


@pytest.fixture(scope="module")
def fit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fit")
    return learn_fit(root, fly_standard_drops(root))


def refining_source(fit: Path, cache_dir: Path, factor: float) -> DaemonLearningSource:
    """The daemon's learning source with refinement on, over the fit's release model scaled
    by ``factor`` (0.7: the signal of a payload 30 % lighter than the one dropped)."""
    cfg = CompanionConfig.model_validate({"predictor": {"refine_after_drop": True}})
    model = ReleaseModel.load(fit / "predictor.npz").scaled(factor)
    src = DaemonLearningSource(cfg, predictor=model, cache=SignalCache(cache_dir))
    src.bind(load_design_file(fit / "design.json", ActuationMode.THRUST), HOVER)
    return src


def fly_hybrid(fit: Path, src: DaemonLearningSource, mass_kg: float, seed: int) -> dict[str, Any]:
    """One hybrid drop in-process with the source's signal, then its refinement."""
    design = load_design_file(fit / "design.json", ActuationMode.THRUST)
    f = fly_drop(
        DropFlightConfig(
            mass_kg=mass_kg,
            seed=seed,
            dob="hybrid",  # type: ignore[arg-type]
            settle_s=6.0,
            record_s=RECORD_S,
            design=design,
            d_l=src.get(mass_kg, "lifted"),
            method="lifted",
        )
    )
    dob = f.messages["/dob"]
    summary = src.after_drop(
        mass_kg,
        "lifted",
        t_s=np.array([m["t_s"] for m in dob]),
        z_m=np.array([m["z_m"] for m in dob]),
        z_ref_m=np.array([m["z_ref_m"] for m in dob]),
        t_release_s=f.t_drop_s,
        l2_m=f.report["l2_m"],
    )
    return {"l2_m": f.report["l2_m"], "summary": summary}


def test_refine_three_drops_from_a_predictor_30_percent_off(fit: Path, tmp_path: Path) -> None:
    """Third drop's l2 ≤ 0.6 × the first's (measured 0.32 with the 0.7× model), with
    version and count in the stored entry and per mass in ``refinements()``."""
    src = refining_source(fit, tmp_path, 0.7)
    runs = [fly_hybrid(fit, src, MASS_KG, seed=200 + j) for j in range(3)]
    l2 = [r["l2_m"] for r in runs]
    assert l2[2] <= 0.6 * l2[0], l2
    assert runs[2]["summary"]["version"] == 3
    assert runs[2]["summary"]["count"] == 3
    (entry,) = src.refinements()
    assert entry["mass_kg"] == pytest.approx(MASS_KG)
    assert entry["count"] == 3
    sidecars = list(tmp_path.glob("*-refined_*.json"))
    assert len(sidecars) == 1
    side = json.loads(sidecars[0].read_text())
    assert side["version"] == 3
    assert [h["action"] for h in side["history"]] == ["refined"] * 3
    # nearby masses take the refined neighbour's correction; far ones do not
    base = src.provider("lifted").get(0.14).d_l
    assert np.max(np.abs(src.get(0.14, "lifted") - base)) > 0.0
    far = src.provider("lifted").get(0.18).d_l
    np.testing.assert_array_equal(src.get(0.18, "lifted"), far)


def test_refine_reverts_a_step_that_made_the_next_drop_worse() -> None:
    """A drop worse than ratio × the previous + noise undoes the last step; count and version
    record it; a drop within noise steps on."""
    policy = RefinementPolicy(gamma=0.5, max_step=0.01, max_abs=0.15, revert_ratio=1.1,
                              noise_m=0.003)  # fmt: skip
    n = 10
    ref = Refinement(mass_kg=0.1, key="k", delta=np.zeros(n), prev_delta=np.zeros(n))
    step = lambda e: -np.asarray(e)  # noqa: E731 -- an L with GL = -I
    ref = refine_after_drop(ref, base_d_l=np.zeros(n), e_m=np.full(n, 1.0), l2_m=0.10,
                            learning_signal=step, policy=policy)  # fmt: skip
    first = ref.delta.copy()
    assert np.allclose(first, -0.01)  # bounded by max_step
    ref = refine_after_drop(ref, base_d_l=np.zeros(n), e_m=np.full(n, 1.0), l2_m=0.2,
                            learning_signal=step, policy=policy)  # fmt: skip
    assert ref.history[-1]["action"] == "reverted"
    assert ref.reverts == 1
    assert ref.count == 0
    np.testing.assert_array_equal(ref.delta, np.zeros(n))
    assert ref.version == 2
    ref = refine_after_drop(ref, base_d_l=np.zeros(n), e_m=np.full(n, 1.0), l2_m=0.105,
                            learning_signal=step, policy=policy)  # fmt: skip
    assert ref.history[-1]["action"] == "refined"
    assert ref.count == 1


def test_refine_store_ignores_corrupt_and_foreign_entries(tmp_path: Path) -> None:
    """An entry whose bytes do not match its checksum, or made for another key, is not used."""
    store = RefinementStore(tmp_path, namespace="thrust-lifted", key="abc")
    ref = Refinement(mass_kg=0.1, key="abc", delta=np.ones(4), prev_delta=np.zeros(4),
                     version=1, count=1)  # fmt: skip
    npz = store.save(ref)
    loaded = store.load(0.1)
    assert loaded is not None
    assert loaded.version == 1
    assert RefinementStore(tmp_path, namespace="thrust-lifted", key="other").load(0.1) is None
    npz.write_bytes(npz.read_bytes()[:-3])
    assert store.load(0.1) is None


def test_refine_runs_off_the_event_loop(fit: Path) -> None:
    """The daemon hands the window to ``after_drop`` in a worker thread, not the loop's."""
    seen: dict[str, Any] = {}

    class Source:
        def after_drop(self, mass_kg: float, method: str | None, **kw: Any) -> dict[str, Any]:
            seen["thread"] = threading.current_thread()
            seen["mass_kg"] = mass_kg
            return {"version": 1}

    events: list[tuple[str, dict[str, Any]]] = []
    cfg = CompanionConfig.model_validate({"predictor": {"refine_after_drop": True}})
    seq = DropSequence.__new__(DropSequence)
    seq.config = cfg
    seq.learning = Source()  # type: ignore[assignment]
    seq.recorder = SimpleNamespace(event=lambda t, kind, **f: events.append((kind, f)))  # type: ignore[assignment]
    seq.refinement_log = []
    seq._refining = None
    w = SimpleNamespace(t_s=np.zeros(3), z_m=np.zeros(3), z_ref_m=np.zeros(3))

    async def main() -> threading.Thread:
        seq._refine(0.13, "lifted", w, 0.0, 0.1)
        assert seq._refining is not None
        await seq._refining
        await asyncio.sleep(0)  # the done callback runs on the loop
        return threading.current_thread()

    loop_thread = asyncio.run(main())
    assert seen["thread"] is not loop_thread
    assert seen["mass_kg"] == 0.13
    assert events
    assert events[0][0] == "refinement"
    assert seq.refinement_log[0]["version"] == 1
