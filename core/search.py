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
from .features import ClipFeatures, compute_features
from .library import Library, ResultRow, top_results
from .loading import load_clip
from .similarity import DEFAULT_LEVEL, DEFAULT_T, QueryScores
from .skeleton import Clip

__all__ = ["Query", "ResultRow", "SearchSession", "run_query", "run_library_query", "DEFAULT_TOP"]

DEFAULT_TOP = 100


@dataclass
class Query:
    """A query clip and its scores against the library it was run on."""

    path: str
    clip: Clip
    features: ClipFeatures
    scores: QueryScores
    library_row: int | None = None  # the query's own row when it is a library clip
    request_id: int = 0


def _read(path: str, cancelled):
    """A clip and its features, or None when ``cancelled()`` turns True between the steps."""
    clip = load_clip(path)
    if cancelled():
        return None
    feats = compute_features(clip)
    return None if cancelled() else (clip, feats)


def run_query(library: Library, path: str, request_id: int = 0,
              cancelled=lambda: False) -> Query | None:
    """Read a query clip and score it against ``library`` (long: run it on a worker).

    Returns None when ``cancelled()`` turns True between the steps (a newer query came).

    Raises
    ------
    MotionFileError
        If the clip cannot be read or mapped.
    """
    path = os.path.abspath(os.fspath(path))
    got = _read(path, cancelled)
    if got is None:
        return None
    clip, feats = got
    rel = library.relpath_of(path)
    row = library.row_of(rel) if rel else None
    return Query(path, clip, feats, library.score(feats, mirror=True, duration=clip.duration), row, request_id)


def run_library_query(library: Library, row: int, request_id: int = 0,
                      cancelled=lambda: False) -> Query | None:
    """Query with clip ``row`` of the library ("find similar"); its scores come from the index."""
    path = os.path.join(library.root, library.paths[row])
    got = _read(path, cancelled)
    if got is None:
        return None
    clip, feats = got
    return Query(path, clip, feats, library.score_row(row, mirror=True), row, request_id)


@dataclass
class SearchSession:
    """Library + query + controls -> ranking. Emits ``events`` when any of them change.

    Events: ``library`` (new library), ``query`` (new query), ``ranking`` (the ranked rows
    changed: new query or a control moved), ``controls`` (t, level, mirror or top changed).
    """

    library: Library | None = None
    query: Query | None = None
    t: float = DEFAULT_T
    level: int = DEFAULT_LEVEL
    mirror: bool = False
    top: int = DEFAULT_TOP
    _rows: list[ResultRow] = field(default_factory=list)
    _latest_request: int = 0

    def __post_init__(self):
        self.events = EventGroup("library", "query", "ranking", "controls")

    # -- library and query ---------------------------------------------------------------
    def set_library(self, library: Library | None) -> None:
        self.library = library
        self.query = None
        self._rows = []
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
        if self.library is None or len(query.scores.cs) != len(self.library):
            return False  # scored against another library
        self.query = query
        self.events.query.emit(query)
        self._rerank()
        return True

    def find_similar(self, row: int) -> Query:
        """Query with a library clip, here and now (the window runs :func:`run_library_query`
        on a worker and hands the result to :meth:`set_query`)."""
        if self.library is None:
            raise MocapSearchError("no library is open")
        q = run_library_query(self.library, row, self.next_request_id())
        self.set_query(q)
        return q

    # -- controls ------------------------------------------------------------------------
    def set_controls(self, t: float | None = None, level: int | None = None,
                     mirror: bool | None = None, top: int | None = None) -> None:
        changed = False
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
        if changed:
            self.events.controls.emit()
            self._rerank()

    # -- ranking -------------------------------------------------------------------------
    @property
    def rows(self) -> list[ResultRow]:
        return self._rows

    def _rerank(self) -> None:
        q, lib = self.query, self.library
        if q is None or lib is None:
            self._rows = []
        else:
            self._rows = top_results(lib, q.scores, self.t, self.level, self.mirror, self.top,
                                     exclude=q.library_row)
        self.events.ranking.emit(self._rows)
