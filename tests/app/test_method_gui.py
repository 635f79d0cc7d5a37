"""The Method box of the results: Enhanced or the paper's; re-ranking, t and L, headers, settings."""

from __future__ import annotations

import threading

import numpy as np
from PySide6.QtCore import QPoint, QSettings, Qt

import mocapsearch.app.qt_main_window as qt_main_window
from mocapsearch.app.qt_workers import Worker
from mocapsearch.core.methods import default_controls, method_title

from .test_window import WAIT, choose_method, open_library, run_query


def shown(w):
    return [r.path for r in w.results_model.rows]


def header(w, column, role=Qt.DisplayRole):
    return w.results_model.headerData(column, Qt.Horizontal, role)


def expected_paths(w, method, t, level):
    lib = w.session.library
    scores = lib.score_row(w.session.query.library_row, mirror=True, method=method)
    return [lib.paths[i] for i in scores.rank(t, level, top=w.session.top, exclude=w.session.query.library_row)]


def test_the_method_box_offers_both_methods_and_says_what_each_does(qtbot, make_window):
    w = make_window()
    combo = w.method_combo
    assert [combo.itemText(k) for k in range(combo.count())] == ["Enhanced", "Paper (Takebayashi et al.)"]
    assert combo.currentData() == w.session.method == "enhanced"  # the default
    for k in range(combo.count()):
        tip = combo.itemData(k, Qt.ToolTipRole)
        t0, l0 = default_controls(combo.itemData(k))
        assert method_title(combo.itemData(k)) in tip
        assert f"resets t and L to its defaults (t = {t0:.2f}, L = {l0})" in tip
    assert method_title("enhanced") in combo.toolTip()
    assert combo.isVisible() and w.t_slider.isVisible()
    # Beside the t and L controls: in their panel, just above them.
    assert combo.parentWidget() is w.t_slider.parentWidget()
    top = combo.mapTo(w, QPoint(0, 0)).y()
    assert top < w.t_slider.mapTo(w, QPoint(0, 0)).y() < top + 4 * combo.height()


def test_switching_the_method_reranks_resets_t_and_l_and_says_which_ranked(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    t0, l0 = default_controls("enhanced")
    assert (w.t_slider.value(), w.level_slider.value()) == (round(t0 * 100), l0)
    assert shown(w) == expected_paths(w, "enhanced", t0, l0)
    assert w.results_dock.windowTitle() == "Results — Enhanced"
    assert "ranked by the Enhanced method" in w.results_count.text()
    assert "ranked by the Enhanced method" in w.status_label.text()
    assert [header(w, c) for c in (2, 3, 4)] == ["Sim", "Local", "Global"]
    assert "t = 1" in header(w, 3, Qt.ToolTipRole) and "t = 0" in header(w, 4, Qt.ToolTipRole)
    assert "learned" in header(w, 2, Qt.ToolTipRole)
    # Local and Global are the enhanced Sim at t = 1 and at t = 0.
    q = w.session.query
    s1, s0 = q.scores.scores(1.0, l0)[0], q.scores.scores(0.0, l0)[0]
    rows = w.results_model.rows
    for k in range(3):
        r = rows[k]
        assert w.results_model.index(k, 3).data() == f"{s1[r.row]:.3f}"
        assert w.results_model.index(k, 4).data() == f"{s0[r.row]:.3f}"
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.t_slider.setValue(80)
    choose_method(qtbot, w, "paper")
    assert (w.session.t, w.session.level) == (0.5, 4)
    assert (w.t_slider.value(), w.level_slider.value()) == (50, 4)  # the sliders follow the session
    assert w.t_label.text() == "t = 0.50" and w.level_label.text() == "L = 4"
    assert shown(w) == expected_paths(w, "paper", 0.5, 4)
    paper = w.session.library.score_row(q.library_row, mirror=True)
    sim, ls, cs = paper.scores(0.5, 4)
    r = w.results_model.rows[0]
    assert [w.results_model.index(0, c).data() for c in (2, 3, 4)] == \
        [f"{sim[r.row]:.3f}", f"{ls[r.row]:.3f}", f"{cs[r.row]:.3f}"]
    assert w.results_dock.windowTitle() == "Results — Paper (Takebayashi et al.)"
    assert "ranked by the Paper (Takebayashi et al.) method" in w.results_count.text()
    assert "ranked by the Paper (Takebayashi et al.) method" in w.status_label.text()
    assert "LSim" in header(w, 3, Qt.ToolTipRole) and "CSim" in header(w, 4, Qt.ToolTipRole)
    assert method_title("paper") in w.method_combo.toolTip()
    # And back: the enhanced defaults again, the enhanced ranking again.
    choose_method(qtbot, w, "enhanced")
    assert (w.t_slider.value(), w.level_slider.value()) == (round(t0 * 100), l0)
    assert shown(w) == expected_paths(w, "enhanced", t0, l0)


def test_a_new_query_uses_the_method_chosen(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    choose_method(qtbot, w, "paper")
    run_query(qtbot, w, demo_lib / "kick_fast-large.bvh")
    assert w.session.query.method == "paper"
    assert shown(w) == expected_paths(w, "paper", 0.5, 4)


def test_the_method_is_remembered_with_its_t_and_level(qtbot, make_window, demo_lib):
    w = make_window()
    choose_method(qtbot, w, "paper")
    w.t_slider.setValue(30)
    w.level_slider.setValue(5)
    qtbot.waitUntil(lambda: w.session.level == 5, timeout=3000)
    w.close()
    w2 = make_window()
    assert w2.method_combo.currentText() == "Paper (Takebayashi et al.)" and w2.session.method == "paper"
    assert (w2.t_slider.value(), w2.level_slider.value()) == (30, 5)
    assert (w2.session.t, w2.session.level) == (0.3, 5)
    assert w2.results_dock.windowTitle() == "Results — Paper (Takebayashi et al.)"


def test_settings_from_before_the_method_choice_start_the_enhanced_method_at_its_defaults(
        qtbot, make_window, tmp_path):
    old = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    old.setValue("search/t", 0.8)  # the paper's t and L of an earlier version
    old.setValue("search/level", 6)
    old.sync()
    w = make_window()
    t0, l0 = default_controls("enhanced")
    assert w.session.method == "enhanced" and (w.session.t, w.session.level) == (t0, l0)
    assert (w.t_slider.value(), w.level_slider.value()) == (round(t0 * 100), l0)


def test_a_large_library_rescores_on_a_worker_while_the_window_answers(qtbot, make_window, demo_lib, monkeypatch):
    gate = threading.Event()
    real = qt_main_window.rescored

    def held(*args, **kwargs):
        gate.wait(20)  # held until the test has looked at the window meanwhile
        return real(*args, **kwargs)

    monkeypatch.setattr(qt_main_window, "rescored", held)
    w = make_window()
    w.rescore_on_worker_above = 10  # the demo library's 44 clips count as large
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_slow-large.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1])
    picked = w.selected_result_paths()
    w.method_combo.setCurrentIndex(w.method_combo.findData("paper"))
    # At once: the method and its t and L are set, and the list says it is being re-scored.
    assert w.session.method == "paper" and (w.t_slider.value(), w.level_slider.value()) == (50, 4)
    assert w.results_model.rowCount() == 0
    assert "Re-scoring 44 clips with the Paper (Takebayashi et al.) method" in w.results_count.text()
    assert "Re-scoring" in w.status_label.text()
    assert any(x.name == "rescore" for x in w.active_workers())
    qtbot.keyClicks(w.library_filter, "walk")  # the window takes typing meanwhile
    assert w.library_filter.text() == "walk"
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        gate.set()
    assert w.session.query.method == "paper"
    assert shown(w) == expected_paths(w, "paper", 0.5, 4)
    assert "ranked by the Paper (Takebayashi et al.) method" in w.results_count.text()
    assert w.selected_result_paths() == sorted(picked, key=shown(w).index)  # the selection is kept
    assert [c.name for c in w.player.playback.clips][0] == "walk_slow-large.bvh"
    assert len(w.player.playback.clips) == 3  # the player kept the query and the two results


def test_a_query_running_while_the_method_changes_arrives_rescored(qtbot, make_window, demo_lib, monkeypatch):
    gate = threading.Event()
    real = qt_main_window.run_query

    def held(*args, **kwargs):
        gate.wait(20)
        return real(*args, **kwargs)

    monkeypatch.setattr(qt_main_window, "run_query", held)
    w = make_window()
    w.rescore_on_worker_above = 10
    open_library(qtbot, w, demo_lib)
    w.open_query(str(demo_lib / "jump_fast-small.bvh"))  # runs, held, under the enhanced method
    w.method_combo.setCurrentIndex(w.method_combo.findData("paper"))
    assert w.session.method == "paper"
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        gate.set()
    assert w.session.query.method == "paper"
    assert shown(w) == expected_paths(w, "paper", 0.5, 4)
    scores = np.array([r.sim for r in w.results_model.rows])
    assert np.all(np.diff(scores) <= 1e-12)


def test_switching_back_before_the_rescoring_arrives_shows_the_first_ranking_and_drops_the_late_one(
        qtbot, make_window, demo_lib, monkeypatch):
    gate = threading.Event()
    real = qt_main_window.rescored
    finished = []

    def held(*args, **kwargs):
        gate.wait(20)
        try:
            return real(*args, **kwargs)
        finally:
            finished.append(1)

    monkeypatch.setattr(qt_main_window, "rescored", held)
    w = make_window()
    w.rescore_on_worker_above = 10
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "bow_fast-large.bvh")
    before = shown(w)
    w.method_combo.setCurrentIndex(w.method_combo.findData("paper"))
    assert w.results_model.rowCount() == 0
    w.method_combo.setCurrentIndex(w.method_combo.findData("enhanced"))
    assert w.session.method == "enhanced" and shown(w) == before  # its scores were still there
    assert "ranked by the Enhanced method" in w.results_count.text()
    gate.set()
    # The late worker is deleted only after its result and its end were delivered.
    qtbot.waitUntil(lambda: bool(finished) and not any(x.name == "rescore" for x in w.findChildren(Worker)),
                    timeout=WAIT)
    assert w.session.method == "enhanced" and w.session.query.method == "enhanced"
    assert shown(w) == before
