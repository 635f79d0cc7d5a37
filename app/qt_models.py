"""Qt item models over the core's library table and ranking, and the Sim bar delegate."""

from __future__ import annotations

import os

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, QRectF, QSortFilterProxyModel, Qt
from PySide6.QtGui import QBrush, QColor, QPalette
from PySide6.QtWidgets import QStyle, QStyledItemDelegate

__all__ = ["LibraryTableModel", "LibraryFilterModel", "ResultsTableModel", "SimBarDelegate", "SORT_ROLE"]

SORT_ROLE = Qt.UserRole + 1
PATH_ROLE = Qt.UserRole + 2
ROW_ROLE = Qt.UserRole + 3


def _reason(error: str, path: str) -> str:
    """An index error without the file name it starts with (the row already names it);
    a line number stays (``line 12: ...``)."""
    if error.startswith(path + ":"):
        rest = error[len(path) + 1:].lstrip()
        line, sep, why = rest.partition(": ")
        return f"line {line}: {why}" if sep and line.isdigit() else rest
    return error


class LibraryTableModel(QAbstractTableModel):
    """Every clip of the open library: name, folder, duration, frames, rate, joints, label, status."""

    COLUMNS = ("Name", "Folder", "Duration", "Frames", "Rate", "Joints", "Label", "Status")

    def __init__(self, parent=None):
        super().__init__(parent)
        self._lib = None
        self._names: list[str] = []
        self._folders: list[str] = []

    def set_library(self, lib) -> None:
        self.beginResetModel()
        self._lib = lib
        if lib is not None:
            self._names = [os.path.basename(p) for p in lib.paths]
            self._folders = [os.path.dirname(p) for p in lib.paths]
            t = lib.table
            self._duration = t["duration"]
            self._rate = np.where(t["frame_time"] > 0, 1.0 / np.where(t["frame_time"] > 0, t["frame_time"], 1), 0)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() or self._lib is None else len(self._lib)

    def columnCount(self, parent=QModelIndex()):
        return len(self.COLUMNS)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if orientation == Qt.Horizontal and role == Qt.DisplayRole:
            return self.COLUMNS[section]
        return None

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid() or self._lib is None:
            return None
        r, c = index.row(), index.column()
        t = self._lib.table
        err = t["error"][r]
        if role == PATH_ROLE:
            return self._lib.paths[r]
        if role == ROW_ROLE:
            return r
        if role in (Qt.DisplayRole, SORT_ROLE):
            if c == 0:
                return self._names[r]
            if c == 1:
                return self._folders[r]
            if err:
                if c in (2, 3, 4, 5):
                    return "—" if role == Qt.DisplayRole else -1.0
                return t["label"][r] if c == 6 else "failed: " + _reason(err, self._lib.paths[r])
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
            if c == 7:
                return "indexed"
        if role == Qt.ToolTipRole:
            return f"{self._lib.paths[r]}\n{err}" if err else self._lib.paths[r]
        if role == Qt.ForegroundRole and err:
            return QBrush(QColor("#c0392b"))
        if role == Qt.TextAlignmentRole and c in (2, 3, 4, 5):
            return int(Qt.AlignRight | Qt.AlignVCenter)
        return None

    def is_valid(self, row: int) -> bool:
        return self._lib is not None and not self._lib.table["error"][row]


class LibraryFilterModel(QSortFilterProxyModel):
    """Sorts by the numeric sort role; filters on name, folder and label (case-insensitive)."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSortRole(SORT_ROLE)
        self.setFilterCaseSensitivity(Qt.CaseInsensitive)
        self._needle = ""
        self._failed_only = False

    def _refilter(self, change) -> None:
        # Qt 6.10 deprecates invalidateFilter() for begin/endFilterChange(); 6.8 has only the former.
        if hasattr(self, "beginFilterChange"):
            self.beginFilterChange()
            change()
            self.endFilterChange()
        else:
            change()
            self.invalidateFilter()

    def set_text(self, text: str) -> None:
        self._refilter(lambda: setattr(self, "_needle", text.strip().lower()))

    def set_failed_only(self, on: bool) -> None:
        self._refilter(lambda: setattr(self, "_failed_only", bool(on)))

    def filterAcceptsRow(self, row, parent):
        m = self.sourceModel()
        if self._failed_only and m.is_valid(row):
            return False
        if not self._needle:
            return True
        hay = " ".join(str(m.index(row, c, parent).data()) for c in (0, 1, 6)).lower()
        return all(word in hay for word in self._needle.split())


class ResultsTableModel(QAbstractTableModel):
    """The ranked results: rank, clip, Sim (drawn as a bar), LSim, CSim, label."""

    COLUMNS = ("#", "Clip", "Sim", "LSim", "CSim", "Label")

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows = []

    def set_rows(self, rows) -> None:
        self.beginResetModel()
        self.rows = list(rows)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.rows)

    def columnCount(self, parent=QModelIndex()):
        return len(self.COLUMNS)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if orientation == Qt.Horizontal and role == Qt.DisplayRole:
            return self.COLUMNS[section]
        if orientation == Qt.Horizontal and role == Qt.ToolTipRole:
            return ("rank", "library clip", "Sim = t·LSim + (1−t)·CSim", "local similarity LSim(L)",
                    "global similarity CSim", "label")[section]
        return None

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        r = self.rows[index.row()]
        c = index.column()
        if role == Qt.DisplayRole:
            return (str(r.rank), os.path.basename(r.path) + ("  ⇋" if r.mirrored else ""),
                    f"{r.sim:.3f}", f"{r.lsim:.3f}", f"{r.csim:.3f}", r.label)[c]
        if role == SORT_ROLE and c == 2:
            return r.sim
        if role == PATH_ROLE:
            return r.path
        if role == ROW_ROLE:
            return r.row
        if role == Qt.ToolTipRole:
            tip = r.path
            if r.mirrored:
                tip += "\n(matched by the query's mirror image)"
            return tip
        if role == Qt.TextAlignmentRole and c in (0, 2, 3, 4):
            return int(Qt.AlignRight | Qt.AlignVCenter)
        return None


class SimBarDelegate(QStyledItemDelegate):
    """Draws a Sim value as a bar behind its number."""

    def paint(self, painter, option, index):
        value = index.data(SORT_ROLE)
        if value is None:
            return super().paint(painter, option, index)
        painter.save()
        if option.state & QStyle.State_Selected:
            painter.fillRect(option.rect, option.palette.highlight())
        rect = QRectF(option.rect.adjusted(2, 3, -2, -3))
        bar = QRectF(rect.left(), rect.top(), rect.width() * max(0.0, min(1.0, float(value))), rect.height())
        painter.fillRect(bar, QColor(52, 152, 219, 150))
        role = QPalette.HighlightedText if option.state & QStyle.State_Selected else QPalette.Text
        painter.setPen(option.palette.color(role))
        painter.drawText(rect.adjusted(0, 0, -3, 0), int(Qt.AlignRight | Qt.AlignVCenter), f"{value:.3f}")
        painter.restore()
