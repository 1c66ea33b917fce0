"""The paper preset (eq. 34, section 4) and the as-designed DOB objects built from it.

``paper_preset()`` loads ``companion/data/eq34.json`` through :mod:`importlib.resources` and
returns the printed transfer functions (P̂, M, Q, L, T; Ts = 0.01 s) next to what we *design*
from P̂ and Q: ``M = Q·P̂⁻¹`` realised causally by
:func:`~companion.control.dob.stable_inverse`, ``C = 0`` (the plant absorbs the baseline
controller, section 4), and the augmented plant ``F`` of eqs. (25)–(26).

The printed M is ``P̂⁻¹`` with a one-sample advance, i.e. non-causal; it is kept as
polynomial coefficients (``m_printed_num_z_inv``/``..._den_...``) because a
:class:`~companion.control.lti.DiscreteTF` must be proper.

>>> pre = paper_preset()
>>> pre.dt_s, pre.F.A.shape, round(pre.p_hat.dcgain(), 4)
(0.01, (5, 5), 0.9704)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

from .augment import AugmentedPlant, build_F
from .dob import InverseDesign, stable_inverse
from .lti import DiscreteTF

__all__ = ["PaperPreset", "load_eq34", "paper_preset"]


@lru_cache(maxsize=1)
def _eq34_text() -> str:
    return resources.files("companion.data").joinpath("eq34.json").read_text(encoding="utf-8")


def load_eq34() -> dict[str, Any]:
    """The raw ``eq34.json`` dict (a fresh copy each call)."""
    data = json.loads(_eq34_text())
    assert isinstance(data, dict)
    return data


@dataclass(frozen=True)
class PaperPreset:
    """Printed eq. (34) blocks and the as-designed objects (DOB-channel units, Ts = dt_s s)."""

    dt_s: float
    p_hat: DiscreteTF
    q: DiscreteTF
    l_printed: DiscreteTF
    t_printed: DiscreteTF
    m_printed_num_z_inv: list[float]
    m_printed_den_z_inv: list[float]
    inverse: InverseDesign
    F: AugmentedPlant
    raw: dict[str, Any]

    @property
    def m(self) -> DiscreteTF:
        """As-designed causal ``M = Q·P̂⁻¹``."""
        return self.inverse.m

    @property
    def c(self) -> None:
        """Baseline controller of the design: none (C = 0, absorbed in P̂)."""
        return None


def paper_preset() -> PaperPreset:
    """Build the preset (fast; no optimisation)."""
    raw = load_eq34()
    dt = float(raw["sample_time_s"])

    def tf(key: str) -> DiscreteTF:
        return DiscreteTF.from_z_inverse(raw[key]["num"], raw[key]["den"], dt)

    p_hat, q = tf("P_hat"), tf("Q")
    inv = stable_inverse(p_hat, q)
    return PaperPreset(
        dt_s=dt, p_hat=p_hat, q=inv.q, l_printed=tf("L"), t_printed=tf("T"),
        m_printed_num_z_inv=[float(x) for x in raw["M"]["num"]],
        m_printed_den_z_inv=[float(x) for x in raw["M"]["den"]],
        inverse=inv, F=build_F(p_hat, inv.m, inv.q, None), raw=raw,
    )  # fmt: skip
