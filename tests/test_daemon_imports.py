"""The daemon's import path stays light: neither torch nor scipy (RSS target)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

_PROBE = (
    "import json, sys\n"
    "import companion.daemon.service, companion.cli.run\n"
    "from companion.config import load_config\n"
    "from companion.control.law import ControlLaw\n"
    "from companion.control.design import design_for_mode\n"
    "cfg = load_config(None)\n"
    "law = ControlLaw(cfg.law_config(), design_for_mode('thrust', hover_thrust=0.5),\n"
    "                 hover_thrust=0.5)\n"
    "law.engage(z_m=1.0, xy_m=(0.0, 0.0))\n"
    "law.set_dob('standard')\n"
    "for k in range(100):\n"
    "    law.step(1.0, (0.0, 0.0), k * 0.01)\n"
    "heavy = ('torch', 'scipy', 'cvxpy', 'control', 'matplotlib')\n"
    "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & set(heavy))))\n"
)


def test_daemon_imports_no_torch_no_scipy() -> None:
    """Importing the service and flying the control law (design built in) loads neither
    torch nor scipy (nor cvxpy, python-control, matplotlib)."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, cwd=REPO, check=True
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


_WARM_PROBE = (
    "import json, sys\n"
    "from companion.config import load_config\n"
    "from companion.predictor.provider import provider_for_daemon\n"
    "src = provider_for_daemon(load_config(None))\n"
    "src.warm_up()\n"
    "heavy = ('torch', 'scipy', 'cvxpy', 'control', 'matplotlib')\n"
    "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & set(heavy))))\n"
)


def test_daemon_learning_source_warm_up_loads_scipy_but_not_the_solver() -> None:
    """The start-up warm-up of the learning-signal source (a cache hit needs the design's
    key: C's LTI form, which composes with scipy) loads scipy, never torch, cvxpy or
    matplotlib; those stay for a cache miss (cvxpy) or training (torch)."""
    out = subprocess.run(
        [sys.executable, "-c", _WARM_PROBE], capture_output=True, text=True, cwd=REPO, check=True
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["scipy"]
