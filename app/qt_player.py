"""The player: the query and the selected results playing side by side as 3-D skeletons.

:class:`SkeletonCanvas` owns one vispy ``SceneCanvas`` and draws N :class:`DisplayClip` on a
shared floor grid; :class:`QtPlayer` embeds it with a transport bar and mirrors a
:class:`~mocapsearch.core.playback.Playback` clock (the model holds time, speed, loop and
play/pause; the widgets only show them).

The canvas is shown one of two ways (:func:`player_view_mode`):

* ``"gl"``: vispy's own Qt widget (a ``QOpenGLWidget``) in the window. Qt then composes the
  whole top-level window through OpenGL on every repaint of any widget in it: cheap on a GPU,
  most of a repaint's time under a software renderer (Mesa's llvmpipe).
* ``"image"``: the vispy canvas stays a hidden widget that renders into its framebuffer
  object, and a plain widget paints the frame read back from it (``grabFramebuffer``). The
  window has no OpenGL widget and is composed as a raster window; each drawn frame costs a
  read-back of the canvas' pixels. The default under a software renderer.
* ``"native"``: vispy's widget made a native child window (``WA_NativeWindow``): only that
  window is composed through OpenGL, the rest of the window stays raster, with no read-back.
  Not a default: under llvmpipe its frames cost more than in "gl" mode, and a native child
  makes its ancestors and siblings native too, which Qt widget apps meet with trouble
  (docking, stacking); offered to measure on other machines (``bench/bench_gui.py``).
"""

from __future__ import annotations

import functools
import math
import os
import time

import numpy as np
import vispy

vispy.use(app="pyside6")

from PySide6.QtCore import QCoreApplication, QEvent, QRect, Qt, QTimer, Signal  # noqa: E402
from PySide6.QtGui import QColor, QFont, QFontMetrics, QPainter, QResizeEvent  # noqa: E402
from PySide6.QtWidgets import (  # noqa: E402
    QCheckBox,
    QComboBox,
    QHBoxLayout,
    QLabel,
    QSlider,
    QStyle,
    QToolButton,
    QVBoxLayout,
    QWidget,
)
from vispy import scene  # noqa: E402
from vispy.color import Color  # noqa: E402

from mocapsearch.core.library import shared_ends  # noqa: E402
from mocapsearch.core.playback import SPEEDS, DisplayClip, Playback  # noqa: E402

__all__ = [
    "SkeletonCanvas",
    "QtPlayer",
    "QtSkeletonLabels",
    "place_labels",
    "QUERY_COLOR",
    "RESULT_COLORS",
    "skeleton_color",
    "player_view_mode",
    "gl_renderer",
    "VIEW_MODE_ENV",
]

#: Environment variable choosing how the player is shown: "gl", "image", "native" or "auto"
#: (the default: "image" under a software renderer, else "gl").
VIEW_MODE_ENV = "MOCAPSEARCH_PLAYER_VIEW"
VIEW_MODES = ("gl", "image", "native")
#: Substrings of GL_RENDERER naming a renderer that runs on the CPU.
_SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software", "swiftshader", "gdi generic",
                       "basic render driver")

BACKGROUND = "#16191f"
GRID_COLOR = (0.42, 0.46, 0.54, 0.45)
GRID_AXIS_COLOR = (0.62, 0.66, 0.74, 0.75)
#: The query's colour: stronger than any result's.
QUERY_COLOR = "#ff6a2b"
#: Results cycle through these (distinct from the query, from each other and from the floor).
RESULT_COLORS = ("#3fb8ff", "#5fe07a", "#c983ff", "#ffd23f", "#ff5fa8", "#2ee6d0")
EFFECTOR_COLOR = "#ffffff"
#: Distance between the starting points of neighbouring skeletons, in leg lengths.
SPACING = 1.5
#: Length of the effector trails, seconds.
TRAIL_SECONDS = 1.0

_JOINT_SIZE = 6.0
_EFFECTOR_SIZE = 12.0
_BONE_WIDTH = 3.0
_TRAIL_WIDTH = 2.0
_LABEL_GAP = 0.22  # leg lengths between the top of a clip and its label
#: The names above the skeletons: bold, this many points; at most this many characters
#: (cut in the middle), and as wide as this share of the player at most.
LABEL_POINT_SIZE = 9
LABEL_CHARACTERS = 40
LABEL_WIDTH_SHARE = 0.45
_LABEL_PAD = (4, 1)  # pixels of a label's box beside and above/below its text
_LABEL_BOX = QColor(12, 14, 18, 200)  # under a label's text: readable over the floor and the bones


def _stem(name: str) -> str:
    """A clip's name without its motion file extension."""
    for ext in (".bvh", ".BVH", ".amc", ".AMC"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return name


def _short_label(name: str, limit: int = 20) -> str:
    """A clip's name for its label: no extension, long names shortened in the middle."""
    name = _stem(name)
    if len(name) > limit:
        name = name[: limit // 2 - 1] + "…" + name[-(limit // 2 - 1):]
    return name


def distinct_labels(names: list[str], limit: int = 20) -> list[str]:
    """Labels for clips shown together: what every name shares at its start and end (a
    dataset's prefix, a take number) is left out, whole words only (:func:`shared_ends`, as
    the lists leave out a library's shared start), so that what tells them apart survives the
    shortening (``dataset-1_bye_angry_001`` and ``dataset-1_byebye_proud_001`` read
    ``bye_angry`` and ``byebye_proud``)."""
    stems = [_stem(n) for n in names]
    if len(stems) < 2:
        return [_short_label(n, limit) for n in names]
    head, tail = shared_ends(stems)
    return [_short_label(s[head:len(s) - tail].strip("_-. ") or s, limit) for s in stems]


def skeleton_color(i: int) -> str:
    """Colour of the ``i``-th skeleton (0 is the query)."""
    return QUERY_COLOR if i == 0 else RESULT_COLORS[(i - 1) % len(RESULT_COLORS)]


def pelvis_joint(clip: DisplayClip) -> int:
    """The joint where the legs meet: the nearest common ancestor of the two foot effectors.

    A :class:`DisplayClip` names only its effectors; the root is not the pelvis in every
    convention (Bandai-Namco's root sits on the floor), the feet's common ancestor is.
    """
    parent = np.full(clip.positions.shape[1], -1, dtype=np.int64)
    parent[clip.bones[:, 1]] = clip.bones[:, 0]

    def chain(j: int) -> list[int]:
        out = [int(j)]
        while parent[out[-1]] >= 0:
            out.append(int(parent[out[-1]]))
        return out

    left = chain(clip.effectors[3])
    right = set(chain(clip.effectors[4]))
    return next((j for j in left[1:] if j in right), left[-1])


@functools.lru_cache(maxsize=1)
def gl_renderer() -> str:
    """The GL_RENDERER string of a context made the way Qt makes them here ("" if none)."""
    from PySide6.QtGui import QOffscreenSurface, QOpenGLContext

    ctx = QOpenGLContext()
    if not ctx.create():
        return ""
    surface = QOffscreenSurface()
    surface.setFormat(ctx.format())
    surface.create()
    try:
        if not ctx.makeCurrent(surface):
            return ""
        GL_RENDERER = 0x1F01
        return str(ctx.functions().glGetString(GL_RENDERER) or "")
    finally:
        ctx.doneCurrent()
        surface.destroy()


def player_view_mode() -> str:
    """How the player is shown: ``$MOCAPSEARCH_PLAYER_VIEW`` if it is one of :data:`VIEW_MODES`,
    else "image" under a software OpenGL renderer (llvmpipe, ...) and "gl" on a GPU."""
    mode = os.environ.get(VIEW_MODE_ENV, "auto").strip().lower()
    if mode in VIEW_MODES:
        return mode
    renderer = gl_renderer().lower()
    return "image" if any(s in renderer for s in _SOFTWARE_RENDERERS) else "gl"


class _NotifyingSceneCanvas(scene.SceneCanvas):
    """A ``SceneCanvas`` whose update requests also reach a callback: the names over the
    canvas are painted anew with each frame (and in the "image" mode, where its own widget is
    hidden and never paints, the callback has the frame drawn and shown)."""

    def update(self, node=None):
        super().update(node)
        on_update = getattr(self, "_on_update", None)
        if on_update is not None and not self._drawing:
            on_update()


class _CanvasImage(QWidget):
    """The visible player area of the "image" mode: paints the hidden vispy canvas' frame.

    On a paint after an update request it has the canvas draw into its framebuffer object and
    reads the pixels back (``QOpenGLWidget.grabFramebuffer``: vispy's draw event fires as on
    screen); other paints (an expose) reuse the last frame. Resizes are passed on to the canvas,
    mouse and wheel events too (the camera: orbit, zoom, pan).
    """

    def __init__(self, canvas: scene.SceneCanvas, parent=None):
        super().__init__(parent)
        self._canvas = canvas
        self._gl = canvas.native
        self._image = None
        self._dirty = True
        self.setAttribute(Qt.WA_OpaquePaintEvent)  # every pixel is painted
        self.setFocusPolicy(Qt.WheelFocus)

    @property
    def _closed(self) -> bool:
        return bool(self._canvas._closed)

    def request_draw(self) -> None:
        self._dirty = True
        self.update()

    def draw_now(self):
        """Draw the canvas now and keep its frame (a QImage) for the next paints."""
        if self._closed:
            raise RuntimeError("the canvas is closed")
        self._dirty = False
        self._image = self._gl.grabFramebuffer()
        return self._image

    def resizeEvent(self, event) -> None:
        old = self._gl.size() if not self._closed else self.size()
        if old != self.size():
            self._gl.resize(self.size())
            # A hidden widget gets no resize event of its own: the canvas' framebuffer, its
            # viewport and the camera's aspect follow this one.
            QCoreApplication.sendEvent(self._gl, QResizeEvent(self.size(), old))
        self._dirty = True
        super().resizeEvent(event)

    def paintEvent(self, event) -> None:
        img = self._image
        if self._closed:
            img = None
        elif self._dirty or img is None or img.isNull():
            img = self.draw_now()
        p = QPainter(self)
        if img is None or img.isNull() or img.deviceIndependentSize().toSize() != self.size():
            p.fillRect(self.rect(), QColor(BACKGROUND))  # nothing, or not all, to show
        if img is not None and not img.isNull():
            p.drawImage(0, 0, img)
        p.end()

    # Mouse and wheel: vispy's handlers of the hidden widget, with these events (same size,
    # same coordinates).
    def _forward(self, handler: str, ev) -> None:
        if self._closed:
            ev.ignore()
        else:
            getattr(self._gl, handler)(ev)

    def mousePressEvent(self, ev) -> None:
        self._forward("mousePressEvent", ev)

    def mouseReleaseEvent(self, ev) -> None:
        self._forward("mouseReleaseEvent", ev)

    def mouseDoubleClickEvent(self, ev) -> None:
        self._forward("mouseDoubleClickEvent", ev)

    def mouseMoveEvent(self, ev) -> None:
        self._forward("mouseMoveEvent", ev)

    def wheelEvent(self, ev) -> None:
        self._forward("wheelEvent", ev)


class _Layout:
    """Per-clip arrays fixed for one ``set_clips``: offsets and slices into the shared visuals."""

    def __init__(self, clips: list[DisplayClip], spacing: float):
        n = len(clips)
        self.offsets = np.zeros((n, 3), np.float32)
        self.offsets[:, 0] = (np.arange(n) - (n - 1) / 2) * spacing
        self.joint_start = np.cumsum([0] + [c.positions.shape[1] for c in clips])
        self.pelvis = [pelvis_joint(c) for c in clips]
        self.top = [float(c.positions[..., 2].max()) if c.n_frames else 1.0 for c in clips]
        # Trail: the last ~1 s of each effector as a strip of a fixed number of samples, the
        # oldest repeated at the start of the clip, so connect and colours never change.
        self.trail_len = [max(2, int(round(TRAIL_SECONDS / max(c.frame_time, 1e-3))) + 1) for c in clips]
        self.trail_start = np.cumsum([0] + [5 * m for m in self.trail_len])
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for c, off in zip(clips, self.offsets):
            if c.n_frames:
                lo = np.minimum(lo, c.positions.reshape(-1, 3).min(0) + off)
                hi = np.maximum(hi, c.positions.reshape(-1, 3).max(0) + off)
        if not np.isfinite(lo).all():
            lo, hi = np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 2.0])
        self.bounds = (lo, hi)


class SkeletonCanvas:
    """One vispy ``SceneCanvas`` drawing N skeletons (the query first) side by side.

    All skeletons share three visuals: one ``Line`` for every bone (its ``connect`` array is
    computed once per :meth:`set_clips`), one ``Markers`` for every joint (effectors larger and
    white) and one ``Line`` for the effector trails; the names are painted over the canvas by
    :class:`QtSkeletonLabels` (``labels``). Each frame only positions are uploaded.

    Parameters
    ----------
    spacing : float
        Distance along X between the starting points of neighbouring skeletons, leg lengths.
    parent : QWidget | None
        Parent of the native widget.
    mode : str | None
        "gl" (vispy's OpenGL widget is the one to embed), "image" (a plain widget painting
        the frames of a hidden canvas) or "native" (vispy's widget as a native child window);
        None: :func:`player_view_mode`.
    """

    def __init__(self, spacing: float = SPACING, parent=None, mode: str | None = None):
        self.mode = mode or player_view_mode()
        if self.mode not in VIEW_MODES:
            raise ValueError(f"unknown player view mode {self.mode!r} (one of {VIEW_MODES})")
        # keys=None: the window's Qt shortcuts handle the keyboard, not vispy's defaults.
        if self.mode in ("gl", "native"):
            self._canvas = _NotifyingSceneCanvas(keys=None, bgcolor=BACKGROUND, show=False, parent=parent)
            self._native = self._canvas.native
            if self.mode == "native":
                self._native.setAttribute(Qt.WA_NativeWindow)
        else:
            # A hidden top-level canvas: its GL widget is in no window, so no window is
            # composed through OpenGL.
            self._canvas = _NotifyingSceneCanvas(keys=None, bgcolor=BACKGROUND, show=False, parent=None)
            self._native = _CanvasImage(self._canvas, parent)
        self._native.setMinimumSize(320, 200)
        #: The names above the skeletons, painted by Qt over the canvas (:class:`QtSkeletonLabels`).
        self.labels = QtSkeletonLabels(self, self._native)
        on_update = self.labels.update if self.mode != "image" else \
            lambda: (self._native.request_draw(), self.labels.update())
        self._canvas.unfreeze()
        self._canvas._on_update = on_update
        self._canvas.freeze()
        self.view = self._canvas.central_widget.add_view()
        self.camera = scene.cameras.TurntableCamera(fov=35.0, elevation=16.0, azimuth=-22.0, up="+z")
        self.view.camera = self.camera
        self.spacing = float(spacing)
        self.clips: list[DisplayClip] = []
        self.frames: list[int] = []
        self.trails = False
        self.follow = False
        self._layout = _Layout([], self.spacing)
        self._center_z = 1.0
        # Until the user orbits or zooms, a resize re-frames (the first layout comes after set_clips).
        self._auto_fit = True
        self._canvas.events.resize.connect(self._on_resize)
        self._canvas.events.mouse_press.connect(self._on_user_camera)
        self._canvas.events.mouse_wheel.connect(self._on_user_camera)

        self._grid = scene.visuals.Line(parent=self.view.scene, connect="segments", method="gl", width=1.0)
        self._grid.set_gl_state("translucent", depth_test=True)
        self._grid.order = -10
        self._trails = scene.visuals.Line(parent=self.view.scene, method="gl", width=_TRAIL_WIDTH)
        self._trails.set_gl_state("translucent", depth_test=True)
        self._trails.visible = False
        self._bones = scene.visuals.Line(parent=self.view.scene, method="gl", width=_BONE_WIDTH)
        self._bones.set_gl_state("translucent", depth_test=True)
        self._joints = scene.visuals.Markers(parent=self.view.scene, scaling="fixed", antialias=1.0)
        # Joints over bones (a bone's end would cut through the effector disc otherwise).
        self._joints.set_gl_state("translucent", depth_test=False)
        self._joints.order = 5
        self.label_texts: list[str] = []
        for v in (self._grid, self._trails, self._bones, self._joints):
            v.visible = False

    # -- Qt ------------------------------------------------------------------------------
    @property
    def native(self) -> QWidget:
        """The Qt widget to embed (vispy's GL widget, or the widget painting its frames)."""
        return self._native

    @property
    def scene_canvas(self) -> scene.SceneCanvas:
        return self._canvas

    @property
    def events(self):
        """The vispy canvas events (``draw`` fires after each on-screen draw)."""
        return self._canvas.events

    def update(self) -> None:
        """Ask for a redraw (coalesced by vispy until the next paint)."""
        self._canvas.update()

    def close(self) -> None:
        self._canvas.unfreeze()
        self._canvas._on_update = None
        self._canvas.freeze()
        if self.mode == "image":
            gl_widget = self._canvas.native
            self._canvas.close()
            # The hidden GL widget belongs to no window: deleted at the next pass of the event
            # loop, not whenever Python collects the canvas (its destructor makes its own
            # context current, which must not happen inside another canvas' draw).
            gl_widget.deleteLater()
            return
        self._canvas.close()

    @property
    def closed(self) -> bool:
        return bool(self._canvas._closed)

    # -- content -------------------------------------------------------------------------
    def set_clips(self, clips: list[DisplayClip]) -> None:
        """Show these clips (the query first), each at its first frame, and frame them."""
        self.clips = list(clips)
        self._layout = lay = _Layout(self.clips, self.spacing)
        self.frames = [0] * len(self.clips)
        shown = bool(self.clips)
        for v in (self._grid, self._bones, self._joints):
            v.visible = shown
        self._trails.visible = shown and self.trails
        self._set_grid(*lay.bounds)
        if not shown:
            self.label_texts = []
            self._canvas.update()
            return
        colors = [Color(skeleton_color(i)).rgba for i in range(len(self.clips))]
        self._joint_rgba = np.concatenate(
            [np.tile(colors[i], (c.positions.shape[1], 1)) for i, c in enumerate(self.clips)]
        ).astype(np.float32)
        self._joint_edge = (self._joint_rgba * [0.45, 0.45, 0.45, 1.0]).astype(np.float32)
        self._joint_size = np.full(len(self._joint_rgba), _JOINT_SIZE, np.float32)
        self._effector_rows = np.concatenate([lay.joint_start[i] + c.effectors for i, c in enumerate(self.clips)])
        self._joint_face = self._joint_rgba.copy()
        self._joint_face[self._effector_rows] = Color(EFFECTOR_COLOR).rgba
        self._joint_edge[self._effector_rows] = self._joint_rgba[self._effector_rows]
        self._joint_size[self._effector_rows] = _EFFECTOR_SIZE
        bones = np.concatenate([c.bones + lay.joint_start[i] for i, c in enumerate(self.clips)]).astype(np.int32)
        pos = self._joint_positions()
        self._bones.set_data(pos=pos, color=self._joint_rgba, connect=bones)
        self._set_markers(pos)
        # Trails: per vertex the skeleton's colour, fading with age; strips per effector.
        t_conn, t_rgba = [], []
        for i, m in enumerate(lay.trail_len):
            alpha = np.linspace(0.0, 0.85, m, dtype=np.float32)
            for e in range(5):
                s = lay.trail_start[i] + e * m
                t_conn.append(np.stack([np.arange(s, s + m - 1), np.arange(s + 1, s + m)], 1))
                rgba = np.tile(colors[i], (m, 1)).astype(np.float32)
                rgba[:, 3] = alpha
                t_rgba.append(rgba)
        self._trails.set_data(
            pos=self._trail_positions(), color=np.concatenate(t_rgba), connect=np.concatenate(t_conn).astype(np.int32)
        )
        # (the labels are laid out so that they never overlap: cut to fit the player only)
        self.label_texts = [t or f"clip {i}" for i, t in
                            enumerate(distinct_labels([c.name for c in self.clips], LABEL_CHARACTERS))]
        self.fit()

    def show_frames(self, frames: list[int]) -> None:
        """Draw clip ``i`` at frame ``frames[i]`` (clamped to the clip)."""
        if not self.clips:
            return
        self.frames = [int(min(max(f, 0), c.n_frames - 1)) for f, c in zip(frames, self.clips)]
        self.frames += [0] * (len(self.clips) - len(self.frames))
        pos = self._joint_positions()
        self._bones.set_data(pos=pos)
        self._set_markers(pos)
        if self.trails:
            self._trails.set_data(pos=self._trail_positions())
        if self.follow:
            self._follow_pelvis()
        self._canvas.update()

    def set_trails(self, on: bool) -> None:
        """Show the last ~1 s of the head, hands and feet of every skeleton."""
        self.trails = bool(on)
        if self.clips and self.trails:
            self._trails.set_data(pos=self._trail_positions())
        self._trails.visible = bool(self.clips) and self.trails
        self._canvas.update()

    def set_follow(self, on: bool) -> None:
        """Keep the camera centred on the mean pelvis of the shown skeletons."""
        self.follow = bool(on)
        if self.follow and self.clips:
            self._follow_pelvis()
        self._canvas.update()

    def fit(self) -> None:
        """Frame every skeleton over its whole clip, from the current viewing angle."""
        self._auto_fit = True
        lo, hi = self._layout.bounds
        size = np.maximum(hi - lo, 0.5)
        w, h = self._canvas.size
        aspect = max(w, 1) / max(h, 1)
        el = math.radians(self.camera.elevation)
        az = math.radians(self.camera.azimuth)
        # Visible height at the centre is scale_factor (when wider than tall); extents seen
        # from the camera's angles, with a margin for the labels above the heads.
        # The name labels stick out sideways beyond the outer skeletons: half a label each side.
        across = abs(size[0] * math.cos(az)) + abs(size[1] * math.sin(az)) + 3.0
        deep = abs(size[0] * math.sin(az)) + abs(size[1] * math.cos(az))
        tall = (size[2] + _LABEL_GAP + 0.6) * math.cos(el) + deep * math.sin(el)
        sf = max(across / aspect if aspect > 1 else across, tall * (aspect if aspect < 1 else 1.0))
        self.camera.scale_factor = float(sf * 1.12)
        self._center_z = float(lo[2] + size[2] * 0.5 + 0.1)
        center = ((lo + hi) / 2).astype(float)
        center[2] = self._center_z
        self.camera.center = tuple(center)
        if self.follow and self.clips:
            self._follow_pelvis()
        self._canvas.update()

    def render_image(self) -> np.ndarray:
        """The scene drawn off-screen at the canvas size: (H, W, 4) uint8."""
        if self.mode == "image" and not self._canvas.native.isValid():
            self._native.draw_now()  # the hidden widget's context is made on its first draw
        return self._canvas.render()

    # -- internals -----------------------------------------------------------------------
    def _on_resize(self, event=None) -> None:
        if self._auto_fit and self.clips:
            self.fit()

    def _on_user_camera(self, event=None) -> None:
        self._auto_fit = False

    def _joint_positions(self) -> np.ndarray:
        off = self._layout.offsets
        return np.concatenate([c.positions[f] + off[i] for i, (c, f) in enumerate(zip(self.clips, self.frames))])

    def _trail_positions(self) -> np.ndarray:
        out = []
        for i, (c, f) in enumerate(zip(self.clips, self.frames)):
            m = self._layout.trail_len[i]
            idx = np.clip(np.arange(f - m + 1, f + 1), 0, c.n_frames - 1)
            # (m, 5, 3) -> (5, m, 3): one strip per effector, oldest first.
            out.append(c.positions[idx][:, c.effectors].transpose(1, 0, 2).reshape(-1, 3) + self._layout.offsets[i])
        return np.concatenate(out)

    def _pelvis_positions(self) -> np.ndarray:
        lay = self._layout
        return np.array(
            [c.positions[f, lay.pelvis[i]] + lay.offsets[i] for i, (c, f) in enumerate(zip(self.clips, self.frames))]
        )

    def _label_positions(self) -> np.ndarray:
        """(N, 3): where each clip's label stands in the scene, over its pelvis above its top."""
        p = self._pelvis_positions()
        p[:, 2] = np.array(self._layout.top) + _LABEL_GAP
        return p

    def label_anchors(self) -> np.ndarray:
        """(N, 2) float: where each clip's label would stand, in the canvas' pixels (x right, y
        down) from the current camera; NaN for a point behind the camera."""
        if not self.clips:
            return np.zeros((0, 2))
        tr = self.view.scene.node_transform(self._canvas.scene)
        m = np.asarray(tr.map(self._label_positions()), dtype=float).reshape(-1, 4)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = m[:, :2] / m[:, 3:4]
        xy[m[:, 3] <= 0] = np.nan
        return xy

    def _follow_pelvis(self) -> None:
        p = self._pelvis_positions().mean(0)
        self.camera.center = (float(p[0]), float(p[1]), self._center_z)

    def _set_markers(self, pos: np.ndarray) -> None:
        # Markers.set_data resets every style argument left out: always pass all of them.
        self._joints.set_data(
            pos=pos,
            size=self._joint_size,
            face_color=self._joint_face,
            edge_color=self._joint_edge,
            edge_width=1.5,
            symbol="disc",
        )

    def _set_grid(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """A floor grid (z = 0) a little wider than everything the clips reach."""
        step = 0.5
        x0, x1 = math.floor((lo[0] - 1.0) / step) * step, math.ceil((hi[0] + 1.0) / step) * step
        y0, y1 = math.floor((lo[1] - 1.0) / step) * step, math.ceil((hi[1] + 1.0) / step) * step
        xs = np.arange(x0, x1 + step / 2, step)
        ys = np.arange(y0, y1 + step / 2, step)
        seg = [((x, y0, 0), (x, y1, 0)) for x in xs] + [((x0, y, 0), (x1, y, 0)) for y in ys]
        pos = np.array(seg, np.float32).reshape(-1, 3)
        rgba = np.tile(np.array(GRID_COLOR, np.float32), (len(pos), 1))
        # The lines through the origin a little brighter: they show where the clips start.
        on_axis = np.repeat(np.concatenate([np.abs(xs) < 1e-6, np.abs(ys) < 1e-6]), 2)
        rgba[on_axis] = GRID_AXIS_COLOR
        self._grid.set_data(pos=pos, color=rgba, connect="segments")


def place_labels(anchors, sizes, width: int, height: int, gap: int = 2) -> list[QRect]:
    """Boxes for labels that never overlap, each as near its place as the others leave.

    Label ``i`` (``sizes[i]``, width and height in pixels) belongs centred over
    ``anchors[i]`` (x, y), its bottom there. In turn, each takes the nearest free height
    (above first) among its own and those just above or below the labels placed before it, in
    the area ``width`` x ``height`` (moved sideways into it); a label with no free height left
    there (a player too small for them all) takes its own place. A place that is not a number
    (behind the camera) is the area's top middle.
    """
    placed: list[QRect] = []
    for (ax, ay), (w, h) in zip(anchors, sizes):
        w, h = int(min(w, width)), int(h)
        if not (np.isfinite(ax) and np.isfinite(ay)):
            ax, ay = width / 2, h
        x = int(round(min(max(ax - w / 2, 0), width - w)))
        own = int(round(min(max(ay - h, 0), height - h)))
        tops = [own] + [t for r in placed for t in (r.top() - gap - h, r.bottom() + 1 + gap)]
        free = [t for t in tops if 0 <= t <= height - h and not any(
            QRect(x, t, w, h).adjusted(-gap, -gap, gap, gap).intersects(r) for r in placed)]
        top = min(free, key=lambda t: (abs(t - own), t > own)) if free else own
        placed.append(QRect(x, top, w, h))
    return placed


class QtSkeletonLabels(QWidget):
    """The names above the skeletons, painted over the canvas in each skeleton's colour.

    Laid out in the canvas' pixels (:func:`place_labels`), so that neighbours' names never
    overlap (five skeletons side by side stand closer than their names are wide: one goes up
    over the other); each is what tells the clips apart (:func:`distinct_labels`), cut in its
    middle only where it is wider than :data:`LABEL_WIDTH_SHARE` of the player. It passes the
    mouse on to the canvas and follows its size.
    """

    def __init__(self, canvas: "SkeletonCanvas", parent: QWidget):
        super().__init__(parent)
        self._canvas = canvas
        self._fitted = None  # (texts, width, font), their shown texts and their boxes' sizes
        self.setAttribute(Qt.WA_TransparentForMouseEvents)
        self.setAttribute(Qt.WA_NoSystemBackground)
        self.setFocusPolicy(Qt.NoFocus)
        font = QFont(self.font())
        font.setPointSize(LABEL_POINT_SIZE)
        font.setBold(True)
        self.setFont(font)
        self.setGeometry(parent.rect())
        parent.installEventFilter(self)

    def eventFilter(self, obj, event) -> bool:
        if event.type() == QEvent.Resize and obj is self.parentWidget():
            self.setGeometry(obj.rect())
        return False

    def places(self) -> list[tuple[str, str, QRect]]:
        """Each shown label as (text, colour, box in this widget's pixels), the query's first."""
        canvas = self._canvas
        texts = canvas.label_texts
        if not texts or len(texts) != len(canvas.clips):
            return []
        key = (tuple(texts), self.width(), self.font().key())
        if self._fitted is None or self._fitted[0] != key:  # (the same for every frame of these clips)
            fm = QFontMetrics(self.font())
            px, py = _LABEL_PAD
            most = max(40, int(self.width() * LABEL_WIDTH_SHARE)) - 2 * px
            shown = [fm.elidedText(t, Qt.ElideMiddle, most) for t in texts]
            self._fitted = key, shown, [(fm.horizontalAdvance(t) + 2 * px, fm.height() + 2 * py) for t in shown]
        _, shown, sizes = self._fitted
        boxes = place_labels(canvas.label_anchors(), sizes, self.width(), self.height())
        return [(t, skeleton_color(i), b) for i, (t, b) in enumerate(zip(shown, boxes))]

    def paintEvent(self, event) -> None:
        places = self.places()
        if not places:
            return
        p = QPainter(self)
        p.setRenderHint(QPainter.Antialiasing)
        p.setFont(self.font())
        for text, colour, box in places:
            p.setPen(Qt.NoPen)
            p.setBrush(_LABEL_BOX)
            p.drawRoundedRect(box, 3, 3)
            p.setPen(QColor(colour))
            p.drawText(box, int(Qt.AlignCenter), text)
        p.end()


class QtPlayer(QWidget):
    """The skeleton canvas with a transport bar, mirroring a :class:`Playback`.

    Parameters
    ----------
    playback : Playback | None
        The clock to show and drive; a new one if None.
    parent : QWidget | None
    view_mode : str | None
        How the canvas is shown, "gl", "image" or "native" (see the module's docstring); None:
        the default of :func:`player_view_mode`.

    Signals
    -------
    frame_drawn(int)
        After each draw of the canvas, with the frame of the first clip (the query).
    """

    frame_drawn = Signal(int)
    #: Interval of the animation timer, ms (~60 Hz; a slower canvas drops frames).
    TICK_MS = 16
    #: A draw that has not happened after this long (hidden canvas) no longer holds the clock.
    STALE_DRAW_S = 0.5

    def __init__(self, playback: Playback | None = None, parent: QWidget | None = None,
                 view_mode: str | None = None):
        super().__init__(parent)
        self.playback = playback if playback is not None else Playback()
        self.canvas = SkeletonCanvas(parent=self, mode=view_mode)
        self._shut_down = False
        self._draw_pending = False
        self._pending_since = 0.0
        self._last_tick = time.perf_counter()

        self._timer = QTimer(self)
        self._timer.setObjectName("player_animation_timer")
        self._timer.setInterval(self.TICK_MS)
        self._timer.setTimerType(Qt.PreciseTimer)
        self._timer.timeout.connect(self._on_tick)

        self._build_transport()
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(4)
        lay.addWidget(self.canvas.native, 1)
        lay.addLayout(self._bar)

        self.canvas.events.draw.connect(self._on_canvas_draw, position="last")
        self.playback.events.time.connect(self._on_time_change)
        self.playback.events.state.connect(self._on_state_change)
        self._on_state_change()
        self._on_time_change(self.playback.time)

    # -- widgets -------------------------------------------------------------------------
    def _build_transport(self) -> None:
        st = self.style()
        self.play_button = QToolButton(self)
        self.play_button.setToolTip("Play / pause (Space)")
        self.play_button.clicked.connect(self.toggle_play)
        self.step_back_button = QToolButton(self)
        self.step_back_button.setIcon(st.standardIcon(QStyle.SP_MediaSkipBackward))
        self.step_back_button.setToolTip("One frame back (Left)")
        self.step_back_button.clicked.connect(lambda: self.step(-1))
        self.step_forward_button = QToolButton(self)
        self.step_forward_button.setIcon(st.standardIcon(QStyle.SP_MediaSkipForward))
        self.step_forward_button.setToolTip("One frame forward (Right)")
        self.step_forward_button.clicked.connect(lambda: self.step(1))

        self.fit_button = QToolButton(self)
        self.fit_button.setText("Fit")
        self.fit_button.setToolTip("Frame all skeletons (drag: orbit, wheel: zoom, Shift+drag: pan)")
        self.fit_button.clicked.connect(lambda: self.canvas.fit())

        self.slider = QSlider(Qt.Horizontal, self)
        self.slider.setToolTip("Time")
        self.slider.valueChanged.connect(self._on_slider_change)  # a user's move (mirroring blocks it)

        self.frame_label = QLabel(self)
        self.frame_label.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
        self.frame_label.setToolTip("Frame of the query / its frames · time")
        # A fixed size: its text changes on every frame, and a label that may change size asks
        # every layout up to the window's to run again, which repaints most of the window.
        self.frame_label.setFixedSize(
            self.frame_label.fontMetrics().horizontalAdvance("00000 / 00000 · 000.00 s") + 6,
            self.frame_label.sizeHint().height())

        self.loop_box = QCheckBox("Loop", self)
        self.loop_box.toggled.connect(self.playback.set_loop)
        self.speed_combo = QComboBox(self)
        self.speed_combo.setToolTip("Playback speed")
        for s in SPEEDS:
            self.speed_combo.addItem(f"{s:g}×", s)
        self.speed_combo.currentIndexChanged.connect(self._on_speed_choice)
        self.trails_box = QCheckBox("Trails", self)
        self.trails_box.setToolTip("Paths of the head, hands and feet over the last second")
        self.trails_box.toggled.connect(self._on_trails_toggle)
        self.follow_box = QCheckBox("Follow", self)
        self.follow_box.setToolTip("Keep the camera on the skeletons' mean pelvis")
        self.follow_box.toggled.connect(self._on_follow_toggle)

        # Two rows, so the time slider keeps a usable length in a narrow window.
        self._bar = QVBoxLayout()
        self._bar.setContentsMargins(6, 0, 6, 4)
        self._bar.setSpacing(2)
        top = QHBoxLayout()
        top.addWidget(self.slider, 1)
        top.addWidget(self.frame_label)
        row = QHBoxLayout()
        for w in (self.play_button, self.step_back_button, self.step_forward_button):
            row.addWidget(w)
        row.addStretch(1)
        for w in (self.loop_box, self.speed_combo, self.trails_box, self.follow_box, self.fit_button):
            row.addWidget(w)
        self._bar.addLayout(top)
        self._bar.addLayout(row)

    # -- public --------------------------------------------------------------------------
    @property
    def timer(self) -> QTimer:
        """The animation timer (active only while playing)."""
        return self._timer

    def set_clips(self, clips: list[DisplayClip], start_time: float = 0.0) -> None:
        """Play these clips together (the query first), from ``start_time`` seconds."""
        self.playback.set_clips(clips, start_time)  # its time event brings the canvas in step

    def toggle_play(self) -> None:
        self.playback.toggle()

    def step(self, n: int) -> None:
        """Move by ``n`` frames of the query (pauses)."""
        self.playback.step(n)

    def shutdown(self) -> None:
        """Stop the timer, leave the playback and close the vispy canvas (idempotent)."""
        if self._shut_down:
            return
        self._shut_down = True
        self._timer.stop()
        self.playback.events.time.disconnect(self._on_time_change)
        self.playback.events.state.disconnect(self._on_state_change)
        self.canvas.events.draw.disconnect(self._on_canvas_draw)
        self.canvas.close()

    def closeEvent(self, event) -> None:
        self.shutdown()
        super().closeEvent(event)

    def event(self, e) -> bool:
        # deleteLater without close(): the C++ side goes away after this; leave the playback
        # (it would call into a deleted widget) and close the canvas while we still can.
        if e.type() == QEvent.DeferredDelete:
            self.shutdown()
        return super().event(e)

    # -- model -> view -------------------------------------------------------------------
    def _on_time_change(self, t: float) -> None:
        pb = self.playback
        if len(pb.clips) != len(self.canvas.clips) or any(a is not b for a, b in zip(pb.clips, self.canvas.clips)):
            self._on_clips_change()
        if pb.clips:
            self.canvas.show_frames([pb.frame_of(i) for i in range(len(pb.clips))])
        self._mirror_time()
        self._request_draw()

    def _on_clips_change(self) -> None:
        pb = self.playback
        self.canvas.set_clips(pb.clips)
        self.slider.blockSignals(True)
        self.slider.setRange(0, int(round(pb.duration * 1000)))
        self.slider.setSingleStep(max(1, int(round(pb.frame_time * 1000))))
        self.slider.setPageStep(1000)
        self.slider.blockSignals(False)
        enabled = bool(pb.clips)
        for w in (self.play_button, self.step_back_button, self.step_forward_button, self.slider):
            w.setEnabled(enabled)

    def _on_state_change(self) -> None:
        pb = self.playback
        st = self.style()
        self.play_button.setIcon(st.standardIcon(QStyle.SP_MediaPause if pb.playing else QStyle.SP_MediaPlay))
        self.play_button.setText("Pause" if pb.playing else "Play")
        for w, v in ((self.loop_box, pb.loop),):
            w.blockSignals(True)
            w.setChecked(v)
            w.blockSignals(False)
        i = self.speed_combo.findData(pb.speed)
        if i < 0:  # a speed set elsewhere that the menu does not list
            self.speed_combo.blockSignals(True)
            self.speed_combo.addItem(f"{pb.speed:g}×", pb.speed)
            self.speed_combo.blockSignals(False)
            i = self.speed_combo.count() - 1
        self.speed_combo.blockSignals(True)
        self.speed_combo.setCurrentIndex(i)
        self.speed_combo.blockSignals(False)
        if pb.playing and not self._timer.isActive() and not self._shut_down:
            self._last_tick = time.perf_counter()
            self._timer.start()
        elif not pb.playing:
            self._timer.stop()

    def _mirror_time(self) -> None:
        pb = self.playback
        self.slider.blockSignals(True)
        self.slider.setValue(int(round(pb.time * 1000)))
        self.slider.blockSignals(False)
        n = pb.clips[0].n_frames if pb.clips else 0
        k = pb.frame + 1 if n else 0
        self.frame_label.setText(f"{k} / {n} · {pb.time:.2f} s")

    # -- view -> model -------------------------------------------------------------------
    def _on_slider_change(self, value: int) -> None:
        self.playback.seek(value / 1000.0)

    def _on_speed_choice(self, index: int) -> None:
        if index >= 0:
            self.playback.set_speed(float(self.speed_combo.itemData(index)))

    def _on_trails_toggle(self, on: bool) -> None:
        self.canvas.set_trails(on)
        self._request_draw()

    def _on_follow_toggle(self, on: bool) -> None:
        self.canvas.set_follow(on)
        self._request_draw()

    # -- animation -----------------------------------------------------------------------
    def _request_draw(self) -> None:
        if self._shut_down:
            return
        if not self._draw_pending:
            self._draw_pending = True
            self._pending_since = time.perf_counter()
        self.canvas.update()

    def _on_canvas_draw(self, event=None) -> None:
        self._draw_pending = False
        self.frame_drawn.emit(self.playback.frame)

    def _on_tick(self) -> None:
        now = time.perf_counter()
        if self._draw_pending and now - self._pending_since < self.STALE_DRAW_S:
            return  # the last frame is not on screen yet: drop this one, keep the wall clock
        dt = now - self._last_tick
        self._last_tick = now
        self.playback.advance(dt)
