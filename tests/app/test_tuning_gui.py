"""The tuning window (Tools → Tuning…): mAP over t × L, a click sets t and L, cancel, messages."""

from __future__ import annotations

import shutil
import threading

import numpy as np
import pytest
from PySide6.QtCore import Qt

import mocapsearch.app.qt_tuning as qt_tuning
from mocapsearch.core.methods import default_controls, method_name
from mocapsearch.core.tuning import map_grid, pair_scores_for

from .test_window import WAIT, choose_method, open_library, run_query


def open_tuning(qtbot, w):
    """Tools → Tuning… as a user picks it; returns the tuning view once its grid is drawn."""
    w.tuning_action.trigger()
    view = w.tuning_dialog.view
    qtbot.waitExposed(w.tuning_dialog)
    qtbot.waitUntil(lambda: view.grid is not None, timeout=WAIT)
    return view


def cell_texts(view) -> np.ndarray:
    """The numbers written in the cells, as the grid's (rows t, columns L)."""
    nt, nl = view.grid.map.shape
    out = np.zeros((nt, nl))
    for item in view._texts:
        pos = item.pos()
        out[int(round(pos.y())), int(round(pos.x()))] = float(item.textItem.toPlainText())
    return out


@pytest.mark.parametrize("method", ["enhanced", "paper"])
def test_the_heatmap_shows_the_map_of_every_t_and_level(qtbot, make_window, demo_lib, method):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    choose_method(qtbot, w, method)
    view = open_tuning(qtbot, w)
    expected = map_grid(lib, pair_scores=pair_scores_for(method))  # the method the window ranks by
    assert view.grid_method == method
    assert f"ranked by the <b>{method_name(method)}</b> method" in view.summary.text()
    assert w.tuning_dialog.windowTitle() == f"Tuning — mAP over t × L, {method_name(method)} method"
    assert view.grid.map.shape == (11, 7)
    np.testing.assert_allclose(view.grid.map, expected.map)
    assert len(view._texts) == 77
    np.testing.assert_allclose(cell_texts(view), np.round(expected.map, 3))  # each cell says its value
    img = view.image.image
    assert img.shape == (11, 7) and np.ptp(img) > 0  # a real picture, not one colour
    lo, hi = view.colorbar.levels()
    assert lo == pytest.approx(np.nanmin(expected.map)) and hi == pytest.approx(np.nanmax(expected.map))
    left = [label for _, label in view.plot.getAxis("left")._tickLevels[0]]
    assert left == [f"{k / 10:.1f}" for k in range(11)]
    assert "All <b>44</b> labelled clips" in view.summary.text()
    best = expected.best()
    assert f"t = {best[0]:.1f}, L = {best[1]}" in view.summary.text()
    # The cells that read the same as the best are said to tie with it (one bold among 60 of 1.000 looked arbitrary).
    ties = int(np.sum(np.round(expected.map, 3) == round(best[2], 3))) - 1
    said = f"other cell{'s' if ties > 1 else ''} read{'' if ties > 1 else 's'} the same"
    assert (f"(bold; {ties} {said})" in view.summary.text()) == (ties > 0)
    assert not view.progress_bar.isVisible() and not view.cancel_button.isVisible()


def test_clicking_a_cell_sets_t_and_level_and_marks_it(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    choose_method(qtbot, w, "paper")
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    view = open_tuning(qtbot, w)
    assert view.current_cell() == (5, 4, True)  # t = 0.5, L = 4 to start with: the paper's
    assert view.marker.isVisible() and view.marker.rect().center().toTuple() == pytest.approx((4, 5))
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        qtbot.mouseClick(view.plot_widget.viewport(), Qt.LeftButton, pos=view.cell_center(3, 2))
    assert (w.session.t, w.session.level) == (0.3, 2)
    assert w.t_slider.value() == 30 and w.level_slider.value() == 2  # the window's controls follow
    assert w.t_label.text() == "t = 0.30" and w.level_label.text() == "L = 2"
    q = w.session.query
    assert [r.path for r in w.results_model.rows] == \
        [lib.paths[i] for i in q.scores.rank(0.3, 2, top=w.session.top, exclude=q.library_row)]
    assert view.current_cell() == (3, 2, True)
    assert view.marker.rect().center().toTuple() == pytest.approx((2, 3))
    assert f"mAP <b>{view.grid.map[3, 2]:.3f}</b>" in view.summary.text()
    # The slider moves the mark too; between rows it is dashed.
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.t_slider.setValue(85)
    assert view.current_cell() == (8, 2, False) and view.marker.pen().style() == Qt.DashLine
    assert "between rows" in view.summary.text()


def test_a_big_library_is_sampled_and_says_so(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.tuning_action.trigger()
    view = w.tuning_dialog.view
    qtbot.waitUntil(lambda: view.grid is not None, timeout=WAIT)
    view.max_queries = 20
    view.start()
    qtbot.waitUntil(lambda: view.grid is not None and view.grid.sampled, timeout=WAIT)
    assert view.grid.queries == 20 and view.grid.candidates == 44
    assert "random sample of <b>20</b> of the 44 labelled clips" in view.summary.text()
    assert "seed 0" in view.summary.text()


def test_progress_and_cancel_then_compute_again(qtbot, make_window, demo_lib, monkeypatch):
    gate = threading.Event()
    real = qt_tuning.map_grid

    def gated(lib, pair_scores, **kw):
        def scorer(lib_, rows):
            gate.wait(20)  # held until the test has looked at the busy view
            return pair_scores(lib_, rows)

        return real(lib, pair_scores=scorer, **kw)

    monkeypatch.setattr(qt_tuning, "map_grid", gated)
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.tuning_action.trigger()
    view = w.tuning_dialog.view
    qtbot.waitUntil(lambda: view.progress_bar.isVisible(), timeout=5000)
    assert view.cancel_button.isVisible() and view.is_computing() and view.grid is None
    assert "Computing" in view.summary.text()
    # No empty plot meanwhile (a new user saw axes of -500..500 "(x0.001)" for a minute).
    assert not view.plot_widget.isVisible() and view.message.isVisible()
    assert "appears here when it is computed" in view.message.text()
    qtbot.mouseClick(view.cancel_button, Qt.LeftButton)
    gate.set()
    qtbot.waitUntil(lambda: not w.active_workers(), timeout=WAIT)
    assert view.grid is None and "Cancelled" in view.summary.text()
    assert not view.progress_bar.isVisible() and view.compute_button.isVisible()
    assert not view.plot_widget.isVisible() and "cancelled" in view.message.text()
    with qtbot.waitSignal(view.grid_shown, timeout=WAIT):
        qtbot.mouseClick(view.compute_button, Qt.LeftButton)
    assert view.grid.map.shape == (11, 7) and not view.progress_bar.isVisible()
    assert view.plot_widget.isVisible() and not view.message.isVisible()


def test_an_unlabelled_library_gets_a_message_instead(qtbot, make_window, demo_lib, tmp_path):
    flat = tmp_path / "takes"
    flat.mkdir()
    for k, name in enumerate(("walk_fast-large.bvh", "run_fast-small.bvh", "kick_slow-large.bvh")):
        shutil.copy2(demo_lib / name, flat / f"take{k}.bvh")
    w = make_window()
    open_library(qtbot, w, flat)
    w.tuning_action.trigger()
    view = w.tuning_dialog.view
    qtbot.waitExposed(w.tuning_dialog)
    assert view.message.isVisible() and "no labels" in view.message.text()
    assert not view.plot_widget.isVisible() and view.grid is None and not view.is_computing()
    # Opening a labelled library replaces the message with its grid.
    with qtbot.waitSignal(view.grid_shown, timeout=WAIT):
        open_library(qtbot, w, demo_lib)
    assert not view.message.isVisible() and view.plot_widget.isVisible()


def test_the_colour_bar_reads_in_map_units(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    view = open_tuning(qtbot, w)
    axis = view.colorbar.axis
    assert axis.labelText == "mAP" and axis.autoSIPrefixScale == 1.0  # no "(x0.001)" scaling
    ticks = [v for level in axis.tickValues(*view.colorbar.levels(), 400) for v in level[1]]
    assert ticks and all(0 <= v <= 1 for v in ticks)


def test_switching_the_method_computes_the_grid_of_the_new_method(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-both-hands_fast-small.bvh")
    view = open_tuning(qtbot, w)
    enhanced = view.grid.map.copy()
    np.testing.assert_allclose(enhanced, map_grid(lib, pair_scores=pair_scores_for("enhanced")).map)
    t0, l0 = default_controls("enhanced")
    assert view.current_cell() == (round(t0 * 10), l0, True)
    with qtbot.waitSignal(view.grid_shown, timeout=WAIT):
        choose_method(qtbot, w, "paper")
    assert view.grid_method == "paper"
    np.testing.assert_allclose(view.grid.map, map_grid(lib).map)  # the paper's grid now
    assert not np.allclose(view.grid.map, enhanced)
    np.testing.assert_allclose(cell_texts(view), np.round(view.grid.map, 3))
    assert "ranked by the <b>Paper (Takebayashi et al.)</b> method" in view.summary.text()
    assert "Paper (Takebayashi et al.)" in w.tuning_dialog.windowTitle()
    assert view.current_cell() == (5, 4, True)  # the paper's t and L, which the switch set
    # A click still searches with that cell's t and L, by the method shown.
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        qtbot.mouseClick(view.plot_widget.viewport(), Qt.LeftButton, pos=view.cell_center(8, 1))
    assert (w.session.method, w.session.t, w.session.level) == ("paper", 0.8, 1)
    assert (w.t_slider.value(), w.level_slider.value()) == (80, 1)


def test_a_method_switch_while_the_tuning_window_is_closed_recomputes_on_opening(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    view = open_tuning(qtbot, w)
    assert view.grid_method == "enhanced"
    w.tuning_dialog.close()
    choose_method(qtbot, w, "paper")
    assert view.grid is None and not view.is_computing()  # forgotten, not recomputed unseen
    view = open_tuning(qtbot, w)
    assert view.grid_method == "paper"
    np.testing.assert_allclose(view.grid.map, map_grid(lib).map)


@pytest.mark.realdata
def test_the_enhanced_method_s_training_data_is_said_to_be_so(qtbot, make_window, demo_lib, tmp_path):
    """On bandai-namco-2 (here 24 of its clips, as links) the Enhanced grid read mAP 1.000 with
    nothing to say it is the data its parameters were fitted on; evaluate says so."""
    from ..conftest import BN2, need

    lib_dir = tmp_path / "my-copy"
    lib_dir.mkdir()
    for p in sorted((need(BN2) / "data").glob("dataset-2_*_00[12].bvh"))[:24]:
        (lib_dir / p.name).symlink_to(p)
    w = make_window()
    open_library(qtbot, w, lib_dir)
    choose_method(qtbot, w, "enhanced")
    view = open_tuning(qtbot, w)
    assert "<b>Training figures:</b> the <b>Enhanced</b> method's parameters were fitted on bandai-namco-2" \
        in view.summary.text()
    w.tuning_dialog.close()
    choose_method(qtbot, w, "paper")  # (the paper's method fits nothing)
    view = open_tuning(qtbot, w)
    qtbot.waitUntil(lambda: view.grid_method == "paper", timeout=WAIT)
    assert "Training figures" not in view.summary.text()
    w.tuning_dialog.close()
    open_library(qtbot, w, demo_lib)  # the demo library is not bandai-namco-2
    choose_method(qtbot, w, "enhanced")
    view = open_tuning(qtbot, w)
    qtbot.waitUntil(lambda: view.grid_method == "enhanced" and view.grid is not None, timeout=WAIT)
    qtbot.waitUntil(lambda: "All <b>44</b> labelled clips" in view.summary.text(), timeout=WAIT)
    assert "Training figures" not in view.summary.text()
