"""Benchmark of the window: slider move to repainted results, player frame time, start-up.

Each figure is printed beside a floor measured in the same run:

* slider move -> re-ranked and repainted results list, at 3k and 30k clips, against the
  core's re-rank alone (``QueryScores.rank``) on the same rows;
* the player's frame time with four skeletons playing, against an empty canvas's;
* start-up of the window to the first drawn player frame on the demo library, against a
  bare QMainWindow shown.

Run under a display or a virtual one:

    xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_gui.py
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time

import numpy as np


def _app():
    import vispy

    vispy.use(app="pyside6")
    from PySide6.QtWidgets import QApplication

    return QApplication.instance() or QApplication(sys.argv[:1])


def _pump(app, until, timeout=60.0):
    end = time.perf_counter() + timeout
    while not until():
        app.processEvents()
        if time.perf_counter() > end:
            raise RuntimeError("timed out")


def synthetic_library(n: int, seed: int = 0):
    """A library of ``n`` rows: the demo library's real feature rows, repeated with noise."""
    from mocapsearch.app.qt_main_window import demo_library_path
    from mocapsearch.core.index import IndexTable, index_library, read_index
    from mocapsearch.core.library import Library

    tmp = tempfile.mkdtemp(prefix="mocapsearch-bench-")
    rep = index_library(demo_library_path(), index_path=os.path.join(tmp, "demo.h5"), jobs=1)
    table, _ = read_index(rep.index_path)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(table), n)
    big = table.take(idx)
    big.columns["sd"] = (big["sd"] * rng.uniform(0.8, 1.2, (n, 1, 1, 1))).astype(np.float32)
    big.columns["gsd"] = big["gsd"] * rng.uniform(0.8, 1.2, (n, 3))
    big.columns["path"] = np.array([f"clips/{k:07d}_{p}" for k, p in enumerate(big["path"])], dtype=object)
    return Library(demo_library_path(), IndexTable(big.columns), rep.index_path)


def bench_slider(app, n: int, moves: int = 30, player_visible: bool = True):
    from PySide6.QtCore import QSettings

    from mocapsearch.app.qt_main_window import QtMainWindow
    from mocapsearch.core.search import Query

    settings = QSettings(os.path.join(tempfile.mkdtemp(), "s.ini"), QSettings.IniFormat)
    w = QtMainWindow(settings)
    w.show()
    lib = synthetic_library(n)
    w.session.set_library(lib)
    w.library_model.set_library(lib)
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.loading import load_clip
    from mocapsearch.core.playback import display_clip

    scores = lib.score_row(0)
    path = os.path.join(lib.root, "walk_fast-large.bvh")
    clip = load_clip(path)
    feats = compute_features(clip)
    w._query_display = display_clip(clip, feats, "query")
    rid = w.session.next_request_id()
    w.session.set_query(Query(path, clip, feats, scores, 0, rid))
    w.player.setVisible(player_visible)
    app.processEvents()
    times = []
    shown = []
    w.ranking_shown.connect(lambda: shown.append(1))
    for k in range(moves):
        shown.clear()
        t0 = time.perf_counter()
        w.t_slider.setValue(10 + (k * 37) % 80)
        _pump(app, lambda: shown)  # coalesced, re-ranked, model reset
        w.results_view.viewport().repaint()  # the list painted and the window flushed, synchronously
        times.append(time.perf_counter() - t0)
    core = []
    for k in range(moves):
        t0 = time.perf_counter()
        scores.rank((10 + (k * 37) % 80) / 100, 4, top=w.session.top, exclude=0)
        core.append(time.perf_counter() - t0)
    w.close()
    return statistics.median(times), max(times), statistics.median(core)


def bench_player(app, seconds: float = 3.0):
    from mocapsearch.app.qt_main_window import demo_library_path
    from mocapsearch.app.qt_player import QtPlayer
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.loading import load_clip
    from mocapsearch.core.playback import display_clip

    demo = demo_library_path()
    names = ["walk_fast-large.bvh", "run_slow-small.bvh", "wave-both-hands_fast-large.bvh", "kick_slow-large.bvh"]
    clips = []
    for nm in names:
        c = load_clip(os.path.join(demo, nm))
        clips.append(display_clip(c, compute_features(c), nm))
    results = {}
    for label, shown in (("empty canvas", []), ("4 skeletons, trails", clips)):
        p = QtPlayer()
        p.resize(900, 600)
        p.show()
        p.set_clips(shown)
        p.trails_box.setChecked(bool(shown))
        draws = []
        p.canvas.events.draw.connect(lambda ev: draws.append(time.perf_counter()), position="last")
        if shown:
            p.playback.play()
            end = time.perf_counter() + seconds
            _pump(app, lambda: time.perf_counter() > end)
            frames = p.playback.frame
        else:
            # An empty canvas does not animate: force redraws as fast as they come.
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                p.canvas.scene_canvas.update()
                app.processEvents()
            frames = 0
        p.playback.pause()
        gaps = np.diff(draws)
        # Time of one draw itself: render offscreen-to-array for a clean measure.
        t0 = time.perf_counter()
        for _ in range(10):
            p.canvas.render_image()
        render = (time.perf_counter() - t0) / 10
        results[label] = (float(np.median(gaps)) if len(gaps) else float("nan"), len(draws) / seconds, render, frames)
        p.shutdown()
        p.close()
    return results


def bench_startup(app):
    from PySide6.QtCore import QSettings
    from PySide6.QtWidgets import QMainWindow

    from mocapsearch.app.qt_main_window import QtMainWindow, demo_library_path

    t0 = time.perf_counter()
    bare = QMainWindow()
    bare.resize(1400, 900)
    bare.show()
    painted = []
    bare.grab()
    app.processEvents()
    floor = time.perf_counter() - t0
    bare.close()

    settings = QSettings(os.path.join(tempfile.mkdtemp(), "s.ini"), QSettings.IniFormat)
    demo = demo_library_path()
    t0 = time.perf_counter()
    w = QtMainWindow(settings)
    w.show()
    drawn = []
    w.player.frame_drawn.connect(lambda f: drawn.append(time.perf_counter()))
    w.open_library(demo, then_query=os.path.join(demo, "wave-right-hand_slow-large.bvh"))
    _pump(app, lambda: drawn and w.player.playback.clips)
    first = drawn[0] - t0
    w.close()
    del painted
    return floor, first


def main():
    app = _app()
    from PySide6 import __version__ as pyside_version

    print(f"machine: {os.cpu_count()} cores, PySide6 {pyside_version}, numpy {np.__version__}")
    print("\nSlider move -> re-ranked, repainted results list (top 100 shown)")
    print(f"{'clips':>8}{'player':>9}{'median ms':>11}{'max ms':>9}{'core re-rank ms':>17}{'ratio':>8}")
    for n in (3000, 30000):
        for visible in (True, False):
            med, worst, core = bench_slider(app, n, player_visible=visible)
            print(f"{n:>8}{'shown' if visible else 'hidden':>9}{med * 1e3:11.2f}{worst * 1e3:9.2f}"
                  f"{core * 1e3:17.2f}{med / core:8.1f}")
    print("(with the OpenGL player in the window, Qt composes the whole window through GL on every\n"
          " repaint; under Mesa's software renderer that composition is most of the time)")
    print("\nPlayer (900x600 canvas, Mesa llvmpipe software GL here)")
    print(f"{'what':<22}{'frame interval ms':>19}{'draws/s':>9}{'one render ms':>15}")
    res = bench_player(app)
    for label, (gap, rate, render, _) in res.items():
        print(f"{label:<22}{gap * 1e3:19.2f}{rate:9.1f}{render * 1e3:15.2f}")
    e, s = res["empty canvas"], res["4 skeletons, trails"]
    print(f"4 skeletons cost {s[2] / e[2]:.2f}x an empty canvas's render")
    floor, first = bench_startup(app)
    print("\nStart-up")
    print(f"bare QMainWindow shown: {floor * 1e3:.0f} ms; MocapSearch window to first drawn player frame on the "
          f"demo library (index, query, player): {first * 1e3:.0f} ms ({first / floor:.1f}x)")


if __name__ == "__main__":
    main()
