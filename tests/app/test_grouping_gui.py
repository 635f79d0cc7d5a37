"""Near-duplicate groups in the results list: fold, expand, select, play, export, unfold."""

from __future__ import annotations

import json
import os

import pytest
from PySide6.QtCore import QPoint, Qt

from mocapsearch.app.qt_models import ResultsTreeModel
from mocapsearch.core.similarity import csim, level_sums, sim

from ..conftest import BN2, need
from .test_window import WAIT, choose_method, open_library, run_query

pytestmark = pytest.mark.realdata
G = ResultsTreeModel.GROUP_COLUMN


@pytest.fixture(scope="module")
def bn2_dir(tmp_path_factory):
    """The 240 clips of bandai-namco-2 as links in a folder of our own (its index goes there)."""
    d = tmp_path_factory.mktemp("bn2")
    for p in sorted((need(BN2) / "data").glob("*.bvh")):
        os.symlink(p, d / p.name)
    return d


def direct_sim(lib, a, b, t, level):
    f = lib.table
    ls = level_sums(f["ap"][a], f["sd"][a], f["ap"][b][None], f["sd"][b][None])
    return float(sim(ls, csim(f["gsd"][a], f["gsd"][b][None]), t, level)[0])


def group_on(qtbot, w, threshold):
    w.group_spin.setValue(threshold)
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        qtbot.mouseClick(w.group_check, Qt.LeftButton, pos=QPoint(8, w.group_check.height() // 2))
    assert w.group_check.isChecked()


def click_arrow(qtbot, view, top_row):
    """A click on the expand arrow of a top-level row (in the Clip column, left of the name)."""
    model = view.model()
    rect = view.visualRect(model.index(top_row, 1))
    x = view.header().sectionViewportPosition(1) + view.indentation() // 2
    qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=QPoint(x, rect.center().y()))


def test_grouping_folds_near_duplicates_into_rows_that_expand(qtbot, make_window, bn2_dir):
    w = make_window()
    choose_method(qtbot, w, "paper")  # the threshold and direct_sim are the paper's
    lib = open_library(qtbot, w, bn2_dir)
    run_query(qtbot, w, bn2_dir / "dataset-2_walk_active_001.bvh")
    view, model = w.results_view, w.results_model
    flat = [r.path for r in model.rows]
    assert model.rowCount() == len(flat) == 100 and view.isColumnHidden(G)
    assert not w.group_spin.isEnabled()
    group_on(qtbot, w, 0.80)
    assert [r.path for r in model.rows] == flat  # the ranking itself is the same
    assert 10 <= model.rowCount() < 100 and not view.isColumnHidden(G) and w.group_spin.isEnabled()
    assert "in " + str(model.rowCount()) + " rows" in w.results_count.text()
    big = [k for k in range(model.rowCount()) if model.group_at(model.index(k, 0)).members]
    assert big
    for k in range(model.rowCount()):
        g = model.group_at(model.index(k, 0))
        # (the list leaves out the "dataset-2_" and ".bvh" every name of the library has)
        assert model.index(k, 1).data() == os.path.basename(g.leader.path).removeprefix("dataset-2_").removesuffix(".bvh")
        assert model.index(k, G).data() == (f"+ {len(g.members)} similar" if g.members else "")
        for m in g.members:
            assert direct_sim(lib, g.leader.row, m.row, w.session.t, w.session.level) >= 0.80 - 1e-6
    # Folded rows are hidden until the arrow is clicked; then they show under their leader.
    k = big[0]
    parent = model.index(k, 0)
    g = model.group_at(parent)
    assert not view.isExpanded(parent)
    click_arrow(qtbot, view, k)
    assert view.isExpanded(parent)
    children = [model.index(m, 1, parent) for m in range(len(g.members))]
    assert [c.data() for c in children] == [os.path.basename(m.path).removeprefix("dataset-2_").removesuffix(".bvh") for m in g.members]
    view.scrollTo(children[-1])
    assert all(not view.visualRect(c).isEmpty() for c in children)
    assert model.index(0, G, parent).data() == f"{g.member_sims[0]:.3f} to #{g.leader.rank}"
    # Re-ranking keeps the group open while the same clip leads it.
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.t_slider.setValue(52)
    new_k = next(j for j in range(model.rowCount()) if model.group_at(model.index(j, 0)).leader.path == g.leader.path)
    assert model.group_at(model.index(new_k, 0)).members and view.isExpanded(model.index(new_k, 0))
    assert not any(view.isExpanded(model.index(j, 0)) for j in range(model.rowCount()) if j != new_k)
    # Off again: the flat list, every result a row.
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        qtbot.mouseClick(w.group_check, Qt.LeftButton, pos=QPoint(8, w.group_check.height() // 2))
    assert model.rowCount() == 100 and view.isColumnHidden(G)
    assert all(model.rowCount(model.index(k, 0)) == 0 for k in range(100))


def test_a_selected_collapsed_group_exports_whole_and_a_member_plays(qtbot, make_window, bn2_dir, tmp_path):
    w = make_window()
    choose_method(qtbot, w, "paper")  # the explanation below is the paper's
    open_library(qtbot, w, bn2_dir)
    run_query(qtbot, w, bn2_dir / "dataset-2_run_normal_001.bvh")
    group_on(qtbot, w, 0.80)
    view, model = w.results_view, w.results_model
    k = next(j for j in range(model.rowCount()) if len(model.group_at(model.index(j, 0)).members) >= 2)
    g = model.group_at(model.index(k, 0))
    rect = view.visualRect(model.index(k, 3))
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=rect.center())
    assert [r.path for r in w.selected_result_rows()] == [g.leader.path]  # the row: its leader plays
    assert [c.name for c in w.player.playback.clips][1:] == [os.path.basename(g.leader.path)]
    assert w.selected_result_paths() == [r.path for r in g.rows]  # collapsed: the whole group
    dest = tmp_path / "out"
    dest.mkdir()
    w.export_selected(str(dest))
    manifest = json.loads((dest / "mocapsearch-export.json").read_text())
    assert [c["path"] for c in manifest["clips"]] == [r.path for r in g.rows]
    assert f"Exported {len(g)} clip(s)" in w.message_bar.label.text()
    # Expanded, the row is the leader alone; a folded result is picked and played by itself.
    view.expand(model.index(k, 0))
    assert w.selected_result_paths() == [g.leader.path]
    member = model.index(1, 3, model.index(k, 0))
    mrect = view.visualRect(member)
    qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=mrect.center())
    with qtbot.waitSignal(view.doubleClicked, timeout=5000):
        qtbot.mouseDClick(view.viewport(), Qt.LeftButton, pos=mrect.center())
    qtbot.waitUntil(lambda: w.player.playback.playing, timeout=WAIT)
    assert [c.name for c in w.player.playback.clips][1:] == [os.path.basename(g.members[1].path)]
    assert w.selected_result_paths() == [g.members[1].path]
    e = w.explain_panel.explanation  # "Why this result" explains the folded result
    assert e is not None and abs(e.sim - g.members[1].sim) < 1e-9
    # The selection survives a re-rank; a selected folded clip is never hidden.
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.level_slider.setValue(3)
    idx = model.index_of(g.members[1].path)
    assert idx.isValid() and view.selectionModel().isRowSelected(idx.row(), idx.parent())
    assert w.selected_result_paths() == [g.members[1].path]
    assert not idx.parent().isValid() or view.isExpanded(idx.parent())


def test_grouping_is_remembered(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.group_spin.setValue(0.85)
    w.group_check.setChecked(True)
    qtbot.waitUntil(lambda: w.session.group_threshold == 0.85, timeout=3000)
    w.close()
    w2 = make_window()
    assert w2.group_check.isChecked() and w2.group_spin.value() == 0.85
    assert w2.session.group_threshold == 0.85


def test_select_all_selects_what_qts_does_in_one_range(qtbot, make_window, bn2_dir):
    """Ctrl+A on 24,639 results took 1.5 s, Qt walking every row through the model: the view
    selects the rows shown as one range (and the members of open groups), as Qt's does, and
    reads the selection back from its ranges."""
    from PySide6.QtWidgets import QTreeView

    w = make_window()
    open_library(qtbot, w, bn2_dir)
    run_query(qtbot, w, bn2_dir / "dataset-2_run_normal_001.bvh")
    group_on(qtbot, w, 0.80)
    view, model = w.results_view, w.results_model
    grouped = [j for j in range(model.rowCount()) if model.group_at(model.index(j, 0)).members]
    assert len(grouped) >= 2
    view.expand(model.index(grouped[0], 0))  # one group open, the others folded
    view.selectAll()
    ours = sorted((i.row(), -1) if not i.parent().isValid() else (i.parent().row(), i.row())
                  for i in view.selectionModel().selectedRows())
    assert view.selected_positions() == ours
    QTreeView.selectAll(view)  # Qt's own
    theirs = sorted((i.row(), -1) if not i.parent().isValid() else (i.parent().row(), i.row())
                    for i in view.selectionModel().selectedRows())
    assert ours == theirs
    open_members = len(model.group_at(model.index(grouped[0], 0)).members)
    assert len(ours) == model.rowCount() + open_members
    # What export takes: every result (the folded groups whole, the open one by its rows).
    assert len(w.selected_clip_rows()) == len(w.session.rows)


def test_grouping_on_and_off_leaves_the_panels_their_widths(qtbot, make_window, bn2_dir):
    """At 1280×720 the count under the list ("…, in 23 rows (near-duplicates folded)") set the
    results panel's least width: the panel grew by 100 px and kept it when grouping went off."""
    w = make_window()
    w.resize(1280, 720)
    choose_method(qtbot, w, "paper")
    open_library(qtbot, w, bn2_dir)
    run_query(qtbot, w, bn2_dir / "dataset-2_wave-both-hands_active_001.bvh")
    qtbot.wait(200)
    before = (w.results_dock.width(), w.player.width())
    group_on(qtbot, w, 0.80)
    qtbot.wait(200)
    assert "near-duplicates folded" in w.results_count.text()
    assert (w.results_dock.width(), w.player.width()) == before
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.group_check.setChecked(False)
    qtbot.wait(200)
    assert (w.results_dock.width(), w.player.width()) == before


def test_the_count_says_when_nothing_was_folded(qtbot, make_window, bn2_dir):
    w = make_window()
    choose_method(qtbot, w, "paper")
    open_library(qtbot, w, bn2_dir)
    run_query(qtbot, w, bn2_dir / "dataset-2_walk_active_001.bvh")
    group_on(qtbot, w, 0.99)
    assert w.results_model.rowCount() == 100  # (no two of these are as alike as that)
    assert w.results_count.text() == ("100 of 239 clips shown, ranked by the Paper (Takebayashi et al.) method; "
                                      "none is a near-duplicate of another at Sim ≥ 0.99")
