"""The flight sequencer against a recording fake vehicle: phases, streaming before offboard,
the release at a frame before its control step, holding while not commanding, disengage."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import load_config
from companion.control.design import design_for_mode
from companion.control.law import ControlLaw, Setpoint
from companion.flight.sequencer import FlightSequencer, Phase
from companion.flight.vehicle import Frame
from companion.wire.mission import DobSetting
from companion.wire.pose import Pose


class _Vehicle:
    def __init__(self) -> None:
        self.setpoints: list[Setpoint] = []
        self.forwarded: list[int] = []
        self.calls: list[str] = []
        self.offboard = False

    @property
    def hover_thrust(self) -> float:
        return 0.5

    def commanded_thrust(self) -> float | None:
        return 0.55

    def send_setpoint(self, setpoint: Setpoint) -> None:
        self.setpoints.append(setpoint)

    def forward_pose(self, pose: Pose) -> None:
        self.forwarded.append(pose.seq)

    def request_offboard(self) -> None:
        self.calls.append("offboard")
        self.offboard = True

    def in_offboard(self) -> bool:
        return self.offboard

    def release_payload(self) -> None:
        self.calls.append("release")


def _frame(k: int, z_m: float = 1.0) -> Frame:
    pose = Pose(seq=k, t_us=k * 10_000, x_m=0.0, y_m=0.0, z_m=z_m, qw=1.0, qx=0.0, qy=0.0, qz=0.0)
    return Frame(pose=pose, t_s=k * 0.01)


def _sequencer() -> tuple[FlightSequencer, _Vehicle]:
    cfg = load_config(None)
    law = ControlLaw(
        cfg.law_config(), design_for_mode("thrust", hover_thrust=0.5), hover_thrust=0.5
    )
    v = _Vehicle()
    return FlightSequencer(law=law, vehicle=v), v


def test_flight_sequencer_streams_then_requests_offboard() -> None:
    """Engage starts from the autopilot's commanded thrust; setpoints stream for 0.3 s of
    frame time before offboard is requested, then the phase follows the vehicle."""
    seq, v = _sequencer()
    seq.step([_frame(0)])
    assert v.setpoints == []
    assert v.forwarded == [0]
    info = seq.engage(z_ref_m=1.0, pose=_frame(0).pose, t_s=0.0, dob=DobSetting.STANDARD)
    assert (info.thrust_norm, info.source) == (0.55, "ATTITUDE_TARGET")
    assert seq.phase is Phase.STREAMING
    for k in range(1, 30):
        seq.step([_frame(k)])
    assert "offboard" not in v.calls
    seq.step([_frame(30)])
    assert v.calls == ["offboard"]
    assert seq.phase is Phase.OFFBOARD
    assert len(v.setpoints) == 30


def test_flight_sequencer_release_fires_at_the_newest_frame_before_its_step() -> None:
    """Of a batch of frames all step the law but only the newest is sent; an armed release
    fires at the newest frame, before its control step, and opens the drop window there."""
    seq, v = _sequencer()
    seq.engage(z_ref_m=1.0, pose=_frame(0).pose, t_s=0.0, dob=DobSetting.STANDARD)
    fired: list[float] = []
    seq.arm_release(d_l=None, dob=DobSetting.STANDARD, on_release=fired.append)
    n_before = len(v.setpoints)
    seq.step([_frame(1), _frame(2), _frame(3)])
    assert fired == [pytest.approx(0.03)]
    assert v.calls == ["release"]
    assert len(v.setpoints) == n_before + 1
    assert seq.law.drop_t0_s == pytest.approx(0.03)
    w = seq.law.drop_window()
    assert w.t_s[0] == pytest.approx(0.02)
    assert w.t_s[-1] == pytest.approx(0.03)


def test_flight_sequencer_not_commanding_holds_law_and_release() -> None:
    """``commanding=False`` (link down, a failsafe being handled): nothing is stepped or sent
    and the armed release waits; the pose is still forwarded."""
    seq, v = _sequencer()
    seq.engage(z_ref_m=1.0, pose=_frame(0).pose, t_s=0.0, dob=DobSetting.STANDARD)
    seq.arm_release(d_l=None, dob=DobSetting.STANDARD)
    assert seq.step([_frame(1)], commanding=False) is None
    assert v.setpoints == []
    assert v.calls == []
    assert v.forwarded == [1]
    assert seq.release_pending
    seq.step([_frame(2)])
    assert v.calls == ["release"]


def test_flight_sequencer_disengage_stops_commanding_and_the_dob() -> None:
    """Disengage withdraws a pending release, sends nothing more and switches the DOB off."""
    seq, v = _sequencer()
    seq.engage(z_ref_m=1.0, pose=_frame(0).pose, t_s=0.0, dob=DobSetting.HYBRID)
    seq.arm_release(d_l=np.zeros(10), dob=DobSetting.HYBRID)
    seq.disengage()
    assert seq.phase is Phase.IDLE
    assert not seq.release_pending
    assert seq.law.dob_mode == DobSetting.NONE
    seq.step([_frame(1)])
    assert v.setpoints == []
    assert v.calls == []
    with pytest.raises(RuntimeError):
        seq.arm_release(d_l=None, dob=DobSetting.STANDARD)


def test_flight_sequencer_injection_adds_to_the_command() -> None:
    """An injected r(k) is added to the thrust command of the next len(r) frames and recorded
    as (u_a2 + r, z, r, u_a1)."""
    seq, v = _sequencer()
    seq.engage(z_ref_m=1.0, pose=_frame(0).pose, t_s=0.0, dob=DobSetting.NONE)
    seq.step([_frame(1)])
    base = v.setpoints[-1].thrust_norm
    seq.inject(np.array([0.02, -0.02]))
    seq.step([_frame(2)])
    seq.step([_frame(3)])
    seq.step([_frame(4)])
    assert seq.injection_done
    rows = seq.injected
    assert [r[2] for r in rows] == [0.02, -0.02]
    assert v.setpoints[1].thrust_norm - base == pytest.approx(0.02, abs=2e-3)
    assert rows[0][0] == pytest.approx(rows[0][3] + 0.02)  # no DOB: u_a2 = u_a1
