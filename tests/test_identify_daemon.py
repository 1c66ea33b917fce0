"""``python -m mission identify`` through the daemon against the built-in SITL (separate
processes, real zenoh and MAVLink), ``companion identify`` on the daemon's log, and the
daemon's refusal at start of a design file made for the other mode."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from daemon_process import REPO, running_daemon
from sitl_process import running_sitl

from companion.cli import identify as identify_cli
from companion.control.design import builtin_thrust_design, design_file_document
from companion.experiment.identify import excitations_from_log


def test_identify_daemon_refuses_a_design_of_the_other_mode_at_start(tmp_path: Path) -> None:
    """``companion run`` with a thrust-mode design file and ``control.mode = "position"``
    exits 2 at start with a ConfigError naming the mismatch (before connecting anything)."""
    design = tmp_path / "design.json"
    doc = design_file_document(builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    design.write_text(json.dumps(doc))
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(
        f'[control]\nmode = "position"\ndesign_file = "{design}"\n'
        f'[log]\ndirectory = "{tmp_path / "logs"}"\n[state]\ndirectory = "{tmp_path / "st"}"\n'
        "[auth]\nrequired = false\n"
    )
    p = subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    assert "was made for the thrust mode" in p.stderr
    assert "control.mode = 'position'" in p.stderr


@pytest.mark.slow
def test_identify_daemon_flies_the_excitation_and_logs_it(tmp_path: Path) -> None:
    """Take off, ``identify --duration-s 6`` (standard DOB running): the reply gives the log
    and the figures (600 samples, ±0.03, excursion within the bound); the log holds the
    excitation between its events, and ``companion identify`` makes a design from it. An
    amplitude above the mode's maximum is refused ``invalid_argument``; a mocap dropout (a
    failsafe) stops a second excitation (``aborted``, figures included); the vehicle lands."""
    with running_sitl() as sitl, running_daemon(sitl, tmp_path) as d:
        rc, rep = d.mission("takeoff", "1.0", timeout_s=90)
        assert rc == 0, rep
        rc, bad = d.mission("identify", "--amplitude", "0.5")
        assert rc == 1
        assert bad["code"] == "invalid_argument", bad
        rc, rep = d.mission("identify", "--duration-s", "6", "--amplitude", "0.03", timeout_s=60)
        assert rc == 0, rep
        assert rep["code"] == "ok"
        assert rep["samples"] == rep["samples_planned"] == 600
        assert rep["amplitude"] == pytest.approx(0.03)
        assert rep["mode"] == "thrust"
        assert rep["dob"] == "standard"
        assert 0.0 < rep["max_excursion_m"] < rep["excursion_limit_m"]
        assert rep["duration_s"] == pytest.approx(6.0)
        assert rep["settled"] is True  # the reply waited for the steady hover again
        st = d.status()
        assert st["busy"] is None
        assert st["controlling"] is True
        # a failsafe (1 s without mocap) stops a running excitation: aborted, with its figures
        with ThreadPoolExecutor(1) as pool:
            running = pool.submit(d.mission, "identify", "--duration-s", "20", timeout_s=60)
            time.sleep(3.0)
            d.fault({"fault": "mocap_dropout", "duration_s": 1.0})
            rc, ab = running.result()
        assert rc == 1, ab
        assert ab["code"] == "aborted", ab
        assert "failsafe stale_mocap" in ab["error"]
        assert 100 < ab["samples"] < ab["samples_planned"] == 2000
        rc, rep_land = d.mission("land", timeout_s=90)
        assert rc == 0, rep_land
    log = Path(rep["log"])
    found = excitations_from_log(log)
    assert len(found) == 2
    assert found[1].end["aborted"] is not None
    assert found[1].record.u.size == ab["samples"]
    x = found[0]
    assert x.record.u.size == 600
    assert x.start["signal"] == "prbs"
    assert x.end["aborted"] is None
    assert x.record.hover_thrust == pytest.approx(0.5)
    assert x.hover_thrust_measured is not None
    assert abs(x.hover_thrust_measured - 0.513) < 0.02  # the SITL's true hover thrust
    out = tmp_path / "design.json"
    args = argparse.Namespace(
        logs=[log], out=out, json=None, config=None, vaf_tolerance=0.1, force=False
    )
    assert identify_cli.run(args) == 0
    doc = json.loads(out.read_text())
    assert doc["mode"] == "thrust"
    assert [src["used"] for src in doc["sources"]] == [True, False]  # the aborted one is short
