"""Benchmark of the window: slider move to repainted results, player frame time, start-up.

Each figure is printed beside a floor measured in the same run:

* slider move -> re-ranked list painted (the event loop left to do it, nothing forced), at
  3k and 30k clips, with the player shown, hidden, and with a result selected (the explain
  panel follows), against the core's re-rank alone (``QueryScores.rank``) and against the
  same window's floor: one label changed and painted, i.e. one composition of the window;
* that composition alone in a bare 1560x940 window: raster, and with a QOpenGLWidget (a
  vispy canvas) shown or hidden in it (Qt then composes the whole window through OpenGL;
  under Mesa's software renderer that is most of a slider move's time);
* the player's frame time with four skeletons playing, against an empty canvas's, and the
  same four playing inside the main window (each frame also composes the window);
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


class _Paints:
    """Counts the paint events a widget gets (an event filter)."""

    def __init__(self, widget):
        from PySide6.QtCore import QEvent, QObject

        class F(QObject):
            def eventFilter(f, obj, ev):  # noqa: N805
                if ev.type() == QEvent.Paint:
                    self.count += 1
                return False

        self.count = 0
        self._filter = F()
        widget.installEventFilter(self._filter)


def _drain(app, n=5):
    for _ in range(n):
        app.processEvents()


def bench_slider(app, n: int, moves: int = 30, player_visible: bool = True, selected: bool = False):
    """Median and worst time from a t slider move to the re-ranked list painted (and the
    window flushed), with the same window's floor: a label's text changed and painted.

    Nothing is forced: the time runs until the list's viewport has been painted after the
    ranking was shown, as the event loop does it for a user's drag."""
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
    _drain(app, 20)
    if selected:  # a selected result: the explain panel follows every re-rank
        w.select_results([2])
        _pump(app, lambda: not w._workers)
        _drain(app, 20)
    times = []
    shown = []
    list_paints = _Paints(w.results_view.viewport())
    at_shown = [None]

    def on_shown():
        shown.append(1)
        at_shown[0] = list_paints.count

    w.ranking_shown.connect(on_shown)
    for k in range(moves):
        shown.clear()
        t0 = time.perf_counter()
        w.t_slider.setValue(10 + (k * 37) % 80)
        _pump(app, lambda: shown and list_paints.count > at_shown[0])
        times.append(time.perf_counter() - t0)
        _drain(app)
    # The floor: one small widget of this window changed and painted (one composition of
    # the window, through OpenGL when a QOpenGLWidget is in it).
    label_paints = _Paints(w.results_count)
    floor = []
    for k in range(moves):
        before = label_paints.count
        t0 = time.perf_counter()
        w.results_count.setText(f"floor {k}")
        _pump(app, lambda: label_paints.count > before)
        floor.append(time.perf_counter() - t0)
        _drain(app)
    core = []
    for k in range(moves):
        t0 = time.perf_counter()
        scores.rank((10 + (k * 37) % 80) / 100, 4, top=w.session.top, exclude=0)
        core.append(time.perf_counter() - t0)
    w.close()
    _drain(app)
    return statistics.median(times), max(times), statistics.median(floor), statistics.median(core)


def bench_gl_floor(app):
    """One small widget changed and painted in a 1560x940 window: raster only, and with a
    QOpenGLWidget (a vispy canvas) in the window, shown and hidden."""
    from PySide6.QtWidgets import QLabel, QMainWindow, QVBoxLayout, QWidget
    from vispy import scene

    out = {}
    for label, gl, hidden in (("raster window", False, False), ("GL widget shown", True, False),
                              ("GL widget hidden", True, True)):
        w = QMainWindow()
        c = QWidget()
        lay = QVBoxLayout(c)
        lab = QLabel("x")
        lay.addWidget(lab)
        canvas = None
        if gl:
            canvas = scene.SceneCanvas(show=False, parent=c)
            lay.addWidget(canvas.native, 1)
        w.setCentralWidget(c)
        w.resize(1560, 940)
        w.show()
        end = time.perf_counter() + 0.5
        _pump(app, lambda: time.perf_counter() > end)
        if hidden:
            canvas.native.hide()
        _drain(app, 10)
        paints = _Paints(lab)
        ts = []
        for k in range(30):
            before = paints.count
            t0 = time.perf_counter()
            lab.setText(str(k))
            _pump(app, lambda: paints.count > before)
            ts.append(time.perf_counter() - t0)
            _drain(app)
        out[label] = statistics.median(ts)
        if canvas is not None:
            canvas.close()
        w.close()
        _drain(app)
    return out


def _four_demo_clips():
    """The four demo clips both player figures play, ready for the player."""
    from mocapsearch.app.qt_main_window import demo_library_path
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.loading import load_clip
    from mocapsearch.core.playback import display_clip

    demo = demo_library_path()
    names = ["walk_fast-large.bvh", "run_slow-small.bvh", "wave-both-hands_fast-large.bvh", "kick_slow-large.bvh"]
    out = []
    for nm in names:
        c = load_clip(os.path.join(demo, nm))
        out.append(display_clip(c, compute_features(c), nm))
    return out


def bench_player(app, seconds: float = 3.0):
    from mocapsearch.app.qt_player import QtPlayer

    clips = _four_demo_clips()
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


def bench_player_in_window(app, seconds: float = 3.0):
    """Four skeletons with trails playing in the main window's player: each frame also
    composes the whole window. Returns (median frame interval, draws/s, canvas size)."""
    from PySide6.QtCore import QSettings

    from mocapsearch.app.qt_main_window import QtMainWindow

    clips = _four_demo_clips()
    settings = QSettings(os.path.join(tempfile.mkdtemp(), "s.ini"), QSettings.IniFormat)
    w = QtMainWindow(settings)
    w.show()
    end = time.perf_counter() + 0.5
    _pump(app, lambda: time.perf_counter() > end)
    p = w.player
    p.set_clips(clips)
    p.trails_box.setChecked(True)
    draws = []
    p.canvas.events.draw.connect(lambda ev: draws.append(time.perf_counter()), position="last")
    p.playback.play()
    end = time.perf_counter() + seconds
    _pump(app, lambda: time.perf_counter() > end)
    p.playback.pause()
    size = tuple(p.canvas.scene_canvas.size)
    w.close()
    _drain(app)
    return float(np.median(np.diff(draws))), len(draws) / seconds, size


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
    print("\nSlider move -> re-ranked list painted and flushed (top 100 shown; nothing forced)")
    print(f"{'clips':>8}{'player':>9}{'selected':>10}{'median ms':>11}{'max ms':>9}{'floor ms':>10}"
          f"{'core re-rank ms':>17}")
    for n, visible, selected in ((3000, True, False), (3000, False, False), (3000, True, True),
                                 (30000, True, False), (30000, False, False)):
        med, worst, floor, core = bench_slider(app, n, player_visible=visible, selected=selected)
        print(f"{n:>8}{'shown' if visible else 'hidden':>9}{'a row' if selected else '-':>10}{med * 1e3:11.2f}"
              f"{worst * 1e3:9.2f}{floor * 1e3:10.2f}{core * 1e3:17.2f}")
    print("(floor: a label of the same window changed and painted: one composition of the whole\n"
          " window, through OpenGL because the player's QOpenGLWidget is in it)")
    print("\nOne small widget repainted in a 1560x940 window (Qt's composition floor)")
    for label, v in bench_gl_floor(app).items():
        print(f"  {label:<20}{v * 1e3:8.2f} ms")
    print("\nPlayer (900x600 canvas, Mesa llvmpipe software GL here)")
    print(f"{'what':<22}{'frame interval ms':>19}{'draws/s':>9}{'one render ms':>15}")
    res = bench_player(app)
    for label, (gap, rate, render, _) in res.items():
        print(f"{label:<22}{gap * 1e3:19.2f}{rate:9.1f}{render * 1e3:15.2f}")
    e, s = res["empty canvas"], res["4 skeletons, trails"]
    print(f"4 skeletons cost {s[2] / e[2]:.2f}x an empty canvas's render")
    gap, rate, size = bench_player_in_window(app)
    print(f"4 skeletons, trails, in the main window ({size[0]}x{size[1]} canvas): frame interval "
          f"{gap * 1e3:.2f} ms, {rate:.1f} draws/s (each frame composes the whole window)")
    floor, first = bench_startup(app)
    print("\nStart-up")
    print(f"bare QMainWindow shown: {floor * 1e3:.0f} ms; MocapSearch window to first drawn player frame on the "
          f"demo library (index, query, player): {first * 1e3:.0f} ms ({first / floor:.1f}x)")


if __name__ == "__main__":
    main()
