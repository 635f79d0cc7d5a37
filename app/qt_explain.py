"""A small pyqtgraph panel explaining the selected result's score, for either method."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QFontMetrics
from PySide6.QtWidgets import QHBoxLayout, QLabel, QStackedWidget, QVBoxLayout, QWidget

from mocapsearch.core.motion import BLOCK_TITLES, BLOCKS, LOCAL_DIM

__all__ = ["QtExplainPanel"]

_EFFECTORS = ("head", "left hand", "right hand", "left foot", "right foot")
_GLOBAL = ("right", "up", "forward")
_SIMS = ("Sim", "local", "global")
_PARTS = ("Mahalanobis", "LDA")
_LOCAL_BLOCKS = {name for k, (name, _) in enumerate(BLOCKS) if sum(n for _, n in BLOCKS[:k]) < LOCAL_DIM}
_BLUE = (52, 152, 219)
_GREY = (189, 195, 199)
_ORANGE = (230, 126, 34)
_GREEN = (39, 174, 96)
_PURPLE = (142, 68, 173)
_TEXT = "#222"
#: The charts' titles' size.
TITLE_SIZE = "9pt"

_PAPER_TIP = ("LSim by effector: each effector's similarity (their mean is LSim)\n"
              "by level: LS_k, the local similarity at each level (blue: the levels averaged)\n"
              "CSim ratios: min/max of the pelvis spreads, right / up / forward")
_ENHANCED_TIP = ("similarity: Sim at the current t and L; local: Sim at t = 1 (the head, hands "
                 "and feet alone); global: Sim at t = 0 (the pelvis' path alone)\n"
                 "share of the distance: how much of the learned distance d(t, L) comes from the "
                 "Mahalanobis part (the motion descriptor) and from the LDA part (the descriptor "
                 "with the occupancy of level L)\n"
                 "how far apart: per block of the motion descriptor, the root-mean-square "
                 "difference of the two clips in standard deviations of the training clips "
                 "(blue: local, weighed by t; orange: global, weighed by 1 − t)")


def _plot(title, minimum=(120, 110)):
    w = pg.PlotWidget(background="w")
    w.setMinimumSize(*minimum)
    p = w.getPlotItem()
    p.setTitle(title, size=TITLE_SIZE, color=_TEXT)
    _title_over_the_whole_plot(p)
    p.setMouseEnabled(False, False)
    p.hideButtons()
    p.setMenuEnabled(False)
    for name in ("left", "bottom"):
        ax = p.getAxis(name)
        ax.setPen(pg.mkPen("#666"))
        ax.setTextPen(pg.mkPen(_TEXT))
    return w, p


def _title_over_the_whole_plot(p) -> None:
    """A plot's title over its whole width, its axes' too, and only as tall as its text.

    pyqtgraph puts it over the view box alone: a title wider than the box widened the plot
    past its widget, which cut off its right side (at 1280×720 "how far apart (training SDs)"
    and "share of d(t, L)" lost their ends, and the bars theirs); and it keeps the title a row
    of 30 px, room the bars need in a short panel."""
    label = p.titleLabel
    label.item.document().setDocumentMargin(0)
    label.setText(label.text)  # (measured again, without the margin)
    p.layout.removeItem(label)
    p.layout.addItem(label, 0, 0, 1, 3)
    height = int(np.ceil(label.itemRect().height())) + 2
    p.layout.setRowFixedHeight(0, height)
    label.setMaximumHeight(height)


def _hbars(title, names, colour, minimum=(120, 110), value_labels=False):
    """Horizontal bars, one per name (names need room), first on top; optional value labels.
    At least a line of the axis' font tall for each name: fewer pixels and the names overlap."""
    w, p = _plot(title, minimum)
    n = len(names)
    room = n * QFontMetrics(p.getAxis("left").font()).height() + p.layout.rowMinimumHeight(0) \
        + p.getAxis("bottom").minimumHeight() + 4
    w.setMinimumHeight(max(minimum[1], int(room)))
    p.setXRange(0, 1, padding=0.02)
    p.setYRange(-0.6, n - 0.4, padding=0)
    p.invertY(True)
    p.getAxis("left").setTicks([list(enumerate(names))])
    p.getAxis("bottom").setTicks([[(0, "0"), (0.5, ".5"), (1, "1")]])
    w._bars = pg.BarGraphItem(x0=np.zeros(n), y=np.arange(n), width=np.zeros(n), height=0.7,
                              brush=pg.mkBrush(*colour))
    p.addItem(w._bars)
    w._labels = []
    if value_labels:
        for k in range(n):
            t = pg.TextItem("", color=_TEXT, anchor=(0, 0.5))
            t.setPos(0, k)
            p.addItem(t)
            w._labels.append(t)
    return w


def _set_labels(w, values, texts, right_edge, inside_from=0.6):
    """Each bar's value written just past its end (inside it, in white, on a long bar)."""
    for label, v, text in zip(w._labels, values, texts):
        inside = v > inside_from * right_edge
        label.setText(text)
        label.setColor("#fff" if inside else _TEXT)
        label.setAnchor((1, 0.5) if inside else (0, 0.5))
        label.setPos(v, label.pos().y())


#: The heading's tooltip for a result the query's mirror image matched.
_MIRROR_TIP = ("The query's mirror image (left and right swapped) matched this clip better than the query "
               "itself: these are its numbers.")


class QtExplainPanel(QWidget):
    """Why the selected result scored as it did, in the terms of the method that ranked it.

    The paper's method: each effector's part of LSim, each level's LS_k, the three ratios of
    CSim. The enhanced method (:func:`mocapsearch.core.explain.explain_enhanced`): Sim with
    its local-only and global-only values, the two parts' shares of the distance, and how far
    the clips lie apart on each block of the motion descriptor. Named items are horizontal
    bars (their names need room); levels are columns.
    """

    HINT = "Select a result to see why it scored as it did."

    def __init__(self, parent=None):
        super().__init__(parent)
        pg.setConfigOptions(antialias=True)
        self.title = QLabel(self.HINT)
        self.title.setWordWrap(True)
        self.title.setAlignment(Qt.AlignLeft | Qt.AlignTop)  # at the top while the charts are hidden
        # Two lines, which most explanations take: a dock counts a wrapped label one line
        # high, and the window gave the panel too little height for its charts.
        self.title.setMinimumHeight(2 * self.title.fontMetrics().lineSpacing())
        self.stack = QStackedWidget()
        self.stack.addWidget(self._paper_page())
        self.stack.addWidget(self._enhanced_page())
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(self.title)
        lay.addWidget(self.stack, 1)
        self.explanation = None
        self._cleared = False  # True while every bar and label is empty (after clear())
        self.set_method("paper")
        self.clear()

    # ------------------------------------------------------------------ pages
    def _paper_page(self):
        page = QWidget()
        self._eff = _hbars("by effector", _EFFECTORS, _BLUE, value_labels=True)
        self._lvl = self._columns("by level", 7)
        self._glb = _hbars("CSim ratios", _GLOBAL, _ORANGE, value_labels=True)
        row = QHBoxLayout(page)
        row.setContentsMargins(0, 0, 0, 0)
        row.setSpacing(2)
        for w, stretch in ((self._eff, 5), (self._lvl, 4), (self._glb, 4)):
            row.addWidget(w, stretch)
        return page

    def _enhanced_page(self):
        page = QWidget()
        self._sims = _hbars("similarity", _SIMS, _BLUE, (150, 90), value_labels=True)
        # (Sim above both local and global read as a bug: it is not their mix, as the paper's is.)
        self._sims.setToolTip("local: Sim at t = 1, the head, hands and feet alone; global: Sim at t = 0, the "
                              "body's path alone.\nSim at this t mixes the two parts' distances, not these "
                              "two numbers, so it can lie above or below both.")
        self._parts = _hbars("share of d(t, L)", _PARTS, _PURPLE, (150, 80), value_labels=True)
        self._parts.getPlotItem().getAxis("bottom").setTicks([[(0, "0"), (0.5, "50%"), (1, "100%")]])
        self._parts.setToolTip("How much of the learned distance d(t, L) comes from each of its two parts:\n"
                               "Mahalanobis: the motion descriptor, measured against how it varies among the "
                               "clips of one action;\nLDA: the directions of the descriptor and the "
                               "level-L occupancy that best tell actions apart across styles.")
        names = [BLOCK_TITLES[name] for name, _ in BLOCKS]
        # (pyqtgraph's axis labels do not count in a plot's minimum size: room for the longest
        # block name, the bars and their values)
        self._blocks = _hbars("how far apart (training SDs)", names, _BLUE, (300, 200), value_labels=True)
        # (A good match showed longer bars than a poor one: the bars are not the distance's weights.)
        self._blocks.setToolTip("Per block of the motion descriptor, how far apart the two clips are, in standard "
                                "deviations of the training clips (blue: local, weighed by t; orange: the "
                                "body's path, by 1 − t).\nThe learned distance weighs the blocks differently "
                                "(it was fitted to tell actions apart across styles), so a long bar does not "
                                "always mean a low Sim.")
        # Local blocks (weighed by t) above the line, the whole body's path (1 − t) below it.
        n_local = sum(1 for name, _ in BLOCKS if name in _LOCAL_BLOCKS)
        self._blocks.getPlotItem().addItem(pg.InfiniteLine(pos=n_local - 0.5, angle=0,
                                                           pen=pg.mkPen("#999", style=Qt.DashLine)))
        left = QVBoxLayout()
        left.setSpacing(2)
        left.addWidget(self._sims, 3)
        left.addWidget(self._parts, 2)
        row = QHBoxLayout(page)
        row.setContentsMargins(0, 0, 0, 0)
        row.setSpacing(2)
        row.addLayout(left, 3)
        row.addWidget(self._blocks, 5)
        return page

    def _columns(self, title, n):
        w, p = _plot(title)
        p.setYRange(0, 1, padding=0.02)
        p.setXRange(-0.6, n - 0.4, padding=0)
        p.getAxis("bottom").setTicks([[(k, str(k)) for k in range(n)]])
        p.getAxis("left").setTicks([[(0, "0"), (0.5, ".5"), (1, "1")]])
        w._bars = pg.BarGraphItem(x=np.arange(n), height=np.zeros(n), width=0.7, brush=pg.mkBrush(*_BLUE))
        p.addItem(w._bars)
        return w

    # ------------------------------------------------------------------ showing
    @property
    def method(self) -> str:
        return "enhanced" if self.stack.currentIndex() == 1 else "paper"

    def set_method(self, method: str) -> None:
        """Show the page of ``method`` (empty until a result is explained)."""
        self.stack.setCurrentIndex(1 if method == "enhanced" else 0)
        self.setToolTip(_ENHANCED_TIP if method == "enhanced" else _PAPER_TIP)

    def clear(self, text: str = HINT) -> None:
        """Only ``text``: empty charts would look broken."""
        if self.explanation is None and self.title.text() == text and self._cleared:
            return  # already empty: every re-rank without a selection clears, and a repaint costs
        self._cleared = True
        self.explanation = None
        self.title.setText(text)
        self.stack.hide()
        self._eff._bars.setOpts(width=np.zeros(5))
        self._lvl._bars.setOpts(height=np.zeros(7))
        self._glb._bars.setOpts(width=np.zeros(3))
        for w in (self._sims, self._parts, self._blocks, self._eff, self._glb):
            n = len(w._labels)
            w._bars.setOpts(width=np.zeros(n))
            for label in w._labels:
                label.setText("")

    def show_explanation(self, name: str, e) -> None:
        """Show a :class:`mocapsearch.core.explain.Explanation` (the paper's method)."""
        self.set_method("paper")
        self.explanation = e
        self._cleared = False
        self.stack.show()
        mirrored = " (mirror image)" if e.mirrored else ""
        self.title.setToolTip(_MIRROR_TIP if e.mirrored else "")
        self.title.setText(f"<b>{name}</b>{mirrored}: Sim {e.sim:.3f} = {e.t:.2f} × LSim {e.lsim:.3f} "
                           f"+ {1 - e.t:.2f} × CSim {e.csim:.3f}, level {e.level}")
        # Each effector's share on the scale of a whole LSim (its mean over the five is LSim).
        eff = np.asarray(e.effector_lsim, dtype=float) * 5
        self._eff._bars.setOpts(width=eff)
        _set_labels(self._eff, eff, [f"{v:.2f}" for v in eff], 1.0)
        brushes = [pg.mkBrush(*(_BLUE if k <= e.level else _GREY)) for k in range(7)]
        self._lvl._bars.setOpts(height=e.effector_level.sum(axis=0), brushes=brushes)
        glb = np.asarray(e.global_ratios, dtype=float)
        self._glb._bars.setOpts(width=glb)
        _set_labels(self._glb, glb, [f"{v:.2f}" for v in glb], 1.0)

    def show_enhanced(self, name: str, e) -> None:
        """Show a :class:`mocapsearch.core.explain.EnhancedExplanation`."""
        self.set_method("enhanced")
        self.explanation = e
        self._cleared = False
        self.stack.show()
        # (As the paper's panel says it: at 1280x720 the longer words made the heading three lines
        # and cut the bottom chart's scale; the tooltip says it whole.)
        mirrored = " (mirror image)" if e.mirrored else ""
        self.title.setToolTip(_MIRROR_TIP if e.mirrored else "")
        order = np.argsort(-e.block_difference, kind="stable")[:2]
        # (Below what the bars show, 0.00, a difference is rounding: an identical clip differs in nothing.)
        most = " and ".join(BLOCK_TITLES[e.blocks[k][0]] for k in order if e.block_difference[k] >= 0.005)
        differ = f"; they differ most in {most}" if most else "; their motion features are the same"
        # (local only and global only are the similarity chart's: two lines, not three, at 1280x720)
        self.title.setText(f"<b>{name}</b>{mirrored}: Sim {e.sim:.3f} at t = {e.t:.2f}, L = {e.level}{differ}.")
        sims = np.array([e.sim, e.local_sim, e.global_sim])
        self._sims._bars.setOpts(width=sims, brushes=[pg.mkBrush(*c) for c in (_BLUE, _GREEN, _ORANGE)])
        _set_labels(self._sims, sims, [f"{v:.3f}" for v in sims], 1.0)
        shares = np.array([e.mahalanobis_share, e.lda_share])
        self._parts._bars.setOpts(width=shares)
        _set_labels(self._parts, shares, [f"{100 * v:.0f}%" for v in shares] if e.distance > 0 else ["", ""], 1.0)
        d = np.asarray(e.block_difference, dtype=float)
        # A fixed scale up to 2 SDs, so that bars compare across results; wider when needed.
        right = max(2.0, float(d.max()) * 1.25)
        p = self._blocks.getPlotItem()
        p.setXRange(0, right, padding=0.02)
        step = 0.5 if right <= 3 else 1.0 if right <= 6 else 2.0 if right <= 12 else 5.0
        p.getAxis("bottom").setTicks([[(v, f"{v:g}") for v in np.arange(0, right + 1e-9, step)]])
        self._blocks._bars.setOpts(width=d, brushes=[pg.mkBrush(*(_BLUE if local else _ORANGE))
                                                     for local in e.block_local])
        _set_labels(self._blocks, d, [f"{v:.2f}" for v in d], right, inside_from=0.75)
