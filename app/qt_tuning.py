"""The tuning view: mAP of the open library over t × L as a heatmap; a click sets t and L.

It mirrors a :class:`mocapsearch.core.search.SearchSession`: the session's library is what
it measures and the session's method is how (on a worker, with progress and cancel; a
method change computes it again), the session's (t, L) is the marked cell, and a click on a
cell calls ``session.set_controls`` (the window's sliders follow the session). The numbers
come from :func:`mocapsearch.core.tuning.map_grid` with the method's scorer
(:func:`mocapsearch.core.tuning.pair_scores_for`).
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPoint, QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import (
    QDialog, QGraphicsRectItem, QHBoxLayout, QLabel, QProgressBar, QPushButton, QVBoxLayout, QWidget,
)

from mocapsearch.core.enhanced import default_params, trained_on
from mocapsearch.core.methods import method_name
from mocapsearch.core.tuning import MAX_QUERIES, SEED, map_grid, pair_scores_for, tuning_queries, untunable_reason

from .qt_workers import Worker

__all__ = ["QtTuningView", "QtTuningDialog"]

_CMAP = "viridis"
_MARK = "#e74c3c"


class QtTuningView(QWidget):
    """Heatmap of mAP (rows t = 0..1, columns L = 0..6) with each cell's value written in it.

    Signals
    -------
    grid_shown() : a computed grid is on screen
    """

    grid_shown = Signal()
    #: The method of the grid shown or being computed changed (the dialog's title follows).
    method_shown = Signal(str)

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
        #: Queries evaluated at most (a bigger library is sampled, fixed seed).
        self.max_queries = MAX_QUERIES
        self.grid = None  # the TuningGrid shown, for self._grid_library and self.grid_method
        self._grid_library = None
        self.grid_method = None  # the method of the grid shown, or being computed
        self._trained_key, self._trained = None, None  # (see _trained_on)
        self._worker: Worker | None = None
        self._texts: list = []

        self.summary = QLabel()
        self.summary.setWordWrap(True)
        self.summary.setTextFormat(Qt.RichText)
        self.message = QLabel()
        self.message.setWordWrap(True)
        self.message.setObjectName("tuningMessage")
        self.message.setStyleSheet("#tuningMessage { color: #1f618d; background: #eaf2fb; "
                                   "border: 1px solid #1f618d; border-radius: 4px; padding: 8px; }")
        self.message.hide()

        self.plot_widget = pg.PlotWidget(background="w")
        self.plot_widget.setMinimumSize(420, 380)
        p = self.plot = self.plot_widget.getPlotItem()
        p.setMouseEnabled(False, False)
        p.hideButtons()
        p.setMenuEnabled(False)
        p.setLabel("left", "t   (0 = global travel only, 1 = local pose only)")
        p.setLabel("bottom", "level L   (0 coarse … 6 fine)")
        for name in ("left", "bottom"):
            ax = p.getAxis(name)
            ax.setPen(pg.mkPen("#444"))
            ax.setTextPen(pg.mkPen("#222"))
        self.image = pg.ImageItem(axisOrder="row-major")
        p.addItem(self.image)
        self.colorbar = pg.ColorBarItem(values=(0, 1), colorMap=pg.colormap.get(_CMAP),
                                        interactive=False, width=18, pen="#444")
        self.colorbar.setImageItem(self.image, insert_in=p)
        bar_axis = self.colorbar.axis
        bar_axis.setTextPen(pg.mkPen("#222"))
        bar_axis.enableAutoSIPrefix(False)  # mAP 0.45, not "450 (x0.001)"
        bar_axis.setLabel("mAP", color="#222")
        self.marker = QGraphicsRectItem()
        self.marker.setZValue(20)
        self.marker.hide()
        p.addItem(self.marker)
        self.plot_widget.scene().sigMouseClicked.connect(self._on_click)

        self.progress_bar = QProgressBar()
        self.progress_bar.setTextVisible(True)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop computing the grid")
        self.cancel_button.clicked.connect(self.cancel)
        self.compute_button = QPushButton("Compute again")
        self.compute_button.setToolTip("Compute the grid of the open library again")
        self.compute_button.clicked.connect(self.start)
        bottom = QHBoxLayout()
        bottom.addWidget(self.progress_bar, 1)
        bottom.addWidget(self.cancel_button)
        bottom.addWidget(self.compute_button, 0, Qt.AlignRight)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addWidget(self.summary)
        lay.addWidget(self.message)
        lay.addWidget(self.plot_widget, 1)
        lay.addLayout(bottom)
        self._set_busy(False)
        session.events.library.connect(self._on_library_change)
        session.events.controls.connect(self._on_controls_change)
        self._on_library_change(session.library)

    # ------------------------------------------------------------------ computing
    def is_computing(self) -> bool:
        return self._worker is not None

    def start(self) -> None:
        """Compute the grid of the session's library on a worker (replacing a running one)."""
        self.cancel()
        lib = self.session.library
        method = self.session.method
        self._set_method(method)
        reason = untunable_reason(lib)
        if reason is not None:
            self._show_message(reason)
            return
        if self.grid is not None and self._grid_library is lib:
            self.message.hide()
            self.plot_widget.show()  # the grid shown stays until the new one replaces it
        else:
            # No grid yet: a note instead of an empty plot (axes of -500..500 "(x0.001)").
            self.message.setText("The grid of mAP over t × L appears here when it is computed: each of "
                                 "its cells ranks the library once for every query.")
            self.message.show()
            self.plot_widget.hide()
        max_queries = self.max_queries
        scorer = pair_scores_for(method)

        def job(worker):
            queries, _ = tuning_queries(lib, max_queries, SEED)
            return map_grid(lib, queries=queries, pair_scores=scorer,
                            progress=lambda d, t: worker.report((d, t)), cancelled=worker.cancelled)

        w = Worker(job, "tuning", self)
        self._worker = w
        w.progress.connect(lambda ev: w is self._worker and self._on_progress(*ev))
        w.succeeded.connect(lambda grid: w is self._worker and self._on_done(lib, grid))
        w.failed.connect(lambda msg: w is self._worker and self._on_failed(msg))
        w.finished.connect(lambda: self._on_finished(w))
        self.progress_bar.setRange(0, 0)
        self.progress_bar.setFormat("starting…")
        self._set_busy(True)
        self.summary.setText(f"Computing mAP over t × L for <b>{len(lib)}</b> clips with the "
                             f"<b>{method_name(method)}</b> method…")
        w.start()

    def cancel(self) -> None:
        w, self._worker = self._worker, None
        if w is not None:
            w.cancel()
            self._set_busy(False)
            if self.grid is None or self._grid_library is not self.session.library:
                self.summary.setText("Cancelled. <i>Compute again</i> starts over.")
                self.message.setText("No grid: its computing was cancelled.")

    def _on_progress(self, done, total):
        self.progress_bar.setRange(0, max(1, total))
        self.progress_bar.setValue(done)
        self.progress_bar.setFormat(f"{100 * done // max(1, total)} %")

    def _on_done(self, lib, grid):
        self._worker = None
        self._set_busy(False)
        if grid is None:
            return
        self.show_grid(grid, lib)

    def _on_failed(self, msg):
        self._worker = None
        self._set_busy(False)
        self._show_message(f"The grid could not be computed: {msg}")

    def _on_finished(self, w):
        w.deleteLater()

    def _set_busy(self, busy: bool) -> None:
        self.progress_bar.setVisible(busy)
        self.cancel_button.setVisible(busy)
        self.compute_button.setVisible(not busy and self.session.library is not None)

    # ------------------------------------------------------------------ drawing
    def _show_message(self, text: str) -> None:
        self.grid = None
        self._grid_library = self.session.library  # what the message is about
        self.summary.setText("")
        self.message.setText(text)
        self.message.show()
        self.plot_widget.hide()
        self._set_busy(False)
        self.compute_button.hide()

    def show_grid(self, grid, lib) -> None:
        """Draw ``grid`` (a TuningGrid of library ``lib``)."""
        self.grid, self._grid_library = grid, lib
        self.message.hide()
        self.plot_widget.show()
        values = np.asarray(grid.map, dtype=float)
        finite = values[np.isfinite(values)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        if hi - lo < 1e-6:
            lo, hi = lo - 0.005, hi + 0.005  # one colour would hide nothing but divide by zero
        nt, nl = values.shape
        self.image.setImage(np.nan_to_num(values, nan=lo), autoLevels=False)
        self.image.setRect(QRectF(-0.5, -0.5, nl, nt))
        self.colorbar.setLevels((lo, hi))
        p = self.plot
        p.getAxis("left").setTicks([[(i, f"{t:.1f}") for i, t in enumerate(grid.ts)]])
        p.getAxis("bottom").setTicks([[(j, str(L)) for j, L in enumerate(grid.levels)]])
        p.setXRange(-0.5, nl - 0.5, padding=0)
        p.setYRange(-0.5, nt - 0.5, padding=0)
        for item in self._texts:
            p.removeItem(item)
        self._texts = []
        best = grid.best()
        bold = QFont()
        bold.setBold(True)
        for i in range(nt):
            for j in range(nl):
                v = values[i, j]
                # Dark text on the light (high) end of viridis, white on the dark end.
                light = np.isfinite(v) and (v - lo) / (hi - lo) > 0.55
                item = pg.TextItem("—" if not np.isfinite(v) else f"{v:.3f}", anchor=(0.5, 0.5),
                                   color="#111" if light else "#fff")
                if best is not None and (grid.ts[i], grid.levels[j]) == best[:2]:
                    item.setFont(bold)
                item.setPos(j, i)
                item.setZValue(10)
                p.addItem(item)
                self._texts.append(item)
        self._update_marker()
        self._update_summary()
        self.grid_shown.emit()

    def _update_summary(self) -> None:
        g = self.grid
        if g is None:
            return
        if g.sampled:
            who = (f"A random sample of <b>{g.queries}</b> of the {g.candidates} labelled clips "
                   f"(at most {self.max_queries}, seed {g.seed}) query the whole library.")
        else:
            who = (f"All <b>{g.queries}</b> labelled clips query all the others (a result is relevant "
                   f"when it has the query's label).")
        method = f"<b>{method_name(self.grid_method)}</b> method"
        best = g.best()
        s = self.session
        now = g.value(s.t, s.level)
        current = (f"current t = {s.t:.2f}, L = {s.level}: mAP <b>{now:.3f}</b>" if now is not None
                   else f"current t = {s.t:.2f}, L = {s.level} lies between rows (dashed)")
        trained = self._trained_on()
        caveat = (f"<br><b>Training figures:</b> the {method}'s parameters were fitted on {trained}, which this "
                  "library is, so these are not held-out figures (<tt>mocapsearch evaluate --protocol loso</tt> "
                  "gives those)." if trained else "")
        # Cells that read the same to the digits shown tie with the best (on the demo library, 60 read 1.000).
        with np.errstate(invalid="ignore"):
            ties = int(np.sum(np.round(np.asarray(g.map, dtype=float), 3) == round(best[2], 3))) - 1
        tie = f"; {ties} other cell{'s' if ties > 1 else ''} read{'' if ties > 1 else 's'} the same" if ties > 0 else ""
        self.summary.setText(f"mAP of this library over t × L, ranked by the {method}. {who}<br>"
                             f"Best: t = {best[0]:.1f}, L = {best[1]}: mAP <b>{best[2]:.3f}</b> (bold{tie}); "
                             f"{current} (<span style='color:{_MARK}'>red frame</span>). "
                             f"Click a cell to search with its t and L.{caveat}")

    def _trained_on(self) -> str | None:
        """The data the grid's method was fitted on, if the library is it (else None); worked
        out once per library and method, not on every move of t or L."""
        lib = self.session.library
        key = (lib.root, lib.paths[0] if len(lib) else None, self.grid_method) if lib is not None else None
        if self._trained_key != key:
            self._trained_key = key
            self._trained = (trained_on(default_params(), lib.root, lib.paths)
                             if self.grid_method == "enhanced" and lib is not None else None)
        return self._trained

    def current_cell(self) -> tuple[int, int, bool] | None:
        """The marked cell (row, column, exact) or None."""
        if self.grid is None:
            return None
        return self.grid.cell_of(self.session.t, self.session.level)

    def _update_marker(self) -> None:
        cell = self.current_cell()
        if cell is None:
            self.marker.hide()
            return
        i, j, exact = cell
        pen = pg.mkPen(_MARK, width=3, style=Qt.SolidLine if exact else Qt.DashLine)
        self.marker.setPen(pen)
        self.marker.setRect(QRectF(j - 0.46, i - 0.46, 0.92, 0.92))
        self.marker.show()

    def cell_center(self, row: int, column: int) -> QPoint:
        """Where cell (row, column) is drawn, in the plot widget's viewport (for clicks)."""
        scene = self.plot.vb.mapViewToScene(QPointF(column, row))
        return self.plot_widget.mapFromScene(scene)

    # ------------------------------------------------------------------ events
    def _on_click(self, ev):
        if self.grid is None or ev.button() != Qt.LeftButton:
            return
        pos = ev.scenePos()
        if not self.plot.vb.sceneBoundingRect().contains(pos):
            return
        v = self.plot.vb.mapSceneToView(pos)
        i, j = int(round(v.y())), int(round(v.x()))
        if 0 <= i < len(self.grid.ts) and 0 <= j < len(self.grid.levels):
            ev.accept()
            self.session.set_controls(t=self.grid.ts[i], level=self.grid.levels[j])

    def _set_method(self, method) -> None:
        if method != self.grid_method:
            self.grid_method = method
            self.method_shown.emit(method or self.session.method)

    def _clear_grid(self) -> None:
        self.cancel()
        self.grid = None
        self._grid_library = None
        for item in self._texts:
            self.plot.removeItem(item)
        self._texts = []
        self.image.clear()
        self.marker.hide()

    def _on_library_change(self, lib) -> None:
        self._clear_grid()
        if lib is None:
            self._show_message("Open a labelled library to see how well each t and L retrieves its clips.")
        elif self.isVisible():
            self.start()
        else:
            self.summary.setText("")

    def _on_controls_change(self) -> None:
        if self.grid_method is not None and self.grid_method != self.session.method:
            # Another method ranks now: this grid (or the one computing) is not its mAP.
            self._clear_grid()
            self._set_method(self.session.method)
            if self.isVisible() and self.session.library is not None:
                self.start()
            else:
                self.summary.setText("")
            return
        self._update_marker()
        self._update_summary()

    def showEvent(self, event):
        super().showEvent(event)
        lib = self.session.library
        stale = self._grid_library is not lib or self.grid_method != self.session.method
        if lib is not None and stale and not self.is_computing():
            self.start()


class QtTuningDialog(QDialog):
    """A window of its own for the tuning view (non-modal: the results re-rank beside it)."""

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.setModal(False)
        self.view = QtTuningView(session, self)
        self.view.method_shown.connect(self._on_method_shown)
        self._on_method_shown(session.method)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.view)
        self.resize(660, 640)

    def _on_method_shown(self, method: str) -> None:
        self.setWindowTitle(f"Tuning — mAP over t × L, {method_name(method)} method")
