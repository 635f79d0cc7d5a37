"""“Why this result”: the panel explains the selected result in the terms of the method that ranked it."""

from __future__ import annotations

import numpy as np
import pytest

from mocapsearch.core.explain import EnhancedExplanation, Explanation, explain_enhanced
from mocapsearch.core.motion import BLOCK_TITLES, BLOCKS

from .test_window import WAIT, choose_method, open_library, run_query


def select(qtbot, w, k):
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([k])
    return w.results_model.rows[k]


def core_explanation(w, r):
    s, lib = w.session, w.session.library
    motion, ap = s.query.enhanced_inputs(lib)
    return explain_enhanced(lib, motion, ap, r.row, s.t, s.level, mirrored=r.mirrored, window=r.window,
                            query_row=s.query.library_row)


def test_the_enhanced_panel_shows_the_core_s_numbers_as_labelled_bars(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_slow-large.bvh")
    panel = w.explain_panel
    assert panel.explanation is None and "Select a result" in panel.title.text()
    r = select(qtbot, w, 20)
    e = panel.explanation
    assert isinstance(e, EnhancedExplanation) and panel.method == "enhanced"
    assert panel._blocks.isVisible() and not panel._eff.isVisible()  # the enhanced page, not the paper's
    expected = core_explanation(w, r)
    assert e.sim == pytest.approx(r.sim, abs=1e-12) == expected.sim
    assert f"{e.local_sim:.3f}" == w.results_model.index(20, 3).data()  # the Local column
    assert f"{e.global_sim:.3f}" == w.results_model.index(20, 4).data()  # the Global column
    np.testing.assert_allclose(e.block_difference, expected.block_difference)
    # The bars are the numbers, each labelled by its block and its value.
    np.testing.assert_allclose(panel._blocks._bars.opts["width"], e.block_difference)
    names = [label for _, label in panel._blocks.getPlotItem().getAxis("left")._tickLevels[0]]
    assert names == [BLOCK_TITLES[n] for n, _ in BLOCKS]
    assert [lab.toPlainText() for lab in panel._blocks._labels] == [f"{v:.2f}" for v in e.block_difference]
    np.testing.assert_allclose(panel._sims._bars.opts["width"], [e.sim, e.local_sim, e.global_sim])
    # Sim above both local and global read as a bug: the chart says why it can be.
    assert "not these two numbers, so it can lie above or below both" in panel._sims.toolTip()
    assert "a long bar does not always mean a low Sim" in panel._blocks.toolTip()
    assert panel._parts.toolTip().startswith("How much of the learned distance d(t, L) comes from each")
    np.testing.assert_allclose(panel._parts._bars.opts["width"], [e.mahalanobis_share, e.lda_share])
    assert [lab.toPlainText() for lab in panel._parts._labels] == \
        [f"{100 * e.mahalanobis_share:.0f}%", f"{100 * e.lda_share:.0f}%"]
    # The title says the score and where the two differ most.
    top2 = np.argsort(-e.block_difference)[:2]
    text = panel.title.text()
    assert f"Sim {r.sim:.3f}" in text and f"L = {w.session.level}" in text
    assert all(BLOCK_TITLES[BLOCKS[k][0]] in text for k in top2)
    # Readable: every bar inside its plot's range, and the plots inside the dock.
    vb = panel._blocks.getPlotItem().vb
    assert vb.viewRange()[0][1] >= e.block_difference.max()
    page = panel.stack.currentWidget()
    for plot in (panel._sims, panel._parts, panel._blocks):
        assert plot.mapTo(page, plot.rect().bottomRight()).x() <= page.width()
        assert plot.width() >= plot.minimumWidth()
    assert panel.width() <= w.explain_dock.width()


def test_the_mirror_image_that_won_a_row_is_the_one_explained(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_fast-large.bvh")
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.mirror_check.setChecked(True)
    k = next(i for i, r in enumerate(w.results_model.rows) if r.mirrored)
    r = select(qtbot, w, k)
    e = w.explain_panel.explanation
    assert e.mirrored and "(mirror image)" in w.explain_panel.title.text()
    assert "mirror image (left and right swapped) matched this clip" in w.explain_panel.title.toolTip()
    assert e.sim == pytest.approx(r.sim, abs=1e-12)
    plain = explain_enhanced(w.session.library, *w.session.query.enhanced_inputs(w.session.library),
                             r.row, w.session.t, w.session.level)
    assert plain.sim < e.sim  # the query itself scores it lower: the mirror image won the row


def test_switching_the_method_switches_the_explanation(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "kick_fast-small.bvh")
    r = select(qtbot, w, 1)
    assert isinstance(w.explain_panel.explanation, EnhancedExplanation)
    choose_method(qtbot, w, "paper")
    panel = w.explain_panel
    assert panel.method == "paper" and panel._eff.isVisible() and not panel._blocks.isVisible()
    e = panel.explanation
    shown = w.results_model.row_at(w.results_view.currentIndex())
    assert isinstance(e, Explanation) and shown.path == r.path  # the same clip, selected still
    assert e.sim == pytest.approx(shown.sim, abs=1e-9) and "LSim" in panel.title.text()
    choose_method(qtbot, w, "enhanced")
    assert isinstance(w.explain_panel.explanation, EnhancedExplanation)
    assert w.explain_panel._blocks.isVisible()
