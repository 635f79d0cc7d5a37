"""A re-rank in place: what the user has selected, opened and reads follows the clips, the
last slider value always lands, and the list keeps its layout."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPersistentModelIndex, Qt

from mocapsearch.app.qt_models import ResultsTreeModel
from mocapsearch.core.grouping import ResultGroup
from mocapsearch.core.library import ResultRow

from .test_window import WAIT, open_library, run_query, shown_paths


def _rows(paths, sims=None):
    sims = sims if sims is not None else np.linspace(0.9, 0.5, len(paths))
    return [ResultRow(k + 1, k, p, float(s), float(s), float(s)) for k, (p, s) in enumerate(zip(paths, sims))]


def test_a_rerank_of_the_same_shape_moves_persistent_indexes_with_their_clips(qapp):
    m = ResultsTreeModel()
    m.set_rows(_rows(["a", "b", "c", "d"]))
    on_b = QPersistentModelIndex(m.index(1, 3))
    on_d = QPersistentModelIndex(m.index(3, 0))
    resets = []
    m.modelReset.connect(lambda: resets.append(1))
    assert m.set_rows(_rows(["d", "a", "e", "b"])) is True  # a layout change, not a reset
    assert not resets
    assert (on_b.row(), on_b.column()) == (3, 3) and m.row_at(m.index(on_b.row(), 0)).path == "b"
    assert on_d.row() == 0
    assert m.set_rows(_rows(["d", "a", "b", "f"])) is True
    assert on_b.row() == 2
    # The texts are the new ranking's, not the ones made for the old rows.
    assert [m.data(m.index(k, 1)) for k in range(4)] == ["d", "a", "b", "f"]
    assert m.data(m.index(3, 0)) == "4"
    # A clip that left the list: its index becomes invalid.
    m.set_rows(_rows(["d", "a", "e", "g"]))
    assert not on_b.isValid() and on_d.row() == 0
    # Another shape (fewer rows, or groups): a reset.
    assert m.set_rows(_rows(["d", "a"])) is False and resets
    r = _rows(["x", "y", "z"])
    assert m.set_rows(r, [ResultGroup(r[0], [r[2]], np.array([0.99])), ResultGroup(r[1])]) is False
    assert m.rowCount() == 2 and m.rowCount(m.index(0, 0)) == 1
    assert m.data(m.index(0, 6)) == "+ 1 similar"
    assert m.data(m.index(0, 6, m.index(0, 0))) == "0.990 to #1"
    assert m.index_of("z") == m.index(0, 0, m.index(0, 0))
    assert not m.index_of("nowhere").isValid()


def test_selection_and_current_row_follow_their_clips_across_re_ranks(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([1, 4])
    model, view = w.results_model, w.results_view
    chosen = {model.rows[1].path, model.rows[4].path}
    current = model.rows[1].path
    plays = []
    w.players_loaded.connect(lambda: plays.append(1))
    places = set()
    for t_val, level in ((0, 0), (100, 6), (30, 1), (70, 4)):
        with qtbot.waitSignal(w.ranking_shown, timeout=5000):
            w.t_slider.setValue(t_val)
            w.level_slider.setValue(level)
        assert {model.row_at(i).path for i in view.selectionModel().selectedRows()} == chosen
        assert model.row_at(view.currentIndex()).path == current
        places.add(tuple(shown_paths(w).index(p) for p in sorted(chosen)))
        # Every shown cell says what the new ranking says.
        for k, r in enumerate(model.rows):
            assert model.data(model.index(k, 0)) == str(r.rank)
            assert model.data(model.index(k, 2)) == f"{r.sim:.3f}"
            assert model.data(model.index(k, 2), Qt.UserRole + 1) == r.sim
        assert w.explain_panel.explanation is not None  # the current row is still explained
        assert abs(w.explain_panel.explanation.sim - model.row_at(view.currentIndex()).sim) < 1e-9
    assert len(places) > 1  # the selected clips did move
    qtbot.wait(200)
    assert not plays  # the same clips: the player did not reload them


def test_the_last_control_value_always_lands(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    q = w.session.query
    moved = []

    def move_again():  # the user moves on while the first move is being shown
        if not moved:
            moved.append(1)
            w.t_slider.setValue(77)

    w.ranking_shown.connect(move_again)
    w.t_slider.setValue(12)
    qtbot.waitUntil(lambda: w.session.t == 0.77, timeout=5000)
    expected = [w.session.library.paths[i] for i in q.scores.rank(0.77, w.session.level, top=w.session.top,
                                                                 exclude=q.library_row)]
    assert shown_paths(w) == expected
    assert w.t_label.text() == "t = 0.77"
    # A burst ends on its last value, whatever came between.
    for v in (5, 90, 40, 3):
        w.t_slider.setValue(v)
    w.level_slider.setValue(2)
    qtbot.waitUntil(lambda: (w.session.t, w.session.level) == (0.03, 2), timeout=5000)
    qtbot.wait(100)
    assert (w.session.t, w.session.level) == (0.03, 2)


def _ranked_window(qtbot, make_window, demo_lib):
    """A window with a query ranked, its results view, and whether the view's shown columns
    fill its width exactly."""
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    view = w.results_view
    hh = view.header()

    def fills():
        return sum(hh.sectionSize(c) for c in range(hh.count()) if not hh.isSectionHidden(c)) == \
            view.viewport().width()

    return w, view, hh, fills


def test_the_clip_column_takes_the_width_the_others_leave(qtbot, make_window, demo_lib):
    w, view, hh, fills = _ranked_window(qtbot, make_window, demo_lib)
    qtbot.waitUntil(fills, timeout=2000)
    assert hh.sectionSize(1) > 100
    narrow = hh.sectionSize(1)
    view.setColumnWidth(5, hh.sectionSize(5) + 40)  # another column widened: the name gives way
    qtbot.waitUntil(fills, timeout=2000)
    assert hh.sectionSize(1) == narrow - 40
    w.resize(w.width() + 120, w.height())  # a wider window: the name takes it
    qtbot.waitUntil(fills, timeout=2000)
    view.setColumnWidth(5, hh.sectionSize(5) - 40)  # (room for the Similar column below)
    qtbot.waitUntil(fills, timeout=2000)
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.group_check.setChecked(True)  # the Similar column appears
    qtbot.waitUntil(fills, timeout=2000)
    assert not view.isColumnHidden(ResultsTreeModel.GROUP_COLUMN)


def test_names_keep_a_readable_width_and_the_list_scrolls_sideways(qtbot, make_window, demo_lib):
    """A narrow panel (or wide other columns) no longer cuts every name to "w…k"."""
    w, view, hh, fills = _ranked_window(qtbot, make_window, demo_lib)
    label = hh.sectionSize(5)
    view.setColumnWidth(5, label + view.viewport().width())
    qtbot.waitUntil(lambda: view.horizontalScrollBar().maximum() > 0, timeout=2000)
    assert hh.sectionSize(1) == view.clip_min_width >= 120
    view.setColumnWidth(5, label)
    qtbot.waitUntil(lambda: view.horizontalScrollBar().maximum() == 0, timeout=2000)
    assert hh.sectionSize(1) > view.clip_min_width and fills()
