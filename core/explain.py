"""Why a result scored as it did.

The paper's method (:func:`explain_pair`): per-effector and per-level parts of LSim, and
CSim's ratios. The enhanced method (:func:`explain_enhanced`): its local-only and
global-only similarities, how much of the distance ``d(t, L)`` comes from each part of the
learned metric, and how far the two clips' motion descriptors lie apart, block by block
(speed, turning, ...), in units of the training clips' spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import EFFECTORS, N_LEVELS, REGION_LEVEL
from .motion import BLOCKS, LOCAL_DIM
from .similarity import mirror_arrays, ratio

__all__ = ["Explanation", "explain_pair", "EnhancedExplanation", "explain_enhanced"]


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
    # The ranking's arithmetic (similarity.level_sums): per cell in the clip's precision,
    # sums in float64, so the parts add up to the number the results list shows.
    dt = np.result_type(a.dtype, s.dtype)
    qa, qs = qa.astype(dt), qs.astype(dt)
    both = (qa > 0) & (a > 0)
    r = ratio(qs, s).astype(dt)
    r = (r[..., 0] + r[..., 1] + r[..., 2]) / dt.type(3.0)
    S = np.where(both, (qa + a) * dt.type(0.5) * r, dt.type(0.0)).astype(np.float64)  # (5, 127)
    out = np.zeros((5, N_LEVELS))
    for k in range(N_LEVELS):
        out[:, k] = S[:, REGION_LEVEL == k].sum(axis=1) / 5
    return out


def explain_pair(q_ap, q_sd, q_gsd, ap, sd, gsd, t: float, level: int, mirror: bool = False) -> Explanation:
    """Explain ``Sim(t, L)`` of a query against one clip (with ``mirror``: the better image)."""
    q_ap, q_sd = (np.asarray(x, dtype=np.float64) for x in (q_ap, q_sd))
    ap, sd = np.asarray(ap), np.asarray(sd)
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


@dataclass
class EnhancedExplanation:
    """Parts of one pair's score under the enhanced method (:mod:`.enhanced`).

    Attributes
    ----------
    sim : float
        ``Sim(t, L)``, as the ranking has it.
    local_sim, global_sim : float
        ``Sim(1, L)`` (the effectors alone) and ``Sim(0, L)`` (the whole body's path alone):
        the results list's *Local* and *Global* columns.
    distance : float
        ``d(t, L)``; ``sim = 1 / (1 + distance / tau)``.
    tau : float
        ``τ_L``, the median distance of the training pairs at this level.
    mahalanobis_share, lda_share : float
        Shares of ``distance`` from the Mahalanobis part (the motion descriptor) and from the
        discriminant part of level ``L`` (LDA over the descriptor and the occupancy AP_L). Both
        parts are squared norms, so each lies in [0, 1] and they sum to 1 (both 0 when the
        distance is 0).
    blocks : tuple of (name, dims)
        The descriptor's blocks, :data:`.motion.BLOCKS`.
    block_difference : (len(blocks),) ndarray
        Root-mean-square of ``(x_A − x_B) / sd`` over each block's columns: how far the two
        clips lie apart on that block, in standard deviations of the training clips.
    block_share : (len(blocks),) ndarray
        Each block's share of the summed squares of those standardised differences (sums to
        1; all 0 for identical descriptors).
    block_local : (len(blocks),) bool ndarray
        Blocks of the local inputs (weighed by ``t``); the others are global (``1 − t``).
    """

    sim: float
    local_sim: float
    global_sim: float
    distance: float
    tau: float
    mahalanobis_share: float
    lda_share: float
    block_difference: np.ndarray
    block_share: np.ndarray
    block_local: np.ndarray
    t: float
    level: int
    mirrored: bool
    blocks: tuple = BLOCKS
    method: str = "enhanced"


def explain_enhanced(lib, query_motion, query_ap, row: int, t: float, level: int,
                     mirrored: bool = False, window: int = -1, query_row: int | None = None,
                     mirror: bool = False) -> EnhancedExplanation:
    """Explain the enhanced method's ``Sim(t, L)`` of a query against library clip ``row``.

    Parameters
    ----------
    lib : Library
        Its parameters (``lib.params``) and embedding are the ranking's, so ``sim`` is the
        number the results list shows.
    query_motion : (104,) ndarray, the query's motion descriptor.
    query_ap : (5, 127) ndarray, the query's occupancy.
    row : int, the library clip.
    t, level : the controls.
    mirrored : bool
        Explain the query's mirror image instead (the results row it won, ``⇋``).
    window : int
        The window of a long take that matched (a row of ``lib.windows``), -1 for the whole clip.
    query_row : int, optional
        The query's own library row when it is a library clip: its projection is then the
        library's, as in the ranking (so the numbers agree to the last digit).
    mirror : bool
        The ranking compared the mirror image too (the Mirror control; implied by
        ``mirrored``): a clip nearly equal to either image then has both images' terms
        from the exact differences, and so has the explanation.
    """
    from .enhanced import distance, embed_query, mirror_inputs, part_terms_many

    if not 0.0 <= t <= 1.0:
        raise ValueError(f"t must lie in [0, 1], not {t}")
    level = int(level)
    p = lib.params
    motion = np.asarray(query_motion, dtype=np.float64)
    ap = np.asarray(query_ap, dtype=np.float64)
    # The ranking's own arithmetic (its projections of the query and of its mirror image,
    # float32, part_terms), so the numbers agree.
    q, qm = embed_query(p, motion, ap)
    if query_row is not None:
        q = lib.embedding(p).take(query_row)
    if mirrored:
        motion, ap = mirror_inputs(motion, ap)
    other = lib.embedding(p).take([row]) if window < 0 else lib.window_embedding(p).take([window])
    # The images the ranking compared, in one pass as it did; the one asked for explained.
    images = [q, qm] if (mirror or mirrored) else [q]
    terms = part_terms_many(images, other)[1 if mirrored else 0][0]  # (8, 3)
    tau = float(p.tau[level])

    def sim_at(tt):
        return float(1.0 / (1.0 + distance(terms, tt, level) / tau))

    one_part = terms.copy()
    one_part[1 + level] = 0.0  # the Mahalanobis part alone (distance adds parts 0 and 1 + L)
    d_maha = float(distance(one_part, t, level))
    d = float(distance(terms, t, level))
    d_lda = max(d - d_maha, 0.0)
    shares = (d_maha / d, d_lda / d) if d > 0 else (0.0, 0.0)

    src = lib.table["motion"][row] if window < 0 else lib.windows["motion"][window]
    z = (motion - np.asarray(src, dtype=np.float64)) / p.sd
    bounds = np.concatenate([[0], np.cumsum([n for _, n in BLOCKS])])
    sq = np.add.reduceat(z * z, bounds[:-1])
    sizes = np.diff(bounds)
    total = float(sq.sum())
    return EnhancedExplanation(
        sim=sim_at(t), local_sim=sim_at(1.0), global_sim=sim_at(0.0), distance=d, tau=tau,
        mahalanobis_share=float(shares[0]), lda_share=float(shares[1]),
        block_difference=np.sqrt(sq / sizes), block_share=sq / total if total > 0 else np.zeros(len(sq)),
        block_local=bounds[:-1] < LOCAL_DIM, t=float(t), level=level, mirrored=bool(mirrored))
