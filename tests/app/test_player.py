"""The player: real clips drawn with real OpenGL (Mesa under Xvfb), driven through its widgets."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, QTimer, Qt
from PySide6.QtGui import QImage, QWheelEvent
from PySide6.QtOpenGLWidgets import QOpenGLWidget
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication
from vispy.color import Color

from mocapsearch.app import qt_player
from mocapsearch.app.qt_player import BACKGROUND, VIEW_MODE_ENV, QtPlayer, player_view_mode, skeleton_color
from mocapsearch.core.features import compute_features
from mocapsearch.core.loading import load_clip
from mocapsearch.core.playback import Playback, display_clip

from ..conftest import SHARED  # (MOCAPSEARCH_SHARED, else ../shared)
CLIPS = SHARED / "spec" / "clips"


def _display(name: str):
    path = CLIPS / f"{name}.bvh"
    if not path.exists():
        pytest.skip(f"shared clip not found: {path}")
    clip = load_clip(path)
    return display_clip(clip, compute_features(clip), name)


@pytest.fixture(scope="module")
def wave():
    return _display("wave_right_cmu")


@pytest.fixture(scope="module")
def walk():
    return _display("walk_zup_mixamo")


@pytest.fixture(scope="module")
def four(wave, walk):
    return [wave, walk, _display("wave_left_cmu"), _display("raise_both_bandai")]


@pytest.fixture
def make_player(qtbot):
    """Shown players; each is shut down at the end and must leave no timer running."""
    made = []

    def make(clips=None, playback=None, start_time=0.0, view_mode=None):
        p = QtPlayer(playback=playback, view_mode=view_mode)
        qtbot.addWidget(p)
        p.resize(960, 540)
        p.show()
        qtbot.waitExposed(p)
        if clips is not None:
            with qtbot.waitSignal(p.frame_drawn, timeout=5000):
                p.set_clips(clips, start_time)
        made.append(p)
        return p

    yield make
    for p in made:
        p.shutdown()
        assert not [t for t in p.findChildren(QTimer) if t.isActive()]


def colour_mask(img: np.ndarray, colour: str, tol: int = 24) -> np.ndarray:
    """(H, W) bool: pixels within ``tol`` (per channel, 0-255) of ``colour``."""
    c = (np.array(Color(colour).rgb) * 255).astype(int)
    return (np.abs(img[..., :3].astype(int) - c) <= tol).all(-1)


def drawn_skeleton(img: np.ndarray, colour: str) -> tuple[int, int, float]:
    """Pixels of that colour, their vertical extent in pixels, and their mean column."""
    m = colour_mask(img, colour)
    rows, cols = np.nonzero(m)
    if not len(rows):
        return 0, 0, float("nan")
    return int(m.sum()), int(rows.max() - rows.min()), float(cols.mean())


def test_draws_each_skeleton_in_its_colour_side_by_side(make_player, wave, walk):
    p = make_player([wave, walk])
    img = p.canvas.render_image()
    h, w = img.shape[:2]
    assert img.dtype == np.uint8 and img.shape[2] == 4 and h > 100 and w > 100
    stats = [drawn_skeleton(img, skeleton_color(i)) for i in range(2)]
    for count, tall, _ in stats:
        assert count > 300
        # A whole standing body, not just its label: a fifth of the image tall at least.
        assert tall > 0.2 * h
    # The query on the left, the result on its right.
    assert stats[0][2] < stats[1][2]
    background = colour_mask(img, BACKGROUND, tol=6).mean()
    assert 0.5 < background < 0.99


def test_playing_advances_frames_and_the_image(make_player, wave, walk, qtbot):
    p = make_player([wave, walk])
    first = p.canvas.render_image()
    frames, advances = [], []
    p.frame_drawn.connect(frames.append)
    p.playback.events.time.connect(advances.append)
    t0 = time.perf_counter()
    qtbot.mouseClick(p.play_button, Qt.LeftButton)
    assert p.playback.playing and p.timer.isActive()
    qtbot.wait(500)
    p.toggle_play()
    elapsed = time.perf_counter() - t0
    assert not p.playback.playing and not p.timer.isActive()
    assert p.playback.time > 0.1
    assert len(set(frames)) >= 3
    assert frames == sorted(frames)  # 0.5 s is shorter than the clips: no wrap
    # The clock moves only once the last frame is on screen (frame dropping, not lag).
    assert len(advances) <= len(frames) + 2
    later = p.canvas.render_image()
    assert (np.abs(later.astype(int) - first.astype(int)).max(-1) > 30).sum() > 200
    # It kept wall-clock pace (1x): never ahead of the time played, not far behind it.
    # Bounds relative to the measured wall time: a loaded machine makes the wait longer.
    assert 0.3 * elapsed < p.playback.time <= elapsed + 0.02


def test_a_slow_canvas_drops_frames_instead_of_falling_behind(make_player, wave, walk, qtbot):
    p = make_player([wave, walk])
    p.canvas.events.draw.connect(lambda event: time.sleep(0.06))  # ~15 draws a second at most
    frames, advances = [], []
    p.frame_drawn.connect(frames.append)
    p.playback.events.time.connect(advances.append)
    t0 = time.perf_counter()
    p.toggle_play()
    qtbot.wait(600)
    p.toggle_play()
    elapsed = time.perf_counter() - t0
    assert 2 <= len(frames) <= elapsed / 0.06 + 2
    assert len(advances) <= len(frames) + 2  # one clock step per frame shown, not per tick
    assert 0.3 * elapsed < p.playback.time <= elapsed + 0.02  # still in step with the wall clock


def test_the_clock_waits_for_the_canvas_to_draw(make_player, wave, walk, qtbot):
    p = make_player([wave, walk])
    p.canvas.native.hide()  # a canvas that does not draw: every requested frame stays pending
    advances = []
    p.playback.events.time.connect(advances.append)
    p.toggle_play()
    qtbot.wait(300)
    assert len(advances) == 1  # one step, then nothing until that frame is drawn
    p.canvas.native.show()
    qtbot.waitUntil(lambda: len(advances) > 5, timeout=3000)
    p.toggle_play()
    # Once drawing again it jumps to wall-clock time instead of replaying what it missed.
    assert p.playback.time > 0.3


def test_transport_controls_drive_the_playback(make_player, wave, walk, qtbot):
    p = make_player([wave, walk])
    pb = p.playback
    assert pb.frame == 0 and p.frame_label.text().startswith("1 / 48 · ")

    qtbot.mouseClick(p.step_forward_button, Qt.LeftButton)
    assert pb.frame == 1
    qtbot.mouseClick(p.step_forward_button, Qt.LeftButton)
    assert pb.frame == 2 and p.frame_label.text().startswith("3 / 48 · ")
    qtbot.mouseClick(p.step_back_button, Qt.LeftButton)
    assert pb.frame == 1
    p.step(5)
    assert pb.frame == 6

    # Scrubbing seeks; seeking elsewhere moves the slider and the label.
    p.slider.setValue(1000)
    assert pb.time == pytest.approx(1.0)
    assert p.frame_label.text().endswith(" · 1.00 s")
    pb.seek(0.5)
    assert p.slider.value() == 500 and p.frame_label.text().endswith(" · 0.50 s")
    p.slider.triggerAction(p.slider.SliderAction.SliderToMaximum)
    assert pb.time == pytest.approx(pb.duration)

    # Speed both ways.
    p.speed_combo.setCurrentIndex(p.speed_combo.findData(2.0))
    assert pb.speed == 2.0
    pb.set_speed(0.5)
    assert p.speed_combo.currentData() == 0.5

    # Loop both ways.
    assert pb.loop and p.loop_box.isChecked()
    qtbot.mouseClick(p.loop_box, Qt.LeftButton)
    assert pb.loop is False
    pb.set_loop(True)
    assert p.loop_box.isChecked()

    # Play / pause; stepping while playing pauses.
    qtbot.mouseClick(p.play_button, Qt.LeftButton)
    assert pb.playing
    qtbot.mouseClick(p.step_back_button, Qt.LeftButton)
    assert not pb.playing and not p.timer.isActive()


def test_trails_and_follow_change_the_picture(make_player, wave, walk, qtbot):
    p = make_player([wave, walk], start_time=1.0)
    plain = p.canvas.render_image()
    qtbot.mouseClick(p.trails_box, Qt.LeftButton)
    assert p.canvas.trails
    trails = p.canvas.render_image()
    assert (np.abs(trails.astype(int) - plain.astype(int)).max(-1) > 30).sum() > 50

    # Following: the camera centre is the mean pelvis of the two skeletons, and moves with it.
    qtbot.mouseClick(p.follow_box, Qt.LeftButton)
    assert p.canvas.follow
    c1 = np.array(p.canvas.camera.center)
    p.playback.seek(0.0)
    c0 = np.array(p.canvas.camera.center)
    assert np.linalg.norm(c1[:2] - c0[:2]) > 0.3  # the walker went ~1.5 legs in a second
    qtbot.mouseClick(p.follow_box, Qt.LeftButton)
    p.playback.seek(1.0)
    assert np.allclose(p.canvas.camera.center, c0)


def test_four_skeletons_all_visible(make_player, four, qtbot):
    p = make_player(four)
    p.toggle_play()
    qtbot.wait(300)
    p.toggle_play()
    img = p.canvas.render_image()
    stats = [drawn_skeleton(img, skeleton_color(i)) for i in range(4)]
    for count, tall, _ in stats:
        assert count > 200 and tall > 0.15 * img.shape[0]
    cols = [s[2] for s in stats]
    assert cols == sorted(cols)  # left to right in the order given


def test_fit_frames_everything_again_after_zooming_away(make_player, four, qtbot):
    p = make_player(four)
    cam = p.canvas.camera
    fitted = (cam.scale_factor, tuple(cam.center))
    cam.scale_factor = fitted[0] * 0.2  # zoomed in on the middle: the outer skeletons leave the view
    cam.center = (6.0, 0.0, 1.0)
    away = p.canvas.render_image()
    assert drawn_skeleton(away, skeleton_color(0))[0] == 0
    qtbot.mouseClick(p.fit_button, Qt.LeftButton)
    assert cam.scale_factor == pytest.approx(fitted[0]) and np.allclose(cam.center, fitted[1])
    img = p.canvas.render_image()
    assert all(drawn_skeleton(img, skeleton_color(i))[0] > 200 for i in range(4))


def test_shutdown_stops_everything(qtbot, wave, walk):
    pb = Playback()
    p = QtPlayer(playback=pb)
    qtbot.addWidget(p)
    p.show()
    qtbot.waitExposed(p)
    p.set_clips([wave, walk])
    p.toggle_play()
    assert p.timer.isActive()
    p.shutdown()
    assert not p.timer.isActive()
    assert p.canvas.closed
    assert len(pb.events.time) == 0 and len(pb.events.state) == 0
    # The shared clock still works without the view.
    pb.advance(0.1)
    p.close()
    assert not [t for t in p.findChildren(QTimer) if t.isActive()]


def test_close_and_delete_later_leave_the_playback(qtbot, wave):
    pb = Playback()
    p = QtPlayer(playback=pb)
    p.show()
    qtbot.waitExposed(p)
    p.set_clips([wave])
    p.toggle_play()
    p.close()
    assert not p.timer.isActive() and p.canvas.closed and len(pb.events.time) == 0

    q = QtPlayer(playback=pb)
    q.set_clips([wave])
    timer = q.timer
    assert timer.isActive()  # the clock was still playing
    q.deleteLater()
    qtbot.waitUntil(lambda: len(pb.events.time) == 0, timeout=2000)
    pb.advance(0.1)  # no handler left that would touch a deleted widget
    del timer


def test_clips_set_on_a_shared_playback_reach_the_canvas(make_player, wave, walk):
    pb = Playback()
    p = make_player(playback=pb)
    pb.set_clips([walk, wave], 0.3)
    assert [c.name for c in p.canvas.clips] == ["walk_zup_mixamo", "wave_right_cmu"]
    assert p.slider.maximum() == round(pb.duration * 1000) and p.slider.value() == 300
    pb.set_clips([])
    assert p.canvas.clips == [] and not p.play_button.isEnabled()


# -- how the canvas is shown: vispy's GL widget in the window, or its frames painted ----------

def grabbed(widget) -> np.ndarray:
    """What the widget shows on screen, as (H, W, 4) uint8 RGBA (its own paint, via grab())."""
    img = widget.grab().toImage().convertToFormat(QImage.Format_RGBA8888)
    h, w = img.height(), img.width()
    return np.frombuffer(img.constBits(), np.uint8).reshape(h, img.bytesPerLine() // 4, 4)[:, :w].copy()


def drag(widget, start: QPoint, end: QPoint, steps: int = 8) -> None:
    QTest.mousePress(widget, Qt.LeftButton, Qt.NoModifier, start)
    for k in range(1, steps + 1):
        QTest.mouseMove(widget, start + (end - start) * k / steps)
    QTest.mouseRelease(widget, Qt.LeftButton, Qt.NoModifier, end)


def wheel(widget, at: QPoint, notches: int) -> None:
    pos = QPointF(at)
    ev = QWheelEvent(pos, QPointF(widget.mapToGlobal(at)), QPoint(0, 0), QPoint(0, 120 * notches),
                     Qt.NoButton, Qt.NoModifier, Qt.NoScrollPhase, False)
    QApplication.sendEvent(widget, ev)


@pytest.mark.parametrize("mode", ["gl", "image", "native"])
def test_the_player_shows_the_skeletons_on_screen(make_player, wave, walk, qtbot, mode):
    p = make_player([wave, walk], view_mode=mode)
    assert p.canvas.mode == mode
    qtbot.waitUntil(lambda: grabbed(p.canvas.native).shape[0] > 100, timeout=3000)
    img = grabbed(p.canvas.native)
    stats = [drawn_skeleton(img, skeleton_color(i)) for i in range(2)]
    for count, tall, _ in stats:
        assert count > 300 and tall > 0.2 * img.shape[0]
    assert stats[0][2] < stats[1][2]
    # The widget shows what the canvas draws: the same picture as an off-screen render, but
    # for the names Qt paints over it.
    ref = p.canvas.render_image().copy()
    assert ref.shape[:2] == img.shape[:2]
    places = p.canvas.labels.places()
    assert [t for t, _, _ in places] == ["wave_right_cmu", "walk_zup_mixamo"]
    for _, colour, box in places:
        assert colour_mask(img[box.top():box.bottom() + 1, box.left():box.right() + 1], colour, tol=60).sum() > 20
        img[box.top():box.bottom() + 1, box.left():box.right() + 1] = 0
        ref[box.top():box.bottom() + 1, box.left():box.right() + 1] = 0
    for i in range(2):
        a, b = drawn_skeleton(ref, skeleton_color(i))[0], drawn_skeleton(img, skeleton_color(i))[0]
        assert abs(a - b) < 0.1 * a


@pytest.mark.filterwarnings("ignore:.*QMouseEvent.pos:DeprecationWarning")  # vispy's own handlers
@pytest.mark.parametrize("mode", ["gl", "image", "native"])
def test_a_drag_orbits_and_the_wheel_zooms_the_view(make_player, four, qtbot, mode):
    p = make_player(four, view_mode=mode)
    w = p.canvas.native
    cam = p.canvas.camera
    qtbot.wait(100)
    before = grabbed(w)
    az, sf = cam.azimuth, cam.scale_factor
    mid = QPoint(w.width() // 2, w.height() // 2)
    drag(w, mid, mid + QPoint(w.width() // 4, 0))
    assert abs(cam.azimuth - az) > 10  # orbited
    qtbot.waitUntil(lambda: (np.abs(grabbed(w).astype(int) - before.astype(int)).max(-1) > 30).sum() > 500,
                    timeout=3000)
    wheel(w, mid, 3)
    assert cam.scale_factor < 0.9 * sf  # zoomed in
    # The user's camera stays: a resize no longer re-frames.
    p.resize(p.width() - 100, p.height())
    qtbot.wait(50)
    assert cam.scale_factor < 0.9 * sf


def test_resizing_the_image_view_redraws_at_the_new_size(make_player, wave, walk, qtbot):
    p = make_player([wave, walk], view_mode="image")
    p.resize(700, 480)
    qtbot.waitUntil(lambda: tuple(p.canvas.scene_canvas.size) == (p.canvas.native.width(), p.canvas.native.height()),
                    timeout=3000)
    img = grabbed(p.canvas.native)
    assert img.shape[:2] == (p.canvas.native.height(), p.canvas.native.width())
    assert all(drawn_skeleton(img, skeleton_color(i))[0] > 300 for i in range(2))
    # No stale strip of an older, larger frame: the background reaches the right edge.
    assert colour_mask(img[:, -20:], BACKGROUND, tol=6).mean() > 0.8


def test_image_mode_keeps_opengl_widgets_out_of_the_window(make_player, wave, qtbot):
    p = make_player([wave], view_mode="image")
    assert not p.findChildren(QOpenGLWidget)  # the window is composed as a raster window
    g = make_player([wave], view_mode="gl")
    assert g.findChildren(QOpenGLWidget)


def test_the_view_mode_follows_the_setting_and_the_renderer(monkeypatch):
    monkeypatch.delenv(VIEW_MODE_ENV, raising=False)
    monkeypatch.setattr(qt_player, "gl_renderer", lambda: "llvmpipe (LLVM 15.0.6, 256 bits)")
    assert player_view_mode() == "image"
    monkeypatch.setattr(qt_player, "gl_renderer", lambda: "NVIDIA GeForce RTX 3060/PCIe/SSE2")
    assert player_view_mode() == "gl"
    monkeypatch.setattr(qt_player, "gl_renderer", lambda: "")
    assert player_view_mode() == "gl"
    monkeypatch.setenv(VIEW_MODE_ENV, "image")
    assert player_view_mode() == "image"
    monkeypatch.setenv(VIEW_MODE_ENV, "GL")
    assert player_view_mode() == "gl"
    monkeypatch.setenv(VIEW_MODE_ENV, "native")
    assert player_view_mode() == "native"
    monkeypatch.setenv(VIEW_MODE_ENV, "auto")
    assert player_view_mode() == "gl"
    with pytest.raises(ValueError):
        QtPlayer(view_mode="vulkan")
