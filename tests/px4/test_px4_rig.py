"""The PX4 SIH rig on its own: PX4 starts, SIH ground truth becomes mocap, faults, payload.

Needs a PX4 v1.16 SITL build named by ``PX4_SITL_DIR``; skipped (never passed) otherwise.
"""

from __future__ import annotations

import json
import threading
import time

import pytest

from companion.wire.pose import decode_pose
from companion.wire.session import open_session
from sitl.px4sih import px4_sitl_dir, query_state, running_px4_sih

pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(
        px4_sitl_dir() is None, reason="PX4_SITL_DIR does not name a PX4 SITL build (bin/px4)"
    ),
    pytest.mark.timeout(240),
]


def _query(session, key, payload=None):
    for reply in session.get(key, payload=json.dumps(payload) if payload else None, timeout=5):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def test_px4_rig_mocap_from_ground_truth_dropout_and_payload(tmp_path):
    """Poses at ~100 Hz from SIH's truth (vehicle on the ground at the origin), none during a
    mocap_dropout, and a payload release through the payload queryable lowers SIH_MASS."""
    with running_px4_sih(payload_kg=0.145, events=tmp_path / "events.jsonl") as sitl:
        session = open_session(connect=[sitl.zenoh_endpoint])
        try:
            arrivals: list[float] = []
            poses = []
            lock = threading.Lock()

            def on_pose(sample):
                with lock:
                    arrivals.append(time.monotonic())
                    poses.append(decode_pose(sample.payload.to_bytes()))

            sub = session.declare_subscriber(sitl.pose_key, on_pose)
            state = query_state(session, sitl)
            assert state["sih_mass_kg"] == pytest.approx(1.145, abs=1e-6)
            time.sleep(3.0)
            assert query_state(session, sitl)["truth_rate_hz"] > 150.0  # 250 Hz asked
            with lock:
                n_before = len(poses)
                last = poses[-1]
            assert 250 <= n_before <= 330, n_before  # 3 s at 100 Hz, with start-up slack
            assert abs(last.x_m) < 0.05
            assert abs(last.y_m) < 0.05
            assert abs(last.z_m) < 0.05
            assert abs(last.qw) == pytest.approx(1.0, abs=0.01)  # level, facing north
            reply = _query(session, sitl.fault_key, {"fault": "mocap_dropout", "duration_s": 1.0})
            assert reply["accepted"], reply
            t_fault = time.monotonic()
            time.sleep(1.6)
            with lock:
                gap = [t for t in arrivals if t_fault + 0.05 < t < t_fault + 0.95]
                resumed = [t for t in arrivals if t > t_fault + 1.1]
            assert gap == []
            assert len(resumed) > 20
            reply = _query(session, f"sitl/{sitl.subject}/payload", {"action": "release"})
            assert reply["accepted"], reply
            state = query_state(session, sitl)
            assert state["sih_mass_kg"] == pytest.approx(1.0, abs=1e-6)
            assert state["payload_kg"] == 0.0
            sub.undeclare()
        finally:
            session.close()
    kinds = [e["kind"] for e in sitl.read_events()]
    assert kinds[0] == "start"
    assert "released" in kinds
    assert kinds[-1] == "stop"
    assert sitl.process.returncode == 0
