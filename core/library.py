"""A library opened for searching: its index in memory, ready to score a query."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from .errors import MocapSearchError
from .features import ClipFeatures
from .index import IndexTable, default_index_path, index_library, read_index
from .enhanced import EnhancedParams, EnhancedScores, Embedding, default_params, embed, mirror_inputs, score_embedding
from .methods import check_method
from .similarity import QueryScores, score_library

__all__ = ["Library", "ResultRow", "top_results"]


class Library:
    """The clips of an indexed library folder and their features.

    Rows are sorted by library-relative path, so the row number is also the tie-break rank.
    """

    def __init__(self, root: str, table: IndexTable, index_path: str):
        self.root = os.path.abspath(root)
        self.table = table
        self.index_path = index_path
        self.paths: list[str] = list(table["path"])
        self.valid = table.valid
        self.tiebreak = np.arange(len(self.paths))
        self._row = {p: i for i, p in enumerate(self.paths)}
        self._params: EnhancedParams | None = None
        self._embedding = None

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
            index_path = default_index_path(root)[0]
        table, _ = read_index(index_path)
        return cls(root, table, index_path), report

    def row_of(self, relpath: str) -> int | None:
        return self._row.get(relpath)

    def relpath_of(self, path: str) -> str | None:
        """The library-relative path of a file if it lies in this library, else None."""
        full = os.path.abspath(path)
        try:
            rel = os.path.relpath(full, self.root)
        except ValueError:
            return None
        if rel.startswith(".."):
            return None
        rel = rel.replace(os.sep, "/")
        return rel if rel in self._row else None

    def score(self, feats: ClipFeatures, mirror: bool = True, method: str = "paper"):
        """Score a query's features against every clip: :class:`QueryScores` for the paper's
        method, :class:`~.enhanced.EnhancedScores` for the enhanced one."""
        if check_method(method) == "enhanced":
            if feats.motion is None:
                raise MocapSearchError("these features have no motion descriptor (computed by an older version)")
            return self._score_enhanced(feats.motion, feats.ap, mirror)
        t = self.table
        return score_library(feats.ap, feats.sd, feats.gsd, t["ap"], t["sd"], t["gsd"],
                             self.tiebreak, self.valid, mirror=mirror)

    def score_row(self, i: int, mirror: bool = True, method: str = "paper"):
        """Score library clip ``i`` against every clip (itself included)."""
        t = self.table
        if check_method(method) == "enhanced":
            # Its projection from the library's own (so Δ = 0 exactly against itself).
            return self._score_enhanced(t["motion"][i], t["ap"][i], mirror, self.embedding().take(i))
        return score_library(t["ap"][i], t["sd"][i], t["gsd"][i], t["ap"], t["sd"], t["gsd"],
                             self.tiebreak, self.valid, mirror=mirror)

    def embedding(self, params: EnhancedParams | None = None) -> Embedding:
        """The enhanced method's projection of every clip (computed once per parameters)."""
        params = params or self.params
        if self._embedding is None or self._embedding[0] is not params:
            t = self.table
            self._embedding = (params, embed(params, t["motion"], t["ap"]))
        return self._embedding[1]

    def _score_enhanced(self, motion, ap, mirror: bool, q=None) -> EnhancedScores:
        p = self.params
        q = embed(p, motion, ap) if q is None else q
        qm = embed(p, *mirror_inputs(motion, ap)) if mirror else None
        return score_embedding(q, qm, self.embedding(p), p.tau, self.tiebreak, self.valid)

    @property
    def params(self) -> EnhancedParams:
        """The enhanced method's parameters (those shipped unless set)."""
        if self._params is None:
            self._params = default_params()
        return self._params

    @params.setter
    def params(self, value: EnhancedParams | None) -> None:
        self._params = value

    def labels(self) -> list[str]:
        return list(self.table["label"])

    def roles(self, i: int) -> dict:
        text = self.table["roles"][i]
        return json.loads(text) if text else {}

    def failures(self) -> list[tuple[str, str]]:
        return [(p, e) for p, e in zip(self.paths, self.table["error"]) if e]


@dataclass
class ResultRow:
    rank: int
    row: int
    path: str
    sim: float
    lsim: float
    csim: float
    label: str = ""
    mirrored: bool = False  # with a mirror query: the mirror image scored better


def top_results(lib: Library, scores: QueryScores | EnhancedScores, t: float, level: int, mirror: bool = False,
                top: int | None = None, exclude: int | None = None) -> list[ResultRow]:
    """The ranked results as rows (rank from 1)."""
    s, ls, cs = scores.scores(t, level, mirror)
    order = scores.rank(t, level, mirror, top=top, exclude=exclude)
    won = s > scores.scores(t, level, False)[0] if mirror else np.zeros(len(s), bool)
    labels = lib.table["label"]
    return [ResultRow(k + 1, int(i), lib.paths[i], float(s[i]), float(ls[i]), float(cs[i]), labels[i],
                      bool(won[i])) for k, i in enumerate(order)]
