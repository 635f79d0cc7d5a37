"""Similarity of the method (METHOD.md §5), vectorised over a library.

A query against N clips yields, per clip, the seven per-level sums ``LS_0..LS_6`` and
``CSim`` (and, for a mirror query, the level sums of the mirror image); any ``t`` and
``L`` then rank from those eight numbers per clip without touching the features again.
The windows of long takes (:mod:`.subsequence`) a query is compared with keep the same
eight numbers each; a take scores as its best row.

A library's features are read through a :class:`PaperStore`: per (effector, region) cell only
the rows that occupy it, so that a query reads just its own occupied cells (about 0.9 kB a
clip of the store's 1.5 kB, against 10.3 kB of dense features). :func:`level_sums` is the
same computation on the dense arrays, written straightforwardly: the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import HEAD_MIRROR_REGIONS, MIRROR_EFFECTORS, N_LEVELS, N_REGIONS, REGION_LEVEL

__all__ = [
    "ratio", "level_sums", "csim", "lsim", "sim", "QueryScores", "WindowScores", "Best", "score_library",
    "mirror_arrays", "DEFAULT_T", "DEFAULT_LEVEL", "RankedScores", "combine_windows",
    "PaperStore", "score_store", "lsim_table",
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
    """Per-level sums ``LS_k`` of a query against many clips, on the dense arrays (the
    reference :class:`PaperStore` meets; a library queried more than once uses a store).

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
    ap, sd = np.asarray(ap), np.asarray(sd)  # (a column left in the index file is read here)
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


class _LsimTables:
    """Per scores object: the :func:`lsim_table` of its ls and ls_mirror, computed on first use."""

    def _tables(self, i: int) -> np.ndarray:
        cache = self.__dict__.setdefault("_lsim_tables", {})
        if i not in cache:
            cache[i] = lsim_table(self.ls if i == 0 else self.ls_mirror)
        return cache[i]


@dataclass
class WindowScores(_LsimTables):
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


class Best:
    """Per clip, the row that scores best at one (t, L, mirror): the whole clip or a window.

    Attributes
    ----------
    sim, lsim, csim : (N,) ndarrays, of the winning row.
    window : (N,) int ndarray, the winning window's row in the library's windows; -1: the whole clip.
    mirrored : (N,) bool ndarray, the query's mirror image scored that (with a mirror query).

    A ranking reads only ``sim``; the results list shows the other numbers of its top rows
    (:meth:`at`). :meth:`lazy` makes one whose ``lsim``, ``csim`` and ``mirrored`` come from a
    function ``rows -> (lsim, csim, mirrored)`` at those rows (``None``: every row), called
    for the rows asked for, or for all of them (once) when an attribute is read. ``window``
    None means no window won (every entry -1).
    """

    __slots__ = ("sim", "_window", "_parts", "_all")

    def __init__(self, sim, lsim, csim, window, mirrored):
        self.sim = sim
        self._window = window
        self._parts, self._all = None, (lsim, csim, mirrored)

    @classmethod
    def lazy(cls, sim, parts, window=None) -> "Best":
        b = cls(sim, None, None, window, None)
        b._parts, b._all = parts, None
        return b

    def _every(self):
        if self._all is None:
            self._all = self._parts(None)
        return self._all

    @property
    def lsim(self) -> np.ndarray:
        return self._every()[0]

    @property
    def csim(self) -> np.ndarray:
        return self._every()[1]

    @property
    def mirrored(self) -> np.ndarray:
        return self._every()[2]

    @property
    def window(self) -> np.ndarray:
        if self._window is None:
            self._window = np.full(len(self.sim), -1, dtype=np.int64)
        return self._window

    def at(self, rows) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lsim, csim, mirrored, window) of ``rows`` (an int array), computing no other row."""
        rows = np.asarray(rows, dtype=np.int64)
        if self._all is None:
            lsim, csim, mirrored = self._parts(rows)
        else:
            lsim, csim, mirrored = (v[rows] for v in self._all)
        window = np.full(len(rows), -1, dtype=np.int64) if self._window is None else self._window[rows]
        return lsim, csim, mirrored, window


def lsim_table(ls: np.ndarray) -> np.ndarray:
    """``LSim(L)`` for every L from per-level sums (N, 7): (7, N), row L = :func:`lsim` (ls, L)
    (running sums over the levels divided by L + 1; equal to the mean up to ~1e-16). A
    re-rank at any L then reads one row."""
    ls = np.asarray(ls)
    tab = np.empty((N_LEVELS,) + ls.shape[:-1])
    run = np.array(ls[..., 0], dtype=np.float64)
    tab[0] = run
    for level in range(1, N_LEVELS):
        run += ls[..., level]
        np.divide(run, level + 1, out=tab[level])
    return tab


def _rows_at(ls, ls_mirror, cs, t, level, mirror, tables=None):
    """(sim, lsim, mirrored) of rows at (t, L), the better of the query and its image with ``mirror``.

    ``tables``: a callable giving the :func:`lsim_table` of ``ls`` (0) or ``ls_mirror`` (1)."""
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"t must lie in [0, 1], not {t}")
    if not 0 <= level < N_LEVELS:
        raise ValueError(f"level must be 0..{N_LEVELS - 1}, not {level}")
    if mirror and ls_mirror is None:
        raise ValueError("these scores were computed without the mirror image")
    if tables is None:
        def tables(i):
            return lsim_table(ls if i == 0 else ls_mirror)
    glob = (1.0 - t) * cs
    ls_used = tables(0)[level]
    s = t * ls_used
    s += glob
    if mirror:
        lm = tables(1)[level]
        sm = t * lm
        sm += glob
        won = sm > s
        s = np.where(won, sm, s)
        ls_used = np.where(won, lm, ls_used)
    else:
        won = np.zeros(len(s), dtype=bool)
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
        keep = self.valid
        if exclude is not None:
            keep = keep.copy()
            keep[exclude] = False
        every = bool(keep.all())
        idx = None if every else np.flatnonzero(keep)
        n = len(s) if every else idx.size
        # The key: Sim rounded to 1e-12, so that float noise below the spec's tolerance leaves
        # exact ties to the path.
        if top is not None and top < n // 4:
            # Only the top matters: partition the unrounded Sims first (O(N)); the place
            # of the last one rounded is the last key. Rounding moves a key by at most 5e-13,
            # so every clip whose key can reach it is within 1e-12 of it: only those are
            # rounded and sorted, every clip tied with the last place included so the path
            # decides between them.
            neg = np.negative(s if every else s[idx])
            kth = np.round(np.partition(neg, top - 1)[top - 1], 12)
            cand = np.flatnonzero(neg <= kth + 1e-12)
            idx = cand if every else idx[cand]
            key = -np.round(s[idx], 12)
            near = key <= kth
            idx, key = idx[near], key[near]
        else:
            idx = np.arange(n) if every else idx
            key = -np.round(s[idx], 12)
        order = idx[np.lexsort((self.tiebreak[idx], key))]
        return order if top is None else order[:top]


@dataclass
class QueryScores(RankedScores, _LsimTables):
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
        s, ls_used, won = _rows_at(self.ls, self.ls_mirror, self.cs, t, level, mirror, self._tables)
        w = self.windows
        if w is None or not len(w.parent):
            return Best(s, ls_used, self.cs, None, won)
        ws, wls, wwon = _rows_at(w.ls, w.ls_mirror, w.cs, t, level, mirror, w._tables)
        return combine_windows(s, ls_used, self.cs, won, w.parent, w.index, w._starts, w._counts,
                               ws, wls, w.cs, wwon)


def score_library(q_ap, q_sd, q_gsd, ap, sd, gsd, tiebreak, valid, mirror: bool = True,
                  windows=None) -> QueryScores:
    """Score a query's features against a library's dense feature arrays (see :func:`level_sums`).

    ``windows``: (ap, sd, gsd, parent, index) of the window rows to compare the query with
    (parent ascending), or None. The arrays are laid out as a :class:`PaperStore` for this one
    query; a library that is queried repeatedly keeps its stores (:func:`score_store`).
    """
    store = PaperStore.from_arrays(np.asarray(ap), np.asarray(sd), gsd)
    w = None
    if windows is not None:
        w_ap, w_sd, w_gsd, parent, index = windows
        w_store = PaperStore.from_arrays(np.asarray(w_ap), np.asarray(w_sd), w_gsd)
        w = (w_store, 0, len(w_store), None, parent, index)
    return score_store(q_ap, q_sd, q_gsd, store, tiebreak, valid, mirror=mirror, windows=w)


def score_store(q_ap, q_sd, q_gsd, store: "PaperStore", tiebreak, valid, mirror: bool = True,
                windows=None) -> QueryScores:
    """Score a query's features against a library laid out as a :class:`PaperStore`.

    ``windows``: (store, start, stop, perm, parent, index): the window rows ``[start, stop)``
    of their store, taken in the order ``perm`` (None: as they are), are the windows ``index``
    (ascending) of clips ``parent``; or None.
    """
    ls, ls_m = store.level_sums(q_ap, q_sd, mirror)
    cs = store.csim(q_gsd)
    ws = None
    if windows is not None:
        w_store, start, stop, perm, parent, index = windows
        w_ls, w_lsm = w_store.level_sums(q_ap, q_sd, mirror, start, stop)
        w_cs = w_store.csim(q_gsd, start, stop)
        if perm is not None:
            w_ls, w_cs = w_ls[perm], w_cs[perm]
            w_lsm = None if w_lsm is None else w_lsm[perm]
        ws = WindowScores(w_ls, w_cs, w_lsm, np.asarray(parent, dtype=np.int64), np.asarray(index, dtype=np.int64))
    out = QueryScores(ls, cs, ls_m, np.asarray(tiebreak), np.asarray(valid, dtype=bool), ws)
    # LSim at every L now, so the first re-rank costs what every other does.
    for scores in (out, ws) if ws is not None else (out,):
        for i in (0, 1) if mirror else (0,):
            scores._tables(i)
    return out


# ---------------------------------------------------------------------------------------
# The library's features laid out for queries: cell-major, only occupied cells.
# ---------------------------------------------------------------------------------------

#: A cell (effector, region) that at least this share of the rows occupy is stored dense (one
#: value per row, 0 where the row leaves it empty); every other cell as the list of the rows
#: that occupy it. A dense value costs a query about 5 ns, a listed one about 8 (3 of them the
#: scatter into its row's sums); 0.85 was the fastest of 0.3..1 at 100k rows of the real data
#: and takes the least memory (bench/bench_core.py prints the store's bytes per clip).
DENSE_SHARE = 0.85
#: Rows of a dense cell (entries of a listed one) scored at once: the temporaries stay in the
#: core's cache.
STORE_CHUNK = 16384
#: A listed cell with fewer entries than this (in the rows scored) is scored in a batch with
#: other such cells: per-call overhead, not arithmetic, is their cost.
SMALL_CELL = 4096


#: Rows of dense features a store is built from at a time. At 100k clips read from an index
#: file, blocks of 65,536 rows built it in 6.0 s (4.2 s of it the kernel's, giving each new
#: block its pages) with a peak of 1.6 GB; 8,192 rows in one reused buffer, 1.4 s and 0.3 GB.
STORE_BLOCK = 8192


def block_reader(column, block: int):
    """``read(start, stop)``: rows ``[start, stop)`` (at most ``block`` of them) of an array, or
    of a column left in the index file (one with ``read_into``: :class:`~.index.DiskColumn`)
    read into one buffer that every call reuses, so a block must be used before the next is
    asked for. An array's rows are its slice."""
    if not hasattr(column, "read_into"):
        return lambda a, b: column[a:b]
    buf = []

    def read(a, b):
        if not buf:
            buf.append(np.empty((min(block, len(column)),) + tuple(column.shape[1:]), column.dtype))
        return column.read_into(a, b, buf[0])
    return read


def _by_cell(plans) -> dict[int, list]:
    """The plans of a query's images (``(cell or row, level, qa, qs, fast)`` each) grouped by
    the cell (or dense row) they read: ``{cell: [(image, level, qa, qs, fast), ...]}``."""
    uses: dict[int, list] = {}
    for img, plan in enumerate(plans):
        for cell, k, qa, qs, fast in plan:
            uses.setdefault(cell, []).append((img, k, qa, qs, fast))
    return uses


class PaperStore:
    """The paper's features of N rows (clips or windows) in the layout a query reads.

    Most of a joint's 127 regions are empty in most clips (77 of 635 cells occupied on
    average on the real data), and only the cells the query occupies can score (S = 0 where
    AP_A = 0). So the store keeps, per cell ``c = 127·j + m``, only the rows that occupy it:

    * a *dense* cell (occupied by at least :data:`DENSE_SHARE` of the rows): ``AP`` and the
      three SDs of every row, 0 where a row is empty (an empty row then scores exactly 0);
    * a *sparse* cell: the rows occupying it (ascending, int32) and their AP and SDs.

    A query walks its own occupied cells only (and reads nothing else), a cell's dense row in
    slices that stay in cache, with the arithmetic of :func:`level_sums` per cell in the
    library's precision (float32 for an index) and float64 sums: the store's level sums equal
    :func:`level_sums` of the dense arrays up to the float64 summation order (~1e-16). A
    mirror query reads each cell's values once for both images.

    Built once from the dense arrays (or from row blocks of them, so a large library never
    needs a second dense copy); the on-disk index is unchanged.
    """

    def __init__(self, n, dtype, dense_cells, dense_ap, dense_sd, sparse_cells, sparse_ptr,
                 sparse_rows, sparse_ap, sparse_sd, gsd):
        self.n = int(n)
        self.dtype = np.dtype(dtype)
        self.dense_cells = dense_cells      # (D,) cell numbers
        self.dense_ap = dense_ap            # (D, N)
        self.dense_sd = dense_sd            # (3, D, N)
        self.sparse_cells = sparse_cells    # (S,) cell numbers
        self.sparse_ptr = sparse_ptr        # (S + 1,) int64 offsets into the entries
        self.sparse_rows = sparse_rows      # (E,) int32 rows, ascending per cell
        self.sparse_ap = sparse_ap          # (E,)
        self.sparse_sd = sparse_sd          # (3, E)
        self.gsd = np.ascontiguousarray(np.asarray(gsd, dtype=np.float64).T)  # (3, N)
        # cell -> ("dense" row d: d >= 0; sparse cell s: -2 - s; no row occupies it: -1)
        where = np.full(_J * N_REGIONS, -1, dtype=np.int64)
        where[dense_cells] = np.arange(len(dense_cells))
        where[sparse_cells] = -2 - np.arange(len(sparse_cells))
        self._where = where

    def __len__(self) -> int:
        return self.n

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays a query can read (features and σ)."""
        return sum(a.nbytes for a in (self.dense_ap, self.dense_sd, self.sparse_ptr, self.sparse_rows,
                                      self.sparse_ap, self.sparse_sd, self.gsd))

    @classmethod
    def from_arrays(cls, ap, sd, gsd, block: int = STORE_BLOCK) -> "PaperStore":
        """From dense AP (N, 5, 127) and SD (N, 5, 127, 3) (arrays, or columns left in the index
        file, read in blocks of ``block`` rows: :func:`block_reader`) and σ (N, 3)."""
        n = len(ap)
        dt = np.result_type(ap.dtype, sd.dtype) if n else np.dtype(np.float32)
        read_ap, read_sd = block_reader(ap, block), block_reader(sd, block)
        return cls.from_blocks(n, lambda a, b: (read_ap(a, b), read_sd(a, b)), gsd, dt, block, read_ap)

    @classmethod
    def from_blocks(cls, n: int, rows, gsd, dtype, block: int = STORE_BLOCK, ap_rows=None) -> "PaperStore":
        """From ``rows(start, stop) -> (ap (k, 5, 127), sd (k, 5, 127, 3))`` over N rows: two
        passes (occupancy, then values), one block of dense rows in memory at a time.
        ``ap_rows(start, stop) -> ap``, if given, serves the occupancy pass (no SDs read)."""
        dt = np.dtype(dtype)
        n_cells = _J * N_REGIONS
        count = np.zeros(n_cells, dtype=np.int64)
        for a in range(0, n, block):
            ap = ap_rows(a, min(n, a + block)) if ap_rows is not None else rows(a, min(n, a + block))[0]
            count += (np.asarray(ap).reshape(-1, n_cells) > 0).sum(axis=0)
        dense = count >= max(1, DENSE_SHARE * n)
        dense_cells = np.flatnonzero(dense)
        sparse_cells = np.flatnonzero(~dense & (count > 0))
        ptr = np.zeros(len(sparse_cells) + 1, dtype=np.int64)
        np.cumsum(count[sparse_cells], out=ptr[1:])
        d_ap = np.zeros((len(dense_cells), n), dtype=dt)
        d_sd = np.zeros((3, len(dense_cells), n), dtype=dt)
        s_rows = np.empty(ptr[-1], dtype=np.int32 if n < 2 ** 31 else np.int64)
        s_ap = np.empty(ptr[-1], dtype=dt)
        s_sd = np.empty((3, ptr[-1]), dtype=dt)
        fill = ptr[:-1].copy()
        for a in range(0, n, block):
            b = min(n, a + block)
            ap, sd = rows(a, b)
            ap = np.asarray(ap).reshape(b - a, n_cells)
            sd = np.asarray(sd).reshape(b - a, n_cells, 3)
            if len(dense_cells):
                x = ap[:, dense_cells]
                occ = x > 0
                d_ap[:, a:b] = np.where(occ, x, 0).T
                d_sd[:, :, a:b] = np.where(occ[..., None], sd[:, dense_cells], 0).transpose(2, 1, 0)
            if len(sparse_cells):
                occ = ap[:, sparse_cells] > 0                       # (k, S)
                cell_of, row_of = np.nonzero(occ.T)                 # cell-major, rows ascending
                k = np.bincount(cell_of, minlength=len(sparse_cells))
                # Position of each entry: the cell's fill pointer plus its rank within the cell.
                starts = np.cumsum(k) - k
                pos = fill[cell_of] + (np.arange(len(cell_of)) - starts[cell_of])
                c = sparse_cells[cell_of]
                s_rows[pos] = row_of + a
                s_ap[pos] = ap[row_of, c]
                s_sd[:, pos] = sd[row_of, c].T
                fill += k
        return cls(n, dt, dense_cells, d_ap, d_sd, sparse_cells, ptr, s_rows, s_ap, s_sd, gsd)

    # -- a query ------------------------------------------------------------------------

    def _plan(self, q_ap, q_sd):
        """The query's occupied cells the library has: (dense, sparse) lists of
        (row in the store's dense/sparse cells, level, qa, qs (3,), fast)."""
        dt = self.dtype
        q_ap = np.asarray(q_ap).reshape(-1)
        q_sd = np.asarray(q_sd).reshape(-1, 3)
        cells = np.flatnonzero(q_ap > 0)
        where = self._where[cells]
        keep = where != -1
        cells, where = cells[keep], where[keep]
        qa = q_ap[cells].astype(dt)
        qs = q_sd[cells].astype(dt)
        small = dt.type(1e-6)
        # Fast cells: every operation's outcome is that of level_sums without its guards
        # (max(SD_A, SD_B) >= SD_A >= 1e-6, and an empty dense row scores 0 exactly).
        fast = np.isfinite(qa) & np.isfinite(qs).all(axis=1) & (qs >= small).all(axis=1)
        level = REGION_LEVEL[cells % N_REGIONS]
        dense, sparse = [], []
        for w, k, a, s, f in zip(where.tolist(), level.tolist(), qa, qs, fast.tolist()):
            (dense if w >= 0 else sparse).append((w if w >= 0 else -2 - w, k, a, s, f))
        return dense, sparse

    def cells_read(self, q_ap, mirror: bool = False):
        """(dense rows, sparse cells) a query with occupancy ``q_ap`` (and its mirror image with
        ``mirror``) reads, ascending."""
        q = np.asarray(q_ap)
        cells = np.flatnonzero(q.reshape(-1) > 0)
        if mirror:
            m_ap, _ = mirror_arrays(q.reshape(_J, N_REGIONS), np.zeros((_J, N_REGIONS, 3)))
            cells = np.union1d(cells, np.flatnonzero(m_ap.reshape(-1) > 0))
        where = self._where[cells]
        return where[where >= 0], np.sort(-2 - where[where < -1])

    def level_sums(self, q_ap, q_sd, mirror: bool = False, start: int = 0, stop: int | None = None):
        """Per-level sums of the query (and of its mirror image with ``mirror``) against rows
        ``[start, stop)``: ``(ls, ls_mirror or None)``, (stop - start, 7) float64 each."""
        stop = self.n if stop is None else int(stop)
        start = int(start)
        images = [(q_ap, q_sd)]
        if mirror:
            images.append(mirror_arrays(np.asarray(q_ap), np.asarray(q_sd)))
        m = max(0, stop - start)
        acc = np.zeros((len(images), N_LEVELS, m))
        if m:
            plans = [self._plan(a, s) for a, s in images]
            self._dense_pass(acc, [p[0] for p in plans], start, stop)
            self._sparse_pass(acc, [p[1] for p in plans], start, stop)
        # The cells' 2·S summed: LS = 0.5 · Σ 2·S / J, in one pass: 0.1 is 0.2 halved exactly,
        # so x · 0.1 is (x · 0.5) · (1 / 5) to the last bit.
        acc *= 0.5 * (1.0 / _J)
        # Rounding can put a clip with itself a hair above 1 (1 + 1e-8 against float32 rows).
        np.clip(acc, 0.0, 1.0, out=acc)
        out = [acc[i].T for i in range(len(images))]   # (m, 7) views of (7, m): a re-rank reads columns
        return out[0], (out[1] if mirror else None)

    def _dense_pass(self, acc, plans, start, stop):
        # Row by row; a row's slice serves every image that reads it while it is in cache.
        uses = _by_cell(plans)
        if not uses:
            return
        step = min(STORE_CHUNK, stop - start)
        work = _Work(self.dtype, step, len(plans))
        # Level by level (cells of one level in their order: the same sums), so one level's
        # row of sums stays in cache from cell to cell.
        for row in sorted(uses, key=lambda r: (uses[r][0][1], r)):
            mine = [(img, k, work.set(img, qa, qs), fast) for img, k, qa, qs, fast in uses[row]]
            for a in range(start, stop, step):
                b = min(stop, a + step)
                v = work.views(b - a)
                ap = self.dense_ap[row, a:b]
                sd = self.dense_sd[:, row, a:b]
                for img, k, _, fast in mine:
                    acc_k = acc[img, k, a - start:b - start]
                    np.add(acc_k, _cell_scores(ap, sd, v, img, fast, True), out=acc_k)

    def _sparse_pass(self, acc, plans, start, stop):
        uses = _by_cell(plans)
        if not uses:
            return
        m_rows = stop - start
        flat = acc.reshape(len(plans), -1)       # (images, 7·m): entry of row r at level k: k·m + r
        assert np.shares_memory(flat, acc)       # a view (acc is made C-contiguous): adds land in acc
        work = _Work(self.dtype, STORE_CHUNK, len(plans))
        ids_buf = np.empty(STORE_CHUNK, dtype=np.intp)
        w64_buf = np.empty(STORE_CHUNK)
        ranged = start > 0 or stop < self.n
        small = []                                # (lo, hi, cell) of the cells scored in batches
        for cell in sorted(uses, key=lambda c: (uses[c][0][1], c)):  # level by level, as the dense pass
            lo, hi = int(self.sparse_ptr[cell]), int(self.sparse_ptr[cell + 1])
            if ranged:
                rows = self.sparse_rows[lo:hi]
                key = rows.dtype.type  # a key of another type would convert the whole run first
                lo, hi = lo + int(rows.searchsorted(key(start))), lo + int(rows.searchsorted(key(stop)))
            if hi <= lo:
                continue
            if hi - lo < min(SMALL_CELL, STORE_CHUNK):  # (a batch holds up to STORE_CHUNK entries)
                small.append((lo, hi, cell))
                continue
            k = REGION_LEVEL[self.sparse_cells[cell] % N_REGIONS]
            mine = [(img, work.set(img, qa, qs, hi - lo), fast) for img, _, qa, qs, fast in uses[cell]]
            for a in range(lo, hi, STORE_CHUNK):
                b = min(hi, a + STORE_CHUNK)
                m = b - a
                v = work.views(m)
                ids = ids_buf[:m]
                # The entries' places in the flat sums: k·m + row - start (an int32 run, converted).
                np.subtract(self.sparse_rows[a:b], start - int(k) * m_rows, out=ids, casting="unsafe")
                ap = self.sparse_ap[a:b]
                sd = self.sparse_sd[:, a:b]
                w64 = w64_buf[:m]
                for img, _, fast in mine:
                    np.copyto(w64, _cell_scores(ap, sd, v, img, fast, False))
                    np.add.at(flat[img], ids, w64)  # numpy's fast path: float64 into float64, intp rows
        if small:
            self._small_cells(flat, uses, small, start, m_rows, work, ids_buf, w64_buf)

    def _small_cells(self, flat, uses, small, start, m_rows, work, ids_buf, w64_buf):
        """Cells of few entries, gathered into batches of up to STORE_CHUNK entries, so that
        one set of numpy calls scores many cells (a query's own numbers repeated per entry)."""
        batches, cur, size = [], [], 0
        for seg in small:
            if size + seg[1] - seg[0] > STORE_CHUNK and cur:
                batches.append(cur)
                cur, size = [], 0
            cur.append(seg)
            size += seg[1] - seg[0]
        batches.append(cur)
        dt = self.dtype
        sd_buf = np.empty((3, STORE_CHUNK), dt)
        ap_buf = np.empty(STORE_CHUNK, dt)
        rows_buf = np.empty(STORE_CHUNK, self.sparse_rows.dtype)
        n_img = flat.shape[0]
        for batch in batches:
            lo = [s[0] for s in batch]
            hi = [s[1] for s in batch]
            m = sum(hi) - sum(lo)
            counts = np.array([b - a for a, b in zip(lo, hi)])
            sd, ap, rows = sd_buf[:, :m], ap_buf[:m], rows_buf[:m]
            np.concatenate([self.sparse_sd[:, a:b] for a, b in zip(lo, hi)], axis=1, out=sd)
            np.concatenate([self.sparse_ap[a:b] for a, b in zip(lo, hi)], out=ap)
            np.concatenate([self.sparse_rows[a:b] for a, b in zip(lo, hi)], out=rows)
            cells = [s[2] for s in batch]
            level = REGION_LEVEL[self.sparse_cells[cells] % N_REGIONS]
            ids = ids_buf[:m]
            np.copyto(ids, rows)
            np.add(ids, np.repeat(level * m_rows - start, counts), out=ids)
            w64 = w64_buf[:m]
            X, Y, X0, X1, X2, r, w, three, _, _ = work.views(m)
            for img in range(n_img):
                # The image's numbers of each cell of the batch (a cell it does not read: its
                # entries add 0).
                qa = np.zeros(len(batch), dt)
                qs = np.ones((3, len(batch)), dt)
                read = np.zeros(len(batch), bool)
                fast = True
                for i, cell in enumerate(cells):
                    for im, _, a_, s_, f_ in uses[cell]:
                        if im == img:
                            qa[i], qs[:, i], read[i] = a_, s_, True
                            fast = fast and f_
                if not read.any():
                    continue
                qs_e = [None] * n_img
                qa_e = [None] * n_img
                qs_e[img] = np.repeat(qs, counts, axis=1)
                qa_e[img] = np.repeat(qa, counts)
                np.copyto(w64, _cell_scores(ap, sd, (X, Y, X0, X1, X2, r, w, three, qs_e, qa_e), img, fast, False))
                if not read.all():
                    w64[~np.repeat(read, counts)] = 0.0
                np.add.at(flat[img], ids, w64)

    def csim(self, q_gsd, start: int = 0, stop: int | None = None) -> np.ndarray:
        """:func:`csim` of the query's σ against rows ``[start, stop)`` (the same operations)."""
        g = self.gsd[:, start:stop]
        q = np.asarray(q_gsd, dtype=np.float64)
        r = np.zeros(g.shape[1])
        for i in range(3):
            r += _ratio_scalar(g[i], q[i])
        r /= 3.0
        return np.clip(r, 0.0, 1.0, out=r)

    def floor_pass(self, q_ap, mirror: bool = False) -> float:
        """One plain numpy pass (a sum) over exactly the arrays a query with occupancy ``q_ap``
        (and its mirror image with ``mirror``) reads: its cells' dense rows, its sparse cells'
        entries, and σ. For benchmarks."""
        d, s = self.cells_read(q_ap, mirror)
        tot = float(self.gsd.sum())
        for row in d.tolist():
            tot += float(self.dense_ap[row].sum()) + float(self.dense_sd[:, row].sum())
        for cell in s.tolist():
            lo, hi = int(self.sparse_ptr[cell]), int(self.sparse_ptr[cell + 1])
            tot += (float(self.sparse_rows[lo:hi].sum()) + float(self.sparse_ap[lo:hi].sum())
                    + float(self.sparse_sd[:, lo:hi].sum()))
        return tot

    def bytes_read(self, q_ap, mirror: bool = False) -> int:
        """Bytes :meth:`floor_pass` (and a query) reads."""
        d, s = self.cells_read(q_ap, mirror)
        isz = self.dtype.itemsize
        e = int((self.sparse_ptr[s + 1] - self.sparse_ptr[s]).sum())
        return len(d) * self.n * 4 * isz + e * (4 * isz + self.sparse_rows.itemsize) + self.gsd.nbytes


def _ratio_scalar(x: np.ndarray, q):
    """``ratio(x, q)`` of an array against one number, as :func:`ratio` computes it."""
    hi = np.maximum(x, q)
    lo = np.minimum(x, q)
    small = hi < 1e-6
    if small.any():
        return np.where(small, 1.0, lo / np.where(small, 1.0, hi))
    lo /= hi
    return lo


class _Work:
    """Scratch arrays for chunks of up to ``k`` values, and per image the query's numbers of
    the current cell as arrays (numpy's loops over two arrays are faster than those over an
    array and a number); their views per chunk length are made once."""

    def __init__(self, dt, k, n_images):
        self.k = k
        self.X, self.Y = np.empty((3, k), dt), np.empty((3, k), dt)
        self.r, self.w = np.empty(k, dt), np.empty(k, dt)
        self.three = np.full(k, 3.0, dt)
        self.qs = [np.empty((3, k), dt) for _ in range(n_images)]
        self.qa = [np.empty(k, dt) for _ in range(n_images)]
        self._views: dict[int, tuple] = {}

    def set(self, img, qa, qs, k=None):
        """The cell's numbers of image ``img`` (for chunks of up to ``k`` values)."""
        k = self.k if k is None else min(k, self.k)
        self.qs[img][:, :k] = np.asarray(qs)[:, None]
        self.qa[img][:k] = qa
        return k

    def views(self, m):
        v = self._views.get(m)
        if v is None:
            X, Y = self.X[:, :m], self.Y[:, :m]
            v = self._views[m] = (X, Y, X[0], X[1], X[2], self.r[:m], self.w[:m], self.three[:m],
                                  [q[:, :m] for q in self.qs], [q[:m] for q in self.qa])
        return v


def _cell_scores(ap, sd, v, img: int, fast: bool, dense: bool):
    """``2·S`` of one cell of the query against library values ``ap`` (m,), ``sd`` (3, m):
    ``(qa + ap) · (((r_x + r_y) + r_z) / 3)`` in the library's precision, the operations of
    :func:`level_sums` but its ``· 0.5``, which the float64 sums take instead (scaling by a
    power of two is exact: the result is the same number). ``v``: :meth:`_Work.views` of the
    chunk's length; the query's numbers are those of image ``img``."""
    X, Y, X0, X1, X2, r, w, three, qs_all, qa_all = v
    qs3 = qs_all[img]
    if fast:
        # max(SD_A, SD_B) >= SD_A >= 1e-6: ratio = min / max with no guard; an empty dense
        # row (AP = SD = 0) gets ratio 0 and so S = 0 exactly.
        np.minimum(sd, qs3, out=X)
        np.maximum(sd, qs3, out=Y)
        np.divide(X, Y, out=X)
    else:
        dt = ap.dtype.type
        one = dt(1.0)
        np.maximum(sd, qs3, out=Y)
        np.minimum(sd, qs3, out=X)
        tiny = Y < dt(1e-6)
        Y[tiny] = one
        np.divide(X, Y, out=X)
        X[tiny] = one
    np.add(X0, X1, out=r)
    np.add(r, X2, out=r)
    np.divide(r, three, out=r)
    np.add(qa_all[img], ap, out=w)
    np.multiply(w, r, out=w)
    if not fast and dense:
        w[~(ap > 0)] = 0
    return w
