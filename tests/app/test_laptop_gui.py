"""The window at 1280×720, a laptop's: what tells clips apart stays readable."""

from __future__ import annotations

import os

import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QStyle

from mocapsearch.app.qt_models import ROW_ROLE

from .test_window import WAIT, open_library, run_query

LAPTOP = (1280, 720)


def text_room(view, column: int) -> int:
    """The width a cell of ``column`` has for its text (the style's margin off each side)."""
    margin = view.style().pixelMetric(QStyle.PM_FocusFrameHMargin, None, view) + 1
    return view.columnWidth(column) - 2 * margin


@pytest.mark.realdata
def test_clip_names_leave_out_the_start_they_all_share(qtbot, make_window, small_library, tmp_path):
    """Cut in their middle, every Bandai-Namco name read "dataset-…_001.bvh"."""
    w = make_window(size=LAPTOP)
    lib = open_library(qtbot, w, small_library)
    qtbot.wait(50)  # (the first-start panel sizes)
    view, proxy = w.library_view, w.library_proxy
    rows = [proxy.index(k, 0).data(ROW_ROLE) for k in range(proxy.rowCount())]
    real = [os.path.basename(lib.paths[r]) for r in rows]
    shown = [proxy.index(k, 0).data(Qt.DisplayRole) for k in range(proxy.rowCount())]
    assert all(n.startswith("dataset-2_") for n in real)
    # (and the ".bvh" they all end with: at 1280x720 the style then fits, "walk_exh…_019.bvh" did not)
    assert shown == [n[len("dataset-2_"):-len(".bvh")] for n in real]
    assert "names shown without their “dataset-2_”" in w.library_label.text()
    # The whole name in the tooltip; what a user reads in the column tells every clip apart.
    assert [proxy.index(k, 0).data(Qt.ToolTipRole) for k in range(len(rows))] == [lib.paths[r] for r in rows]
    fm = view.fontMetrics()
    read = [fm.elidedText(t, view.textElideMode(), text_room(view, 0)) for t in shown]
    assert len(set(read)) == len(read)
    # Sorting and filtering go by the real names.
    view.sortByColumn(0, Qt.DescendingOrder)
    assert [proxy.index(k, 0).data(Qt.ToolTipRole) for k in range(len(rows))] == sorted(lib.paths, reverse=True)
    w.library_filter.setText("dataset-2_walk")
    assert proxy.rowCount() == sum("_walk_" in p for p in lib.paths) > 0
    w.library_filter.clear()
    # The results list leaves the start out too, the player and the export keep the names.
    query = next(p for p in lib.paths if "_walk_" in p)
    run_query(qtbot, w, small_library / query)
    model = w.results_model
    texts = [model.index(k, 1).data(Qt.DisplayRole) for k in range(model.rowCount())]
    assert texts == [os.path.basename(r.path)[len("dataset-2_"):-len(".bvh")] for r in model.rows]
    fm = w.results_view.fontMetrics()
    read = [fm.elidedText(t, w.results_view.textElideMode(), text_room(w.results_view, 1)) for t in texts]
    assert len(set(read)) == len(read)
    assert model.index(0, 1).data(Qt.ToolTipRole).startswith(model.rows[0].path)
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0])
    assert w.player.canvas.clips[1].name == os.path.basename(model.rows[0].path)
    assert os.path.basename(model.rows[0].path) in w.explain_panel.title.text()
    written = w.export_selected(str(tmp_path / "out"))
    assert os.path.basename(written[0]) == os.path.basename(model.rows[0].path)


@pytest.mark.realdata
def test_five_skeletons_names_read_whole_and_apart(qtbot, make_window, small_library):
    """Cut at 16 characters, four results' names stood on each other over the skeletons."""
    from PySide6.QtGui import QFontMetrics

    from .test_player import colour_mask, grabbed

    w = make_window(size=LAPTOP)
    lib = open_library(qtbot, w, small_library)
    run_query(qtbot, w, small_library / next(p for p in lib.paths if "_walk_" in p))
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1, 2, 3])
    qtbot.wait(100)
    labels = w.player.canvas.labels
    places = labels.places()
    names = [c.name for c in w.player.canvas.clips]
    assert len(places) == len(names) == 5
    texts = [t for t, _, _ in places]
    # What tells them apart, whole: the name but its "dataset-2_" and ".bvh".
    assert texts == [n.removeprefix("dataset-2_").removesuffix(".bvh") for n in names]
    assert any(len(t) > 20 for t in texts)  # (raise-up-both-hands_elderly_…: longer than the old cut)
    fm = QFontMetrics(labels.font())
    boxes = [b for _, _, b in places]
    for k, (text, colour, box) in enumerate(places):
        assert fm.horizontalAdvance(text) <= box.width() and labels.rect().contains(box)
        assert not any(box.intersects(other) for other in boxes[k + 1:])
    # On screen, each in its skeleton's colour.
    img = grabbed(w.player.canvas.native)
    for text, colour, box in places:
        assert colour_mask(img[box.top():box.bottom() + 1, box.left():box.right() + 1], colour, tol=60).sum() > 20


def test_labels_crowded_together_stack_instead_of_overlapping():
    from mocapsearch.app.qt_player import place_labels

    alone = place_labels([(200.0, 100.0)], [(80, 18)], 400, 300)[0]
    assert (alone.left() + alone.width() / 2, alone.top() + alone.height()) == (200, 100)  # centred over it, on it
    anchors = [(40.0 + 50 * k, 120.0 + (k % 2) * 10) for k in range(5)]
    boxes = place_labels(anchors, [(130, 18)] * 5, 320, 200)
    assert all(0 <= b.left() and b.right() < 320 and 0 <= b.top() and b.bottom() < 200 for b in boxes)
    assert not any(a.intersects(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def _chart_fits(plot) -> None:
    """A chart's title reads whole over it, and the chart is inside its widget (wider, its
    right side was cut off: the end of the title, of the bars, of the scale)."""
    from PySide6.QtGui import QFont, QFontMetrics

    from mocapsearch.app.qt_explain import TITLE_SIZE

    item = plot.getPlotItem()
    label = item.titleLabel
    font = QFont(plot.font())
    font.setPointSizeF(float(TITLE_SIZE.removesuffix("pt")))
    assert QFontMetrics(font).horizontalAdvance(label.text) <= plot.viewport().width(), label.text
    shown = plot.mapFromScene(label.item.mapToScene(label.item.boundingRect())).boundingRect()
    assert 0 <= shown.left() and shown.right() <= plot.viewport().width(), label.text
    assert item.geometry().right() <= plot.viewport().width() + 0.5, label.text
    assert item.geometry().bottom() <= plot.viewport().height() + 0.5, label.text


def test_why_this_result_fits_its_charts_and_leaves_the_list_room(qtbot, make_window, demo_lib):
    """At 1280×720 the charts' titles were cut ("how far apart (training SD", "share of d(t,")
    and the panel took 290 of the 674 px the results list shares with it (11 rows shown)."""
    from PySide6.QtGui import QFontMetrics

    from .test_window import choose_method

    w = make_window(size=LAPTOP)
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_slow-large.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([3])
    qtbot.wait(100)
    panel = w.explain_panel
    assert panel.explanation is not None and panel.method == "enhanced"
    for plot in (panel._sims, panel._parts, panel._blocks):
        _chart_fits(plot)
    # Every block's name has a line of its own.
    left = panel._blocks.getPlotItem().getAxis("left")
    assert panel._blocks.getPlotItem().vb.height() / len(left._tickLevels[0]) >= QFontMetrics(left.font()).height()
    # The explanation takes its charts' room, the results list the rest.
    total = w.results_dock.height() + w.explain_dock.height()
    assert w.explain_dock.height() <= 0.4 * total
    assert w.explain_dock.height() >= w.explain_dock.minimumSizeHint().height()
    assert w.results_view.viewport().height() >= 12 * w.results_view.sizeHintForRow(0)
    choose_method(qtbot, w, "paper")
    qtbot.wait(100)
    assert panel.method == "paper"
    for plot in (panel._eff, panel._lvl, panel._glb):
        _chart_fits(plot)


def test_the_library_line_says_how_many_clips_a_filter_leaves(qtbot, make_window, demo_lib):
    w = make_window(size=LAPTOP)
    open_library(qtbot, w, demo_lib)
    assert "shown" not in w.library_label.text() and "44 clips" in w.library_label.text()
    w.library_filter.setText("walk")
    n = w.library_proxy.rowCount()
    assert 0 < n < 44 and f"{n} of 44 clips shown" in w.library_label.text()
    w.library_filter.setText("no such clip")
    assert "0 of 44 clips shown" in w.library_label.text()
    w.library_filter.clear()
    assert "shown" not in w.library_label.text()
    w.failed_only.setChecked(True)  # (a filter too: none failed)
    assert "0 of 44 clips shown" in w.library_label.text()


def test_why_a_file_failed_reads_whole(qtbot, make_window, demo_lib):
    """In "Failed only" the reason read "failed: line… 66 channels", cut in its middle."""
    from PySide6.QtWidgets import QStyleOptionViewItem

    (demo_lib / "cut.bvh").write_text((demo_lib / "bow_fast-small.bvh").read_text()[:5000])
    (demo_lib / "empty.bvh").write_bytes(b"")
    w = make_window(size=LAPTOP)
    open_library(qtbot, w, demo_lib)
    w.failed_only.setChecked(True)
    view, proxy, model = w.library_view, w.library_proxy, w.library_model
    assert proxy.rowCount() == 2 and "2 of 46 clips shown" in w.library_label.text()
    k = next(r for r in range(2) if proxy.index(r, 0).data() == "cut")
    cell = proxy.index(k, model.STATUS_COLUMN)
    text = cell.data()
    why = model.failure(k)
    assert text == "failed: " + why and len(why) > 40
    # Too long for its cell at 1280×720, it is cut at its end: what a user reads is its start.
    opt = QStyleOptionViewItem()
    opt.textElideMode = view.textElideMode()  # (the view's, unless the column's delegate says otherwise)
    delegate = view.itemDelegateForColumn(model.STATUS_COLUMN)
    if delegate is not None:
        delegate.initStyleOption(opt, cell)
    read = view.fontMetrics().elidedText(text, opt.textElideMode, text_room(view, model.STATUS_COLUMN))
    assert read != text and read.endswith("…") and text.startswith(read[:-1])
    # The whole of it: in the tooltip, and under the list for the clip the user is on.
    assert cell.data(Qt.ToolTipRole) == f"cut.bvh\n{text}"
    assert not w.library_reason.isVisible()
    view.selectRow(k)
    assert w.library_reason.isVisible() and why in w.library_reason.text() and "cut.bvh" in w.library_reason.text()
    assert w.library_reason.width() <= w.library_dock.width()
    view.selectRow(1 - k)  # the empty file's reason
    assert "empty" in w.library_reason.text() and why not in w.library_reason.text()
    w.failed_only.setChecked(False)  # an indexed clip has nothing to say
    view.selectRow(next(r for r in range(proxy.rowCount()) if not model.failure(r)))
    assert not w.library_reason.isVisible()
