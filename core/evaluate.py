"""Retrieval quality of the method on a labelled library (METHOD.md §6).

Every clip queries all others (itself excluded); relevant = the same label. Average
precision, precision@10 and R-precision per query, averaged over queries with at least
one relevant clip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MocapSearchError
from .similarity import lsim

__all__ = [
    "Metrics", "all_pairs", "evaluate_scores", "metrics_for_ranking", "GRID_T", "GRID_LEVELS",
    "metrics_of_sim", "library_labels", "Fold", "evaluate_enhanced_loso", "evaluate_enhanced", "evaluate_dtw",
    "QueryPlan", "plan_queries", "FAILED", "NO_LABEL", "NO_STYLE", "ALONE",
]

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


#: Why a clip of the library is no query (:class:`QueryPlan`), in the order they are checked.
FAILED, NO_LABEL, NO_STYLE, ALONE = "failed", "no label", "no style", "alone"


@dataclass
class QueryPlan:
    """What an evaluation ranks and which of its clips query it, with the others and why.

    ``clips`` is the number of clips ranked (those that were indexed); ``queries`` the rows
    that query (a label, a style where the protocol needs one, and at least one other ranked
    clip of their label: METHOD.md §6 averages over queries with R >= 1); ``dropped`` maps
    each reason (:data:`FAILED`, :data:`NO_LABEL`, :data:`NO_STYLE`, :data:`ALONE`) to the
    rows it drops, each row under the first reason that holds.
    """

    clips: int
    labelled: int
    labels: int
    queries: np.ndarray
    dropped: dict[str, np.ndarray]


def plan_queries(labels, valid, styles=None) -> QueryPlan:
    """Which clips query. ``labels`` as :func:`library_labels` gives them ('' = none);
    ``styles`` (sidecar styles, '' = none) when the protocol needs one per query
    (leave-one-style-out)."""
    labels = np.asarray(labels, dtype=object)
    valid = np.asarray(valid, dtype=bool)
    labelled = valid & (labels != "")
    names, counts = np.unique(labels[labelled].astype(str), return_counts=True)
    alone_labels = set(names[counts < 2].tolist())
    alone = labelled & np.array([lab in alone_labels for lab in labels], dtype=bool)
    no_style = np.zeros(len(labels), dtype=bool)
    if styles is not None:
        no_style = labelled & (np.asarray(styles, dtype=object) == "")
    dropped = {FAILED: np.flatnonzero(~valid), NO_LABEL: np.flatnonzero(valid & (labels == ""))}
    if styles is not None:
        dropped[NO_STYLE] = np.flatnonzero(no_style)
    dropped[ALONE] = np.flatnonzero(alone & ~no_style)
    return QueryPlan(int(valid.sum()), int(labelled.sum()), len(names),
                     np.flatnonzero(labelled & ~alone & ~no_style), dropped)


def metrics_for_ranking(order: np.ndarray, relevant: np.ndarray) -> tuple[float, float, float]:
    """AP, P@10 and R-precision of one ranked list; ``relevant`` (len(order),) bool in rank order."""
    R = int(relevant.sum())
    hits = np.cumsum(relevant)
    ranks = np.arange(1, len(order) + 1)
    ap = float((hits[relevant] / ranks[relevant]).sum() / R)
    p10 = float(hits[min(10, len(order)) - 1] / 10) if len(order) else 0.0
    rp = float(hits[R - 1] / R)
    return ap, p10, rp


def evaluate_scores(ls, cs, labels, valid, t: float, level: int, lsm=None, queries=None, sim=None) -> Metrics:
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
    sim : (Q, N) ndarray, optional
        Similarities of the queries' rows already computed (``ls`` and ``cs`` are then unused);
        row k belongs to ``queries[k]``.
    """
    labels = np.asarray(labels, dtype=object)
    n = len(labels)
    if sim is None:
        sim = t * lsim(ls, level) + (1 - t) * cs
        if lsm is not None:
            sim = np.maximum(sim, t * lsim(lsm, level) + (1 - t) * cs)
        row_of = None
    else:
        row_of = {int(q): k for k, q in enumerate(queries)}
    tiebreak = np.arange(n)
    aps, p10s, rps = [], [], []
    qs = np.flatnonzero(valid & (labels != "")) if queries is None else np.asarray(queries)
    for i in qs:
        keep = valid.copy()
        keep[i] = False
        idx = np.flatnonzero(keep)
        r = i if row_of is None else row_of[int(i)]
        order = idx[np.lexsort((tiebreak[idx], -np.round(sim[r, idx], 12)))]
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


def metrics_of_sim(sim: np.ndarray, labels, valid, queries) -> Metrics:
    """Metrics of the rows ``sim`` (Q, N) of clips ``queries``: each query ranks every valid
    clip but itself, ties by row (= path) order."""
    return evaluate_scores(None, None, labels, np.asarray(valid, dtype=bool), 0.0, 0,
                           queries=np.asarray(queries), sim=np.asarray(sim))


def library_labels(lib, label_regex=None) -> list[str]:
    """Each clip's label (sidecar, else the default file-name pattern; ``label_regex``
    overrides both); '' for clips that failed to index (they neither query nor count)."""
    from .labels import DEFAULT_LABEL_REGEX, label_from_name

    if label_regex is not None:
        labels = [label_from_name(p, label_regex) for p in lib.paths]
    else:
        labels = [lab or label_from_name(p, DEFAULT_LABEL_REGEX) for p, lab in zip(lib.paths, lib.labels())]
    return [lab if ok else "" for lab, ok in zip(labels, lib.valid)]


@dataclass
class Fold:
    style: str
    metrics: Metrics
    params: object  # EnhancedParams chosen on the other styles


def evaluate_enhanced_loso(lib, labels, styles, mirror: bool = False, progress=None) -> list[Fold]:
    """METHOD.md §6's leave-one-style-out protocol for the enhanced method: per style ``s``,
    every parameter is chosen on the clips of the other styles only (their queries and
    their gallery), then the queries of ``s`` are scored against the whole library."""
    from .enhanced import choose_params

    labels = np.asarray(labels, dtype=object)
    styles = np.asarray(styles, dtype=object)
    ok = lib.valid & (labels != "") & (styles != "")
    names = sorted(set(styles[ok]))
    if len(names) < 3:
        raise MocapSearchError("leave-one-style-out needs labelled clips of three styles or more "
                               f"(found {len(names)}); give --protocol fitted to use the shipped parameters")
    motion, ap = lib.table["motion"], lib.table["ap"]
    folds = []
    for s in names:
        train = ok & (styles != s)
        params, _ = choose_params(motion[train], ap[train], labels[train], styles[train], progress=progress)
        queries = np.flatnonzero(ok & (styles == s))
        folds.append(Fold(s, _enhanced_metrics(lib, labels, params, params.t, params.level, queries, mirror),
                          params))
    return folds


def _enhanced_metrics(lib, labels, params, t, level, queries, mirror=False) -> Metrics:
    from .enhanced import embed, embed_query, part_terms, similarity

    motion, ap = lib.table["motion"], lib.table["ap"]
    e = embed(params, motion, ap)
    sims = []
    for q in queries:
        s = similarity(part_terms(e.take(q), e), params.tau, t, level)
        if mirror:
            qm = embed_query(params, motion[q], ap[q])[1]
            s = np.maximum(s, similarity(part_terms(qm, e), params.tau, t, level))
        sims.append(s)
    return metrics_of_sim(np.array(sims), labels, lib.valid, np.asarray(queries))


def evaluate_enhanced(lib, labels, params, t: float, level: int, mirror: bool = False, queries=None) -> Metrics:
    """Every labelled clip (or each of ``queries``) queries all others with the given (e.g.
    shipped) parameters."""
    labels = np.asarray(labels, dtype=object)
    if queries is None:
        queries = np.flatnonzero(lib.valid & (labels != ""))
    return _enhanced_metrics(lib, labels, params, t, level, queries, mirror)


def evaluate_dtw(lib, labels, progress=None, queries=None) -> Metrics:
    """The DTW baseline (:mod:`.temporal`): every labelled clip (or each of ``queries``)
    against all others. Reads every clip again (the index keeps no per-frame data)."""
    import os

    from .features import compute_features
    from .loading import load_clip
    from .temporal import dtw_many, series

    labels = np.asarray(labels, dtype=object)
    all_series = []
    for i, rel in enumerate(lib.paths):
        if not lib.valid[i]:
            all_series.append(np.zeros((1, 17), np.float32))
            continue
        f = compute_features(load_clip(os.path.join(lib.root, *rel.split("/"))))
        all_series.append(series(f.local_positions, f.track, f.heading, f.frame_time))
    if queries is None:
        queries = np.flatnonzero(lib.valid & (labels != ""))
    rows = []
    for q in queries:
        rows.append(-dtw_many(all_series[q], all_series))
        if progress:
            progress()
    return metrics_of_sim(np.array(rows), labels, lib.valid, queries)
