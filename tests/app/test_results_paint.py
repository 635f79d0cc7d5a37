"""The results list paints its rows itself (ResultsTreeView.drawRow, 4x cheaper than Qt's
delegates): what the user sees must be what Qt's own painting shows."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor, QImage, QPalette

from mocapsearch.app.qt_models import ResultsTreeModel

from .test_window import WAIT, open_library, run_query


def _pixels(view) -> np.ndarray:
    vp = view.viewport()
    vp.repaint()
    im = vp.grab().toImage().convertToFormat(QImage.Format_RGB32)
    a = np.frombuffer(im.constBits(), np.uint8).reshape(im.height(), im.bytesPerLine())
    return a[:, : im.width() * 4].reshape(im.height(), im.width(), 4)[..., 2::-1].copy()  # BGRA bytes -> RGB


def _both(view):
    """(Qt's painting, the view's own) of the list as it is now."""
    view.own_rows = False
    qt = _pixels(view)
    view.own_rows = True
    view._texts.clear()
    own = _pixels(view)
    assert view._texts, "the view's own row painting did not run"
    return qt, own


def _compare(view, qt, own, light=True):
    """Every pixel outside the Sim column and the played swatches is the same; in those two,
    the same bar and swatch pixels, with the differences the docstrings name."""
    hh = view.header()
    x_sim = hh.sectionViewportPosition(2)
    sim = slice(x_sim, x_sim + hh.sectionSize(2))
    swatch = slice(0, 16)  # the # column's margin, 10 px square, margin
    other = np.ones(qt.shape[:2], bool)
    other[:, sim] = False
    other[:, swatch] = False
    differ = (qt != own).any(axis=2)
    assert not differ[other].any(), f"{int(differ[other].sum())} pixels differ outside the Sim column and swatches"
    if not light:
        return
    # The Sim bar: the same bar (its pale blue over the white rows) in both.
    bar = np.array([52, 152, 219])
    pale = lambda a: (np.abs(a[:, sim].astype(int) - (bar * 150 + 255 * 105) // 255) <= 2).all(axis=2).sum()  # noqa: E731
    assert pale(qt) > 100 and abs(int(pale(qt)) - int(pale(own))) <= 0.02 * pale(qt)


def test_the_results_list_paints_its_rows_as_qt_does(qtbot, make_window, demo_lib):
    w = make_window()
    w.resize(1500, 950)
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    view, model = w.results_view, w.results_model
    qtbot.wait(50)
    _compare(view, *_both(view))
    # Selected and played rows (swatches), the list focused: the current row's focus frame.
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([1, 2])
    w.activateWindow()
    view.setFocus(Qt.TabFocusReason)
    qtbot.waitUntil(view.hasFocus)
    qt, own = _both(view)
    _compare(view, qt, own)
    row = view.visualRect(model.index(2, 3))
    highlight = view.palette().highlight().color()
    hl = np.array([highlight.red(), highlight.green(), highlight.blue()])
    assert (own[row.center().y(), row.left() + 1] == hl).all()  # selected rows are highlighted
    # Folded near-duplicates: branch arrows in the Clip column, a group opened, a folded
    # member selected (its grey "to #k" text turns white with the selection).
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.group_check.setChecked(True)
    k = next(k for k, g in enumerate(model.groups) if g.members)
    view.expand(model.index(k, 0))
    view.selectionModel().select(model.index(0, 0, model.index(k, 0)),
                                 view.selectionModel().SelectionFlag.Select | view.selectionModel().SelectionFlag.Rows)
    qtbot.wait(50)
    assert not view.isColumnHidden(ResultsTreeModel.GROUP_COLUMN)
    _compare(view, *_both(view))
    # A dark palette, and the list disabled: the colours are the palette's, as Qt's.
    dark = QPalette(view.palette())
    for role, colour in ((QPalette.Base, "#202124"), (QPalette.Text, "#e8eaed"), (QPalette.Highlight, "#8ab4f8"),
                         (QPalette.HighlightedText, "#202124")):
        dark.setColor(role, QColor(colour))
    dark.setColor(QPalette.Disabled, QPalette.Text, QColor("#80868b"))
    view.setPalette(dark)
    qtbot.wait(20)
    _compare(view, *_both(view), light=False)
    view.setEnabled(False)
    qtbot.wait(20)
    _compare(view, *_both(view), light=False)
