"""Retrieval quality of the method on a labelled library (METHOD.md §6).

Every clip queries all others (itself excluded); relevant = the same label. Average
precision, precision@10 and R-precision per query, averaged over queries with at least
one relevant clip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .similarity import lsim

__all__ = ["Metrics", "all_pairs", "evaluate_scores", "metrics_for_ranking", "GRID_T", "GRID_LEVELS"]

GRID_T = (0.0, 0.25, 0.5, 0.75, 1.0)
GRID_LEVELS = tuple(range(7))


@dataclass
class Metrics:
    map: float
    p_at_10: float
    r_precision: float
    queries: int
    per_query_ap: np.ndarray

    def line(self) -> str:
        return f"mAP {self.map:.3f}  P@10 {self.p_at_10:.3f}  R-precision {self.r_precision:.3f}"


def all_pairs(lib, mirror: bool = False):
    """Per-level sums (N, N, 7), CSim (N, N) and mirror level sums (or None) of every pair."""
    n = len(lib)
    ls = np.zeros((n, n, 7))
    lsm = np.zeros((n, n, 7)) if mirror else None
    cs = np.zeros((n, n))
    for i in np.flatnonzero(lib.valid):
        q = lib.score_row(int(i), mirror=mirror, windows=False)
        ls[i], cs[i] = q.ls, q.cs
        if mirror:
            lsm[i] = q.ls_mirror
    return ls, cs, lsm


def metrics_for_ranking(order: np.ndarray, relevant: np.ndarray) -> tuple[float, float, float]:
    """AP, P@10 and R-precision of one ranked list; ``relevant`` (len(order),) bool in rank order."""
    R = int(relevant.sum())
    hits = np.cumsum(relevant)
    ranks = np.arange(1, len(order) + 1)
    ap = float((hits[relevant] / ranks[relevant]).sum() / R)
    p10 = float(hits[min(10, len(order)) - 1] / 10) if len(order) else 0.0
    rp = float(hits[R - 1] / R)
    return ap, p10, rp


def evaluate_scores(ls, cs, labels, valid, t: float, level: int, lsm=None, queries=None) -> Metrics:
    """Metrics at one (t, L) from precomputed pair scores.

    Parameters
    ----------
    ls : (N, N, 7) ndarray, cs : (N, N) ndarray
        Pair scores, row = query.
    labels : sequence of str, (N,); '' means unlabelled (never relevant, never a query).
    valid : (N,) bool
    lsm : (N, N, 7) ndarray, optional
        Mirror-image level sums; with it, each pair scores the better of the two.
    queries : index array, optional
        Which rows query (default: all labelled, valid ones).
    """
    labels = np.asarray(labels, dtype=object)
    n = len(labels)
    sim = t * lsim(ls, level) + (1 - t) * cs
    if lsm is not None:
        sim = np.maximum(sim, t * lsim(lsm, level) + (1 - t) * cs)
    tiebreak = np.arange(n)
    aps, p10s, rps = [], [], []
    qs = np.flatnonzero(valid & (labels != "")) if queries is None else np.asarray(queries)
    for i in qs:
        keep = valid.copy()
        keep[i] = False
        idx = np.flatnonzero(keep)
        order = idx[np.lexsort((tiebreak[idx], -np.round(sim[i, idx], 12)))]
        rel = labels[order] == labels[i]
        if not rel.any():
            continue
        ap, p10, rp = metrics_for_ranking(order, rel)
        aps.append(ap)
        p10s.append(p10)
        rps.append(rp)
    if not aps:
        return Metrics(float("nan"), float("nan"), float("nan"), 0, np.array([]))
    return Metrics(float(np.mean(aps)), float(np.mean(p10s)), float(np.mean(rps)), len(aps), np.array(aps))
