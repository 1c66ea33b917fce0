"""The peak rise of the true altitude after a payload release, from the rig's logs.

The rig (:mod:`sitl.px4sih.rig`) writes every ground-truth sample to its truth log (JSONL,
``t_s`` and ``z_m`` among the fields, z up) and its events (JSONL, ``release_command`` and
``released`` with ``t_s``) on one clock, so the release can be found on the truth trace.

>>> import json, pathlib, tempfile
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> rows = [{"t_s": i / 100, "z_m": 1.0 + (0.2 if i >= 150 else 0.0)} for i in range(400)]
>>> _ = (d / "t.jsonl").write_text("".join(json.dumps(r) + "\\n" for r in rows))
>>> ev = [{"t_s": 1.0, "kind": "release_command"}, {"t_s": 1.01, "kind": "released"}]
>>> _ = (d / "e.jsonl").write_text("".join(json.dumps(e) + "\\n" for e in ev))
>>> p = release_peak(d / "t.jsonl", d / "e.jsonl")
>>> round(p["peak_rise_m"], 3), p["t_peak_s"]
(0.2, 0.5)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["release_peak"]


def release_peak(truth_log: Path, events: Path, window_s: float = 7.7) -> dict[str, Any]:
    """``peak_rise_m``: max true z over ``window_s`` (s) after the release command minus the
    mean z over the second before it (m); ``t_peak_s``: when, s after the command;
    ``truth_max_dev_m``: max |z − that mean| over the window (m); ``mass_change_after_s``:
    command to PX4's SIH_MASS echo (s); ``pre_release_z_sd_m``: SD of z over the second before
    (m); ``peak_rise_4s_m`` / ``t_peak_4s_s``: the same over the first 4 s only. Empty if no
    release was logged or the trace does not cover it."""
    release = confirmed = None
    for line in events.read_text(encoding="utf-8").splitlines():
        ev = json.loads(line)
        if ev.get("kind") == "release_command" and release is None:
            release = float(ev["t_s"])
        elif ev.get("kind") == "released" and confirmed is None:
            confirmed = float(ev["t_s"])
    if release is None:
        release = confirmed  # released by the rig itself (no command seen)
    if release is None:
        return {}
    rows = [json.loads(line) for line in truth_log.read_text(encoding="utf-8").splitlines()]
    t = np.array([float(r["t_s"]) for r in rows]) - release
    z = np.array([float(r["z_m"]) for r in rows])
    before = (t >= -1.0) & (t < 0.0)
    after = (t >= 0.0) & (t <= window_s)
    if not before.any() or not after.any():
        return {}
    z0 = float(z[before].mean())
    i = int(np.argmax(np.where(after, z, -np.inf)))
    early = after & (t <= 4.0)  # the first rise, before a slow estimate drift can win
    j = int(np.argmax(np.where(early, z, -np.inf)))
    return {
        "peak_rise_4s_m": float(z[j] - z0),
        "t_peak_4s_s": float(t[j]),
        "peak_rise_m": float(z[i] - z0),
        "t_peak_s": float(t[i]),
        "truth_max_dev_m": float(np.abs(z[after] - z0).max()),
        "mass_change_after_s": None if confirmed is None else confirmed - release,
        "pre_release_z_sd_m": float(z[before].std()),
    }
