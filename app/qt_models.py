"""Qt item models over the core's library table and ranking (groups of near-duplicates), and the Sim bar delegate."""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
from PySide6.QtCore import (QAbstractItemModel, QAbstractTableModel, QCoreApplication, QEvent, QIdentityProxyModel,
                            QItemSelection, QItemSelectionModel, QModelIndex, QPointF, QRect, QRectF, Qt)
from PySide6.QtGui import QBrush, QColor, QPalette, QStaticText, QTextOption
from PySide6.QtWidgets import (QAbstractItemView, QHeaderView, QStyle, QStyledItemDelegate, QStyleOptionFocusRect,
                               QTreeView)

from mocapsearch.core.grouping import ResultGroup
from mocapsearch.core.library import list_ends, trimmed
from mocapsearch.core.subsequence import format_range

__all__ = ["LibraryTableModel", "LibraryFilterModel", "ResultsTreeModel", "ResultsTreeView", "SimBarDelegate",
           "ElideRightDelegate",
           "SORT_ROLE"]

SORT_ROLE = Qt.UserRole + 1
PATH_ROLE = Qt.UserRole + 2
ROW_ROLE = Qt.UserRole + 3


def _display(text: str) -> str:
    """Text for Qt: a file name that is not UTF-8 (lone surrogates) shows its bytes as UTF-8
    with replacement characters instead of failing to convert."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def _reason(error: str, path: str) -> str:
    """An index error without the file name it starts with (the row already names it);
    a line number stays (``line 12: ...``)."""
    if error.startswith(path + ":"):
        rest = error[len(path) + 1:].lstrip()
        line, sep, why = rest.partition(": ")
        return f"line {line}: {why}" if sep and line.isdigit() else rest
    return error


class LibraryTableModel(QAbstractTableModel):
    """Every clip of the open library: name, folder, duration, frames, rate, joints, label, status.

    The model sorts and filters itself, with whole-column operations: a library of 100,000
    files sorts in a fraction of a second, where a QSortFilterProxyModel would call ``data``
    from Python millions of times on the UI thread. Row ``k`` shows library row
    ``self.library_row(k)`` (also given by ``ROW_ROLE``).
    """

    COLUMNS = ("Name", "Folder", "Duration", "Frames", "Rate", "Joints", "Label", "Status")
    STATUS_COLUMN = 7

    def __init__(self, parent=None):
        super().__init__(parent)
        self._lib = None
        self._names: list[str] = []  # file names: what sorts and filters
        self._head = 0  # characters every file name starts with, left out of the Name column
        self._tail = 0  # and of the extension they all end with
        self._folders: list[str] = []
        self._order = np.zeros(0, dtype=np.int64)  # library rows in sort order
        self._shown = np.zeros(0, dtype=np.int64)  # the part of _order that passes the filter
        self._sort = (0, Qt.AscendingOrder)
        self._needle = ""
        self._failed_only = False
        self._haystack: list[str] | None = None
        self._prepared: dict | None = None
        self._status: list[str] = []
        self._duration = self._rate = np.zeros(0)

    def prepare(self, lib) -> dict:
        """What showing ``lib`` needs, computed from it alone: safe to call on a worker thread
        (a library of 100,000 files takes a few tenths of a second), see :meth:`set_library`."""
        t = lib.table
        names = [_display(os.path.basename(p)) for p in lib.paths]
        prepared = {
            "lib": lib,
            "names": names,
            # The words every name starts with ("dataset-2_") tell no clip apart: the Name
            # column leaves them out (cut in its middle, every row read "dataset-…_013.bvh").
            "ends": list_ends(names),  # (and the extension they all have: ".bvh")
            "folders": [_display(os.path.dirname(p)) for p in lib.paths],
            "duration": t["duration"],
            "rate": np.where(t["frame_time"] > 0, 1.0 / np.where(t["frame_time"] > 0, t["frame_time"], 1), 0),
            "status": ["failed: " + _display(_reason(e, p)) if e else "indexed" for p, e in zip(lib.paths, t["error"])],
            "sort": self._sort,
        }
        prepared["order"] = self._sorted_rows(*prepared["sort"], prepared)
        return prepared

    def set_library(self, lib, prepared: dict | None = None) -> None:
        """Show ``lib``; ``prepared`` is :meth:`prepare`'s result for it, if it was made beforehand."""
        if lib is not None and (prepared is None or prepared["lib"] is not lib):
            kept = self._prepared
            prepared = kept if kept is not None and kept["lib"] is lib else self.prepare(lib)
        self._prepared = None
        self.beginResetModel()
        self._lib = lib
        self._haystack = None
        if lib is not None:
            self._names, self._folders = prepared["names"], prepared["folders"]
            self._head, self._tail = prepared["ends"]
            self._duration, self._rate, self._status = prepared["duration"], prepared["rate"], prepared["status"]
            self._order = prepared["order"] if prepared["sort"] == self._sort else self._sorted_rows(*self._sort)
        else:
            self._order = np.zeros(0, dtype=np.int64)
            self._head = self._tail = 0
        self._shown = self._filtered(self._order)
        self.endResetModel()

    def expect(self, prepared: dict) -> None:
        """Keep ``prepared`` for the next :meth:`set_library` of its library."""
        self._prepared = prepared

    # -- sorting and filtering, whole columns at once ------------------------------------
    def _sort_keys(self, column: int, d: dict):
        lib = d["lib"]
        t = lib.table
        if column == 0:
            return d["names"]
        if column == 1:
            return d["folders"]
        if column == 6:
            return [str(x) for x in t["label"]]
        if column == 7:
            return d["status"]
        values = {2: d["duration"], 3: t["frames"], 4: d["rate"], 5: t["joints"]}[column]
        return np.where(lib.valid, np.asarray(values, dtype=np.float64), -1.0)

    def _sorted_rows(self, column: int, order, d: dict | None = None) -> np.ndarray:
        d = d or {"lib": self._lib, "names": self._names, "folders": self._folders, "status": self._status,
                  "duration": self._duration, "rate": self._rate}
        n = len(d["lib"])
        keys = self._sort_keys(column, d)
        descending = order == Qt.DescendingOrder
        if isinstance(keys, np.ndarray):
            rows = np.argsort(-keys if descending else keys, kind="stable")
        else:  # Python's sort is stable; ties keep the library (path) order
            rows = np.array(sorted(range(n), key=keys.__getitem__, reverse=descending), dtype=np.int64)
        return rows.astype(np.int64)

    def _filtered(self, rows: np.ndarray) -> np.ndarray:
        if self._lib is None or not (self._needle or self._failed_only):
            return rows
        keep = np.ones(len(self._lib), dtype=bool)
        if self._failed_only:
            keep &= ~self._lib.valid
        if self._needle:
            if self._haystack is None:
                labels = self._lib.table["label"]
                self._haystack = [f"{a} {b} {c}".lower() for a, b, c in zip(self._names, self._folders, labels)]
            words = self._needle.split()
            keep &= np.fromiter((all(w in h for w in words) for h in self._haystack), bool, len(self._haystack))
        return rows[keep[rows]]

    def sort(self, column, order=Qt.AscendingOrder):
        self._sort = (int(column), order)
        if self._lib is None:
            return
        # Rows only (VerticalSortHint): the header keeps its sections (it would hide the
        # hidden Similar column again, which repaints the list once more).
        self.layoutAboutToBeChanged[_LAYOUT_ARGS].emit([], _ROWS_ONLY)
        old = self.persistentIndexList()
        old_rows = [int(self._shown[i.row()]) for i in old]
        self._order = self._sorted_rows(*self._sort)
        self._shown = self._filtered(self._order)
        where = np.empty(len(self._lib), dtype=np.int64)
        where[self._shown] = np.arange(len(self._shown))
        self.changePersistentIndexList(old, [self.index(int(where[r]), i.column()) for r, i in zip(old_rows, old)])
        self.layoutChanged[_LAYOUT_ARGS].emit([], _ROWS_ONLY)

    def set_filter(self, text: str | None = None, failed_only: bool | None = None) -> None:
        if text is not None:
            self._needle = text.strip().lower()
        if failed_only is not None:
            self._failed_only = bool(failed_only)
        self.beginResetModel()
        self._shown = self._filtered(self._order)
        self.endResetModel()

    def library_row(self, row: int) -> int:
        return int(self._shown[row])

    def path_text(self, row: int) -> str:
        """The library-relative path of view row ``row``'s clip, as Qt can show it."""
        return _display(self._lib.paths[self.library_row(row)])

    def failure(self, row: int) -> str:
        """Why the clip of view row ``row`` could not be indexed, whole ("" for an indexed one)."""
        r = self.library_row(row)
        return self._status[r][len("failed: "):] if self._lib.table["error"][r] else ""

    def shown_count(self) -> int:
        """Rows the filter leaves (all of the library's without one)."""
        return len(self._shown)

    def filtered(self) -> bool:
        """Whether a filter (a text, “Failed only”) is on."""
        return bool(self._needle or self._failed_only)

    def shared_start(self) -> str:
        """What every file name of the library starts with and the Name column leaves out."""
        return self._names[0][:self._head] if self._head else ""

    def view_row(self, library_row: int) -> int | None:
        """Where a library row is shown, or None if the filter hides it."""
        hits = np.flatnonzero(self._shown == library_row)
        return int(hits[0]) if hits.size else None

    # -- the Qt model ------------------------------------------------------------------
    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() or self._lib is None else len(self._shown)

    def columnCount(self, parent=QModelIndex()):
        return len(self.COLUMNS)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if orientation == Qt.Horizontal and role == Qt.DisplayRole:
            return self.COLUMNS[section]
        return None

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid() or self._lib is None or index.row() >= len(self._shown):
            return None
        r, c = int(self._shown[index.row()]), index.column()
        t = self._lib.table
        err = t["error"][r]
        if role == PATH_ROLE:
            return self._lib.paths[r]
        if role == ROW_ROLE:
            return r
        if role in (Qt.DisplayRole, SORT_ROLE):
            if c == 0:
                return trimmed(self._names[r], self._head, self._tail) if role == Qt.DisplayRole else self._names[r]
            if c == 1:
                return self._folders[r]
            if c == 7:
                return self._status[r]
            if err:
                if c in (2, 3, 4, 5):
                    return "—" if role == Qt.DisplayRole else -1.0
                return t["label"][r]
            if c == 2:
                v = float(self._duration[r])
                return f"{v:.2f} s" if role == Qt.DisplayRole else v
            if c == 3:
                return int(t["frames"][r])
            if c == 4:
                v = float(self._rate[r])
                return f"{v:.0f} fps" if role == Qt.DisplayRole else v
            if c == 5:
                return int(t["joints"][r])
            if c == 6:
                return t["label"][r]
        if role == Qt.ToolTipRole:  # the whole name, and the whole of why it failed
            path = _display(self._lib.paths[r])
            return f"{path}\n{self._status[r]}" if err else path
        if role == Qt.ForegroundRole and err:
            return QBrush(QColor("#c0392b"))
        if role == Qt.TextAlignmentRole and c in (2, 3, 4, 5):
            return int(Qt.AlignRight | Qt.AlignVCenter)
        return None

    def is_valid(self, row: int) -> bool:
        return self._lib is not None and not self._lib.table["error"][self.library_row(row)]


class LibraryFilterModel(QIdentityProxyModel):
    """The library view's model: sorting and the name/failed filters are forwarded to the
    LibraryTableModel, which does them a column at a time."""

    def set_text(self, text: str) -> None:
        self.sourceModel().set_filter(text=text)

    def set_failed_only(self, on: bool) -> None:
        self.sourceModel().set_filter(failed_only=on)


_SWATCHES: dict[str, object] = {}


def _swatch(colour: str):
    """A small square of a skeleton's colour, to tie a result row to its skeleton in the player."""
    from PySide6.QtGui import QPixmap

    pm = _SWATCHES.get(colour)
    if pm is None:
        pm = QPixmap(10, 10)
        pm.fill(QColor(colour))
        _SWATCHES[colour] = pm
    return pm


class ResultsTreeModel(QAbstractItemModel):
    """The ranked results: rank, clip, Sim (drawn as a bar), Local and Global (Sim at t = 1 and
    at t = 0: LSim and CSim for the paper's method), label, group.

    One top-level row per group of near-duplicates (:class:`mocapsearch.core.grouping.ResultGroup`):
    its leader, with the other members as child rows. With grouping off every group is one
    result, so the tree is the flat ranked list. ``rows`` is always every result in rank order.
    """

    COLUMNS = ("#", "Clip", "Sim", "Local", "Global", "Label", "Similar")
    LABEL_COLUMN = 5
    GROUP_COLUMN = 6
    TIPS = ("rank", "library clip", "", "", "", "label",
            "near-duplicates folded under this result (their Sim to it at the current t and L "
            "reaches the threshold); for a folded result, its Sim to the one it is folded under")
    #: The Sim, Local and Global columns' tooltips by method: both methods' Local is Sim at
    #: t = 1 and Global Sim at t = 0, but what those measure differs.
    METHOD_TIPS = {
        "paper": ("Sim = t·LSim + (1−t)·CSim (the paper's method)",
                  "LSim(L), the local similarity: where the head, hands and feet spend their time "
                  "around their limbs, levels 0..L (Sim at t = 1)",
                  "CSim, the global similarity: how alike the pelvis spreads through the world "
                  "(Sim at t = 0)"),
        "enhanced": ("Sim(t, L) = 1 / (1 + d(t, L) / τ_L), d a distance learned across styles "
                     "(the enhanced method)",
                     "Sim at t = 1: the head, hands and feet alone (how they move, and where they "
                     "go at level L)",
                     "Sim at t = 0: the whole body's path alone (pelvis velocity, turning, height)"),
    }

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows = []
        self.groups = []
        self.played: dict[str, str] = {}  # path -> colour of its skeleton in the player
        self.method = "enhanced"
        self._where: dict[str, QModelIndex] | None = None  # path -> index (column 0), made on demand
        # Each shown cell asks for about ten roles on every paint: their text is made once per
        # ranking, the first time a row is painted (only the rows in view ever are).
        self._text: dict[tuple[int, int], tuple] = {}
        self._names: dict[tuple, str] = {}  # (path, mirrored, start, end) -> the Clip column's text
        self._short: list[str] | None = None  # the library's clip names (Library.short_names), by row
        self._head = self._tail = 0  # characters every one of them starts and ends with (".bvh"), left out

    def set_clip_names(self, names: list[str] | None) -> None:
        """The names the Clip column shows, by library row: a file name, with its folders where
        other clips share it (None: file names). Set with the library, before its rankings.
        The Clip column leaves out the words they all start with (:meth:`shown_name`)."""
        self._short = names
        self._head, self._tail = list_ends(names) if names else (0, 0)
        self._names.clear()
        self._text.clear()

    def clip_name(self, r) -> str:
        """Result ``r``'s clip as the list names it."""
        names = self._short
        return names[r.row] if names is not None and 0 <= r.row < len(names) else os.path.basename(r.path)

    def shown_name(self, r) -> str:
        """Result ``r``'s clip as the Clip column shows it: :meth:`clip_name` without the words
        every clip of the library starts with ("dataset-2_") and the extension they all end
        with (".bvh"), which tell none apart."""
        names = self._short
        if names is not None and 0 <= r.row < len(names):
            return trimmed(names[r.row], self._head, self._tail)
        return os.path.basename(r.path)

    def set_method(self, method: str) -> None:
        """Which method's numbers the columns show (their tooltips say what they measure)."""
        if method != self.method:
            self.method = method
            self.headerDataChanged.emit(Qt.Horizontal, 2, 4)

    def set_played(self, colours: dict[str, str]) -> None:
        """Mark the rows shown in the player with their skeleton's colour (in the # column)."""
        self.played = dict(colours)
        if self.groups:
            self.dataChanged.emit(self.index(0, 0), self.index(len(self.groups) - 1, 0), [Qt.DecorationRole])
        for k, g in enumerate(self.groups):
            if g.members:
                parent = self.index(k, 0)
                self.dataChanged.emit(self.index(0, 0, parent), self.index(len(g.members) - 1, 0, parent),
                                      [Qt.DecorationRole])

    @staticmethod
    def _shape(groups) -> list[int]:
        return [len(g.members) for g in groups]

    def set_rows(self, rows, groups=None) -> bool:
        """Show ranked ``rows``, folded as ``groups`` (default: each result alone).

        A ranking of the same shape as the one shown (as many groups, each as many members:
        a re-rank of the flat top N) is a layout change: every persistent index (the view's
        selection, current row and open groups) follows its clip to its new place, or becomes
        invalid if the clip left the list. Any other ranking resets the model. Returns True
        for a layout change."""
        rows = list(rows)
        groups = list(groups) if groups is not None else [ResultGroup(r) for r in rows]
        if not self.groups or self._shape(groups) != self._shape(self.groups):
            self.beginResetModel()
            self._take(rows, groups)
            self.endResetModel()
            return False
        # Rows only (VerticalSortHint): the header keeps its sections (it would hide the
        # hidden Similar column again, which repaints the list once more).
        self.layoutAboutToBeChanged[_LAYOUT_ARGS].emit([], _ROWS_ONLY)
        old = self.persistentIndexList()
        paths = [self.row_at(i).path if i.isValid() else None for i in old]
        self._take(rows, groups)
        where = self._index_map()
        new = []
        for i, path in zip(old, paths):
            at = where.get(path)
            new.append(QModelIndex() if at is None else
                       at if i.column() == 0 else self.index(at.row(), i.column(), at.parent()))
        self.changePersistentIndexList(old, new)
        self.layoutChanged[_LAYOUT_ARGS].emit([], _ROWS_ONLY)
        return True

    def _take(self, rows, groups) -> None:
        self.rows, self.groups = rows, groups
        self._where = None
        self._text = {}
        if len(self._names) > 20_000:
            self._names = {}

    def _index_map(self) -> dict[str, QModelIndex]:
        if self._where is None:
            where = {}
            for k, g in enumerate(self.groups):
                top = self.createIndex(k, 0, 0)
                where[g.leader.path] = top
                for m, r in enumerate(g.members):
                    where[r.path] = self.createIndex(m, 0, k + 1)
            self._where = where
        return self._where

    # -- where things are ----------------------------------------------------------------
    def row_at(self, index):
        """The ResultRow an index shows (a group's row shows its leader)."""
        if not index.isValid():
            return None
        gid = index.internalId()
        if gid == 0:
            return self.groups[index.row()].leader
        return self.groups[gid - 1].members[index.row()]

    def group_at(self, index):
        """The ResultGroup of a top-level index, None for a folded result's index."""
        if not index.isValid() or index.internalId() != 0:
            return None
        return self.groups[index.row()]

    def index_of(self, path: str):
        """The index (column 0) where the result ``path`` is, or an invalid one."""
        return self._index_map().get(path, QModelIndex())

    # -- the Qt model ------------------------------------------------------------------
    def index(self, row, column, parent=QModelIndex()):
        # internalId: 0 for a group's row, 1 + the group's position for a folded result.
        if parent.isValid():
            if parent.internalId() != 0 or parent.column() != 0 or not 0 <= parent.row() < len(self.groups):
                return QModelIndex()
            if 0 <= row < len(self.groups[parent.row()].members) and 0 <= column < len(self.COLUMNS):
                return self.createIndex(row, column, parent.row() + 1)
            return QModelIndex()
        if 0 <= row < len(self.groups) and 0 <= column < len(self.COLUMNS):
            return self.createIndex(row, column, 0)
        return QModelIndex()

    def parent(self, index=QModelIndex()):
        if not index.isValid() or index.internalId() == 0:
            return QModelIndex()
        return self.createIndex(index.internalId() - 1, 0, 0)

    def rowCount(self, parent=QModelIndex()):
        if not parent.isValid():
            return len(self.groups)
        if parent.internalId() == 0 and parent.column() == 0:
            return len(self.groups[parent.row()].members)
        return 0

    def columnCount(self, parent=QModelIndex()):
        return len(self.COLUMNS)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if orientation == Qt.Horizontal and role == Qt.DisplayRole:
            return self.COLUMNS[section]
        if orientation == Qt.Horizontal and role == Qt.ToolTipRole:
            if 2 <= section <= 4:
                return self.METHOD_TIPS[self.method][section - 2]
            return self.TIPS[section]
        return None

    def _name(self, r) -> str:
        key = (r.path, r.mirrored, r.start, r.end)
        name = self._names.get(key)
        if name is None:
            # The mirror mark first and the matched range last: the name is elided in the middle.
            span = format_range(r.start, r.end)
            name = ("⇋ " if r.mirrored else "") + _display(self.shown_name(r)) + (f"  {span}" if span else "")
            self._names[key] = name
        return name

    def _texts(self, index) -> tuple:
        key = (index.internalId(), index.row())
        texts = self._text.get(key)
        if texts is None:
            r = self.row_at(index)
            gid = key[0]
            if gid == 0:
                g = self.groups[index.row()]
                similar = f"+ {len(g.members)} similar" if g.members else ""
            else:
                g = self.groups[gid - 1]
                similar = f"{g.member_sims[index.row()]:.3f} to #{g.leader.rank}"
            texts = (str(r.rank), self._name(r), f"{r.sim:.3f}", f"{r.lsim:.3f}", f"{r.csim:.3f}", r.label, similar)
            self._text[key] = texts
        return texts

    def data(self, index, role=Qt.DisplayRole):
        # Every painted cell asks for about ten roles: the two it shows come first, and the
        # roles this model never answers return before any lookup.
        if role == _DISPLAY:
            if not index.isValid():
                return None
            return self._texts(index)[index.column()]
        if role == _ALIGN:
            return _RIGHT if index.column() in _RIGHT_COLUMNS else None
        if role not in _ANSWERED or not index.isValid():
            return None
        c = index.column()
        if role == _DECORATION:
            if c != 0:
                return None
            path = self.row_at(index).path if self.played else None
            # A decoration stays visible on a selected row. Every row has one (a clear one when
            # its clip is not played): a row with a decoration is 2 px taller, and the list's
            # rows are all as tall as its first.
            return _swatch(self.played[path] if path in self.played else "transparent")
        if role == _FOREGROUND:
            return _GREY if c == self.GROUP_COLUMN and index.internalId() != 0 else None
        r = self.row_at(index)
        if role == SORT_ROLE:
            return r.sim if c == 2 else None
        if role == PATH_ROLE:
            return r.path
        if role == ROW_ROLE:
            return r.row
        # Qt.ToolTipRole
        group = self.group_at(index)
        tip = _display(r.path)
        if r.start is not None:
            tip += f"\nthe stretch {format_range(r.start, r.end)} of this take matched; playing it starts there"
        if r.mirrored:
            tip += "\n(matched by the query's mirror image)"
        if group is not None and group.members:
            tip += (f"\n+ {len(group.members)} near-duplicate(s) folded under it; selected while "
                    "collapsed, the whole group is exported and copied")
        elif group is None:
            g = self.groups[index.internalId() - 1]
            leader = _display(self.clip_name(g.leader))
            tip += f"\nSim {g.member_sims[index.row()]:.3f} to #{g.leader.rank} {leader}"
        return tip


_RIGHT = int(Qt.AlignRight | Qt.AlignVCenter)
_RIGHT_COLUMNS = frozenset((0, 2, 3, 4))  # the numbers: rank, Sim, Local, Global
_LAYOUT_ARGS = "QList<QPersistentModelIndex>,QAbstractItemModel::LayoutChangeHint"
_ROWS_ONLY = QAbstractItemModel.LayoutChangeHint.VerticalSortHint
_GREY = QBrush(QColor("#7f8c8d"))
_DISPLAY, _ALIGN, _DECORATION, _FOREGROUND = (int(r) for r in (Qt.DisplayRole, Qt.TextAlignmentRole, Qt.DecorationRole,
                                                             Qt.ForegroundRole))
_ANSWERED = frozenset(int(r) for r in (Qt.DecorationRole, Qt.ForegroundRole, Qt.ToolTipRole, SORT_ROLE, PATH_ROLE, ROW_ROLE))


class ResultsTreeView(QTreeView):
    """The results list's view: the Clip column takes the width the others leave, and rows of
    a :class:`ResultsTreeModel` are painted here, a row at a time.

    That column is sized here rather than by the header's Stretch mode: a stretched header
    repaints itself after every layout of the list, a second composition of the window per
    re-rank (and with an OpenGL widget in the window each one is a whole-window draw).
    Like a stretched section, the user cannot drag it.

    Painting: Qt's own row painting asks a delegate for each cell, the delegate asks the model
    for about ten roles and the style lays the text out anew: about 40 µs a cell, 10 ms for
    the list in view, most of a slider move's time. :meth:`drawRow` paints the same pixels
    (the row's selection, the branch arrows of folded results, the played clips' swatches,
    the Sim bar, elided texts) from the model's texts with laid-out texts kept between paints
    (QStaticText): about 2-2.5 ms. What is the same for every row (the shown columns, the
    focused row) is read once a paint (:class:`_RowPlan`). Anything it does not know
    (another model, right-to-left, alternating row colours, a style sheet, a style that does
    not highlight a selected row's branch room) is left to Qt's painting (:meth:`_qt_paints`)."""

    STRETCH_COLUMN = 1
    #: The Clip column's least width: in a narrow panel the list scrolls sideways rather than
    #: cut every name to "d…h".
    clip_min_width = 120
    #: Laid-out texts kept for the next paints (a re-rank shows mostly the same numbers).
    TEXT_CACHE = 20_000

    def __init__(self, parent=None):
        super().__init__(parent)
        hh = self.header()
        hh.setStretchLastSection(False)
        hh.sectionResized.connect(self._other_column_resized)
        self._texts: dict[tuple, tuple] = {}  # (text, width, elide mode) -> (QStaticText, w, h)
        self._paint_key = None  # what the kept texts were laid out for (font, style, elide mode)
        self._margin = None
        self._own_style = False  # the style paints rows as drawRow does (see _qt_paints)
        self._plan = None  # this paint's _RowPlan, or None: Qt paints the rows
        #: False: Qt paints the rows (the delegates'), as it does for anything :meth:`drawRow`
        #: does not know. The tests compare the two.
        self.own_rows = True

    def setModel(self, model) -> None:
        super().setModel(model)
        self.header().setSectionResizeMode(self.STRETCH_COLUMN, QHeaderView.Fixed)
        self.fit_stretch_column()

    def _other_column_resized(self, column: int, old: int, new: int) -> None:
        if column != self.STRETCH_COLUMN:
            self.fit_stretch_column()

    def fit_stretch_column(self) -> None:
        hh = self.header()
        c = self.STRETCH_COLUMN
        if hh.count() <= c:
            return
        others = sum(hh.sectionSize(k) for k in range(hh.count()) if k != c and not hh.isSectionHidden(k))
        width = max(hh.minimumSectionSize(), self.clip_min_width, self.viewport().width() - others)
        if hh.sectionSize(c) != width:
            hh.resizeSection(c, width)

    def event(self, event) -> bool:
        # The window's Left/Right step the player's frame; on a folded group (or in an open
        # one) they open and close it, as in any tree.
        if event.type() == QEvent.ShortcutOverride and event.key() in (Qt.Key_Left, Qt.Key_Right) \
                and not event.modifiers() & ~Qt.KeypadModifier:
            idx = self.currentIndex()
            if idx.isValid():
                first = idx.siblingAtColumn(0)
                model = self.model()
                if (event.key() == Qt.Key_Right and model.hasChildren(first) and not self.isExpanded(first)) or \
                        (event.key() == Qt.Key_Left and (self.isExpanded(first) or first.parent().isValid())):
                    event.accept()
                    return True
        return super().event(event)

    def viewportEvent(self, event) -> bool:
        t = event.type()
        if t == QEvent.Resize:  # the view resized, or its scroll bar came or went
            self.fit_stretch_column()
        elif t == QEvent.Paint:
            style = self.style()
            key = (self.font().key(), id(style), self.textElideMode())
            if key != self._paint_key or len(self._texts) > self.TEXT_CACHE:
                self._texts.clear()
                self._paint_key = key
                # The style's margin of an item's text (QCommonStyle: the focus frame's + 1).
                self._margin = style.pixelMetric(QStyle.PM_FocusFrameHMargin, None, self) + 1
                # drawRow paints a selected row's branch room and its focus frame from x = 0,
                # as styles do that show the decoration selected (Fusion, and most).
                self._own_style = bool(style.styleHint(QStyle.SH_ItemView_ShowDecorationSelected, None, self))
            self._plan = None if self._qt_paints() else self._row_plan()
        return super().viewportEvent(event)

    def selectAll(self) -> None:
        """Every shown row, as one range per level: Qt's own walks the rows index by index
        through the model (1.0 s for 24,639 results). As Qt's, a collapsed group's members are
        not selected (export and copy take a selected collapsed group whole)."""
        model, sm = self.model(), self.selectionModel()
        if not isinstance(model, ResultsTreeModel) or sm is None or self.selectionMode() in (
                QAbstractItemView.SingleSelection, QAbstractItemView.NoSelection):
            return super().selectAll()
        n = model.rowCount()
        if not n:
            return
        last = model.columnCount() - 1
        sel = QItemSelection(model.index(0, 0), model.index(n - 1, last))
        for k, g in enumerate(model.groups):
            if g.members:
                parent = model.index(k, 0)
                if self.isExpanded(parent):
                    sel.select(model.index(0, 0, parent), model.index(len(g.members) - 1, last, parent))
        sm.select(sel, QItemSelectionModel.ClearAndSelect)

    def selected_positions(self) -> list[tuple[int, int]]:
        """The selected rows as (group, member) places, member -1 for a group's own row, in
        the list's order: ``selectionModel().selectedRows()`` without a model index per row
        (0.6 s for 24,639 selected results)."""
        sm = self.selectionModel()
        if sm is None:
            return []
        last = self.model().columnCount() - 1 if self.model() is not None else 0
        seen = set()
        for rng in sm.selection():
            if rng.left() > 0 or rng.right() < last:  # part of a row: selectedRows' own rule decides
                return sorted((i.row(), -1) if not i.parent().isValid() else (i.parent().row(), i.row())
                              for i in sm.selectedRows())
            parent = rng.parent()
            g = parent.row() if parent.isValid() else -1
            for r in range(rng.top(), rng.bottom() + 1):
                seen.add((r, -1) if g < 0 else (g, r))
        return sorted(seen)

    def layout_now(self) -> None:
        """Do the layout a model change left pending. Done by the next paint instead, the
        layout asks for one more paint: two compositions of the window per re-rank."""
        self.executeDelayedItemsLayout()

    # -- painting ---------------------------------------------------------------------
    def _qt_paints(self) -> bool:
        """Rows Qt paints itself (see the class): anything but this model in the usual setup."""
        if not self.own_rows or not self._own_style or not isinstance(self.model(), ResultsTreeModel):
            return True
        if self.isRightToLeft() or self.alternatingRowColors():
            return True
        # A style sheet may style the items (QStyleSheetStyle paints them by its rules).
        app = QCoreApplication.instance()
        return bool(self.styleSheet() or (app is not None and app.styleSheet()))

    def _row_plan(self) -> "_RowPlan":
        hh = self.header()
        focused = self.hasFocus() or self.viewport().hasFocus()
        # A column's delegate may cut its texts otherwise (ElideRightDelegate): both paintings follow it.
        return _RowPlan([(c, hh.sectionViewportPosition(c), hh.sectionSize(c),
                          getattr(self.itemDelegateForColumn(c), "elide", None))
                         for c in range(hh.count()) if not hh.isSectionHidden(c)],
                        self.treePosition(), self.indentation(), self.rootIsDecorated(),
                        self.currentIndex().siblingAtColumn(0) if focused else None, -hh.offset(), hh.length())

    def _static(self, text: str, width: int, fm, font, mode=None):
        key = (text, width, mode)
        hit = self._texts.get(key)
        if hit is None:
            # (elidedText returns the text when it fits, by its exact width, as Qt decides)
            shown = fm.elidedText(_one_line(text), self.textElideMode() if mode is None else mode, width)
            st = QStaticText(shown)
            st.setTextFormat(Qt.PlainText)
            st.setTextOption(_LEFT_TO_RIGHT)
            st.prepare(font=font)
            size = st.size()
            hit = self._texts[key] = (st, size.width(), size.height())
        return hit

    def drawRow(self, painter, option, index) -> None:
        plan = self._plan  # (made when the paint began: the same for every row)
        if plan is None:
            return super().drawRow(painter, option, index)
        model = self.model()
        r = option.rect
        top, h = r.top(), r.height()
        pal = option.palette
        state = _flag(option.state)
        cg = (QPalette.Disabled if not state & _STATE_ENABLED else
              QPalette.Active if state & _STATE_ACTIVE else QPalette.Inactive)
        sm = self.selectionModel()
        selected = sm is not None and sm.isRowSelected(index.row(), index.parent())
        if selected:
            painter.fillRect(r, pal.brush(cg, QPalette.Highlight))
            pen = pal.color(cg, QPalette.HighlightedText)
        else:
            pen = pal.color(cg, QPalette.Text)
        texts = model._texts(index)
        result = model.row_at(index)
        member = index.internalId() != 0
        fm, font, margin = option.fontMetrics, option.font, self._margin
        painter.save()
        painter.setClipRect(r)  # as Qt clips each cell: a taller fallback font stays in its row
        painter.setPen(pen)
        for c, x, width, elide in plan.columns:
            if c == plan.tree:  # the branch arrows' room: one indentation per depth (+1 with arrows)
                indent = plan.indentation * (int(member) + int(plan.decorated))
                if indent:
                    if indent > width:  # a narrow Clip column: Qt clips the arrows to it
                        painter.save()
                        painter.setClipRect(QRect(x, top, width, h), Qt.IntersectClip)
                        self.drawBranches(painter, QRect(x, top, indent, h), index)
                        painter.restore()
                    else:
                        self.drawBranches(painter, QRect(x, top, indent, h), index)
                    painter.setPen(pen)
                x, width = x + indent, width - indent
            x0, avail = x + margin, width - 2 * margin
            if c == 2:
                _sim_bar(painter, x, top, width, h, result.sim)
                x0, avail = x + 2, width - 7  # (SimBarDelegate's number: 2 px in, 5 from the right)
            elif c == 0 and model.played:
                colour = model.played.get(result.path)
                if colour is not None:
                    pm = _swatch(colour)
                    painter.drawPixmap(x + margin, top + (h - pm.height()) // 2, pm)
                    x0 = x + pm.width() + 3 * margin
                    avail = width - pm.width() - 4 * margin
            text = texts[c]
            if not text or avail <= 0:
                continue
            st, tw, th = self._static(text, avail, fm, font, elide)
            tx = x0 + avail - tw if c in _RIGHT_COLUMNS else x0
            ty = top + (h - th) / 2
            if c == ResultsTreeModel.GROUP_COLUMN and member and not selected:
                painter.setPen(_GREY.color())
                painter.drawStaticText(QPointF(tx, ty), st)
                painter.setPen(pen)
            else:
                painter.drawStaticText(QPointF(tx, ty), st)
        painter.restore()
        if plan.current is not None and index == plan.current:
            # The current row's focus frame, as QTreeView draws it for allColumnsShowFocus.
            o = QStyleOptionFocusRect()
            o.initFrom(self)
            o.state = option.state | QStyle.State_KeyboardFocusChange
            o.backgroundColor = pal.color(QPalette.Normal, QPalette.Highlight if selected else QPalette.Window)
            o.rect = QRect(plan.frame_x, top, plan.frame_width, h)
            self.style().drawPrimitive(QStyle.PE_FrameFocusRect, o, painter, self)


class _RowPlan(NamedTuple):
    """What :meth:`ResultsTreeView.drawRow` needs of the view, the same for every row of a paint."""

    columns: list      # (column, x in the viewport, width, elide mode or None) of the shown columns
    tree: int          # the column with the branch arrows (treePosition)
    indentation: int
    decorated: bool    # rootIsDecorated: top-level rows have arrow room too
    current: object    # the current row's index (column 0) when the list has focus, else None
    frame_x: int       # the focus frame's left and width: the header's whole length
    frame_width: int


def _one_line(text: str) -> str:
    """A name with line breaks in it (a file may be named so) on one line, each break shown."""
    if "\n" in text or "\r" in text or "\u2028" in text or "\u2029" in text:
        for brk in ("\r\n", "\n", "\r", "\u2028", "\u2029"):
            text = text.replace(brk, "\u21b5")
    return text


_LEFT_TO_RIGHT = QTextOption()  # as Qt lays an item's text out: not by its first letter's script
_LEFT_TO_RIGHT.setTextDirection(Qt.LeftToRight)
_LEFT_TO_RIGHT.setWrapMode(QTextOption.NoWrap)


def _flag(state) -> int:
    return state.value if hasattr(state, "value") else int(state)


_STATE_ACTIVE = _flag(QStyle.State_Active)
_STATE_ENABLED = _flag(QStyle.State_Enabled)
_BAR = QColor(52, 152, 219, 150)


def _sim_bar(painter, x, top, width, h, value) -> None:
    """The Sim bar of a cell (x, top, width, h), behind its number: both paintings draw it so."""
    painter.fillRect(QRectF(x + 2, top + 3, (width - 4) * max(0.0, min(1.0, float(value))), h - 6), _BAR)


class ElideRightDelegate(QStyledItemDelegate):
    """A column whose texts are cut at their end: labels that share their ends ("wave-right-hand",
    "wave-left-hand") differ near their start."""

    elide = Qt.ElideRight  # (what the list's own painting reads, see ResultsTreeView._row_plan)

    def initStyleOption(self, option, index):
        super().initStyleOption(option, index)
        option.textElideMode = self.elide


class SimBarDelegate(QStyledItemDelegate):
    """Draws a Sim value as a bar behind its number."""

    def paint(self, painter, option, index):
        value = index.data(SORT_ROLE)
        if value is None:
            return super().paint(painter, option, index)
        painter.save()
        if option.state & QStyle.State_Selected:
            painter.fillRect(option.rect, option.palette.highlight())
        r = option.rect
        _sim_bar(painter, r.x(), r.y(), r.width(), r.height(), value)
        rect = QRectF(r.adjusted(2, 3, -2, -3))
        role = QPalette.HighlightedText if option.state & QStyle.State_Selected else QPalette.Text
        painter.setPen(option.palette.color(role))
        painter.drawText(rect.adjusted(0, 0, -3, 0), int(Qt.AlignRight | Qt.AlignVCenter), f"{value:.3f}")
        painter.restore()
