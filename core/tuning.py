"""Tuning ``t`` and ``L`` on a labelled library: mAP over a grid of (t, L) (METHOD.md §6).

Every labelled clip queries all others (itself excluded), relevant = the same label, and the
mean average precision is computed at each (t, L) of the grid. Large libraries evaluate a
fixed-seed random sample of at most :data:`MAX_QUERIES` queries (each still ranks the whole
library).

Where the similarities come from is pluggable: ``pair_scores(lib, rows)`` returns, for a few
query rows, an object whose ``sim_at(t, level)`` gives their ``(Q, N)`` Sim matrix at that
(t, L) (or is that callable itself). The grid code only ranks those matrices, so another
method plugs in its own scorer. The default, :func:`paper_pair_scores`, is the paper's
method: the level sums and CSim of each query row (mirror off), from which any (t, L) is
``t·LSim(L) + (1−t)·CSim``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import N_LEVELS
from .similarity import sim

__all__ = [
    "TUNING_T", "TUNING_LEVELS", "MAX_QUERIES", "SEED", "TuningGrid", "PaperPairScores",
    "paper_pair_scores", "EnhancedPairScores", "enhanced_pair_scores", "pair_scores_for", "average_precisions", "tuning_queries", "untunable_reason", "map_grid",
]

#: The grid's rows: t = 0, 0.1, ..., 1.
TUNING_T = tuple(k / 10 for k in range(11))
#: The grid's columns: every level.
TUNING_LEVELS = tuple(range(N_LEVELS))
#: Queries evaluated at most; a larger library draws a random sample of this many.
MAX_QUERIES = 300
#: The sample's seed: the same library gives the same sample, hence the same grid.
SEED = 0
#: (query, clip) pairs scored and ranked at once: bounds memory on a large library
#: (the paper scorer holds 8 float64 per pair, the ranking 2 more).
PAIR_BUDGET = 1_000_000
_BLOCK_QUERIES = 64


@dataclass
class PaperPairScores:
    """The paper method's components for Q query rows against the N clips of a library.

    Attributes
    ----------
    ls : (Q, N, 7) ndarray, per-level sums LS_0..LS_6.
    cs : (Q, N) ndarray, CSim.
    """

    ls: np.ndarray
    cs: np.ndarray

    def sim_at(self, t: float, level: int) -> np.ndarray:
        """``Sim(t, L)`` of every query row against every clip: (Q, N)."""
        return sim(self.ls, self.cs, t, level)


@dataclass
class EnhancedPairScores:
    """The enhanced method's per-part terms (Q, N, 8, 3) of Q query rows (mirror off)."""

    terms: np.ndarray
    tau: np.ndarray

    def sim_at(self, t: float, level: int) -> np.ndarray:
        from .enhanced import similarity

        return similarity(self.terms, self.tau, t, level)


def enhanced_pair_scores(lib, rows) -> EnhancedPairScores:
    """The enhanced method's scorer, from the library's embedding (float32 terms: a block is
    at most PAIR_BUDGET pairs, 96 MB)."""
    from .enhanced import part_terms

    e = lib.embedding()
    rows = np.asarray(rows, dtype=np.int64)
    terms = np.zeros((rows.size, len(lib), 1 + N_LEVELS, 3), dtype=np.float32)
    for k, i in enumerate(rows):
        terms[k] = part_terms(e.take(int(i)), e)
    return EnhancedPairScores(terms, lib.params.tau)


def pair_scores_for(method: str):
    """The scorer of ``method`` for :func:`map_grid`."""
    return enhanced_pair_scores if method == "enhanced" else paper_pair_scores


def paper_pair_scores(lib, rows) -> PaperPairScores:
    """The paper's scorer: each query row's level sums and CSim from the index (mirror off)."""
    rows = np.asarray(rows, dtype=np.int64)
    ls = np.zeros((rows.size, len(lib), N_LEVELS))
    cs = np.zeros((rows.size, len(lib)))
    for k, i in enumerate(rows):
        q = lib.score_row(int(i), mirror=False, windows=False)
        ls[k], cs[k] = q.ls, q.cs
    return PaperPairScores(ls, cs)


def _label_codes(labels) -> np.ndarray:
    """Integer codes of labels (N,); -1 for '' (unlabelled: never relevant, never a query)."""
    labels = np.asarray(labels, dtype=object).astype(str)
    uniq, codes = np.unique(labels, return_inverse=True)
    codes = codes.astype(np.int64)
    if uniq.size and uniq[0] == "":
        codes -= 1  # '' sorts first: it becomes -1, the others 0..
    return codes


def average_precisions(sim_matrix: np.ndarray, rows, codes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Average precision of each query row's ranking of the library (§6).

    Parameters
    ----------
    sim_matrix : (Q, N) ndarray
        Sim of query row ``rows[k]`` against every clip.
    rows : (Q,) int array
        The query rows (each is left out of its own ranking).
    codes : (N,) int ndarray
        Label codes, -1 for unlabelled.
    valid : (N,) bool ndarray
        Clips with features; the others do not rank.

    Returns
    -------
    (Q,) float ndarray
        AP per query; NaN for a query with no relevant clip.

    Notes
    -----
    The ranking is :meth:`QueryScores.rank`'s: descending Sim rounded at 1e-12, ties by
    library row (the path order), done as one stable sort of every row at once.
    """
    rows = np.asarray(rows, dtype=np.int64)
    q, n = sim_matrix.shape
    key = -np.round(np.asarray(sim_matrix, dtype=np.float64), 12)
    # Left-out clips sort last and are never relevant, so they cannot change an AP.
    key[:, ~valid] = np.inf
    key[np.arange(q), rows] = np.inf
    order = np.argsort(key, axis=1, kind="stable")
    own = codes[rows]
    rel = (codes[order] == own[:, None]) & valid[order] & (order != rows[:, None]) & (own[:, None] >= 0)
    hits = np.cumsum(rel, axis=1)
    r = hits[:, -1] if n else np.zeros(q, dtype=np.int64)
    precision = hits / np.arange(1, n + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ap = np.where(rel, precision, 0.0).sum(axis=1) / r
    return np.where(r > 0, ap, np.nan)


def _candidates(lib) -> np.ndarray:
    """Rows that can query: valid, labelled, and sharing their label with another valid clip."""
    codes = _label_codes(lib.labels())
    valid = np.asarray(lib.valid, dtype=bool)
    ok = valid & (codes >= 0)
    counts = np.bincount(codes[ok], minlength=max(1, int(codes.max(initial=-1)) + 1))
    return np.flatnonzero(ok & (counts[np.maximum(codes, 0)] >= 2))


def tuning_queries(lib, max_queries: int | None = MAX_QUERIES, seed: int = SEED) -> tuple[np.ndarray, int]:
    """The query rows of a tuning run and how many clips could query.

    Every clip that can query (valid, labelled, its label shared with another clip), or, when
    there are more than ``max_queries``, a random sample of that many drawn with ``seed``.

    Returns
    -------
    (rows (Q,) sorted int ndarray, candidates int)
    """
    cand = _candidates(lib)
    if max_queries is not None and cand.size > max_queries:
        rng = np.random.default_rng(seed)
        return np.sort(rng.choice(cand, size=max_queries, replace=False)), int(cand.size)
    return cand, int(cand.size)


def untunable_reason(lib) -> str | None:
    """Why a library cannot be tuned (no labels, or no label shared by two clips), else None."""
    if lib is None or len(lib) == 0:
        return "No library is open."
    labels = [lab for lab, ok in zip(lib.labels(), lib.valid) if ok and lab]
    if not labels:
        return ("The clips of this library have no labels, so there is nothing to measure mAP "
                "against. Labels come from a .json sidecar beside each clip ({\"label\": \"walk\"}) "
                "or from the file name up to its first “_” (walk_01.bvh → walk).")
    if _candidates(lib).size == 0:
        return ("No two clips of this library share a label, so no query has a relevant clip "
                "to find: mAP is undefined.")
    return None


@dataclass
class TuningGrid:
    """mAP over t (rows) × L (columns) on one library.

    Attributes
    ----------
    ts : tuple of float, (T,)
    levels : tuple of int, (L,)
    map : (T, L) ndarray, mean AP over the queries (NaN where no query counted).
    queries : int, queries evaluated.
    candidates : int, clips that could query (``queries < candidates`` when sampled).
    seed : int, the sample's seed.
    """

    ts: tuple
    levels: tuple
    map: np.ndarray
    queries: int
    candidates: int
    seed: int = SEED

    @property
    def sampled(self) -> bool:
        return self.queries < self.candidates

    def best(self) -> tuple[float, int, float] | None:
        """(t, L, mAP) of the best cell (ties: the smaller t, then the smaller L); None if no query counted."""
        if not np.isfinite(self.map).any():
            return None
        i, j = np.unravel_index(int(np.nanargmax(self.map)), self.map.shape)
        return self.ts[i], self.levels[j], float(self.map[i, j])

    def cell_of(self, t: float, level: int) -> tuple[int, int, bool] | None:
        """The (row, column) nearest to (t, L), and whether it is exactly that (t, L)."""
        if level not in self.levels:
            return None
        i = int(np.argmin(np.abs(np.asarray(self.ts) - t)))
        return i, self.levels.index(level), abs(self.ts[i] - t) < 1e-9

    def value(self, t: float, level: int) -> float | None:
        cell = self.cell_of(t, level)
        if cell is None or not cell[2]:
            return None
        return float(self.map[cell[0], cell[1]])


def map_grid(lib, ts=TUNING_T, levels=TUNING_LEVELS, queries=None, pair_scores=None,
             progress=None, cancelled=None) -> TuningGrid | None:
    """mAP of a library at every (t, L) of the grid.

    Parameters
    ----------
    lib : Library
    ts : sequence of float, the rows (default 0, 0.1, ..., 1).
    levels : sequence of int, the columns (default 0..6).
    queries : int array, optional
        The query rows; default :func:`tuning_queries` (all that can query, at most
        :data:`MAX_QUERIES` drawn with :data:`SEED`).
    pair_scores : callable, optional
        ``pair_scores(lib, rows)`` -> an object with ``sim_at(t, level) -> (len(rows), N)``
        ndarray, or that callable itself. Default :func:`paper_pair_scores`.
    progress : callable, optional
        ``progress(done, total)``, counted in (query, cell) evaluations, after each cell of
        each block of queries.
    cancelled : callable, optional
        Polled between blocks and cells; when it returns True the computation stops and
        None is returned.

    Returns
    -------
    TuningGrid, or None if cancelled.
    """
    pair_scores = pair_scores or paper_pair_scores
    cancelled = cancelled or (lambda: False)
    ts, levels = tuple(float(t) for t in ts), tuple(int(L) for L in levels)
    if queries is None:
        queries, candidates = tuning_queries(lib)
    else:
        queries = np.asarray(queries, dtype=np.int64)
        candidates = int(_candidates(lib).size)
    codes = _label_codes(lib.labels())
    valid = np.asarray(lib.valid, dtype=bool)
    n = max(1, len(lib))
    # Blocks of queries: memory bounded by PAIR_BUDGET, and progress often enough to watch.
    block = max(1, min(_BLOCK_QUERIES, PAIR_BUDGET // n))
    ap_sum = np.zeros((len(ts), len(levels)))
    counted = np.zeros((len(ts), len(levels)), dtype=np.int64)
    total, done = len(queries) * len(ts) * len(levels), 0
    if progress is not None:
        progress(0, total)
    for start in range(0, len(queries), block):
        rows = queries[start:start + block]
        got = pair_scores(lib, rows)
        sim_at = getattr(got, "sim_at", got)
        for i, t in enumerate(ts):
            for j, level in enumerate(levels):
                if cancelled():
                    return None
                ap = average_precisions(sim_at(t, level), rows, codes, valid)
                ok = ~np.isnan(ap)
                ap_sum[i, j] += ap[ok].sum()
                counted[i, j] += int(ok.sum())
                done += len(rows)
                if progress is not None:
                    progress(done, total)
    with np.errstate(invalid="ignore", divide="ignore"):
        grid = np.where(counted > 0, ap_sum / np.maximum(counted, 1), np.nan)
    n_counted = int(counted.max()) if counted.size else 0
    return TuningGrid(ts, levels, grid, n_counted, max(candidates, n_counted))
