"""What a new user's pass over the window found: an empty folder, a filter that outlived its
library, keys that did not act, more results selected than the player shows, empty charts,
panels that stayed squeezed, labels that hid what tells clips apart."""

from __future__ import annotations

import os
import shutil

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication

from mocapsearch.app.qt_main_window import MAX_PLAYED_RESULTS
from mocapsearch.app.qt_models import ResultsTreeModel

from .test_window import WAIT, open_library, run_query


def _focus(qtbot, w, widget):
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5000)
    widget.setFocus()
    qtbot.waitUntil(widget.hasFocus, timeout=2000)


def test_an_empty_folder_opened_under_a_query_says_so_and_runs_nothing(qtbot, make_window, demo_lib, tmp_path):
    """It re-ran the last query on the empty library: "unexpected error: ValueError: cannot
    reshape array of size 0"."""
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    empty = tmp_path / "empty"
    empty.mkdir()
    failed = []
    w.query_failed.connect(failed.append)
    open_library(qtbot, w, empty)
    qtbot.wait(300)
    assert not failed and "query" not in w._workers
    assert w.message_bar.isVisible()
    assert f"{empty} holds no .bvh or .amc file" in w.message_bar.label.text()
    assert w.results_model.rowCount() == 0
    # A clip dropped now gets the library's reason, in words.
    with qtbot.waitSignal(w.query_failed, timeout=WAIT) as sig:
        w.open_query(str(demo_lib / "walk_fast-small.bvh"))
    assert sig.args[0] == f"{empty}: the library holds no .bvh or .amc file"


def test_a_filter_is_the_library_s_own(qtbot, make_window, demo_lib, tmp_path):
    """Typed for one library, it hid all of the next one ("demo — 44 clips" over an empty list)."""
    other = tmp_path / "other"
    other.mkdir()
    for name in ("walk_slow-small.bvh", "run_fast-large.bvh"):
        shutil.copy(demo_lib / name, other / name)
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.library_filter.setText("kick")
    assert w.library_proxy.rowCount() == 4
    open_library(qtbot, w, other)
    assert w.library_filter.text() == "" and w.library_proxy.rowCount() == 2
    w.library_filter.setText("run")
    open_library(qtbot, w, other)  # the same library opened again keeps it
    assert w.library_filter.text() == "run" and w.library_proxy.rowCount() == 1


def test_enter_acts_and_tab_leaves_the_library(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    view = w.library_view
    _focus(qtbot, w, view)
    row = w.library_model.view_row(lib.row_of("jump_slow-large.bvh"))
    view.selectRow(row)
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        qtbot.keyClick(view, Qt.Key_Return)  # Find similar, as a double-click does
    assert w.session.query.library_row == lib.row_of("jump_slow-large.bvh")
    # Enter on a result plays it beside the query.
    results = w.results_view
    _focus(qtbot, w, results)
    results.setCurrentIndex(w.results_model.index(1, 0))
    qtbot.keyClick(results, Qt.Key_Enter, Qt.KeypadModifier)
    qtbot.waitUntil(lambda: w.player.playback.playing, timeout=WAIT)
    assert [c.name for c in w.player.playback.clips][1] == os.path.basename(w.results_model.rows[1].path)
    # Tab moves on from the library's table instead of from cell to cell.
    _focus(qtbot, w, view)
    qtbot.keyClick(view, Qt.Key_Tab)
    assert not view.hasFocus()


def test_right_and_left_open_and_close_a_group_and_step_frames_elsewhere(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    w.group_spin.setValue(0.5)
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.group_check.setChecked(True)
    view, model = w.results_view, w.results_model
    k = next(k for k in range(model.rowCount()) if model.group_at(model.index(k, 0)).members)
    plain = next(k for k in range(model.rowCount()) if not model.group_at(model.index(k, 0)).members)
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([k])
    _focus(qtbot, w, view)
    view.setCurrentIndex(model.index(k, 0))
    pb = w.player.playback
    frame = pb.frame
    qtbot.keyClick(view, Qt.Key_Right)
    assert view.isExpanded(model.index(k, 0)) and pb.frame == frame  # opened, no frame step
    qtbot.keyClick(view, Qt.Key_Left)
    assert not view.isExpanded(model.index(k, 0)) and pb.frame == frame
    view.setCurrentIndex(model.index(plain, 0))
    qtbot.keyClick(view, Qt.Key_Right)  # a row with nothing folded in it: the player's frame
    assert pb.frame == frame + 1


def test_more_selected_than_the_player_shows_is_said_and_followed(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1, 2, 3, 4, 5])
    assert f"Playing the best {MAX_PLAYED_RESULTS} of the 6 selected" in w.status_label.text()
    best = [r.path for r in w.selected_result_rows()[:MAX_PLAYED_RESULTS]]
    assert [c.name for c in w.player.playback.clips[1:]] == [os.path.basename(p) for p in best]
    # A re-rank that changes which selected clips rank best: the player follows them.
    for t, level in ((100, 0), (0, 6), (100, 6)):
        w.t_slider.setValue(t)
        w.level_slider.setValue(level)
        qtbot.wait(50)
        best = [r.path for r in w.selected_result_rows()[:MAX_PLAYED_RESULTS]]
        qtbot.waitUntil(lambda: [c.name for c in w.player.playback.clips[1:]] ==
                        [os.path.basename(p) for p in best], timeout=WAIT)
        assert len(w.selected_result_rows()) == 6
    # Fewer selected again: the status bar no longer speaks of six.
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0])
    assert "Playing the best" not in w.status_label.text() and "clips ranked" in w.status_label.text()


def test_the_explanation_shows_charts_only_for_a_result(qtbot, make_window, demo_lib):
    w = make_window()
    panel = w.explain_panel
    assert panel.method == w.session.method == "enhanced"  # its page is the method's from the start
    assert not panel.stack.isVisible() and panel.title.text() == panel.HINT
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    assert not panel.stack.isVisible()
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0])
    qtbot.waitUntil(panel.stack.isVisible, timeout=5000)
    w.results_view.clearSelection()
    qtbot.waitUntil(lambda: not panel.stack.isVisible(), timeout=5000)


def test_the_panels_get_their_widths_back_when_the_window_grows(qtbot, make_window, demo_lib):
    """After one shrink only the player grew again, even at 2400 px, and names read "d…h"."""
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.resize(1500, 900)
    qtbot.wait(200)
    lib_w, res_w = w.library_dock.width(), w.results_dock.width()
    w.resize(w.minimumSizeHint().width(), 600)
    qtbot.waitUntil(lambda: w.results_dock.width() < res_w - 50, timeout=5000)
    w.resize(1500, 900)
    qtbot.waitUntil(lambda: abs(w.results_dock.width() - res_w) <= 2 and abs(w.library_dock.width() - lib_w) <= 2,
                    timeout=5000)
    # A width the user gives a panel is the one it comes back to.
    w.resizeDocks([w.results_dock], [res_w + 80], Qt.Horizontal)
    qtbot.waitUntil(lambda: abs(w.results_dock.width() - (res_w + 80)) <= 2, timeout=5000)
    w.resize(w.minimumSizeHint().width(), 600)
    qtbot.wait(200)
    w.resize(1500, 900)
    qtbot.waitUntil(lambda: abs(w.results_dock.width() - (res_w + 80)) <= 2, timeout=5000)
    # The same for the explanation's height under the results (after a shorter window).
    exp_h = w.explain_dock.height()
    w.resize(1500, w.minimumSizeHint().height())
    qtbot.waitUntil(lambda: w.explain_dock.height() < exp_h - 50, timeout=5000)
    w.resize(1500, 900)
    qtbot.waitUntil(lambda: abs(w.explain_dock.height() - exp_h) <= 2, timeout=5000)


def test_skeleton_labels_keep_what_tells_the_clips_apart():
    from mocapsearch.app.qt_player import distinct_labels

    assert distinct_labels(["dataset-1_byebye_feminine_001.bvh", "dataset-1_byebye_proud_001.bvh",
                            "dataset-1_bye_angry_001.bvh"]) == ["byebye_feminine", "byebye_proud", "bye_angry"]
    assert distinct_labels(["wave-right-hand_slow-large.bvh", "wave-right-hand_slow-small.bvh"]) == ["large", "small"]
    assert distinct_labels(["take_001.bvh", "take_002.bvh"]) == ["001", "002"]
    assert distinct_labels(["same.bvh", "same.bvh"]) == ["same", "same"]  # nothing apart: the name
    assert distinct_labels(["walk.bvh"]) == ["walk"]
    long = distinct_labels(["a_" + "x" * 40 + "_1.bvh", "a_" + "y" * 40 + "_1.bvh"])
    assert all(len(t) <= 20 and "…" in t for t in long)


def test_a_library_s_name_says_more_than_data():
    from mocapsearch.app.qt_main_window import _library_name

    assert _library_name("/work/shared/data/bandai-namco-1/data") == "bandai-namco-1/data"
    assert _library_name("/home/me/Mocap Library/") == "Mocap Library"


def test_labels_are_cut_at_their_end_so_that_actions_stay_apart(qtbot, make_window, demo_lib):
    """Cut in the middle, "wave-right-hand" and "wave-left-hand" both read "wave-…-hand"."""
    from PySide6.QtWidgets import QStyleOptionViewItem

    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    view = w.results_view
    view.setColumnWidth(ResultsTreeModel.LABEL_COLUMN, 70)
    view._texts.clear()
    view.viewport().repaint()
    # The list's own painting: the Label column's texts cut at their end ...
    cut = {(text, width): st.text() for (text, width, mode), (st, _, _) in view._texts.items()
           if mode == Qt.ElideRight}
    (text, width), shown = next((k, v) for k, v in cut.items() if k[0] == "wave-right-hand")
    assert shown.startswith("wave-r") and shown.endswith("…")
    # ... so that another hand's label reads otherwise at that width.
    st, _, _ = view._static("wave-left-hand", width, view.fontMetrics(), view.font(), Qt.ElideRight)
    assert st.text().startswith("wave-l") and st.text() != shown
    # Qt's painting (its delegate) cuts them so too.
    opt = QStyleOptionViewItem()
    view.itemDelegateForColumn(ResultsTreeModel.LABEL_COLUMN).initStyleOption(
        opt, w.results_model.index(0, ResultsTreeModel.LABEL_COLUMN))
    assert opt.textElideMode == Qt.ElideRight


def test_rows_keep_their_height_when_results_play(qtbot, make_window, demo_lib):
    """The played clips' swatches made every row 2 px taller: the first click moved the list."""
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    view, model = w.results_view, w.results_model
    before = [view.visualRect(model.index(k, 1)).top() for k in range(8)]
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1])
    qtbot.wait(50)
    assert model.played  # the swatches are shown
    assert [view.visualRect(model.index(k, 1)).top() for k in range(8)] == before
