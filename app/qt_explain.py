"""A small pyqtgraph panel explaining the selected result's score."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

__all__ = ["QtExplainPanel"]

_EFFECTORS = ("head", "L hand", "R hand", "L foot", "R foot")
_GLOBAL = ("right", "up", "forward")


class QtExplainPanel(QWidget):
    """Three bar charts: each effector's share of LSim, each level's LS_k, the three CSim ratios."""

    def __init__(self, parent=None):
        super().__init__(parent)
        pg.setConfigOptions(antialias=True)
        self.title = QLabel("Select a result to see why it scored as it did.")
        self.title.setWordWrap(True)
        self.plots = pg.GraphicsLayoutWidget()
        self.plots.setBackground("w")
        self.plots.setMinimumHeight(150)
        self._eff = self._plot(0, "LSim by effector", _EFFECTORS)
        self._lvl = self._plot(1, "LS_k by level", [str(k) for k in range(7)])
        self._glb = self._plot(2, "CSim ratios", _GLOBAL)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(self.title)
        lay.addWidget(self.plots, 1)
        self.explanation = None

    def _plot(self, col, title, ticks):
        p = self.plots.addPlot(row=0, col=col, title=title)
        p.setMouseEnabled(False, False)
        p.hideButtons()
        p.setYRange(0, 1, padding=0.02)
        p.getAxis("bottom").setTicks([list(enumerate(ticks))])
        p.setXRange(-0.6, len(ticks) - 0.4, padding=0)
        item = pg.BarGraphItem(x=np.arange(len(ticks)), height=np.zeros(len(ticks)), width=0.7,
                               brush=pg.mkBrush(52, 152, 219))
        p.addItem(item)
        p._bars = item
        return p

    def clear(self, text: str = "Select a result to see why it scored as it did.") -> None:
        self.explanation = None
        self.title.setText(text)
        for p in (self._eff, self._lvl, self._glb):
            p._bars.setOpts(height=np.zeros(len(p._bars.opts["x"])))

    def show_explanation(self, name: str, e) -> None:
        """Show a :class:`mocapsearch.core.explain.Explanation`."""
        self.explanation = e
        mirrored = " (mirror image)" if e.mirrored else ""
        self.title.setText(f"<b>{name}</b>{mirrored}: Sim {e.sim:.3f} = {e.t:.2f}·LSim {e.lsim:.3f} "
                           f"+ {1 - e.t:.2f}·CSim {e.csim:.3f} at level {e.level}")
        eff = e.effector_lsim * 5  # per effector, on the 0..1 scale of a whole LSim
        self._eff._bars.setOpts(height=eff)
        ls = e.effector_level.sum(axis=0)
        brushes = [pg.mkBrush(52, 152, 219) if k <= e.level else pg.mkBrush(189, 195, 199) for k in range(7)]
        self._lvl._bars.setOpts(height=ls, brushes=brushes)
        self._glb._bars.setOpts(height=e.global_ratios, brush=pg.mkBrush(230, 126, 34))
