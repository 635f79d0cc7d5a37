"""Drive the window through its states and save a screenshot of each (for review).

Run under a virtual screen:

    xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python tools/take_screenshots.py OUT_DIR [--big LIB] [--takes LIB] [--size 1280x720]

States: the demo library with a query and three results playing, ranked by the enhanced
method, its "Why this result" panel (and a close-up of it); the Method box open; the same
query ranked by the paper's method, with the paper's panel; mirror on (a row won by the
mirror image explained); a library holding broken files (failed-only filter); a broken
dropped file; an export; the tuning window of each method after a click on a cell (alone,
and over the window); near-duplicate groups with one expanded (``--takes`` a library of
repeated takes, else the demo library), and a query of that library with four results playing
and the library filtered; indexing a large library in progress (with
``--big``, e.g. ../shared/data). ``--size`` gives the window a size (a laptop's 1280x720);
by default it is sized to the screen, as on a first start.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time


def link_library(src: str, dest: str) -> str:
    """A library folder of links to the motion files of ``src``: indexed from scratch, in ``dest``."""
    for folder, _, files in os.walk(src):
        for f in files:
            if f.lower().endswith((".bvh", ".amc", ".asf")):
                rel = os.path.relpath(os.path.join(folder, f), src)
                os.makedirs(os.path.dirname(os.path.join(dest, rel)), exist_ok=True)
                os.symlink(os.path.abspath(os.path.join(folder, f)), os.path.join(dest, rel))
    return dest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="folder for the PNG files")
    p.add_argument("--big", help="a large library folder to show indexing in progress")
    p.add_argument("--takes", help="a library of repeated takes (e.g. ../shared/data/bandai-namco-2/data) "
                                   "for the near-duplicate groups; default: the demo library")
    p.add_argument("--size", help="the window's size, WIDTHxHEIGHT (e.g. 1280x720); default: sized to the screen")
    args = p.parse_args(argv)
    size = None
    if args.size:
        try:
            size = tuple(int(v) for v in args.size.lower().split("x"))
            if len(size) != 2 or min(size) <= 0:
                raise ValueError
        except ValueError:
            p.error(f"--size {args.size}: give WIDTHxHEIGHT, e.g. 1280x720")
    os.makedirs(args.out, exist_ok=True)

    import vispy

    vispy.use(app="pyside6")
    from PySide6.QtCore import QCoreApplication, QSettings, Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    from mocapsearch.app.qt_main_window import QtMainWindow, demo_library_path
    from mocapsearch.core.grouping import default_group_threshold
    from mocapsearch.core.methods import default_controls

    app = QApplication.instance() or QApplication(sys.argv[:1])
    tmp = tempfile.mkdtemp(prefix="mocapsearch-shots-")
    QCoreApplication.setOrganizationName("MocapSearchScreenshots")
    settings = QSettings(os.path.join(tmp, "settings.ini"), QSettings.IniFormat)
    os.environ["XDG_CACHE_HOME"] = os.path.join(tmp, "cache")

    def wait(pred, timeout=60.0):
        end = time.monotonic() + timeout
        while not pred():
            app.processEvents()
            time.sleep(0.01)
            if time.monotonic() > end:
                raise SystemExit(f"timed out waiting at line {sys._getframe(1).f_lineno}")

    def pause(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)

    def shot(w, name):
        pause(0.3)
        path = os.path.join(args.out, name)
        w.grab().save(path)
        print(path)

    def screen(w, name):
        """The whole screen: the window and the dialogs over it."""
        pause(0.3)
        path = os.path.join(args.out, name)
        w.screen().grabWindow(0).save(path)
        print(path)

    lib_dir = os.path.join(tmp, "demo")
    shutil.copytree(demo_library_path(), lib_dir, ignore=shutil.ignore_patterns(".mocapsearch"))
    w = QtMainWindow(settings)
    if size is not None:  # (before the first layout: the panels take their first-start shares of it)
        w.resize(*size)
    w.show()
    loaded = []
    w.library_loaded.connect(loaded.append)
    w.open_library(lib_dir)
    wait(lambda: loaded)
    ranked = []
    w.ranking_shown.connect(lambda: ranked.append(1))
    w.open_query(os.path.join(lib_dir, "wave-right-hand_slow-large.bvh"))
    wait(lambda: ranked)
    played = []
    w.players_loaded.connect(lambda: played.append(1))
    w.select_results([0, 1, 2])
    wait(lambda: played)
    w.player.trails_box.setChecked(True)
    w.player.playback.play()
    pause(1.5)
    shot(w, "1-query-and-results-playing.png")
    shot(w.explain_dock, "1b-why-this-result-enhanced.png")

    # The Method box, open; then the paper's method ranks the same query.
    w.method_combo.showPopup()
    screen(w, "1c-method-box-open.png")
    w.method_combo.hidePopup()
    ranked.clear()
    w.method_combo.setCurrentIndex(w.method_combo.findData("paper"))
    wait(lambda: ranked and w.session.method == "paper")
    pause(0.5)
    shot(w, "1d-paper-method.png")
    shot(w.explain_dock, "1e-why-this-result-paper.png")
    ranked.clear()
    w.method_combo.setCurrentIndex(w.method_combo.findData("enhanced"))
    wait(lambda: ranked and w.session.method == "enhanced")

    w.mirror_check.setChecked(True)
    pause(0.5)
    m = w.results_model
    won = next((k for k, r in enumerate(m.rows) if r.mirrored), None)
    if won is not None:  # a row the mirror image won, explained
        played.clear()
        w.select_results([won])
        wait(lambda: played)
    shot(w, "2-mirror-on.png")
    w.mirror_check.setChecked(False)

    bad = os.path.join(tmp, "broken take.bvh")
    text = open(os.path.join(lib_dir, "run_fast-small.bvh")).read().splitlines()
    text[-3] += " 12.5"
    open(bad, "w").write("\n".join(text) + "\n")
    failed = []
    w.query_failed.connect(failed.append)
    w.open_paths([bad])
    wait(lambda: failed)
    shot(w, "3-broken-file-dropped.png")

    dest = os.path.join(tmp, "export")
    os.makedirs(dest)
    shutil.copy2(os.path.join(lib_dir, w.results_model.rows[0].path), dest)
    w.export_selected(dest)
    shot(w, "4-export-done.png")

    open(os.path.join(lib_dir, "empty.bvh"), "wb").close()
    open(os.path.join(lib_dir, "cut.bvh"), "w").write(open(os.path.join(lib_dir, "bow_fast-small.bvh")).read()[:5000])
    loaded.clear()
    w.open_library(lib_dir)
    wait(lambda: loaded)
    w.failed_only.setChecked(True)
    w.library_view.selectRow(0)  # (the whole of why it failed, under the list)
    shot(w, "5-library-with-failed-files.png")
    w.failed_only.setChecked(False)

    # Tools → Tuning…: the grid of the demo library, then a click on the cell t = 0.3, L = 3;
    # then the paper's method: its grid is computed, a click on t = 0.3, L = 2.
    wait(lambda: w.session.query is not None and not w.active_workers())
    w.tuning_action.trigger()
    view = w.tuning_dialog.view
    wait(lambda: view.grid is not None)
    QTest.mouseClick(view.plot_widget.viewport(), Qt.LeftButton, Qt.NoModifier, view.cell_center(3, 3))
    wait(lambda: w.session.t == 0.3 and w.session.level == 3)
    shot(w.tuning_dialog, "6-tuning-enhanced.png")
    screen(w, "6-tuning-beside-the-window.png")
    w.method_combo.setCurrentIndex(w.method_combo.findData("paper"))
    wait(lambda: view.grid is not None and view.grid_method == "paper")
    QTest.mouseClick(view.plot_widget.viewport(), Qt.LeftButton, Qt.NoModifier, view.cell_center(3, 2))
    wait(lambda: w.session.t == 0.3 and w.session.level == 2)
    shot(w.tuning_dialog, "6b-tuning-paper.png")
    w.tuning_dialog.close()
    w.method_combo.setCurrentIndex(w.method_combo.findData("enhanced"))

    # Near-duplicate groups: a walk query at the enhanced method's defaults, grouping at its
    # default threshold (core.grouping.GROUP_THRESHOLDS), the first group expanded.
    takes = lib_dir
    if args.takes:
        takes = link_library(args.takes, os.path.join(tmp, "takes"))
        loaded.clear()
        w.open_library(takes)
        wait(lambda: loaded, timeout=300)
    walk = next(p for p in sorted(w.session.library.paths) if "walk_" in p and "turn" not in p)
    w.session.set_controls(t=default_controls("enhanced")[0], level=default_controls("enhanced")[1])
    ranked.clear()
    w.open_query(os.path.join(takes, walk))
    wait(lambda: ranked and w.session.query is not None
         and w.session.library.paths[w.session.query.library_row] == walk)
    w.group_spin.setValue(default_group_threshold("enhanced"))
    w.group_check.setChecked(True)
    wait(lambda: w.results_model.rowCount() < len(w.results_model.rows))
    m = w.results_model
    first = next(k for k in range(m.rowCount()) if m.group_at(m.index(k, 0)).members)
    w.results_view.expand(m.index(first, 0))
    played.clear()
    w.select_results([first])
    wait(lambda: played)
    shot(w, "7-near-duplicate-groups.png")
    w.group_check.setChecked(False)
    wait(lambda: w.results_model.rowCount() == len(w.results_model.rows))
    # The same query with four results playing (four labels above the skeletons), then the
    # library filtered by the query's action.
    played.clear()
    w.select_results([0, 1, 2, 3])
    wait(lambda: played)
    pause(0.5)
    shot(w, "7b-four-results-playing.png")
    action = os.path.basename(walk).split("_")[1 if os.path.basename(walk).startswith("dataset") else 0]
    w.library_filter.setText(action)
    shot(w, "7c-library-filtered.png")
    w.library_filter.clear()

    if args.big:
        # A fresh view of the big library (links to its files), so it is indexed from scratch.
        big = link_library(args.big, os.path.join(tmp, "big"))
        loaded.clear()
        w.open_library(big)
        wait(lambda: w.progress_bar.maximum() > 0 and w.progress_bar.value() > 30)
        shot(w, "8-indexing-in-progress.png")
        w.cancel_indexing()
        wait(lambda: loaded, timeout=120)
        shot(w, "9-indexing-cancelled.png")
    w.close()
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
