"""A small pyqtgraph panel explaining the selected result's score."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

__all__ = ["QtExplainPanel"]

_EFFECTORS = ("head", "left hand", "right hand", "left foot", "right foot")
_GLOBAL = ("right", "up", "forward")
_BLUE = (52, 152, 219)
_GREY = (189, 195, 199)
_ORANGE = (230, 126, 34)


class QtExplainPanel(QWidget):
    """Each effector's part of LSim, each level's LS_k, and the three ratios of CSim.

    Named items are horizontal bars (their names need room); levels are columns. Three
    plot widgets side by side, so Qt shares the dock's width between them.
    """

    HINT = "Select a result to see why it scored as it did."

    def __init__(self, parent=None):
        super().__init__(parent)
        pg.setConfigOptions(antialias=True)
        self.title = QLabel(self.HINT)
        self.setToolTip("LSim by effector: each effector's similarity (their mean is LSim)\n"
                        "by level: LS_k, the local similarity at each level (blue: the levels averaged)\n"
                        "CSim ratios: min/max of the pelvis spreads, right / up / forward")
        self.title.setWordWrap(True)
        self._eff = self._hbars("by effector", _EFFECTORS, _BLUE)
        self._lvl = self._columns("by level", 7)
        self._glb = self._hbars("CSim ratios", _GLOBAL, _ORANGE)
        row = QHBoxLayout()
        row.setSpacing(2)
        for w, stretch in ((self._eff, 5), (self._lvl, 4), (self._glb, 4)):
            row.addWidget(w, stretch)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(self.title)
        lay.addLayout(row, 1)
        self.explanation = None

    def _plot(self, title):
        w = pg.PlotWidget(background="w")
        w.setMinimumSize(120, 130)
        p = w.getPlotItem()
        p.setTitle(title, size="9pt")
        p.setMouseEnabled(False, False)
        p.hideButtons()
        p.setMenuEnabled(False)
        return w, p

    def _hbars(self, title, names, colour):
        w, p = self._plot(title)
        n = len(names)
        p.setXRange(0, 1, padding=0.02)
        p.setYRange(-0.6, n - 0.4, padding=0)
        p.invertY(True)  # first item on top
        p.getAxis("left").setTicks([list(enumerate(names))])
        p.getAxis("bottom").setTicks([[(0, "0"), (0.5, ".5"), (1, "1")]])
        w._bars = pg.BarGraphItem(x0=np.zeros(n), y=np.arange(n), width=np.zeros(n), height=0.7,
                                  brush=pg.mkBrush(*colour))
        p.addItem(w._bars)
        return w

    def _columns(self, title, n):
        w, p = self._plot(title)
        p.setYRange(0, 1, padding=0.02)
        p.setXRange(-0.6, n - 0.4, padding=0)
        p.getAxis("bottom").setTicks([[(k, str(k)) for k in range(n)]])
        p.getAxis("left").setTicks([[(0, "0"), (0.5, ".5"), (1, "1")]])
        w._bars = pg.BarGraphItem(x=np.arange(n), height=np.zeros(n), width=0.7, brush=pg.mkBrush(*_BLUE))
        p.addItem(w._bars)
        return w

    def clear(self, text: str = HINT) -> None:
        self.explanation = None
        self.title.setText(text)
        self._eff._bars.setOpts(width=np.zeros(5))
        self._lvl._bars.setOpts(height=np.zeros(7))
        self._glb._bars.setOpts(width=np.zeros(3))

    def show_explanation(self, name: str, e) -> None:
        """Show a :class:`mocapsearch.core.explain.Explanation`."""
        self.explanation = e
        mirrored = " (mirror image)" if e.mirrored else ""
        self.title.setText(f"<b>{name}</b>{mirrored}: Sim {e.sim:.3f} = {e.t:.2f} × LSim {e.lsim:.3f} "
                           f"+ {1 - e.t:.2f} × CSim {e.csim:.3f}, level {e.level}")
        # Each effector's share on the scale of a whole LSim (its mean over the five is LSim).
        self._eff._bars.setOpts(width=e.effector_lsim * 5)
        brushes = [pg.mkBrush(*(_BLUE if k <= e.level else _GREY)) for k in range(7)]
        self._lvl._bars.setOpts(height=e.effector_level.sum(axis=0), brushes=brushes)
        self._glb._bars.setOpts(width=e.global_ratios)
