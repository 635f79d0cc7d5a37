"""Benchmark of the window: slider move to repainted results, player frame time, start-up.

The window figures are measured for two ways of showing the player (``qt_player``'s view
modes): "gl", vispy's QOpenGLWidget in the window (Qt then composes the whole window through
OpenGL), and "image", the canvas drawn into its framebuffer object by a hidden widget and its
pixels read back and painted by a plain widget (the window stays a raster window);
``BENCH_MODES=gl,image,native`` adds "native", vispy's widget as a native child window. The
default this machine gets is printed first.

Each figure is printed beside a floor measured in the same run:

* slider move -> re-ranked list painted (the event loop left to do it, nothing forced), at
  3k and 30k clips, with the player shown, hidden, and with a result selected (the explain
  panel follows), against the core's re-rank alone (``QueryScores.rank``) and against the
  same window's floor: one label changed and painted, i.e. one composition of the window;
* that composition alone in a bare 1560x940 window: raster, with a QOpenGLWidget (a vispy
  canvas) shown or hidden in it (Qt then composes the whole window through OpenGL; under
  Mesa's software renderer that is most of a slider move's time), and with the "image" mode's
  player view in it;
* the player's frame time with four skeletons playing, against an empty canvas's, and the
  same four playing inside the main window (each frame also composes the window): at the
  player's 16 ms ticks, and with the ticks unthrottled (a frame as soon as the last one is
  drawn: the frame's whole cost); in "image" mode, one frame's draw with and without the
  read-back of its pixels;
* start-up of the window to the first drawn player frame on the demo library, against a
  bare QMainWindow shown (each view mode in a process of its own).

Run under a display or a virtual one:

    xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_gui.py [--only slider,floor,player,window,startup]
"""

from __future__ import annotations

import contextlib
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


#: The player's view modes measured (``BENCH_MODES=gl,image,native`` adds the native child).
MODES = tuple(os.environ.get("BENCH_MODES", "gl,image").split(","))


@contextlib.contextmanager
def view_mode(mode: str):
    """Players made inside show their canvas this way (``qt_player.VIEW_MODE_ENV``)."""
    from mocapsearch.app.qt_player import VIEW_MODE_ENV

    old = os.environ.get(VIEW_MODE_ENV)
    os.environ[VIEW_MODE_ENV] = mode
    try:
        yield
    finally:
        if old is None:
            del os.environ[VIEW_MODE_ENV]
        else:
            os.environ[VIEW_MODE_ENV] = old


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
    """One small widget changed and painted in a 1560x940 window: raster only, with a
    QOpenGLWidget (a vispy canvas) in the window, shown, hidden and made a native child
    window, and with the "image" mode's player view (a plain widget painting a hidden
    canvas' frames)."""
    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QLabel, QMainWindow, QVBoxLayout, QWidget
    from vispy import scene

    from mocapsearch.app.qt_player import SkeletonCanvas

    out = {}
    for label, gl, hidden in (("raster window", False, False), ("GL widget shown", True, False),
                              ("GL widget hidden", True, True), ("GL widget native", "native", False),
                              ("image view shown", "image", False)):
        w = QMainWindow()
        c = QWidget()
        lay = QVBoxLayout(c)
        lab = QLabel("x")
        lay.addWidget(lab)
        canvas = None
        if gl == "image":
            canvas = SkeletonCanvas(parent=c, mode="image")
            lay.addWidget(canvas.native, 1)
        elif gl:
            canvas = scene.SceneCanvas(show=False, parent=c)
            if gl == "native":
                canvas.native.setAttribute(Qt.WA_NativeWindow)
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


def _frame_intervals(app, p, seconds: float, unthrottled: bool):
    """Median interval between drawn frames of ``p`` playing for ``seconds``, and draws/s.

    unthrottled: the animation timer fires as often as the event loop lets it (the player
    still waits for the last frame to be drawn), so the interval is a frame's whole cost."""
    draws = []

    def on_draw(ev):
        draws.append(time.perf_counter())

    p.canvas.events.draw.connect(on_draw, position="last")
    p.timer.setInterval(1 if unthrottled else p.TICK_MS)
    p.playback.play()
    end = time.perf_counter() + seconds
    _pump(app, lambda: time.perf_counter() > end)
    p.playback.pause()
    p.timer.setInterval(p.TICK_MS)
    p.canvas.events.draw.disconnect(on_draw)
    _drain(app)
    gaps = np.diff(draws)
    return (float(np.median(gaps)) if len(gaps) else float("nan")), len(draws) / seconds


def _draw_split(app, p, repeat: int = 20):
    """In "image" mode: one frame drawn into the hidden canvas' framebuffer (finished), and
    the same frame drawn and read back into a QImage (what each shown frame costs)."""
    from vispy.gloo import gl

    sc = p.canvas.scene_canvas
    native = sc.native
    draw, grab = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        native.makeCurrent()
        sc.events.draw(region=None)
        sc.context.flush_commands()
        gl.glFinish()
        native.doneCurrent()
        draw.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        p.canvas.native.draw_now()
        grab.append(time.perf_counter() - t0)
    return statistics.median(draw), statistics.median(grab)


def bench_player(app, mode: str, seconds: float = 3.0):
    from mocapsearch.app.qt_player import QtPlayer

    clips = _four_demo_clips()
    results = {}
    for label, shown in (("empty canvas", []), ("4 skeletons, trails", clips)):
        p = QtPlayer(view_mode=mode)
        p.resize(900, 600)
        p.show()
        p.set_clips(shown)
        p.trails_box.setChecked(bool(shown))
        end = time.perf_counter() + 0.3
        _pump(app, lambda: time.perf_counter() > end)
        if shown:
            gap, rate = _frame_intervals(app, p, seconds, unthrottled=False)
            free, _ = _frame_intervals(app, p, seconds, unthrottled=True)
        else:
            # An empty canvas does not animate: force redraws as fast as they come.
            draws = []
            p.canvas.events.draw.connect(lambda ev: draws.append(time.perf_counter()), position="last")
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                p.canvas.scene_canvas.update()
                app.processEvents()
            gaps = np.diff(draws)
            gap = free = float(np.median(gaps)) if len(gaps) else float("nan")
            rate = len(draws) / seconds
        # Time of one draw itself: render offscreen-to-array for a clean measure.
        t0 = time.perf_counter()
        for _ in range(10):
            p.canvas.render_image()
        render = (time.perf_counter() - t0) / 10
        split = _draw_split(app, p) if mode == "image" else None
        results[label] = (gap, rate, free, render, split)
        p.shutdown()
        p.close()
        _drain(app)
    return results


def bench_player_in_window(app, seconds: float = 3.0):
    """Four skeletons with trails playing in the main window's player: each frame also
    composes the whole window. Returns (median frame interval at 16 ms ticks, draws/s, the
    interval unthrottled, canvas size)."""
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
    gap, rate = _frame_intervals(app, p, seconds, unthrottled=False)
    free, _ = _frame_intervals(app, p, seconds, unthrottled=True)
    size = tuple(p.canvas.scene_canvas.size)
    w.close()
    _drain(app)
    return gap, rate, free, size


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


#: The benchmark's parts, in order (``--only slider,player`` runs some of them).
PARTS = ("slider", "floor", "player", "window", "startup")


def main(parts=PARTS):
    app = _app()
    from PySide6 import __version__ as pyside_version

    from mocapsearch.app.qt_player import gl_renderer, player_view_mode

    print(f"machine: {os.cpu_count()} cores, PySide6 {pyside_version}, numpy {np.__version__}")
    print(f"OpenGL renderer: {gl_renderer() or '?'}; the player's default view mode here: "
          f"{player_view_mode()}")
    tables = {"slider": _slider_table, "floor": _floor_table, "player": _player_table, "window": _window_table,
              "startup": lambda app: _startup_table()}
    for part in PARTS:
        if part in parts:
            tables[part](app)


def _slider_table(app):
    print("\nSlider move -> re-ranked list painted and flushed (top 100 shown; nothing forced)")
    print(f"{'mode':>6}{'clips':>8}{'player':>9}{'selected':>10}{'median ms':>11}{'max ms':>9}{'floor ms':>10}"
          f"{'core re-rank ms':>17}")
    for n, visible, selected in ((3000, True, False), (3000, False, False), (3000, True, True),
                                 (30000, True, False), (30000, False, False)):
        for mode in MODES:  # in turn: a busy machine slows both alike
            with view_mode(mode):
                med, worst, floor, core = bench_slider(app, n, player_visible=visible, selected=selected)
            print(f"{mode:>6}{n:>8}{'shown' if visible else 'hidden':>9}{'a row' if selected else '-':>10}"
                  f"{med * 1e3:11.2f}{worst * 1e3:9.2f}{floor * 1e3:10.2f}{core * 1e3:17.2f}")
    print("(floor: a label of the same window changed and painted: one composition of the whole\n"
          " window; through OpenGL in \"gl\" mode, where the player's QOpenGLWidget is in it)")


def _floor_table(app):
    print("\nOne small widget repainted in a 1560x940 window (Qt's composition floor)")
    for label, v in bench_gl_floor(app).items():
        print(f"  {label:<20}{v * 1e3:8.2f} ms")


def _player_table(app):
    print("\nPlayer alone (900x600 widget)")
    print(f"{'mode':>6}  {'what':<22}{'frame interval ms':>19}{'draws/s':>9}{'unthrottled ms':>16}"
          f"{'one render ms':>15}")
    for mode in MODES:
        res = bench_player(app, mode)
        for label, (gap, rate, free, render, split) in res.items():
            print(f"{mode:>6}  {label:<22}{gap * 1e3:19.2f}{rate:9.1f}{free * 1e3:16.2f}{render * 1e3:15.2f}")
        e, s = res["empty canvas"], res["4 skeletons, trails"]
        print(f"{'':>8}4 skeletons cost {s[3] / e[3]:.2f}x an empty canvas's render")
        if s[4] is not None:
            draw, grab = s[4]
            print(f"{'':>8}one frame of 4 skeletons drawn into the framebuffer: {draw * 1e3:.2f} ms; drawn and "
                  f"read back into a QImage: {grab * 1e3:.2f} ms (read-back {(grab - draw) * 1e3:.2f} ms)")


def _window_table(app):
    print("\n4 skeletons, trails, in the main window (each frame also composes the window)")
    for mode in MODES:
        with view_mode(mode):
            gap, rate, free, size = bench_player_in_window(app)
        print(f"{mode:>6}  {size[0]}x{size[1]} canvas: frame interval {gap * 1e3:.2f} ms at 16 ms ticks "
              f"({rate:.1f} draws/s); unthrottled {free * 1e3:.2f} ms")


def _startup_table():
    print("\nStart-up (each in a new process: in one already warmed up the second mode would gain)")
    import subprocess

    for mode in MODES:
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--startup", mode],
                             capture_output=True, text=True, check=True).stdout.split()
        floor, first = float(out[-2]), float(out[-1])
        print(f"{mode:>6}  bare QMainWindow shown: {floor * 1e3:.0f} ms; MocapSearch window to first drawn "
              f"player frame on the demo library (index, query, player): {first * 1e3:.0f} ms "
              f"({first / floor:.1f}x)")


def startup_only(mode: str) -> None:
    """Start-up in this (new) process, printed as "floor first" in seconds."""
    app = _app()
    with view_mode(mode):
        floor, first = bench_startup(app)
    print(floor, first)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--startup":
        startup_only(sys.argv[2])
    elif len(sys.argv) == 3 and sys.argv[1] == "--only":
        unknown = set(sys.argv[2].split(",")) - set(PARTS)
        if unknown:
            sys.exit(f"bench_gui.py: no part {', '.join(sorted(unknown))} (parts: {', '.join(PARTS)})")
        main(tuple(sys.argv[2].split(",")))
    else:
        main()
