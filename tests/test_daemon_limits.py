"""Limits, in-process: the DOB output magnitude and rate limits, the thrust limits
and the altitude controller's anti-windup fire, and the service logs each limit that fires as
``/event kind=limit`` (on, then off)."""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from companion.config import load_config
from companion.control.design import design_for_mode
from companion.control.law import ControlLaw
from companion.wire.mission import DobSetting


def _law(dob: str = "none") -> ControlLaw:
    cfg = load_config(None)
    law = ControlLaw(
        cfg.law_config(), design_for_mode("thrust", hover_thrust=0.5), hover_thrust=0.5
    )
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    law.set_dob(DobSetting(dob))
    return law


def test_limits_thrust_and_anti_windup_fire() -> None:
    """A 3 m altitude error saturates the thrust at limits.thrust_max with anti-windup on;
    the command never leaves [thrust_min, thrust_max]."""
    law = _law()
    lim = load_config(None).limits
    outs = [law.step(-2.0, (0.0, 0.0), k * 0.01) for k in range(200)]
    thrusts = [o.setpoint.thrust_norm for o in outs]
    assert max(thrusts) == pytest.approx(lim.thrust_max)
    assert min(thrusts) >= lim.thrust_min
    assert any("thrust" in o.limits for o in outs)
    assert any("anti_windup" in o.limits for o in outs)
    low = [law.step(5.0, (0.0, 0.0), 2.0 + k * 0.01) for k in range(200)]
    assert min(o.setpoint.thrust_norm for o in low) == pytest.approx(lim.thrust_min)


def test_limits_dob_magnitude_and_rate() -> None:
    """A large unmodelled disturbance (z pinned 1 m low) drives d̂ into its limits: |d̂_a| ≤
    thrust_dob_max_abs and its change per sample ≤ max_rate·Ts; ``dob`` is reported."""
    law = _law("standard")
    lim = load_config(None).limits
    outs = [law.step(0.0 - 0.01 * k, (0.0, 0.0), k * 0.01) for k in range(300)]
    d_a = [o.dob.d_hat_a for o in outs]
    assert max(abs(v) for v in d_a) <= lim.thrust_dob_max_abs + 1e-12
    steps = [abs(b - a) for a, b in itertools.pairwise(d_a)]
    assert max(steps) <= lim.thrust_dob_max_rate_per_s * 0.01 + 1e-9
    assert any("dob" in o.limits for o in outs)
    assert any(o.dob.limited for o in outs)


class _FakeLog:
    def __init__(self) -> None:
        self.records: list[tuple[str, float, dict[str, Any]]] = []

    def write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        self.records.append((topic, t_s, msg))


def test_limits_logged_as_events() -> None:
    """The daemon's recorder writes /event kind=limit state=on when a limit starts firing and
    state=off when it stops."""
    from companion.flightlog.recorder import FlightRecorder

    fake = _FakeLog()
    rec = FlightRecorder(fake)
    law = _law()
    for k in range(50):
        rec.log_limits(k * 0.01, law.step(-2.0, (0.0, 0.0), k * 0.01))
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    for k in range(50, 60):
        rec.log_limits(k * 0.01, law.step(1.0, (0.0, 0.0), k * 0.01))
    events = [m for topic, _, m in fake.records if topic == "/event" and m["kind"] == "limit"]
    on = {e["limit"] for e in events if e["state"] == "on"}
    off = {e["limit"] for e in events if e["state"] == "off"}
    assert {"thrust", "anti_windup"} <= on
    assert {"thrust", "anti_windup"} <= off
