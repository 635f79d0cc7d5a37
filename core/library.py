"""A library opened for searching: its index in memory, ready to score a query."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from .errors import MocapSearchError
from .features import ClipFeatures
from .index import (IndexTable, default_index_path, index_library, options_index_path, read_index,
                    read_only_own_index)

#: Feature columns a library opened for searching leaves in its index file (see DiskColumn).
#: POSIX only: there a re-index can rename a new file over one that is open; Windows refuses.
ON_DISK = ("sd", "ap") if os.name == "posix" else ()
from .similarity import PaperStore, QueryScores, score_store
from .enhanced import EnhancedParams, EnhancedScores, Embedding, default_params, embed, embed_query, score_embedding
from .methods import check_method
from .subsequence import eligible_windows

__all__ = ["Library", "ResultRow", "top_results", "unique_tails", "shared_ends"]


def indexed_table(index_path: str, report=None, on_disk=ON_DISK) -> IndexTable:
    """The table of the index at ``index_path`` (columns ``on_disk`` left in the file), or an
    empty one if ``report``'s run found nothing to index and so wrote no index."""
    if report is not None and report.table is not None:
        return report.table  # (it could not be written: kept in memory for this run)
    if report is not None and not report.clips and not os.path.exists(index_path):
        return IndexTable()
    return read_index(index_path, on_disk=on_disk)[0]


class Library:
    """The clips of an indexed library folder and their features.

    Rows are sorted by library-relative path, so the row number is also the tie-break rank.
    ``windows`` holds the window rows of long takes (parent row, start and stop frames and the
    features of each), see :mod:`.subsequence`.
    """

    def __init__(self, root: str, table: IndexTable, index_path: str, role_override: dict | None = None,
                 up: str | None = None):
        self.root = os.path.abspath(root)
        #: The indexing options the clips' features were made with (a role mapping, an up
        #: axis): a query's features are made with them too (:meth:`features`).
        self.role_override = role_override
        self.up = up
        self.table = table
        self.windows = table.windows
        self._params: EnhancedParams | None = None
        self._projections: dict[str, tuple] = {}  # "clips"/"windows" -> (params, Embedding)
        self._stores: dict[str, tuple] = {}  # "clips"/"windows" -> (PaperStore, ...)
        self.index_path = index_path
        self.paths: list[str] = list(table["path"])
        self.valid = table.valid
        self.tiebreak = np.arange(len(self.paths))
        self._row = {p: i for i, p in enumerate(self.paths)}
        self._short_names: list[str] | None = None

    def __len__(self) -> int:
        return len(self.paths)

    @classmethod
    def open(cls, root, index_path: str | None = None, update: bool = True, **index_kwargs):
        """Open a library, indexing it first if ``update`` (only new or changed files are read).

        Returns
        -------
        (Library, IndexReport or None)
        """
        root = os.path.abspath(os.fspath(root))
        if not os.path.isdir(root):
            raise MocapSearchError(f"{root}: the library folder does not exist")
        report = None
        if update:
            report = index_library(root, index_path, **index_kwargs)
            index_path = report.index_path
        elif index_path is None:
            index_path = options_index_path(root, index_kwargs.get("role_override"), index_kwargs.get("up"))
            if index_path is None:
                index_path = default_index_path(root)[0]
                index_path = read_only_own_index(root, index_path) or index_path
        # The clips' SDs and APs (10.3 of an index's 10.8 kB a clip) stay in the file: the
        # paper's queries read the PaperStore made from them (1.5 kB a clip), the enhanced method
        # its projection; a few rows are read when a result is explained or grouped.
        table = indexed_table(index_path, report)
        return cls(root, table, index_path, index_kwargs.get("role_override"), index_kwargs.get("up")), report

    def features(self, clip) -> ClipFeatures:
        """A clip's features as this library's were made (its role mapping and up axis)."""
        from .features import compute_features

        return compute_features(clip, role_override=self.role_override, up=self.up)

    def check_searchable(self) -> None:
        """Raise :class:`MocapSearchError` naming the folder if no clip of it can be ranked."""
        if not self.valid.any():
            raise MocapSearchError(
                f"{self.root}: the library holds no clip that could be indexed ({len(self)} file(s) failed)"
                if len(self) else f"{self.root}: the library holds no .bvh or .amc file")

    @property
    def short_names(self) -> list[str]:
        """Each clip's name as a list shows it: its file name, with as many of its folders as
        tell it from the library's other clips of that name (:func:`unique_tails`)."""
        if self._short_names is None:
            self._short_names = unique_tails(self.paths)
        return self._short_names

    def row_of(self, relpath: str) -> int | None:
        return self._row.get(relpath)

    def relpath_of(self, path: str) -> str | None:
        """The library-relative path of a file if it lies in this library, else None."""
        # As given, then with symbolic links resolved (a library opened through a link, a
        # query named through one).
        for full, root in ((os.path.abspath(path), self.root), (os.path.realpath(path), os.path.realpath(self.root))):
            try:
                rel = os.path.relpath(full, root)
            except ValueError:
                continue
            if rel.startswith(".."):
                continue
            rel = rel.replace(os.sep, "/")
            if rel in self._row:
                return rel
        return None

    def score(self, feats: ClipFeatures, mirror: bool = True, duration: float | None = None,
              method: str = "paper"):
        """Score a query's features against every clip: :class:`QueryScores` for the paper's
        method, :class:`~.enhanced.EnhancedScores` for the enhanced one.

        ``duration``: the query's length in seconds; with it, a long take scores as the best of
        its whole row and its windows of about that length (:func:`.subsequence.eligible_windows`).
        Without it, whole clips only.
        """
        self.check_searchable()
        if check_method(method) == "enhanced":
            if feats.motion is None:
                raise MocapSearchError("these features have no motion descriptor (computed by an older version)")
            return self._score_enhanced(feats.motion, feats.ap, mirror, duration)
        return score_store(feats.ap, feats.sd, feats.gsd, self.paper_store(), self.tiebreak, self.valid,
                           mirror=mirror, windows=self._paper_windows(duration))

    def score_row(self, i: int, mirror: bool = True, windows: bool = True, method: str = "paper"):
        """Score library clip ``i`` against every clip (itself included); ``windows=False``:
        whole clips only (what the evaluation protocol compares)."""
        self.check_searchable()
        t = self.table
        duration = float(t["duration"][i]) if windows else None
        if check_method(method) == "enhanced":
            # Its projection from the library's own (so Δ = 0 exactly against itself).
            return self._score_enhanced(t["motion"][i], t["ap"][i], mirror, duration, self.embedding().take(i))
        return score_store(t["ap"][i], t["sd"][i], t["gsd"][i], self.paper_store(), self.tiebreak, self.valid,
                           mirror=mirror, windows=self._paper_windows(duration))

    def _eligible(self, duration: float | None):
        w = self.windows
        if duration is None or not len(w):
            return None
        index = np.flatnonzero(eligible_windows(w["duration"], duration))
        return index if index.size else None

    def paper_store(self) -> PaperStore:
        """The clips' features laid out for the paper's method's queries (built once, in memory)."""
        if "clips" not in self._stores:
            t = self.table
            self._stores["clips"] = (PaperStore.from_arrays(t["ap"], t["sd"], t["gsd"]),)
        return self._stores["clips"][0]

    def _paper_windows(self, duration: float | None):
        """The windows a query of ``duration`` s is compared with, as :func:`score_store` takes them.

        The windows' store holds them by ascending duration, so those of about one length (an
        interval of durations, :func:`.subsequence.eligible_windows`) are one range of it."""
        w = self.windows
        if duration is None or not len(w):
            return None
        if "windows" not in self._stores:
            order = np.argsort(w["duration"], kind="stable")
            self._stores["windows"] = (PaperStore.from_blocks(
                len(order), lambda a, b: (w["ap"][order[a:b]], w["sd"][order[a:b]]), w["gsd"][order],
                np.result_type(w["ap"].dtype, w["sd"].dtype), ap_rows=lambda a, b: w["ap"][order[a:b]]),
                order, w["duration"][order])
        store, order, seconds = self._stores["windows"]
        hit = np.flatnonzero(eligible_windows(seconds, duration))
        if not hit.size:
            return None
        lo, hi = int(hit[0]), int(hit[-1]) + 1
        rows = order[lo:hi]
        if hi - lo != hit.size:  # not an interval (cannot happen with a monotone test): take the hits
            rows = order[hit]
        perm = np.argsort(rows, kind="stable")
        index = rows[perm]
        if hi - lo != hit.size:
            perm = (hit - lo)[perm]
        return store, lo, hi, perm, w["parent"][index], index

    def embedding(self, params: EnhancedParams | None = None) -> Embedding:
        """The enhanced method's projection of every clip (computed once per parameters)."""
        return self._projection("clips", self.table, params)

    def window_embedding(self, params: EnhancedParams | None = None) -> Embedding:
        """The projection of every window row (see :meth:`embedding`)."""
        return self._projection("windows", self.windows, params)

    def _projection(self, key: str, rows, params) -> Embedding:
        params = params or self.params
        cached = self._projections.get(key)
        if cached is None or cached[0] is not params:
            cached = self._projections[key] = (params, embed(params, rows["motion"], rows["ap"]))
        return cached[1]

    def _score_enhanced(self, motion, ap, mirror: bool, duration=None, q=None) -> EnhancedScores:
        p = self.params
        # One call for the query and its mirror image (a library row's own projection is ``q``).
        pair = embed_query(p, motion, ap) if (q is None or mirror) else None
        q = pair[0] if q is None else q
        qm = pair[1] if mirror else None
        index = self._eligible(duration)
        windows = None
        if index is not None:
            windows = (self.window_embedding(p).take(index), self.windows["parent"][index], index)
        return score_embedding(q, qm, self.embedding(p), p.tau, self.tiebreak, self.valid, windows)

    @property
    def params(self) -> EnhancedParams:
        """The enhanced method's parameters (those shipped unless set)."""
        if self._params is None:
            self._params = default_params()
        return self._params

    @params.setter
    def params(self, value: EnhancedParams | None) -> None:
        self._params = value

    def features_of(self, row: int, window: int = -1):
        """(ap, sd, gsd) of clip ``row``, or of its window ``window`` (a row of ``windows``)."""
        src = self.table if window < 0 else self.windows
        k = row if window < 0 else window
        return src["ap"][k], src["sd"][k], src["gsd"][k]

    def window_frames(self, window: int) -> tuple[int, int]:
        """``[start, stop)`` frames of window ``window`` in its clip."""
        return int(self.windows["start"][window]), int(self.windows["stop"][window])

    def labels(self) -> list[str]:
        return list(self.table["label"])

    def roles(self, i: int) -> dict:
        text = self.table["roles"][i]
        return json.loads(text) if text else {}

    def failures(self) -> list[tuple[str, str]]:
        return [(p, e) for p, e in zip(self.paths, self.table["error"]) if e]


@dataclass
class ResultRow:
    """One ranked clip. ``start``/``end``: the matched time range of a long take, seconds from
    its start (``end`` is the end of its last frame); None when the clip matched whole.
    ``window``: that range's row in ``Library.windows`` (-1 for a whole clip)."""

    rank: int
    row: int
    path: str
    sim: float
    lsim: float
    csim: float
    label: str = ""
    mirrored: bool = False  # with a mirror query: the mirror image scored better
    start: float | None = None
    end: float | None = None
    window: int = -1


def unique_tails(paths: list[str]) -> list[str]:
    """For each ``/``-separated relative path, its shortest tail of whole parts that no other
    path ends with: the file name where it is the only one of that name, else the name with
    its folders back to the first that differs (``hero/walk.bvh``, ``villain/walk.bvh``)."""
    parts = [p.split("/") for p in paths]
    out = [q[-1] for q in parts]
    by_name: dict[str, list[int]] = {}
    for i, name in enumerate(out):
        by_name.setdefault(name, []).append(i)
    for rows in by_name.values():
        depth = 1
        left = rows if len(rows) > 1 else []
        while left:
            depth += 1
            tails: dict[str, list[int]] = {}
            for i in left:
                tails.setdefault("/".join(parts[i][-depth:]), []).append(i)
            left = []
            for tail, same in tails.items():
                if len(same) == 1 or all(len(parts[i]) <= depth for i in same):
                    for i in same:
                        out[i] = tail
                else:
                    left.extend(same)
    return out


def _ends_word(c: str) -> bool:
    """A character after which a name's next word starts: ``dataset-1_walk_001.bvh``."""
    return c in "_-." or c.isspace()


def shared_ends(names, tail: bool = True) -> tuple[int, int]:
    """How many characters at the start and at the end of every name are whole words that all
    of them share (a dataset's prefix, a take number), as ``(head, tail)``: what a list of
    these names can leave out, since it tells none of them apart. Each name keeps a character
    between the two at least; fewer than two names share nothing.

    ``tail=False`` looks at the starts only, in time linear in the names (a library's
    100,000: the shortest name and the two extremes of their order tell the head)."""
    if len(names) < 2:
        return 0, 0
    lo, hi = min(names), max(names)
    shortest = min(map(len, names))
    head = min(len(os.path.commonprefix([lo, hi])), shortest - 1)
    while head > 0 and not _ends_word(lo[head - 1]):  # back to the end of a whole word
        head -= 1
    if not tail:
        return head, 0
    rev = [s[::-1] for s in names]
    end = min(len(os.path.commonprefix([min(rev), max(rev)])), shortest - head - 1)
    # Back to the start of a whole word: right after a separator, in every name.
    while end > 0 and not all(_ends_word(s[-end - 1]) for s in names):
        end -= 1
    return head, end


def shared_extension(names) -> int:
    """The length of the file extension (``.bvh``, its dot included) every name ends with,
    compared without case, or 0 (names of two formats, or a name with no extension): a list
    of them can leave it out, since it tells none of them apart."""
    ext = None
    for n in names:
        e = os.path.splitext(n)[1].casefold()
        if not e or (ext is not None and e != ext):
            return 0
        ext = e
    return len(ext) if ext is not None and len(names) > 1 else 0


def list_ends(names) -> tuple[int, int]:
    """What a list of clip names leaves out of each, as ``(head, tail)`` characters for
    :func:`trimmed`: the whole words every name starts with (``dataset-2_``) and the extension
    they all end with (``.bvh``). The Library and Results lists both show names so."""
    return (shared_ends(names, tail=False)[0], shared_extension(names)) if len(names) else (0, 0)


def trimmed(name: str, head: int, tail: int) -> str:
    """``name`` without its first ``head`` and last ``tail`` characters (:func:`shared_ends`,
    :func:`shared_extension`), keeping a character at least."""
    end = len(name) - tail
    return name[head:end] if end - head >= 1 else name[head:]


def top_results(lib: Library, scores: QueryScores | EnhancedScores, t: float, level: int, mirror: bool = False,
                top: int | None = None, exclude: int | None = None) -> list[ResultRow]:
    """The ranked results as rows (rank from 1)."""
    b = scores.best(t, level, mirror)
    order = scores.rank(t, level, mirror, top=top, exclude=exclude, best=b)
    labels = lib.table["label"]
    lsim, csim, mirrored, window = b.at(order)  # computed for these rows only
    out = []
    for k, i in enumerate(order):
        w = int(window[k])
        start = end = None
        if w >= 0:
            ft = float(lib.table["frame_time"][i])
            a, z = lib.window_frames(w)
            start, end = a * ft, z * ft
        out.append(ResultRow(k + 1, int(i), lib.paths[i], float(b.sim[i]), float(lsim[k]), float(csim[k]),
                             labels[i], bool(mirrored[k]), start, end, w))
    return out
