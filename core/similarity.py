"""Similarity of the method (METHOD.md §5), vectorised over a library.

A query against N clips yields, per clip, the seven per-level sums ``LS_0..LS_6`` and
``CSim`` (and, for a mirror query, the level sums of the mirror image); any ``t`` and
``L`` then rank from those eight numbers per clip without touching the features again.
The windows of long takes (:mod:`.subsequence`) a query is compared with keep the same
eight numbers each; a take scores as its best row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import HEAD_MIRROR_REGIONS, MIRROR_EFFECTORS, N_LEVELS, REGION_LEVEL

__all__ = [
    "ratio", "level_sums", "csim", "lsim", "sim", "QueryScores", "WindowScores", "Best", "score_library",
    "mirror_arrays", "DEFAULT_T", "DEFAULT_LEVEL", "RankedScores", "combine_windows",
]

DEFAULT_T = 0.5
DEFAULT_LEVEL = 4
_J = 5
#: Rows scored at once: bounds the temporaries of a query over a large library.
CHUNK = 4096


def ratio(a, b):
    """``min(a, b) / max(a, b)``, 1 where ``max(a, b) < 1e-6``."""
    a = np.asarray(a)
    b = np.asarray(b)
    hi = np.maximum(a, b)
    lo = np.minimum(a, b)
    small = hi < 1e-6
    return np.where(small, 1.0, lo / np.where(small, 1.0, hi))


def mirror_arrays(ap: np.ndarray, sd: np.ndarray):
    """AP (..., 5, 127) and SD (..., 5, 127, 3) of the mirror image."""
    ap = ap[..., MIRROR_EFFECTORS, :].copy()
    sd = sd[..., MIRROR_EFFECTORS, :, :].copy()
    ap[..., 0, :] = ap[..., 0, HEAD_MIRROR_REGIONS]
    sd[..., 0, :, :] = sd[..., 0, HEAD_MIRROR_REGIONS, :]
    return ap, sd


# (635, 7) matrix that sums the cells of each level: S (N, 635) @ _LEVEL_SUM -> (N, 7).
_CELL_LEVEL = np.tile(REGION_LEVEL, _J)


def level_sums(q_ap: np.ndarray, q_sd: np.ndarray, ap: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """Per-level sums ``LS_k`` of a query against many clips.

    Parameters
    ----------
    q_ap : (5, 127) ndarray
    q_sd : (5, 127, 3) ndarray
    ap : (N, 5, 127) ndarray
    sd : (N, 5, 127, 3) ndarray

    Returns
    -------
    (N, 7) float64 ndarray
    """
    n = ap.shape[0]
    q_ap = np.asarray(q_ap).reshape(-1)
    q_sd = np.asarray(q_sd).reshape(-1, 3)
    # Only cells the query visits can score (S = 0 where AP_A = 0): gather just those.
    cells = np.flatnonzero(q_ap > 0)
    out = np.zeros((n, N_LEVELS))
    if cells.size == 0 or n == 0:
        return out
    qa = q_ap[cells]
    qs = q_sd[cells]
    onehot = np.zeros((cells.size, N_LEVELS))
    onehot[np.arange(cells.size), _CELL_LEVEL[cells]] = 1.0 / _J
    ap2 = ap.reshape(n, -1)
    sd2 = sd.reshape(n, -1, 3)
    # Arithmetic per cell in the library's precision (float32 for an index: the stored
    # precision; ratios of equal numbers stay exactly 1), sums in float64: a clip against
    # itself sums exactly as before.
    dt = np.result_type(ap.dtype, sd.dtype)
    qa32 = qa.astype(dt)
    qs32 = qs.astype(dt)[None]
    small = dt.type(1e-6)
    for start in range(0, n, CHUNK):
        stop = min(start + CHUNK, n)
        a = ap2[start:stop, cells]
        s = sd2[start:stop, cells, :]
        hi = np.maximum(qs32, s)
        lo = np.minimum(qs32, s)
        tiny = hi < small
        one = dt.type(1.0)
        r = np.where(tiny, one, lo / np.where(tiny, one, hi))
        r = (r[..., 0] + r[..., 1] + r[..., 2]) / dt.type(3.0)
        S = np.where(a > 0, (qa32 + a) * dt.type(0.5) * r, dt.type(0.0))
        out[start:stop] = S.astype(np.float64) @ onehot
    # Rounding can put a clip with itself a hair above 1 (1 + 1e-8 against float32 rows).
    return np.clip(out, 0.0, 1.0, out=out)


def csim(q_gsd: np.ndarray, gsd: np.ndarray) -> np.ndarray:
    """CSim of a query's σ (3,) against (N, 3): (N,)."""
    return np.clip(ratio(np.asarray(q_gsd)[None], np.asarray(gsd)).mean(axis=-1), 0.0, 1.0)


def lsim(ls: np.ndarray, level: int) -> np.ndarray:
    """``LSim(L)`` from per-level sums (..., 7)."""
    if not 0 <= level < N_LEVELS:
        raise ValueError(f"level must be 0..{N_LEVELS - 1}, not {level}")
    return ls[..., : level + 1].mean(axis=-1)


def sim(ls: np.ndarray, cs: np.ndarray, t: float, level: int) -> np.ndarray:
    """``Sim = t·LSim(L) + (1−t)·CSim``."""
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"t must lie in [0, 1], not {t}")
    return t * lsim(ls, level) + (1.0 - t) * cs


@dataclass
class WindowScores:
    """What a query leaves per window row it is compared with (the windows of about its length).

    Attributes
    ----------
    ls : (E, 7) ndarray, cs : (E,) ndarray, ls_mirror : (E, 7) ndarray or None
        As :class:`QueryScores`, per window.
    parent : (E,) int ndarray, ascending: the clip row each window is part of.
    index : (E,) int ndarray: the window's row in the library's windows.
    """

    ls: np.ndarray
    cs: np.ndarray
    ls_mirror: np.ndarray | None
    parent: np.ndarray
    index: np.ndarray

    def __post_init__(self):
        # Groups of one parent, for per-clip maxima in O(E) (reduceat).
        self._starts, self._counts = window_groups(self.parent)


@dataclass
class Best:
    """Per clip, the row that scores best at one (t, L, mirror): the whole clip or a window.

    Attributes
    ----------
    sim, lsim, csim : (N,) ndarrays, of the winning row.
    window : (N,) int ndarray, the winning window's row in the library's windows; -1: the whole clip.
    mirrored : (N,) bool ndarray, the query's mirror image scored that (with a mirror query).
    """

    sim: np.ndarray
    lsim: np.ndarray
    csim: np.ndarray
    window: np.ndarray
    mirrored: np.ndarray


def _rows_at(ls, ls_mirror, cs, t, level, mirror):
    """(sim, lsim, mirrored) of rows at (t, L), the better of the query and its image with ``mirror``."""
    s = sim(ls, cs, t, level)
    ls_used = lsim(ls, level)
    won = np.zeros(len(s), dtype=bool)
    if mirror:
        if ls_mirror is None:
            raise ValueError("these scores were computed without the mirror image")
        sm = sim(ls_mirror, cs, t, level)
        won = sm > s
        s = np.where(won, sm, s)
        ls_used = np.where(won, lsim(ls_mirror, level), ls_used)
    return s, ls_used, won


def window_groups(parent: np.ndarray):
    """Starts and sizes of the runs of one parent in ``parent`` (ascending), for reduceat."""
    p = np.asarray(parent)
    starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]]) if len(p) else np.zeros(0, np.int64)
    return starts, np.diff(np.r_[starts, len(p)])


def combine_windows(s, ls_used, cs_used, won, parent, index, starts, counts, ws, wls, wcs, wwon) -> Best:
    """Per clip, the better of its whole row (s, ...) and its best window (ws, ...; window rows
    grouped by ``parent`` ascending, ``index`` their rows in the library's windows): a window
    wins only when strictly better. Shared by both methods."""
    window = np.full(len(s), -1, dtype=np.int64)
    if len(parent):
        gmax = np.maximum.reduceat(ws, starts)
        # The first window of each clip that reaches its maximum.
        pos = np.arange(len(ws))
        hit = np.where(ws == np.repeat(gmax, counts), pos, len(ws))
        first = np.minimum.reduceat(hit, starts)
        clip = parent[starts]
        better = gmax > s[clip]
        clip, first = clip[better], first[better]
        s, ls_used, cs_used, won = s.copy(), np.array(ls_used, copy=True), np.array(cs_used, copy=True), won.copy()
        s[clip] = ws[first]
        ls_used[clip] = wls[first]
        cs_used[clip] = wcs[first]
        won[clip] = wwon[first]
        window[clip] = index[first]
    return Best(s, ls_used, cs_used, window, won)


class RankedScores:
    """Ranking shared by the methods' per-query scores: subclasses give ``best``, ``tiebreak``
    and ``valid``."""

    def best(self, t: float, level: int, mirror: bool = False) -> Best:  # pragma: no cover
        raise NotImplementedError

    def scores(self, t: float = DEFAULT_T, level: int = DEFAULT_LEVEL, mirror: bool = False):
        """(sim, lsim, csim) per clip, (N,) each, of its best row; with ``mirror`` the better of
        the query and its image."""
        b = self.best(t, level, mirror)
        return b.sim, b.lsim, b.csim

    def rank(self, t: float = DEFAULT_T, level: int = DEFAULT_LEVEL, mirror: bool = False,
             top: int | None = None, exclude: int | None = None, best: Best | None = None) -> np.ndarray:
        """Clip indices by descending Sim, ties by path; failed clips and ``exclude`` left out.

        ``best`` is :meth:`best` at the same (t, L, mirror), when the caller has it already.
        """
        s = (best or self.best(t, level, mirror)).sim
        keep = self.valid.copy()
        if exclude is not None:
            keep[exclude] = False
        idx = np.flatnonzero(keep)
        # Round away float noise below the spec's tolerance so exact ties fall back to the path.
        key = -np.round(s[idx], 12)
        if top is not None and top < idx.size // 4:
            # Only the top matters: partition first (O(N)), then sort the few that can be in it,
            # every clip tied with the last place included so the path decides between them.
            kth = np.partition(key, top - 1)[top - 1]
            cand = key <= kth
            idx, key = idx[cand], key[cand]
        order = idx[np.lexsort((self.tiebreak[idx], key))]
        return order if top is None else order[:top]


@dataclass
class QueryScores(RankedScores):
    """What a query leaves per library clip (and window); ranking at any t and L reads only this.

    Attributes
    ----------
    ls : (N, 7) ndarray, per-level sums of the query against each clip.
    cs : (N,) ndarray, CSim.
    ls_mirror : (N, 7) ndarray or None, per-level sums of the query's mirror image.
    tiebreak : (N,) int ndarray, rank of each clip's library-relative path (ties sort by it).
    valid : (N,) bool ndarray, clips that have features (failed files do not rank).
    windows : WindowScores or None
        The windows of long takes the query is compared with; a clip then scores as the best
        of its whole row and its windows (a window only when strictly better). Re-ranking is
        O(N + E) from these numbers.
    """

    ls: np.ndarray
    cs: np.ndarray
    ls_mirror: np.ndarray | None
    tiebreak: np.ndarray
    valid: np.ndarray
    windows: WindowScores | None = None

    def best(self, t: float = DEFAULT_T, level: int = DEFAULT_LEVEL, mirror: bool = False) -> Best:
        """Per clip, the scores of its best row and which row that is."""
        s, ls_used, won = _rows_at(self.ls, self.ls_mirror, self.cs, t, level, mirror)
        w = self.windows
        if w is None or not len(w.parent):
            return Best(s, ls_used, self.cs, np.full(len(s), -1, dtype=np.int64), won)
        ws, wls, wwon = _rows_at(w.ls, w.ls_mirror, w.cs, t, level, mirror)
        return combine_windows(s, ls_used, self.cs, won, w.parent, w.index, w._starts, w._counts,
                               ws, wls, w.cs, wwon)


def _level_and_global(q_ap, q_sd, q_gsd, ap, sd, gsd, mirror):
    ls = level_sums(q_ap, q_sd, ap, sd)
    ls_m = None
    if mirror:
        m_ap, m_sd = mirror_arrays(np.asarray(q_ap), np.asarray(q_sd))
        ls_m = level_sums(m_ap, m_sd, ap, sd)
    return ls, csim(q_gsd, gsd), ls_m


def score_library(q_ap, q_sd, q_gsd, ap, sd, gsd, tiebreak, valid, mirror: bool = True,
                  windows=None) -> QueryScores:
    """Score a query's features against a library's feature arrays (see :func:`level_sums`).

    ``windows``: (ap, sd, gsd, parent, index) of the window rows to compare the query with
    (parent ascending), or None.
    """
    ls, cs, ls_m = _level_and_global(q_ap, q_sd, q_gsd, ap, sd, gsd, mirror)
    ws = None
    if windows is not None:
        w_ap, w_sd, w_gsd, parent, index = windows
        w_ls, w_cs, w_lsm = _level_and_global(q_ap, q_sd, q_gsd, w_ap, w_sd, w_gsd, mirror)
        ws = WindowScores(w_ls, w_cs, w_lsm, np.asarray(parent, dtype=np.int64), np.asarray(index, dtype=np.int64))
    return QueryScores(ls, cs, ls_m, np.asarray(tiebreak), np.asarray(valid, dtype=bool), ws)
