"""``companion report``: metrics per drop event and PNG plots from a synthetic flight log."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main as companion_main
from companion.flightlog import FlightLogWriter

Z_REF_M = 1.5
T_DROPS_S = (5.0, 20.0)


def drop_error(t_rel: float) -> float:
    """Synthetic post-drop altitude error, m (0 before the release)."""
    if t_rel < 0:
        return 0.0
    return 0.1 * math.exp(-0.5 * t_rel) * math.sin(2 * math.pi * t_rel) + 0.003


def write_synthetic_log(path: Path, *, with_dob: bool = True, end_s: float = 30.0) -> None:
    """100 Hz flight with two drops (hybrid then standard) at T_DROPS_S."""
    with FlightLogWriter(path, config_snapshot={"synthetic": True}, background=False) as log:
        for k in range(round(end_s * 100)):
            t = k / 100.0
            e = sum(drop_error(t - td) for td in T_DROPS_S)
            z = Z_REF_M + e
            log.write(
                "/pose",
                t,
                {
                    "seq": k,
                    "x_m": 0.0,
                    "y_m": 0.0,
                    "z_m": z,
                    "qw": 1.0,
                    "qx": 0.0,
                    "qy": 0.0,
                    "qz": 0.0,
                },
            )
            if with_dob:
                log.write(
                    "/dob",
                    t,
                    {
                        "dob": "hybrid",
                        "mode": "thrust",
                        "z_m": z,
                        "z_ref_m": Z_REF_M,
                        "u_a1": 0.02 * e,
                        "d_hat_o": -e,
                        "d_hat_l": 0.5 * e,
                        "d_hat_a": -0.5 * e,
                        "u_a2": 0.02 * e + 0.5 * e,
                        "limited": False,
                    },
                )
            for i, td in enumerate(T_DROPS_S):
                if k == round(td * 100):
                    event = {
                        "kind": "drop_command",
                        "mass_kg": 0.095,
                        "dob": ("hybrid", "standard")[i],
                    }
                    if not with_dob:
                        event["z_ref_m"] = Z_REF_M
                    log.write("/event", t, event)


def expected_metrics(t_release_s: float) -> tuple[float, float, float]:
    """Hand computation on the 770-sample grid: (l2_m, max_dev_m, ss_err_m)."""
    grid = t_release_s + np.arange(770) / 100.0
    e = np.array([sum(drop_error(t - td) for td in T_DROPS_S) for t in grid])
    return float(np.sqrt(np.sum(e**2))), float(np.max(np.abs(e))), float(np.mean(np.abs(e[-100:])))


@pytest.mark.parametrize("with_dob", [True, False])
def test_report_cli_metrics_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], with_dob: bool
) -> None:
    """Both drops are evaluated (from /dob, or /pose + event z_ref) and the PNGs are written."""
    log_path = tmp_path / "flight.mcap"
    write_synthetic_log(log_path, with_dob=with_dob)
    out = tmp_path / "plots"
    assert companion_main(["report", str(log_path), "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    drops = result["drops"]
    assert [d["t_release_s"] for d in drops] == list(T_DROPS_S)
    assert [d["dob"] for d in drops] == ["hybrid", "standard"]
    for d in drops:
        assert d["source"] == ("/dob" if with_dob else "/pose")
        l2, mx, ss = expected_metrics(d["t_release_s"])
        m = d["metrics"]
        np.testing.assert_allclose(
            [m["l2_m"], m["max_dev_m"], m["ss_err_m"]], [l2, mx, ss], rtol=1e-9
        )
    names = {Path(p).name for p in result["plots"]}
    expected = {"altitude.png", "drop0_altitude.png", "drop1_altitude.png"}
    if with_dob:
        expected |= {"drop0_dob.png", "drop1_dob.png"}
    assert names == expected
    for name in names:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_cli_window_not_covered_exit_1(tmp_path: Path) -> None:
    """A log that ends inside the second window: that drop is reported, exit status 1."""
    log_path = tmp_path / "short.mcap"
    write_synthetic_log(log_path, end_s=24.0)
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(log_path), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1, proc.stderr
    assert "drop 0 at t=5.000 s" in proc.stdout
    assert "l2_m=" in proc.stdout
    assert "drop 1 at t=20.000 s" in proc.stdout
    assert "not evaluated" in proc.stdout
    assert (tmp_path / "short_report").exists() is False


def test_report_cli_unreadable_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A missing or non-MCAP file gives exit status 2 and a message."""
    assert companion_main(["report", str(tmp_path / "missing.mcap")]) == 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"definitely not mcap")
    assert companion_main(["report", str(bad)]) == 2
    assert "cannot read" in capsys.readouterr().out


def test_report_cli_default_out_dir(tmp_path: Path) -> None:
    """Without --out, plots go to <log dir>/<stem>_report."""
    log_path = tmp_path / "flight.mcap"
    write_synthetic_log(log_path, end_s=14.0)
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(log_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stdout  # one drop (t = 5 s), window covered
    assert (tmp_path / "flight_report" / "drop0_altitude.png").exists()
