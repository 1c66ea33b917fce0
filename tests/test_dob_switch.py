"""Switching the DOB off in the hover is bumpless: the estimate it held fades out over
``hover.dob_switch_ramp_s`` instead of stepping the command (found: ``--dob none`` with
``control.dob = "standard"`` stepped the setpoint by the 3–10 cm the DOB was holding)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.control.design import design_for_mode
from companion.control.law import ControlLaw
from companion.flight.sim import SimFlight, SimRecorder
from companion.flight.vehicle import Frame
from companion.wire.mission import ActuationMode, DobSetting
from sitl.config import PlantConfig
from sitl.vehicle import SimVehicle


def _switch_off_in_hover(mode: str, ramp_s: float) -> dict[str, Any]:
    """Hover 8 s with the standard DOB (payload 0.15 kg on), switch it off, fly 4 s more."""
    cfg = CompanionConfig.model_validate(
        {"control": {"mode": mode}, "hover": {"dob_switch_ramp_s": ramp_s}}
    )
    v = SimVehicle(PlantConfig(payload_mass_kg=0.15, seed=3), autopilot="px4")
    hover = float(v.params.get("MPC_THR_HOVER"))
    law = ControlLaw(
        cfg.law_config(),
        design_for_mode(ActuationMode(mode), hover_thrust=hover),
        hover_thrust=hover,
    )
    rec = SimRecorder()
    sim = SimFlight(vehicle=v, law=law, recorder=rec)
    # engage from the hover parameter (no payload in it), so the DOB takes up the payload's
    # weight and holds it when switched off
    sim.vehicle.commanded_thrust = lambda: None  # type: ignore[method-assign]
    t_switch: dict[str, float] = {}

    def engage(t_s: float, frames: list[Frame]) -> bool:
        if not frames:
            return False
        sim.sequencer.engage(z_ref_m=1.0, pose=frames[-1].pose, t_s=t_s, dob=DobSetting.STANDARD)
        return True

    def switch(t_s: float, frames: list[Frame]) -> bool:
        t_switch["t"] = t_s
        t_switch["d_hat_a"] = rec.messages["/dob"][-1]["d_hat_a"]
        law.set_dob(DobSetting.NONE)
        return True

    sim.take_off(1.0)
    sim.at(6.0, engage)
    sim.at(14.0, switch)
    sim.run(lambda t: t >= 18.0, max_t_s=30.0, what="hover")
    dob = [m for m in rec.messages["/dob"] if m["t_s"] >= t_switch["t"] - 0.5]
    u = np.array([m["u_a2"] for m in dob])
    z = np.array([m["z_m"] for m in dob])
    return {
        "held": abs(t_switch["d_hat_a"]),
        "max_step": float(np.max(np.abs(np.diff(u)))),
        "max_dev_m": float(np.max(np.abs(z - 1.0))),
        "done": law.dob_switch_done,
    }


def test_dob_switch_off_thrust_mode_hands_the_estimate_to_c() -> None:
    """Thrust mode: the 0.06 thrust the DOB held moves into C's integrator; the altitude stays
    within 1 cm (the old switch sagged 17 cm: see docs/fit-your-vehicle.md) and the command
    moves by well under the held estimate per sample."""
    r = _switch_off_in_hover("thrust", 1.0)
    assert r["held"] > 0.03, r
    assert r["max_dev_m"] < 0.01, r
    assert r["max_step"] < 0.4 * r["held"], r
    assert r["done"]


def test_dob_switch_off_position_mode_fades_the_estimate() -> None:
    """Position mode: the held estimate fades out over dob_off_ramp_s (1 s = 100 samples)
    instead of stepping the altitude setpoint."""
    cfg = CompanionConfig.model_validate(
        {"control": {"mode": "position"}, "hover": {"dob_switch_ramp_s": 1.0}}
    )
    law = ControlLaw(cfg.law_config(), design_for_mode(ActuationMode.POSITION, hover_thrust=0.5))
    law.set_dob(DobSetting.STANDARD)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    u = []
    t = 0.0
    for _ in range(300):  # the vehicle sits 5 cm low: the DOB raises the setpoint
        u.append(law.step(0.95, (0.0, 0.0), t).dob.u_a2)
        t += 0.01
    held = law.step(0.95, (0.0, 0.0), t).dob.d_hat_a
    assert abs(held) > 0.03
    law.set_dob(DobSetting.NONE)
    after = []
    for _ in range(150):
        t += 0.01
        after.append(law.step(0.95, (0.0, 0.0), t).dob.u_a2)
    steps = np.abs(np.diff(np.r_[u[-1], after]))
    assert steps.max() <= abs(held) / 100 * 1.01 + 1e-9, (steps.max(), held)
    assert after[-1] == pytest.approx(1.0)
    assert law.dob_switch_done
