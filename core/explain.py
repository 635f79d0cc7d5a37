"""Why a result scored as it did: per-effector and per-level parts of LSim, and CSim's ratios."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import EFFECTORS, N_LEVELS, REGION_LEVEL
from .similarity import mirror_arrays, ratio

__all__ = ["Explanation", "explain_pair"]


@dataclass
class Explanation:
    """Parts of one pair's score.

    Attributes
    ----------
    effector_level : (5, 7) ndarray
        Contribution of each effector at each level to ``LS_k`` (columns sum to ``LS_k``).
    effector_lsim : (5,) ndarray
        Each effector's share of ``LSim(L)`` (sums to ``lsim``).
    global_ratios : (3,) ndarray
        ``ratio(σ_A,i, σ_B,i)`` for right, up, forward (their mean is ``csim``).
    """

    effector_level: np.ndarray
    effector_lsim: np.ndarray
    global_ratios: np.ndarray
    lsim: float
    csim: float
    sim: float
    t: float
    level: int
    mirrored: bool
    effectors: tuple = EFFECTORS


def _effector_level(qa, qs, a, s):
    both = (qa > 0) & (a > 0)
    r = ratio(qs, s).mean(axis=-1)
    S = np.where(both, (qa + a) * 0.5 * r, 0.0)  # (5, 127)
    out = np.zeros((5, N_LEVELS))
    for k in range(N_LEVELS):
        out[:, k] = S[:, REGION_LEVEL == k].sum(axis=1) / 5
    return out


def explain_pair(q_ap, q_sd, q_gsd, ap, sd, gsd, t: float, level: int, mirror: bool = False) -> Explanation:
    """Explain ``Sim(t, L)`` of a query against one clip (with ``mirror``: the better image)."""
    q_ap, q_sd, ap, sd = (np.asarray(x, dtype=np.float64) for x in (q_ap, q_sd, ap, sd))
    el = _effector_level(q_ap, q_sd, ap, sd)
    g = ratio(np.asarray(q_gsd), np.asarray(gsd))
    cs = float(g.mean())
    ls = float(el.sum(axis=0)[: level + 1].mean())
    mirrored = False
    if mirror:
        m_ap, m_sd = mirror_arrays(q_ap, q_sd)
        elm = _effector_level(m_ap, m_sd, ap, sd)
        lsm = float(elm.sum(axis=0)[: level + 1].mean())
        if t * lsm > t * ls:
            el, ls, mirrored = elm, lsm, True
    per_eff = el[:, : level + 1].mean(axis=1)
    return Explanation(el, per_eff, g, ls, cs, t * ls + (1 - t) * cs, t, level, mirrored)
