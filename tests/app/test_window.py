"""The main window under a real X server (Xvfb) with real OpenGL: what a user does."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
from PySide6.QtCore import QMimeData, QPointF, Qt, QTimer, QUrl
from PySide6.QtGui import QDragEnterEvent, QDropEvent
from PySide6.QtWidgets import QApplication


from ..conftest import BN2, need

WAIT = 30_000


def open_library(qtbot, w, root):
    with qtbot.waitSignal(w.library_loaded, timeout=WAIT):
        w.open_library(str(root))
    return w.session.library


def run_query(qtbot, w, path):
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.open_query(str(path))


def choose_method(qtbot, w, method):
    """Pick a method in the results' Method box, as a user does; returns once it has ranked."""
    combo = w.method_combo
    k = combo.findData(method)
    assert k >= 0
    if w.session.query is not None and w.session.method != method:
        with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
            combo.setCurrentIndex(k)
    else:
        combo.setCurrentIndex(k)
    assert w.session.method == method and combo.currentText() == combo.itemText(k)


def drop(w, paths):
    """A real drag-enter + drop of local files on the window, as a file manager sends them."""
    mime = QMimeData()
    mime.setUrls([QUrl.fromLocalFile(str(p)) for p in paths])
    pos = QPointF(w.width() / 2, w.height() / 2)
    enter = QDragEnterEvent(pos.toPoint(), Qt.CopyAction, mime, Qt.LeftButton, Qt.NoModifier)
    QApplication.sendEvent(w, enter)
    assert enter.isAccepted()
    ev = QDropEvent(pos, Qt.CopyAction, mime, Qt.LeftButton, Qt.NoModifier)
    QApplication.sendEvent(w, ev)
    assert ev.isAccepted()


def shown_paths(w):
    return [r.path for r in w.results_model.rows]


def test_dropping_a_clip_runs_a_query_and_fills_the_results(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    assert w.library_model.rowCount() == len(lib) == 44
    query = demo_lib / "kick_fast-large.bvh"
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        drop(w, [query])
    assert w.session.query.library_row == lib.row_of("kick_fast-large.bvh")
    paths = shown_paths(w)
    assert len(paths) == 43 and "kick_fast-large.bvh" not in paths  # every other clip, not itself
    assert paths[0].startswith("kick_")  # its own kind first
    assert "kick_fast-large" in w.query_label.text()


def test_dropping_a_folder_opens_it_as_a_library(qtbot, make_window, demo_lib, tmp_path):
    w = make_window()
    other = tmp_path / "other"
    other.mkdir()
    for name in ("walk_slow-small.bvh", "run_fast-large.bvh", "jump_slow-large.bvh"):
        shutil.copy2(demo_lib / name, other / name)
    with qtbot.waitSignal(w.library_loaded, timeout=WAIT):
        drop(w, [other])
    assert sorted(w.session.library.paths) == ["jump_slow-large.bvh", "run_fast-large.bvh", "walk_slow-small.bvh"]
    assert str(other) in w.recent_libraries()


def test_sliders_rerank_exactly_as_the_core(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    q = w.session.query
    top = w.session.top
    seen_orders = set()
    for t_val, level in ((0, 0), (100, 6), (25, 2), (80, 5)):
        with qtbot.waitSignal(w.ranking_shown, timeout=5000):
            w.t_slider.setValue(t_val)
            w.level_slider.setValue(level)
        expected = [w.session.library.paths[i]
                    for i in q.scores.rank(t_val / 100, level, top=top, exclude=q.library_row)]
        assert shown_paths(w) == expected
        assert w.session.t == t_val / 100 and w.session.level == level
        seen_orders.add(tuple(expected))
        # The Sim column shows the core's numbers.
        s = q.scores.scores(t_val / 100, level)[0]
        assert [round(r.sim, 9) for r in w.results_model.rows] == \
            [round(float(s[w.session.library.row_of(p)]), 9) for p in expected]
    assert len(seen_orders) > 1  # the controls really reorder


def test_a_burst_of_slider_moves_reranks_once(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    count = []
    w.ranking_shown.connect(lambda: count.append(1))
    for v in range(0, 101, 5):  # 21 moves in one go, as a drag delivers them
        w.t_slider.setValue(v)
    qtbot.waitUntil(lambda: len(count) >= 1, timeout=5000)
    qtbot.wait(100)
    assert len(count) == 1
    assert w.session.t == 1.0


def test_mirror_and_top_n(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_fast-large.bvh")
    plain = {r.path: r.sim for r in w.results_model.rows}
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.mirror_check.setChecked(True)
    mirrored = {r.path: r.sim for r in w.results_model.rows}
    assert all(mirrored[p] >= plain[p] - 1e-12 for p in plain)
    left = [r for r in w.results_model.rows if r.path.startswith("wave-left-hand")]
    assert any(r.mirrored for r in left)  # the left-hand waves match by the mirror image
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.top_spin.setValue(5)
    assert w.results_model.rowCount() == 5


def test_a_broken_dropped_file_shows_a_message_and_changes_nothing(qtbot, make_window, demo_lib, tmp_path):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "bow_slow-large.bvh")
    before_rows = shown_paths(w)
    before_query = w.session.query
    bad = tmp_path / "broken take.bvh"
    text = (demo_lib / "run_fast-small.bvh").read_text().splitlines()
    text[-3] = text[-3] + " 12.5"  # one value too many on a frame line
    bad.write_text("\n".join(text) + "\n")
    with qtbot.waitSignal(w.query_failed, timeout=WAIT) as blocker:
        drop(w, [bad])
    msg = blocker.args[0]
    assert "broken take.bvh" in msg and f":{len(text) - 2}:" in msg and "values" in msg
    assert w.message_bar.isVisible() and w.message_bar.level == "error"
    assert "broken take.bvh" in w.message_bar.label.text()
    assert w.session.query is before_query and shown_paths(w) == before_rows
    # Not a motion file at all:
    note = tmp_path / "notes.txt"
    note.write_text("hello")
    drop(w, [note])
    assert "not a motion file" in w.message_bar.label.text()
    assert shown_paths(w) == before_rows


def test_export_writes_files_and_manifest_and_never_overwrites(qtbot, make_window, demo_lib, tmp_path):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "jump_fast-small.bvh")
    w.select_results([0, 1, 2])
    chosen = w.selected_result_paths()
    assert len(chosen) == 3
    dest = tmp_path / "export dir"
    dest.mkdir()
    (dest / chosen[0]).write_text("do not touch")
    written = w.export_selected(str(dest))
    assert len(written) == 4
    assert (dest / chosen[0]).read_text() == "do not touch"
    stem, ext = os.path.splitext(chosen[0])
    assert (dest / f"{stem} (2){ext}").read_bytes() == (demo_lib / chosen[0]).read_bytes()
    for p in chosen[1:]:
        assert (dest / p).read_bytes() == (demo_lib / p).read_bytes()
    manifest = json.loads((dest / "mocapsearch-export.json").read_text())
    assert manifest["t"] == w.session.t and manifest["level"] == w.session.level
    assert manifest["method"] == w.session.method == "enhanced"
    assert manifest["query"].endswith("jump_fast-small.bvh")
    assert [c["path"] for c in manifest["clips"]] == chosen
    assert w.message_bar.label.text() == (
        f"Exported 3 clip(s) and mocapsearch-export.json to {dest}; 1 renamed to avoid overwriting: {stem} (2){ext}")


def test_background_indexing_keeps_the_window_responsive_and_can_be_cancelled(qtbot, make_window, tmp_path):
    src = need(BN2) / "data"
    lib_dir = tmp_path / "big"
    lib_dir.mkdir()
    # 480 real clips: long enough to watch the event loop while it runs.
    for k, p in enumerate(sorted(src.glob("*.bvh"))):
        for copy in range(2):
            os.symlink(p, lib_dir / f"{copy}_{p.name}")
    w = make_window()
    ticks_while_indexing = []
    timer = QTimer()
    timer.setInterval(20)
    timer.timeout.connect(lambda: "index" in w._workers and ticks_while_indexing.append(time.perf_counter()))
    timer.start()
    w.open_library(str(lib_dir))
    assert w.cancel_button.isVisible() and w.progress_bar.isVisible()
    qtbot.waitUntil(lambda: w.progress_bar.maximum() > 0 and w.progress_bar.value() >= 20, timeout=WAIT)
    # The window answers while the worker indexes: the filter box takes typing.
    qtbot.keyClicks(w.library_filter, "walk")
    assert w.library_filter.text() == "walk"
    with qtbot.waitSignal(w.library_loaded, timeout=WAIT):
        qtbot.mouseClick(w.cancel_button, Qt.LeftButton)
    timer.stop()
    # A timer of the event loop kept firing while indexing ran (it could not, were the
    # indexing on the UI thread); no wall-clock bound is asserted: CI machines are noisy.
    assert len(ticks_while_indexing) >= 5
    lib = w.session.library
    assert 0 < len(lib) < 480  # cancelled part way; what was done is kept
    assert "cancelled" in w.status_label.text()
    assert not w.cancel_button.isVisible()


def test_failed_files_are_listed_in_the_library(qtbot, make_window, demo_lib):
    (demo_lib / "empty.bvh").write_bytes(b"")
    (demo_lib / "cut.bvh").write_text((demo_lib / "bow_fast-small.bvh").read_text()[:5000])
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    assert len(lib.failures()) == 2
    assert "could not be indexed" in w.message_bar.label.text()
    name_width = w.library_view.columnWidth(0)
    w.failed_only.setChecked(True)
    assert w.library_proxy.rowCount() == 2
    names = {w.library_proxy.index(r, 0).data() for r in range(2)}
    assert names == {"empty", "cut"}  # (the ".bvh" every name has is left out)
    reasons = {w.library_proxy.index(r, 0).data(Qt.ToolTipRole) for r in range(2)}
    assert any("empty" in r for r in reasons) and any("MOTION" in r or "ends" in r for r in reasons)
    # With "Failed only", the name and the reason are what is on screen.
    shown = [c for c in range(w.library_model.columnCount()) if not w.library_view.isColumnHidden(c)]
    assert shown == [0, 7]
    status = {w.library_proxy.index(r, 7).data() for r in range(2)}
    assert all(s.startswith("failed: ") for s in status) and any("empty" in s for s in status)
    # Unticked, names have their room back (fitted to the two failures, they were cut short).
    assert w.library_view.columnWidth(0) < name_width
    w.failed_only.setChecked(False)
    assert w.library_view.columnWidth(0) == name_width


def test_the_failure_note_survives_the_query_rerun_on_reopening(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_slow-small.bvh")
    (demo_lib / "empty.bvh").write_bytes(b"")
    old_query = w.session.query
    w.open_library(str(demo_lib))  # reopening re-runs the query
    qtbot.waitUntil(lambda: w.session.query is not None and w.session.query is not old_query
                    and w.results_model.rowCount() > 0,
                    timeout=WAIT)
    assert w.message_bar.isVisible() and "could not be indexed" in w.message_bar.label.text()


def test_a_clean_library_clears_the_last_library_s_failure_note(qtbot, make_window, demo_lib, tmp_path):
    (demo_lib / "empty.bvh").write_bytes(b"")
    w = make_window()
    open_library(qtbot, w, demo_lib)
    assert w.message_bar.isVisible() and "could not be indexed" in w.message_bar.label.text()
    clean = tmp_path / "clean"
    clean.mkdir()
    shutil.copy2(demo_lib / "walk_slow-small.bvh", clean / "walk_slow-small.bvh")
    open_library(qtbot, w, clean)
    assert not w.message_bar.isVisible()


def test_find_similar_from_the_library_browser(qtbot, make_window, demo_lib):
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    w.library_filter.setText("raise-up-left")
    assert w.library_proxy.rowCount() == 4
    w.library_view.selectRow(0)
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        qtbot.mouseClick(w.find_similar_button, Qt.LeftButton)
    q = w.session.query
    assert lib.paths[q.library_row].startswith("raise-up-left-hand")
    assert lib.paths[q.library_row] not in shown_paths(w)


def test_selected_results_play_beside_the_query(qtbot, make_window, demo_lib):
    w = make_window()
    choose_method(qtbot, w, "paper")  # the explanation below is the paper's
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_slow-large.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1])
    pb = w.player.playback
    assert len(pb.clips) == 3 and pb.clips[0].name == "walk_slow-large.bvh"
    start = pb.frame
    with qtbot.waitSignal(w.player.frame_drawn, timeout=5000):
        w.player.toggle_play()
    qtbot.wait(600)
    assert pb.frame != start
    img = w.player.canvas.render_image()
    bg = img[0, 0, :3].astype(int)
    differs = np.abs(img[..., :3].astype(int) - bg).sum(axis=-1) > 60
    assert differs.sum() > 500  # skeletons, grid and labels were drawn
    # The explanation panel explains the current result.
    e = w.explain_panel.explanation
    assert e is not None and abs(e.sim - w.results_model.rows[0].sim) < 1e-9


def test_settings_persist(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    w.t_slider.setValue(30)
    w.level_slider.setValue(2)
    # (Both: L = 2 is already the enhanced method's default.)
    qtbot.waitUntil(lambda: (w.session.t, w.session.level) == (0.3, 2), timeout=3000)
    w.close()
    w2 = make_window()
    assert w2.t_slider.value() == 30 and w2.level_slider.value() == 2
    assert w2.recent_libraries()[0] == str(demo_lib)


def test_gui_screenshot_command(tmp_path, demo_lib):
    """`mocapsearch gui --screenshot` opens, loads, queries, draws, saves the whole window, exits 0."""
    import subprocess
    import sys

    from PySide6.QtGui import QImage

    out = tmp_path / "shot.png"
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"), XDG_CACHE_HOME=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", "gui", "--library", str(demo_lib),
                        "--query", str(demo_lib / "wave-both-hands_slow-large.bvh"), "--screenshot", str(out)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    img = QImage(str(out))
    assert img.width() >= 800 and img.height() >= 500
    # Not blank: the dark player area and the light panels are both there, and many colours.
    colours = {img.pixel(x, y) for x in range(0, img.width(), 7) for y in range(0, img.height(), 7)}
    assert len(colours) > 50
    bad = subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", "gui", "--library", str(demo_lib),
                          "--query", str(demo_lib / "README.md"), "--screenshot", str(tmp_path / "x.png")],
                         capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_player_settings_persist(qtbot, make_window, demo_lib):
    w = make_window()
    w.player.speed_combo.setCurrentIndex(w.player.speed_combo.findData(2.0))
    w.player.trails_box.setChecked(True)
    w.player.loop_box.setChecked(False)
    w.close()
    w2 = make_window()
    assert w2.player.playback.speed == 2.0 and not w2.player.playback.loop
    assert w2.player.trails_box.isChecked() and w2.player.loop_box.isChecked() is False


def test_first_start_opens_the_demo_library_with_a_query(tmp_path):
    import subprocess
    import sys

    from mocapsearch.app.qt_main_window import demo_library_path

    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"), XDG_CACHE_HOME=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", "gui", "--screenshot", str(tmp_path / "s.png")],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    assert f"library: {demo_library_path()};" in p.stdout
    assert "wave-right-hand_slow-large.bvh" in p.stdout and "43 results shown" in p.stdout


def test_keyboard_shortcuts_drive_the_player(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "run_slow-large.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0])
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5000)
    w.results_view.setFocus()
    pb = w.player.playback
    assert not pb.playing
    qtbot.keyClick(w.results_view, Qt.Key_Space)
    assert pb.playing
    qtbot.keyClick(w.results_view, Qt.Key_Space)
    assert not pb.playing
    f = pb.frame
    qtbot.keyClick(w.results_view, Qt.Key_Right)
    assert pb.frame == f + 1
    qtbot.keyClick(w.results_view, Qt.Key_Left)
    assert pb.frame == f
    shortcuts = {a.shortcut().toString() for a in w.actions()}
    assert {"Ctrl+O", "Ctrl+E", "Ctrl+Q", "Ctrl+F", "Space", "Right", "Left"} <= shortcuts


def test_double_click_plays_that_result_beside_the_query(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "kick_slow-small.bvh")
    view = w.results_view
    rect = view.visualRect(w.results_model.index(2, 1))
    # A real double-click arrives as a click, then the double-click event.
    qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=rect.center())
    with qtbot.waitSignal(view.doubleClicked, timeout=5000):
        qtbot.mouseDClick(view.viewport(), Qt.LeftButton, pos=rect.center())
    qtbot.waitUntil(lambda: w.player.playback.playing, timeout=5000)
    names = [c.name for c in w.player.playback.clips]
    assert names == ["kick_slow-small.bvh", os.path.basename(w.results_model.rows[2].path)]


def test_the_row_the_user_is_on_stays_in_sight_after_a_re_rank(qtbot, make_window, demo_lib):
    """After a t move the selected clip fell to a place off-screen: the player and the
    explanation showed a clip with no row to be seen, and Export took it."""
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "wave-right-hand_slow-large.bvh")
    view, q = w.results_view, w.session.query
    top = w.session.top
    # The clip shown near the top at t = 0.5 that falls furthest by t = 0 (global only).
    now = [w.session.library.paths[i] for i in q.scores.rank(w.session.t, w.session.level, top=top,
                                                             exclude=q.library_row)]
    later = [w.session.library.paths[i] for i in q.scores.rank(0.0, w.session.level, top=top,
                                                               exclude=q.library_row)]
    k = max(range(5), key=lambda i: later.index(now[i]))
    assert later.index(now[k]) >= 20  # (far below the rows in view)
    w.select_results([k])
    assert view.viewport().rect().intersects(view.visualRect(view.currentIndex()))
    with qtbot.waitSignal(w.ranking_shown, timeout=5000):
        w.t_slider.setValue(0)
    idx = view.currentIndex()
    assert w.results_model.row_at(idx).path == now[k] and idx.row() == later.index(now[k])
    assert view.viewport().rect().intersects(view.visualRect(idx))  # scrolled to it
