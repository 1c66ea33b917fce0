"""The paper's section-4 experiment end to end (``companion experiment``).

Steps (:mod:`companion.experiment.pipeline`): identify P̂ (:mod:`.identify`), design M, Q and
L, the drop dataset, training, learning signals (:mod:`.steps`), then the drops through the
whole product (:mod:`.fullstack`) or in-process (:mod:`.simstack`); Monte Carlo
(:mod:`.montecarlo`), figures (:mod:`.figures`) and the table (:mod:`.table`). Artefacts are
reused by input hash (:mod:`.artefacts`). Light to import: nothing heavy (torch, matplotlib,
zenoh) is loaded until a step needs it.
"""

from __future__ import annotations

from companion.experiment.artefacts import ArtefactStore, inputs_key
from companion.experiment.pipeline import SCHEMA_VERSION, ExperimentConfig, run_experiment
from companion.experiment.simstack import Case, CaseResult, make_cases

__all__ = [
    "SCHEMA_VERSION",
    "ArtefactStore",
    "Case",
    "CaseResult",
    "ExperimentConfig",
    "inputs_key",
    "make_cases",
    "run_experiment",
]
