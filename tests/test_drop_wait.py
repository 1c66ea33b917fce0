"""A drop waits for a steady hover (``hover.drop_wait_s``) instead of refusing at once, and
switches a DOB that differs from the running one in the hover, settled before the release."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace
from typing import Any

from learn_helpers import drop_sequence

from companion.config import CompanionConfig
from companion.control.design import builtin_thrust_design
from companion.wire.mission import DobSetting


class LateHover:
    """Hovering steadily from ``after_s`` after creation on."""

    def __init__(self, after_s: float) -> None:
        self._at = time.monotonic() + after_s

    @property
    def hovering(self) -> bool:
        return time.monotonic() >= self._at


def _cfg(**hover: Any) -> CompanionConfig:
    return CompanionConfig.model_validate({"hover": {"steady_s": 0.1, **hover}})


def test_drop_wait_for_a_late_hover() -> None:
    """Not yet hovering at the request: the drop waits (0.3 s here) instead of refusing."""
    cfg = _cfg(drop_wait_s=2.0)
    seq = drop_sequence(cfg, builtin_thrust_design(hover_thrust=0.5), None, hover=LateHover(0.3))
    assert seq.validate(0.1, "standard", "lifted") is None  # no not_hovering up front
    t0 = time.monotonic()
    assert asyncio.run(seq._wait_hover(cfg.hover.drop_wait_s)) is None
    assert 0.25 <= time.monotonic() - t0 < 1.5


def test_drop_wait_times_out_with_not_hovering() -> None:
    """No steady hover within drop_wait_s: ``not_hovering`` naming the wait and tolerances."""
    cfg = _cfg(drop_wait_s=0.3)
    seq = drop_sequence(cfg, builtin_thrust_design(hover_thrust=0.5), None, hover=LateHover(60))
    r = asyncio.run(seq._wait_hover(cfg.hover.drop_wait_s))
    assert r is not None, r
    assert r["code"] == "not_hovering", r
    assert "0.3 s" in r["error"], r


def test_drop_wait_switches_the_dob_in_the_hover() -> None:
    """Running standard, drop asks none: switched before the release (event logged), the
    switch is complete and the hover steady again when it returns; hybrid over standard needs
    no switch (they share the observer)."""
    cfg = _cfg(drop_wait_s=1.0)
    events: list[tuple[str, dict[str, Any]]] = []
    rec = SimpleNamespace(event=lambda t, kind, **f: events.append((kind, f)))
    seq = drop_sequence(cfg, builtin_thrust_design(hover_thrust=0.5), None, recorder=rec)
    seq.law.set_dob(DobSetting.STANDARD)
    assert asyncio.run(seq._switch_dob(DobSetting.HYBRID)) is None
    assert events == []
    assert seq.law.dob_mode == "standard"
    t0 = time.monotonic()
    assert asyncio.run(seq._switch_dob(DobSetting.NONE)) is None
    assert time.monotonic() - t0 >= cfg.hover.steady_s  # settled after the switch
    assert seq.law.dob_mode == "none"
    assert seq.law.dob_switch_done
    assert events == [("dob_switch", {"dob_from": "standard", "dob_to": "none", "reason": "drop"})]
