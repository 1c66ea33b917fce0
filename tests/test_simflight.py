"""In-process drop flight: the daemon's MCAP topics, hover before the release, the drop."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.flight.sim_drop import DropFlightConfig, fly_drop
from companion.flightlog import read_flight_log
from companion.wire.mission import ActuationMode, DobSetting


def test_simflight_writes_daemon_topics(tmp_path: Path) -> None:
    """A drop flight logs /config, /pose, /setpoint, /dob, /telemetry, /event, /drop_report."""
    path = tmp_path / "drop.mcap"
    f = fly_drop(DropFlightConfig(mass_kg=0.12, seed=4), log_path=path)
    log = read_flight_log(path)
    for topic in ("/config", "/pose", "/setpoint", "/dob", "/telemetry", "/event", "/drop_report"):
        assert log.get(topic), topic
    kinds = [m["kind"] for _, m in log["/event"]]
    assert "drop_command" in kinds
    assert "release_ack" in kinds
    assert f.release_ack == 0
    assert not log.truncated
    dob = [m for _, m in log["/dob"]]
    assert dob == f.messages["/dob"]
    t = np.array([m["t_s"] for m in dob])
    assert np.allclose(np.diff(t), 0.01, atol=1e-6)


def test_simflight_hovers_then_drops(tmp_path: Path) -> None:
    """Before the release the vehicle hovers at 1 m; after it, it rises and recovers."""
    f = fly_drop(DropFlightConfig(mass_kg=0.19, seed=1))
    tr = f.trace()
    k0 = int(np.searchsorted(tr.t_s, tr.t_drop_s))
    pre = tr.z_m[k0 - 100 : k0]
    assert abs(pre.mean() - 1.0) < 0.02
    post = tr.z_m[k0 : k0 + 770]
    assert post.max() - 1.0 > 0.02
    assert f.report["l2_m"] > 0
    assert any(e["kind"] == "payload_released" for e in f.vehicle_events)


def test_simflight_dataset_build_small(tmp_path: Path) -> None:
    """``build_dataset`` flies, logs, labels from the logs and writes a consistent manifest."""
    import hashlib
    import json

    from companion.predictor.dataset import DatasetConfig, build_dataset, load_dataset

    ds = build_dataset(DatasetConfig(n=2, workers=1, seed=5), tmp_path, progress=False)
    assert ds.labels.shape == (2, 770)
    np.testing.assert_allclose(ds.masses_kg, [0.02, 0.19])
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert man["seeds"] == [5000, 5001]
    assert man["dob"] == "standard"
    for row in man["files"]:
        blob = (tmp_path / "flights" / row["path"]).read_bytes()
        assert hashlib.sha256(blob).hexdigest() == row["sha256"]
    assert load_dataset(tmp_path).labels_sha256 == man["labels_sha256"]
    assert np.all(ds.labels[1, 100:] > ds.labels[0, 100:])  # heavier payload, larger step


def test_simflight_drop_dob_runs_through_the_hover() -> None:
    """The flight's DOB is active from offboard entry; at a hybrid release the observer keeps
    its state — up to the release sample it is the standard flight's, sample for sample (same
    seed), no restart from zero — and d̂_l plays from the drop-command sample."""
    d_l = np.zeros(770)
    d_l[:5] = 1e-4
    fh = fly_drop(DropFlightConfig(mass_kg=0.145, seed=2, dob=DobSetting.HYBRID, d_l=d_l))
    fs = fly_drop(DropFlightConfig(mass_kg=0.145, seed=2, dob=DobSetting.STANDARD))
    dob, std = fh.messages["/dob"], fs.messages["/dob"]
    t = np.array([m["t_s"] for m in dob])
    k0 = int(np.searchsorted(t, fh.t_drop_s - 1e-9))
    assert {m["dob"] for m in dob} == {"hybrid"}
    assert {m["dob"] for m in std} == {"standard"}
    d_o = np.array([m["d_hat_o"] for m in dob])
    d_o_std = np.array([m["d_hat_o"] for m in std])
    assert np.array_equal(d_o[: k0 + 1], d_o_std[: k0 + 1])
    assert np.mean(np.abs(d_o[k0 - 100 : k0])) > 5e-4  # running, not restarted at 0
    assert all(m["d_hat_l"] == 0.0 for m in dob[:k0])
    assert dob[k0]["d_hat_l"] == 1e-4  # d̂_l plays from the drop-command sample


def test_simflight_position_mode_dob_holds_the_reference() -> None:
    """Position mode (the paper's eq. (34) design, no C outside the DOB): the DOB's operating
    point is the setpoint, so it removes the hover's altitude offset and the drop's, instead
    of holding the altitude it was switched on at; and it beats no DOB after the release."""
    err: dict[str, tuple[float, float]] = {}
    for dob in (DobSetting.NONE, DobSetting.STANDARD):
        f = fly_drop(
            DropFlightConfig(mass_kg=0.145, seed=3, mode=ActuationMode.POSITION, dob=dob)
        )
        rows = f.messages["/dob"]
        t = np.array([m["t_s"] for m in rows])
        e = np.array([m["z_m"] - m["z_ref_m"] for m in rows])
        k0 = int(np.searchsorted(t, f.t_drop_s - 1e-9))
        window = e[k0 : k0 + 770]
        err[dob] = (float(np.mean(np.abs(e[k0 - 100 : k0]))), float(np.linalg.norm(window)))
    hover_std, l2_std = err["standard"]
    assert hover_std < 0.005  # within 5 mm of the reference in the last second of the hover
    assert l2_std < 0.5 * err["none"][1]
