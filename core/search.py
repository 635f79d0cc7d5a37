"""The state of a search session: library, query, controls and the ranking they give.

This is the model the window mirrors. Computing a query's scores is long work (the
window runs :func:`run_query` on a worker); everything else here is O(N) or less and
runs on every slider move.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field


from .errors import MocapSearchError
from .events import EventGroup
from .features import ClipFeatures
from .grouping import ResultGroup, ResultPairs, group_results
from .library import Library, ResultRow, top_results
from .loading import load_clip
from .enhanced import EnhancedScores
from .methods import DEFAULT_METHOD, check_method, default_controls
from .similarity import QueryScores
from .skeleton import Clip

__all__ = ["Query", "ResultRow", "ResultGroup", "SearchSession", "run_query", "run_library_query",
           "DEFAULT_TOP", "KEEP"]

DEFAULT_TOP = 100
#: ``set_controls(group_threshold=KEEP)``: leave grouping as it is (None turns it off).
KEEP = object()


@dataclass
class Query:
    """A query clip and its scores against the library it was run on."""

    path: str
    clip: Clip
    features: ClipFeatures
    scores: QueryScores | EnhancedScores
    library_row: int | None = None  # the query's own row when it is a library clip
    request_id: int = 0
    method: str = "paper"

    def enhanced_inputs(self, library: Library):
        """(motion descriptor (104,), AP (5, 127)) the enhanced method scores this query from:
        a library clip's indexed row (as :func:`_score` does), else the file's features."""
        if self.library_row is not None:
            t = library.table
            return t["motion"][self.library_row], t["ap"][self.library_row]
        return self.features.motion, self.features.ap


def _score(library: Library, feats: ClipFeatures, row: int | None, method: str, duration: float | None):
    # A library clip's scores come from its indexed features (the same numbers as every
    # other clip's, so its own Sim is exactly 1).
    if row is not None and method == "enhanced":
        return library.score_row(row, mirror=True, method=method)
    return library.score(feats, mirror=True, duration=duration, method=method)


def rescored(library: Library, query: Query, method: str, request_id: int | None = None) -> Query:
    """``query`` scored by another method (no file is read again; O(N): run it on a worker
    for a large library)."""
    return Query(query.path, query.clip, query.features,
                 _score(library, query.features, query.library_row, method, query.clip.duration),
                 query.library_row, query.request_id if request_id is None else request_id, method)


def _read(library: Library, path: str, cancelled):
    """A clip and its features (as the library's were made), or None when ``cancelled()``
    turns True between the steps."""
    clip = load_clip(path)
    if cancelled():
        return None
    feats = library.features(clip)
    return None if cancelled() else (clip, feats)


def run_query(library: Library, path: str, request_id: int = 0,
              cancelled=lambda: False, method: str = DEFAULT_METHOD) -> Query | None:
    """Read a query clip and score it against ``library`` (long: run it on a worker).

    Returns None when ``cancelled()`` turns True between the steps (a newer query came).

    Raises
    ------
    MotionFileError
        If the clip cannot be read or mapped.
    """
    path = os.path.abspath(os.fspath(path))
    got = _read(library, path, cancelled)
    if got is None:
        return None
    clip, feats = got
    rel = library.relpath_of(path)
    row = library.row_of(rel) if rel else None
    return Query(path, clip, feats, _score(library, feats, row, method, clip.duration), row, request_id, method)


def run_library_query(library: Library, row: int, request_id: int = 0,
                      cancelled=lambda: False, method: str = DEFAULT_METHOD) -> Query | None:
    """Query with clip ``row`` of the library ("find similar"); its scores come from the index."""
    path = os.path.join(library.root, library.paths[row])
    got = _read(library, path, cancelled)
    if got is None:
        return None
    clip, feats = got
    return Query(path, clip, feats, library.score_row(row, mirror=True, method=method), row, request_id, method)


@dataclass
class SearchSession:
    """Library + query + controls -> ranking. Emits ``events`` when any of them change.

    Events: ``library`` (new library), ``query`` (new query), ``ranking`` (the ranked rows
    changed: new query or a control moved), ``controls`` (t, level, mirror, top or
    group_threshold changed).

    ``group_threshold`` folds near-duplicate results into groups (:attr:`groups`, see
    :mod:`.grouping`); None, the default, shows every result as its own row. Off by default
    because a row then is a rank, as on the command line and in exports: folding is the
    user's choice (the window offers :data:`.grouping.DEFAULT_GROUP_THRESHOLD`).
    """

    library: Library | None = None
    query: Query | None = None
    t: float | None = None  # None: the method's default (methods.default_controls)
    level: int | None = None
    mirror: bool = False
    top: int = DEFAULT_TOP
    group_threshold: float | None = None
    method: str = DEFAULT_METHOD
    _rows: list[ResultRow] = field(default_factory=list)
    _groups: list[ResultGroup] = field(default_factory=list)
    _latest_request: int = 0

    def __post_init__(self):
        self.events = EventGroup("library", "query", "ranking", "controls")
        check_method(self.method)
        t0, l0 = default_controls(self.method)
        self.t = t0 if self.t is None else self.t
        self.level = l0 if self.level is None else self.level
        # Pair scores between shown results, kept across re-ranks and queries of one library.
        self._pairs = ResultPairs(self.library, self.method) if self.library is not None else None

    # -- library and query ---------------------------------------------------------------
    def set_library(self, library: Library | None) -> None:
        self.library = library
        self.query = None
        self._rows = []
        self._groups = []
        self._pairs = ResultPairs(library, self.method) if library is not None else None
        self.events.library.emit(library)
        self.events.ranking.emit(self._rows)

    def next_request_id(self) -> int:
        """A number for a query about to be started; only the latest one's result is taken."""
        self._latest_request += 1
        return self._latest_request

    def is_current(self, request_id: int) -> bool:
        return request_id == self._latest_request

    def set_query(self, query: Query) -> bool:
        """Take a finished query; a stale one (a newer was started since) is discarded."""
        if query is None or not self.is_current(query.request_id):
            return False
        if self.library is None or len(query.scores.valid) != len(self.library):
            return False  # scored against another library
        if query.method != self.method:  # the method changed while it ran
            query = rescored(self.library, query, self.method)
        self.query = query
        self.events.query.emit(query)
        self._rerank()
        return True

    def find_similar(self, row: int) -> Query:
        """Query with a library clip, here and now (the window runs :func:`run_library_query`
        on a worker and hands the result to :meth:`set_query`)."""
        if self.library is None:
            raise MocapSearchError("no library is open")
        q = run_library_query(self.library, row, self.next_request_id(), method=self.method)
        self.set_query(q)
        return q

    # -- controls ------------------------------------------------------------------------
    def set_controls(self, t: float | None = None, level: int | None = None,
                     mirror: bool | None = None, top: int | None = None, group_threshold=KEEP,
                     method: str | None = None, rescore: bool = True) -> None:
        """Change any of the controls (None, or KEEP for ``group_threshold``, leaves one as it is);
        a change re-ranks. ``group_threshold``: a Sim in [0, 1], or None to stop grouping.

        ``method`` (``"enhanced"`` or ``"paper"``): the query is scored again (O(N), no file
        read) and t and L start from the method's defaults unless given in the same call:
        the two methods' scales differ, so a t tuned for one means little for the other.
        With ``rescore=False`` the query is not scored here: the ranking stays empty
        (:attr:`awaiting_rescore`) until :meth:`set_query` takes it scored by the new method
        (:func:`rescored`, which the window runs on a worker for a large library)."""
        changed = False
        if method is not None and check_method(method) != self.method:
            self.method = method
            t0, l0 = default_controls(method)
            t = t0 if t is None else t
            level = l0 if level is None else level
            if self.library is not None:
                self._pairs = ResultPairs(self.library, method)
                if self.query is not None and rescore and self.query.method != method:
                    self.query = rescored(self.library, self.query, method)
            changed = True
        if t is not None:
            t = float(min(1.0, max(0.0, t)))
            changed |= t != self.t
            self.t = t
        if level is not None:
            level = int(min(6, max(0, level)))
            changed |= level != self.level
            self.level = level
        if mirror is not None:
            changed |= bool(mirror) != self.mirror
            self.mirror = bool(mirror)
        if top is not None:
            top = max(1, int(top))
            changed |= top != self.top
            self.top = top
        if group_threshold is not KEEP:
            if group_threshold is not None:
                group_threshold = float(min(1.0, max(0.0, group_threshold)))
            changed |= group_threshold != self.group_threshold
            self.group_threshold = group_threshold
        if changed:
            self.events.controls.emit()
            self._rerank()

    # -- ranking -------------------------------------------------------------------------
    @property
    def rows(self) -> list[ResultRow]:
        """The ranked results, best first (``top`` of them)."""
        return self._rows

    @property
    def groups(self) -> list[ResultGroup]:
        """The results as groups of near-duplicates in rank order (each alone when grouping is off)."""
        return self._groups

    @property
    def awaiting_rescore(self) -> bool:
        """The method changed with ``rescore=False`` and the query's scores are still the
        other method's: nothing is ranked until :meth:`set_query` takes it scored again."""
        return self.query is not None and self.query.method != self.method

    def _rerank(self) -> None:
        q, lib = self.query, self.library
        if q is None or lib is None or self.awaiting_rescore:
            self._rows = []
        else:
            self._rows = top_results(lib, q.scores, self.t, self.level, self.mirror, self.top,
                                     exclude=q.library_row)
        self._groups = group_results(self._rows, lib, self.t, self.level, self.group_threshold, self._pairs)
        self.events.ranking.emit(self._rows)
