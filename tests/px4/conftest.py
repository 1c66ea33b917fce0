"""Fixtures of the PX4 SIH rig tests (``-m px4``; they skip unless ``PX4_SITL_DIR`` is set).

The helpers of ``tests/`` (``daemon_process``, ``sitl_process``) are imported from the
parent directory, which pytest does not put on ``sys.path`` for this sub-directory.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
