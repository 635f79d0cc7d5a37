"""The results list paints its rows itself (ResultsTreeView.drawRow, 4x cheaper than Qt's
delegates): what the user sees must be what Qt's own painting shows."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor, QPalette

from mocapsearch.app.qt_models import ResultsTreeModel

from .test_player import grabbed
from .test_window import WAIT, open_library, run_query


def _pixels(view) -> np.ndarray:
    """The list's viewport as painted now, (H, W, 3) RGB."""
    view.viewport().repaint()
    return grabbed(view.viewport())[..., :3]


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
    k = qt.shape[1] / view.viewport().width()  # device pixels a logical one (a HiDPI screen: 2)
    x_sim = hh.sectionViewportPosition(2)
    sim = slice(int(x_sim * k), int((x_sim + hh.sectionSize(2)) * k))
    swatch = slice(0, int(16 * k))  # the # column's margin, 10 px square, margin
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
    k = own.shape[1] / view.viewport().width()
    assert (own[int(row.center().y() * k), int((row.left() + 1) * k)] == hl).all()  # selected rows are highlighted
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


def test_names_are_shortened_and_laid_out_as_qt_does(qtbot, make_window, demo_lib):
    """Names that barely fit or not (Qt decides by their exact width), names in a
    right-to-left script or with other scripts' fallback fonts, at many column widths."""
    import shutil

    src = demo_lib / "wave-right-hand_slow-small.bvh"
    for name in ("שלום_wave-right-hand.bvh", "波_走る_テスト_wave.bvh", "tab\there_wave.bvh", "x" * 120 + ".bvh"):
        shutil.copy(src, demo_lib / name)
    w = make_window()
    w.resize(1500, 950)
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, src)
    view = w.results_view
    view.clip_min_width = 0  # (the window keeps 120 px; the painting is compared below that too)
    hh = view.header()
    widths = set()
    for label_width in range(90, 330, 7):  # the Clip column takes what the Label column leaves
        hh.resizeSection(5, label_width)
        qtbot.wait(1)
        if hh.sectionSize(1) < 50:
            # (a name cut to its "…" alone: Qt places that "…" by the height of the whole
            # name's fonts, one pixel higher for the CJK name; the view by the "…"'s own)
            break
        widths.add(hh.sectionSize(1))
        _compare(view, *_both(view))
    assert len(widths) >= 10 and min(widths) < 120  # many widths, down to names cut short


def test_styles_and_style_sheets_it_does_not_know_are_left_to_qt(qtbot, make_window, demo_lib):
    from PySide6.QtWidgets import QStyleFactory

    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    view = w.results_view

    def own_painting_runs():
        view._texts.clear()
        view.viewport().repaint()
        return bool(view._texts)

    assert own_painting_runs()
    view.setStyleSheet("QTreeView::item:selected { background: #c0392b; }")
    assert not own_painting_runs()
    view.setStyleSheet("")
    assert own_painting_runs()
    windows = QStyleFactory.create("Windows")  # a selected row's branch room is not highlighted
    if windows is not None:
        view.setStyle(windows)
        assert not own_painting_runs()
