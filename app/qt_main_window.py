"""The MocapSearch main window: library browser, results that re-rank live, skeleton player.

The window mirrors :class:`mocapsearch.core.search.SearchSession` (library, query, controls,
ranking) and :class:`mocapsearch.core.playback.Playback`; it decides nothing itself. Long
work (indexing, a query, loading clips to play) runs on :class:`Worker` threads; a newer
job of a kind cancels the older one and stale results are dropped by request id.
"""

from __future__ import annotations

import html
import os
from collections import OrderedDict

from PySide6.QtCore import QCoreApplication, QEvent, QItemSelectionModel, QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QAbstractItemView, QCheckBox, QComboBox, QDockWidget, QDoubleSpinBox, QFileDialog, QFormLayout, QFrame,
    QHBoxLayout, QHeaderView, QLabel, QLineEdit, QMainWindow, QMessageBox, QProgressBar, QPushButton,
    QSlider, QSpinBox, QTableView, QToolButton, QVBoxLayout, QWidget,
)

from mocapsearch import __version__
from mocapsearch.core.explain import explain_enhanced, explain_pair
from mocapsearch.core.export import export_summary, plan_export, run_export
from mocapsearch.core.grouping import default_group_threshold
from mocapsearch.core.index import index_library, with_scan_errors
from mocapsearch.core.library import ON_DISK, Library, indexed_table
from mocapsearch.core.loading import is_motion_file, load_clip
from mocapsearch.core.methods import DEFAULT_METHOD, METHODS, default_controls, method_name, method_title
from mocapsearch.core.playback import display_clip
from mocapsearch.core.search import SearchSession, rescored, run_library_query, run_query
from mocapsearch.core.subsequence import format_range

from .qt_explain import QtExplainPanel
from .qt_models import (
    ROW_ROLE, ElideRightDelegate, LibraryFilterModel, LibraryTableModel, ResultsTreeModel, ResultsTreeView,
    SimBarDelegate,
)
from .qt_player import QtPlayer, skeleton_color
from .qt_workers import Worker

__all__ = ["QtMainWindow", "MAX_PLAYED_RESULTS", "RESCORE_ON_WORKER_ABOVE"]

#: Results shown in the player beside the query.
MAX_PLAYED_RESULTS = 4
_PLAYING_SOME = "Playing the best"
#: Libraries of more clips than this re-score a query for another method on a worker (a
#: query of 100,000 clips takes 0.5 s by the README's figures, so this many about 0.1 s: a
#: smaller library is done at once, without the list emptying meanwhile).
RESCORE_ON_WORKER_ABOVE = 20_000
#: Exports of more files than this copy on a worker, with progress and Cancel (24,639 files
#: took 10-12.5 s, the window frozen; a hundred small clips take a few tens of ms).
EXPORT_ON_WORKER_ABOVE = 200
_RECENT_MAX = 8
#: Posted to the window when a control moves: the controls are applied once per burst.
_APPLY_CONTROLS = QEvent.Type(QEvent.registerEventType())


class QtMessageBar(QFrame):
    """An inline, dismissable message above the player: errors never block the window."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("messageBar")
        self.label = QLabel()
        self.label.setWordWrap(True)
        self.label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        close = QToolButton()
        close.setText("✕")
        close.setAutoRaise(True)
        close.clicked.connect(self.hide)
        lay = QHBoxLayout(self)
        lay.setContentsMargins(8, 4, 4, 4)
        lay.addWidget(self.label, 1)
        lay.addWidget(close)
        self.level = ""
        self.about_query = False
        self.hide()

    def show_message(self, text: str, level: str = "info") -> None:
        colours = {"error": ("#fdecea", "#c0392b"), "info": ("#eaf2fb", "#1f618d"),
                   "ok": ("#e9f7ef", "#1e8449")}
        bg, fg = colours.get(level, colours["info"])
        self.setStyleSheet(f"#messageBar {{ background: {bg}; border: 1px solid {fg}; border-radius: 4px; }}"
                           f" QLabel {{ color: {fg}; }}")
        self.level = level
        self.about_query = False  # set by the window for a failed query's message
        self.label.setText(text)
        self.show()


class QtMainWindow(QMainWindow):
    """The application window.

    Signals
    -------
    library_loaded(object) : a library finished opening (the Library)
    query_failed(str) : a query could not be run (the message shown)
    ranking_shown() : the results list shows a new ranking
    exported(list) : an export finished (the written paths, its manifest last)
    """

    library_loaded = Signal(object)
    library_failed = Signal(str)
    query_failed = Signal(str)
    ranking_shown = Signal()
    players_loaded = Signal()
    exported = Signal(list)

    def __init__(self, settings: QSettings | None = None, parent=None, role_override: dict | None = None,
                 up: str | None = None):
        super().__init__(parent)
        self.settings = settings or QSettings()
        #: Indexing options for every library this window opens and their queries
        #: (``mocapsearch gui --roles FILE --up AXIS``): a role mapping, an up axis.
        self.role_override = role_override
        self.up = up
        self.session = SearchSession()
        self._workers: dict[str, Worker] = {}
        self._pending_open_query: str | None = None
        self._display_cache: OrderedDict[tuple, object] = OrderedDict()  # (path, frames or None, label) -> DisplayClip
        self._play_request = 0
        self.tuning_dialog = None  # made on first use (Tools → Tuning…)
        self.rescore_on_worker_above = RESCORE_ON_WORKER_ABOVE
        self.export_on_worker_above = EXPORT_ON_WORKER_ABOVE
        self._name_width = None  # the library's Name column width before “Failed only”
        self._shown_query = None  # the query the label and the player show
        self._kept_selection = None  # (paths, current) kept while a rescoring ranks nothing
        self._library_root = None  # the open library's folder (a filter is the library's own)
        self._played: list[tuple] = []  # (library path, window) of the results the player shows
        self._dock_widths: dict = {}  # {dock: width} the user wants (docks shrink with the window)
        self._window_size = None  # the size the last resizeEvent saw
        self._explain_height = None  # the explanation's height the user wants
        self._restoring_docks = False
        self.setWindowTitle("MocapSearch")
        self.setAcceptDrops(True)
        self._size_to_screen()
        self._build_player()
        self._build_library_dock()
        self._build_results_dock()
        self._build_explain_dock()
        self._build_status_bar()
        self._build_menus()
        self._connect_session()
        self._restore_settings()
        for dock in (self.library_dock, self.results_dock, self.explain_dock):
            dock.installEventFilter(self)

    # ------------------------------------------------------------------ construction
    def _build_player(self):
        central = QWidget()
        lay = QVBoxLayout(central)
        lay.setContentsMargins(4, 4, 4, 4)
        self.message_bar = QtMessageBar()
        self.query_label = QLabel("Drop a BVH or AMC clip here to search the library for similar motions.")
        self.query_label.setObjectName("queryLabel")
        self.query_label.setWordWrap(True)  # a long name must not widen the player's minimum
        self.query_label.setMinimumWidth(200)
        self.query_label.setStyleSheet("#queryLabel { font-size: 13pt; padding: 2px; }")
        self.player = QtPlayer()
        lay.addWidget(self.message_bar)
        lay.addWidget(self.query_label)
        lay.addWidget(self.player, 1)
        self.setCentralWidget(central)

    def _build_library_dock(self):
        dock = QDockWidget("Library", self)
        dock.setObjectName("libraryDock")
        w = QWidget()
        lay = QVBoxLayout(w)
        lay.setContentsMargins(4, 4, 4, 4)
        self.library_label = QLabel("No library open")
        self.library_label.setWordWrap(True)
        row = QHBoxLayout()
        self.library_filter = QLineEdit()
        self.library_filter.setPlaceholderText("Filter by name, folder or label")
        self.library_filter.setClearButtonEnabled(True)
        self.failed_only = QCheckBox("Failed only")
        row.addWidget(self.library_filter, 1)
        row.addWidget(self.failed_only)
        self.library_model = LibraryTableModel(self)
        self.library_proxy = LibraryFilterModel(self)
        self.library_proxy.setSourceModel(self.library_model)
        self.library_view = QTableView()
        self.library_view.setModel(self.library_proxy)
        self.library_view.setSortingEnabled(True)
        self.library_view.sortByColumn(0, Qt.AscendingOrder)
        self.library_view.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.library_view.setSelectionMode(QAbstractItemView.SingleSelection)
        self.library_view.verticalHeader().hide()
        self.library_view.verticalHeader().setDefaultSectionSize(22)
        self.library_view.horizontalHeader().setSectionResizeMode(QHeaderView.Interactive)
        self.library_view.horizontalHeader().setStretchLastSection(True)
        self.library_view.setColumnWidth(0, 190)
        self.library_view.setTextElideMode(Qt.ElideMiddle)
        self.library_view.setWordWrap(False)  # (wrapped at a hyphen, a name lost its end, not its middle)
        # Why a file failed reads from its start ("failed: line 130: frame 3 has…"): cut in
        # its middle, it read "failed: line… 66 channels". The whole of it is under the list.
        self.library_view.setItemDelegateForColumn(LibraryTableModel.STATUS_COLUMN,
                                                   ElideRightDelegate(self.library_view))
        self.library_view.setContextMenuPolicy(Qt.ActionsContextMenu)
        self.library_view.doubleClicked.connect(lambda idx: self.find_similar(self._library_row(idx)))
        self.library_view.setTabKeyNavigation(False)  # Tab goes to the next panel, not the next cell
        self.library_view.installEventFilter(self)
        self.library_reason = QLabel()  # why the current clip could not be indexed, whole
        self.library_reason.setObjectName("libraryReason")
        self.library_reason.setWordWrap(True)
        self.library_reason.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.library_reason.setStyleSheet("#libraryReason { color: #c0392b; }")
        self.library_reason.hide()
        self.library_view.selectionModel().currentChanged.connect(lambda *_: self._show_failure_reason())
        self.find_similar_button = QPushButton("Find similar")
        self.find_similar_button.setToolTip("Search the library for clips like the selected one (Ctrl+F)")
        self.find_similar_button.clicked.connect(lambda: self.find_similar())
        self.library_filter.textChanged.connect(lambda text: self._filter_library(text=text))
        self.failed_only.toggled.connect(lambda on: self._filter_library(failed_only=on))
        lay.addWidget(self.library_label)
        lay.addLayout(row)
        lay.addWidget(self.library_view, 1)
        lay.addWidget(self.library_reason)
        lay.addWidget(self.find_similar_button)
        dock.setWidget(w)
        self.addDockWidget(Qt.LeftDockWidgetArea, dock)
        self.library_dock = dock

    def _build_results_dock(self):
        dock = QDockWidget("Results", self)
        dock.setObjectName("resultsDock")
        w = QWidget()
        lay = QVBoxLayout(w)
        lay.setContentsMargins(4, 4, 4, 4)
        form = QFormLayout()
        self.method_combo = QComboBox()
        for k, m in enumerate(METHODS):
            self.method_combo.addItem(method_name(m), m)
            self.method_combo.setItemData(k, self._method_tip(m), Qt.ToolTipRole)
        self.method_combo.setToolTip(self._method_tip(self.session.method))
        self.method_combo.currentIndexChanged.connect(self._on_method_chosen)
        form.addRow("Method", self.method_combo)
        self.t_slider = QSlider(Qt.Horizontal)
        self.t_slider.setRange(0, 100)
        self.t_slider.setToolTip("t: weight of the local (pose) similarity against the global (travel) one")
        self.t_label = self._value_label("t = 0.00")
        trow = QHBoxLayout()
        trow.addWidget(QLabel("global"))
        trow.addWidget(self.t_slider, 1)
        trow.addWidget(QLabel("local"))
        trow.addWidget(self.t_label)
        form.addRow("t", trow)
        self.level_slider = QSlider(Qt.Horizontal)
        self.level_slider.setRange(0, 6)
        self.level_slider.setPageStep(1)
        self.level_slider.setTickPosition(QSlider.TicksBelow)
        self.level_slider.setTickInterval(1)
        self.level_slider.setToolTip("Level L: how finely the sphere around each limb is divided (0 coarse, 6 fine)")
        self.level_label = self._value_label("L = 6")
        lrow = QHBoxLayout()
        lrow.addWidget(self.level_slider, 1)
        lrow.addWidget(self.level_label)
        form.addRow("Level", lrow)
        orow = QHBoxLayout()
        self.mirror_check = QCheckBox("Mirror (left ⇋ right)")
        self.mirror_check.setToolTip("Also match the query's mirror image; rows won by it are marked ⇋")
        self.top_spin = QSpinBox()
        self.top_spin.setRange(1, 1_000_000)
        self.top_spin.setSingleStep(10)
        self.top_spin.setPrefix("top ")
        orow.addWidget(self.mirror_check)
        orow.addStretch(1)
        orow.addWidget(self.top_spin)
        form.addRow("", orow)
        grow = QHBoxLayout()
        self.group_check = QCheckBox("Group near-duplicates")
        self.group_check.setToolTip(
            "Fold each result whose Sim to a better-ranked one reaches the threshold under it "
            "(“+ n similar”; expand with the arrow or +).\nA collapsed group that is selected is "
            "exported and copied whole; expand it to pick single clips. The player plays the "
            "rows you select.")
        self.group_spin = QDoubleSpinBox()
        self.group_spin.setRange(0.5, 1.0)
        self.group_spin.setSingleStep(0.01)
        self.group_spin.setDecimals(2)
        self.group_spin.setPrefix("Sim ≥ ")
        self.group_spin.setToolTip("Results at least this similar to each other (at the current t and L) fold together")
        grow.addWidget(self.group_check)
        grow.addStretch(1)
        grow.addWidget(self.group_spin)
        form.addRow("", grow)
        lay.addLayout(form)
        self.results_model = ResultsTreeModel(self)
        self.results_view = ResultsTreeView()
        self.results_view.setModel(self.results_model)
        self.results_view.setUniformRowHeights(True)  # a long list lays out without asking each row
        self.results_view.setTreePosition(1)  # the arrow and the folded results in the Clip column
        self.results_view.setRootIsDecorated(False)  # no arrow room while nothing is grouped
        self.results_view.setExpandsOnDoubleClick(False)  # a double-click plays
        self.results_view.setAllColumnsShowFocus(True)
        self.results_view.setIndentation(14)
        self.results_view.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.results_view.setSelectionMode(QAbstractItemView.ExtendedSelection)
        self.results_view.setItemDelegateForColumn(2, SimBarDelegate(self.results_view))
        self.results_view.setItemDelegateForColumn(ResultsTreeModel.LABEL_COLUMN, ElideRightDelegate(self.results_view))
        self.results_view.setTextElideMode(Qt.ElideMiddle)  # variants differ at the end of names
        hh = self.results_view.header()  # the Clip column takes the rest (ResultsTreeView)
        hh.moveSection(ResultsTreeModel.GROUP_COLUMN, 2)  # "+ n similar" beside the name
        for c, wdt in ((0, 46), (2, 76), (3, 50), (4, 50), (5, 90), (ResultsTreeModel.GROUP_COLUMN, 84)):
            self.results_view.setColumnWidth(c, wdt)
        self.results_view.setColumnHidden(ResultsTreeModel.GROUP_COLUMN, True)
        self.results_view.doubleClicked.connect(self._on_result_double_click)
        self.results_view.installEventFilter(self)
        self.results_view.selectionModel().selectionChanged.connect(self._on_result_selection_change)
        self.results_count = QLabel("")
        # Wrapped: a longer count (grouping on) must not set the panel's least width, which a
        # dock keeps after the text shortens again (the player lost 100 px for good).
        self.results_count.setWordWrap(True)
        lay.addWidget(self.results_view, 1)
        lay.addWidget(self.results_count)
        dock.setWidget(w)
        self.addDockWidget(Qt.RightDockWidgetArea, dock)
        self.results_dock = dock
        # Slider bursts are coalesced: the newest values are applied once per event-loop pass,
        # by an event posted at normal priority. Qt posts its repaint requests at low priority,
        # so the re-ranked list is painted in the same pass as the moved slider: one
        # composition of the window per move, not two (a QTimer(0) fires after the repaint).
        self._controls_pending = False
        self.t_slider.valueChanged.connect(self._controls_changed)
        self.level_slider.valueChanged.connect(self._controls_changed)
        self.mirror_check.toggled.connect(self._controls_changed)
        self.top_spin.valueChanged.connect(self._controls_changed)
        self.group_check.toggled.connect(self._controls_changed)
        self.group_spin.valueChanged.connect(self._controls_changed)

    @staticmethod
    def _value_label(widest: str) -> QLabel:
        """A label of a slider's value, of a fixed size: its text changes on every move, and a
        label whose size may change asks the whole dock to lay itself out again (which
        repaints the results list once more)."""
        label = QLabel(widest)
        label.setFixedSize(max(70, label.sizeHint().width()), label.sizeHint().height())
        return label

    @staticmethod
    def _method_tip(method: str) -> str:
        t0, l0 = default_controls(method)
        return (f"{method_title(method)}.\nChoosing it re-ranks the results and resets t and L "
                f"to its defaults (t = {t0:.2f}, L = {l0}).")

    def _build_explain_dock(self):
        dock = QDockWidget("Why this result", self)
        dock.setObjectName("explainDock")
        self.explain_panel = QtExplainPanel()
        self.explain_panel.set_method(self.session.method)
        dock.setWidget(self.explain_panel)
        self.addDockWidget(Qt.RightDockWidgetArea, dock)
        self.explain_dock = dock

    def _build_status_bar(self):
        sb = self.statusBar()
        self.status_label = QLabel("")
        self.progress_bar = QProgressBar()
        self.progress_bar.setMaximumWidth(260)
        self.progress_bar.setTextVisible(True)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop indexing (what is done so far is kept), or an export (its files are "
                                      "taken back)")
        self.cancel_button.clicked.connect(self.cancel_indexing)
        sb.addWidget(self.status_label, 1)
        sb.addPermanentWidget(self.progress_bar)
        sb.addPermanentWidget(self.cancel_button)
        self.progress_bar.hide()
        self.cancel_button.hide()

    def _action(self, text, slot, shortcut=None, menu=None, tip=None, checkable=False):
        a = QAction(text, self)
        if shortcut:
            a.setShortcut(QKeySequence(shortcut))
        if tip:
            a.setStatusTip(tip)
        a.setCheckable(checkable)
        a.triggered.connect(slot)
        if menu is not None:
            menu.addAction(a)
        self.addAction(a)  # shortcuts work whichever dock has the focus
        return a

    def _build_menus(self):
        mb = self.menuBar()
        m = mb.addMenu("&File")
        self.open_action = self._action("&Open Query Clip…", lambda: self.open_query_dialog(), QKeySequence.Open, m,
                                        "Search the library for clips like a BVH or AMC file")
        self._action("Open &Library Folder…", lambda: self.open_library_dialog(), "Ctrl+Shift+O", m,
                     "Index and open a folder of motion files")
        self.recent_menu = m.addMenu("Open &Recent Library")
        self._action("Open &Demo Library", lambda: self.open_library(demo_library_path()), None, m)
        m.addSeparator()
        self.export_action = self._action("&Export Selected Results…", lambda: self.export_selected(), "Ctrl+E", m,
                                          "Copy the selected result clips (a selected collapsed group: all its "
                                          "clips) and a manifest to a folder")
        m.addSeparator()
        self._action("&Quit", self.close, QKeySequence.Quit, m)

        m = mb.addMenu("&Edit")
        self._action("&Find Similar to Library Clip", lambda: self.find_similar(), "Ctrl+F", m)
        self._action("Select &All Results", self.results_view.selectAll, None, m)
        self._action("&Copy Selected Paths", self.copy_selected_paths, QKeySequence.Copy, m)
        self._action("Filter &Library", lambda: self.library_filter.setFocus(), "Ctrl+L", m)

        m = mb.addMenu("&View")
        for dock in (self.library_dock, self.results_dock, self.explain_dock):
            m.addAction(dock.toggleViewAction())
        m.addSeparator()
        self.play_action = self._action("&Play / Pause", self.player.toggle_play, Qt.Key_Space, m)
        self._action("Step &Forward", lambda: self.player.step(1), Qt.Key_Right, m)
        self._action("Step &Back", lambda: self.player.step(-1), Qt.Key_Left, m)
        self._action("&Reset Camera", self.player.canvas.fit, "Ctrl+0", m)

        m = mb.addMenu("&Tools")
        self.tuning_action = self._action("&Tuning…", lambda: self.show_tuning(), "Ctrl+T", m,
                                          "mAP of this labelled library over t × L; click a cell to use it")

        m = mb.addMenu("&Help")
        self._action("&About MocapSearch", self.show_about, None, m)

    def _connect_session(self):
        self.session.events.controls.connect(self._on_controls_change)
        self.session.events.ranking.connect(self._on_ranking_change)
        self.session.events.query.connect(self._on_query_change)
        self.session.events.library.connect(self._on_library_change)

    # ------------------------------------------------------------------ settings
    def _restore_settings(self):
        s = self.settings
        geo = s.value("window/geometry")
        if geo is not None:
            self.restoreGeometry(geo)
        state = s.value("window/state")
        if state is None or not self.restoreState(state):
            # First start: room for names in both lists; the player takes the rest.
            QTimer.singleShot(0, self._default_dock_sizes)
        # The method first: t and L are read as that method's. Settings from before the
        # method choice hold the paper's t and L, which mean little for another method.
        method = s.value("search/method")
        self.session.set_controls(method=method if method in METHODS else DEFAULT_METHOD)
        t0, l0 = default_controls(self.session.method)
        if method in METHODS:
            t0, l0 = float(s.value("search/t", t0)), int(s.value("search/level", l0))
        self.t_slider.setValue(int(round(t0 * 100)))
        self.level_slider.setValue(l0)
        self.mirror_check.setChecked(s.value("search/mirror", False) in (True, "true"))
        self.top_spin.setValue(int(s.value("search/top", 100)))
        self.group_spin.setValue(float(s.value("search/group_threshold",
                                               default_group_threshold(self.session.method))))
        self.group_check.setChecked(s.value("search/group", False) in (True, "true"))
        self._apply_controls()
        self._on_controls_change()  # the method's name and headers, even if nothing changed
        pb = self.player.playback
        pb.set_speed(float(s.value("player/speed", 1.0)))
        pb.set_loop(s.value("player/loop", True) in (True, "true"))
        self.player.trails_box.setChecked(s.value("player/trails", False) in (True, "true"))
        self.player.follow_box.setChecked(s.value("player/follow", False) in (True, "true"))
        self._update_recent_menu()

    def _size_to_screen(self):
        from PySide6.QtGui import QGuiApplication

        screen = QGuiApplication.primaryScreen()
        avail = screen.availableGeometry() if screen is not None else None
        w, h = 1560, 940
        if avail is not None:
            w, h = min(w, int(avail.width() * 0.95)), min(h, int(avail.height() * 0.92))
        self.resize(w, h)

    #: The explanation's share of the height it and the results list have (a first start).
    EXPLAIN_SHARE = 0.34

    def _default_dock_sizes(self):
        # In proportion to the window (a laptop's 1366x768 leaves the player 500 px with the
        # widths of a 1560 px window), within what the lists' names and the charts need.
        w, h = self.width(), self.height()
        lib = int(min(320, max(220, 0.19 * w)))
        # (At 1280 px the Clip column then has 150 px: walk_exhausted_019 whole, and a long
        # take's "walk_elderly_001  0.0–9.5 s" mostly; with 470 px it read "walk_elde…0.0–9.5 s".)
        res = int(min(600, max(490, 0.38 * w)))
        self.resizeDocks([self.library_dock, self.results_dock], [lib, res], Qt.Horizontal)
        # Heights that add up to what the two have: other sizes are scaled to it (at 1280x720
        # the explanation took 290 of 674 px, the results list showed 11 rows).
        total = self.results_dock.height() + self.explain_dock.height()
        if total <= 0:  # (not laid out yet)
            total = h - 120
        least = self.explain_dock.minimumSizeHint().height()
        explain = int(min(320, max(least, self.EXPLAIN_SHARE * total)))
        self.resizeDocks([self.results_dock, self.explain_dock], [max(200, total - explain), explain], Qt.Vertical)

    #: Width the player keeps at least when docks get their widths back.
    PLAYER_MIN_WIDTH = 420

    def _side_docks(self):
        return [d for d in (self.library_dock, self.results_dock)
                if d.isVisible() and not d.isFloating()]

    def resizeEvent(self, event):
        """A window made smaller squeezes the side panels; made larger again, the panels get
        the widths they had (as far as the player keeps PLAYER_MIN_WIDTH), instead of the
        player taking all of it."""
        super().resizeEvent(event)
        self._window_size = self.size()
        if event.size().height() > event.oldSize().height():
            self._restore_explain_height()
        if not self._dock_widths or event.size().width() <= event.oldSize().width():
            return
        docks = self._side_docks()
        want = [self._dock_widths.get(d, d.width()) for d in docks]
        room = max(0, self.width() - self.PLAYER_MIN_WIDTH)
        if sum(want) > room:
            want = [int(w * room / sum(want)) for w in want]
        if any(w > d.width() + 1 for w, d in zip(want, docks)):
            self._give_back(docks, [max(w, d.width()) for w, d in zip(want, docks)], Qt.Horizontal)

    def _give_back(self, docks, sizes, orientation):
        """resizeDocks, with the sizes it gives not taken for the user's (they may be less)."""
        self._restoring_docks = True
        self.resizeDocks(docks, sizes, orientation)
        QTimer.singleShot(0, lambda: setattr(self, "_restoring_docks", False))

    def _restore_explain_height(self):
        """The results list and the explanation share the right side: made taller again, the
        window gives the explanation back the height it had (the list took all of it)."""
        want, res, exp = self._explain_height, self.results_dock, self.explain_dock
        if not want or not (res.isVisible() and exp.isVisible()) or res.isFloating() or exp.isFloating() \
                or self.dockWidgetArea(res) != self.dockWidgetArea(exp) or exp.height() >= want - 1:
            return
        total = res.height() + exp.height()
        want = min(want, max(0, total - 200))  # (the list keeps 200 px)
        if want > exp.height() + 1:
            self._give_back([res, exp], [total - want, want], Qt.Vertical)

    def _dock_resized(self, dock):
        # The window's layout resizes the docks before the window's resizeEvent runs: a dock
        # resized while the window's size is not yet the one its last resizeEvent saw is
        # squeezed (or grown) by the window, not by the user.
        if (self._window_size == self.size() and not self._restoring_docks and self.isVisible()
                and not dock.isFloating()):
            # The user dragged a separator (or restored a layout): the size to come back to.
            if dock is self.explain_dock:
                self._explain_height = dock.height()
            else:
                self._dock_widths[dock] = dock.width()

    def save_settings(self):
        s = self.settings
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState())
        s.setValue("search/method", self.session.method)
        s.setValue("search/t", self.session.t)
        s.setValue("search/level", self.session.level)
        s.setValue("search/mirror", self.session.mirror)
        s.setValue("search/top", self.session.top)
        s.setValue("search/group", self.session.group_threshold is not None)
        s.setValue("search/group_threshold", self.group_spin.value())
        if self.session.library is not None:
            s.setValue("library/last", self.session.library.root)
        s.setValue("player/speed", self.player.playback.speed)
        s.setValue("player/loop", self.player.playback.loop)
        s.setValue("player/trails", self.player.trails_box.isChecked())
        s.setValue("player/follow", self.player.follow_box.isChecked())
        s.sync()

    def recent_libraries(self) -> list[str]:
        v = self.settings.value("library/recent", [])
        if isinstance(v, str):
            v = [v]
        return [p for p in (v or []) if p]

    def _remember_library(self, root: str):
        recent = [root] + [p for p in self.recent_libraries() if p != root]
        self.settings.setValue("library/recent", recent[:_RECENT_MAX])
        self.settings.setValue("library/last", root)
        self._update_recent_menu()

    def _update_recent_menu(self):
        self.recent_menu.clear()
        recent = self.recent_libraries()
        for p in recent:
            a = self.recent_menu.addAction(p)
            a.triggered.connect(lambda checked=False, p=p: self.open_library(p))
        self.recent_menu.setEnabled(bool(recent))

    # ------------------------------------------------------------------ library
    def open_library_dialog(self):
        d = QFileDialog.getExistingDirectory(self, "Open a library folder",
                                             self.settings.value("library/last", os.path.expanduser("~")))
        if d:
            self.open_library(d)

    def open_library(self, root: str, then_query: str | None = None) -> None:
        """Index ``root`` in the background (status bar progress, cancellable), then open it."""
        root = os.path.abspath(root)
        if not os.path.isdir(root):
            self.show_error(f"{root}: no such folder")
            return
        self._pending_open_query = then_query
        self._stop_worker("index")

        model = self.library_model

        override, up = self.role_override, self.up

        def job(worker):
            # Options of the user's: their own index file beside the library's main one.
            report = index_library(root, progress=worker.report, cancel=worker.cancelled, role_override=override,
                                   up=up, unwritable_ok=True)
            # The SDs and APs stay in the file (core.library.ON_DISK), unless rows must be added for
            # what the scan could not use (a folder named x.bvh, a symlink loop): listed too.
            table = indexed_table(report.index_path, report, on_disk=() if report.scan_errors else ON_DISK)
            lib = Library(root, with_scan_errors(table, report.scan_errors), report.index_path, override, up)
            lib.short_names  # (made here, off the UI thread, as the list's texts below)
            # The library list's names, statuses and order are made here, off the UI thread.
            return lib, report, model.prepare(lib)

        w = Worker(job, "index", self)
        self._start_worker("index", w, self._on_library_opened, self._on_library_failed, self._on_index_progress)
        self.status_label.setText(f"Indexing {root}…")
        self.progress_bar.setRange(0, 0)
        self.progress_bar.show()
        self.cancel_button.show()

    def cancel_indexing(self):
        """The status bar's Cancel: the indexing, else an export (which takes back its files)."""
        w = self._workers.get("index")
        if w is not None:
            w.cancel()
            self.status_label.setText("Cancelling… (what is done is kept)")
        elif self._workers.get("export") is not None:
            self._workers["export"].cancel()
            self.status_label.setText("Cancelling the export…")

    def _on_index_progress(self, ev):
        if ev.phase == "index" and ev.total:
            self.progress_bar.setRange(0, ev.total)
            self.progress_bar.setValue(ev.done)
            self.progress_bar.setFormat(f"{ev.done}/{ev.total}")
        elif ev.phase == "write":
            self.status_label.setText("Writing the index…")

    def _on_library_opened(self, result):
        lib, report, prepared = result
        self.library_model.expect(prepared)
        if "export" not in self._workers:  # (an export's bar stays)
            self._hide_progress()
        previous = self.session.query.path if self.session.query is not None else None
        self.session.set_library(lib)
        self._remember_library(lib.root)
        failed = len(lib.failures())  # scan errors included
        parts = [f"{len(lib)} clips", f"{failed} failed" if failed else "", "indexing cancelled: "
                 "the rest is indexed next time" if report.cancelled else "", report.note or ""]
        self.status_label.setText(f"{lib.root}: " + ", ".join(p for p in parts if p))
        # One bar says all of it: a read-only library's note must not hide the failures.
        messages = []
        if failed:
            messages.append(f"{failed} file(s) of this library could not be indexed; tick “Failed only” "
                            "in the library to see them and why.")
            if lib.role_override and failed == len(lib):
                messages.append("Not one clip fits the role mapping this window was started with "
                                "(mocapsearch gui --roles): does it name this library's joints?")
        if report.note:
            messages.append(report.note[:1].upper() + report.note[1:] + ".")
        if report.rebuilt:  # (the command line says it too)
            messages.append(f"The index was made anew: {report.rebuilt}.")
        if report.cancelled:
            messages.append(f"Indexing was cancelled: {len(lib)} clips are searchable now; the rest are "
                            "indexed the next time this library is opened.")
        searchable = bool(lib.valid.any())
        if not len(lib) and not report.cancelled:
            messages.append(f"{lib.root} holds no .bvh or .amc file (subfolders included): open another "
                            "folder to search.")
        if messages:
            self.message_bar.show_message(" ".join(messages), "error" if failed else "info")
        else:
            self.message_bar.hide()  # what it said was about the library shown before
        self.library_loaded.emit(lib)
        q, self._pending_open_query = self._pending_open_query, None
        if q is None and previous and os.path.isfile(previous) and searchable:
            q = previous  # the library changed under the query: search it again
        if q:
            self.open_query(q)

    def _on_library_failed(self, message):
        self._hide_progress()
        self.status_label.setText("")
        self.show_error(message)
        self.library_failed.emit(message)

    def _hide_progress(self):
        self.progress_bar.hide()
        self.cancel_button.hide()

    def _on_library_change(self, lib):
        if lib is None or lib.root != self._library_root:
            # Another library: the last one's filter would hide it (and say nothing).
            self._library_root = lib.root if lib is not None else None
            self.library_filter.clear()
            self.failed_only.setChecked(False)
        self._shown_query = None
        self._kept_selection = None
        self.library_model.set_library(lib)
        self._show_failure_reason()
        self._show_failure_columns(self.failed_only.isChecked())
        self.results_model.set_clip_names(lib.short_names if lib is not None else None)
        self.results_model.set_rows([])
        self.explain_panel.clear()
        self.player.set_clips([])
        self.query_label.setText("Drop a BVH or AMC clip here to search the library for similar motions.")
        self._show_library_label()
        if lib is not None:
            self.setWindowTitle(f"MocapSearch — {_library_name(lib.root)}")

    def _show_library_label(self) -> None:
        """The library's name, its clips and failures, its folder; what the lists leave out of
        the names (the start every one shares)."""
        lib = self.session.library
        if lib is None:
            self.library_label.setText("No library open")
            return
        ok = int(lib.valid.sum())
        options = ", ".join(x for x in (f"{len(lib.role_override)} role(s) mapped" if lib.role_override else "",
                                        f"up {lib.up}" if lib.up else "") if x)
        # (Not the ".bvh" they may all end with too, which reads for itself.)
        start = self.library_model.shared_start()
        shared = f" · names shown without their “{html.escape(start)}”" if start else ""
        model = self.library_model
        shown = f" · <b>{model.shown_count():,} of {len(lib):,} clips shown</b>" if model.filtered() else ""
        self.library_label.setText(f"<b>{_library_name(lib.root)}</b> — {ok:,} clips"
                                   f"{f', {len(lib) - ok:,} failed' if ok < len(lib) else ''}"
                                   f"{f' ({options})' if options else ''}{shown}<br>"
                                   f"<small>{html.escape(lib.root)}{shared}</small>")

    def _show_failure_columns(self, failed_only: bool) -> None:
        """With “Failed only”, the name and why it failed; else every column but an empty Folder."""
        lib = self.session.library
        flat = lib is None or not any("/" in p for p in lib.paths)
        for c in range(1, self.library_model.columnCount() - 1):
            self.library_view.setColumnHidden(c, failed_only or (c == 1 and flat))
        if failed_only:
            if self._name_width is None:
                self._name_width = self.library_view.columnWidth(0)
            self.library_view.resizeColumnToContents(0)  # the rest of the width for the reason
        elif self._name_width is not None:
            # Back to the width it had: fitted to "cut.bvh", names of the whole library were cut.
            self.library_view.setColumnWidth(0, self._name_width)
            self._name_width = None

    def _library_row(self, proxy_index=None) -> int | None:
        if proxy_index is None:
            sel = self.library_view.selectionModel().selectedRows()
            if not sel:
                return None
            proxy_index = sel[0]
        return proxy_index.data(ROW_ROLE)

    def _filter_library(self, text=None, failed_only=None):
        """Apply the library filter; the selected clip stays selected if it is still shown."""
        row = self._library_row()
        if text is not None:
            self.library_proxy.set_text(text)
        if failed_only is not None:
            self.library_proxy.set_failed_only(failed_only)
            self._show_failure_columns(failed_only)
        shown = self.library_model.view_row(row) if row is not None else None
        if shown is not None:
            self.library_view.selectRow(shown)
        self._show_library_label()  # (how many clips the filter leaves)
        self._show_failure_reason()

    def _show_failure_reason(self) -> None:
        """Under the list, why the current clip could not be indexed (its row cuts it short)."""
        idx = self.library_view.currentIndex()
        why = self.library_model.failure(idx.row()) if idx.isValid() and self.session.library is not None else ""
        if why:
            path = self.library_model.path_text(idx.row())
            self.library_reason.setText(f"<b>{html.escape(path)}</b> could not be indexed: {html.escape(why)}")
        self.library_reason.setVisible(bool(why))

    # ------------------------------------------------------------------ query
    def open_query_dialog(self):
        start = self.session.library.root if self.session.library is not None else os.path.expanduser("~")
        path, _ = QFileDialog.getOpenFileName(self, "Open a query clip", start,
                                              "Motion files (*.bvh *.BVH *.amc *.AMC);;All files (*)")
        if path:
            self.open_query(path)

    def open_query(self, path: str) -> None:
        """Search the library for clips like the file at ``path`` (on a worker)."""
        lib = self.session.library
        if lib is None:
            self.show_error("Open a library first: File → Open Library Folder, or drop a folder here.")
            return
        rid = self.session.next_request_id()
        method = self.session.method
        self._stop_worker("query")
        self._stop_worker("rescore")
        self._run_query_worker(lambda worker: run_query(lib, path, rid, worker.cancelled, method),
                               os.path.basename(path))

    def find_similar(self, row: int | None = None) -> None:
        """Query with a library clip (the selected one by default)."""
        lib = self.session.library
        if row is None:
            row = self._library_row()
        if lib is None or row is None:
            self.show_error("Select a clip of the library first.")
            return
        if not lib.valid[row]:
            self.show_error(f"{lib.paths[row]} could not be indexed: {lib.table['error'][row]}")
            return
        rid = self.session.next_request_id()
        method = self.session.method
        self._stop_worker("query")
        self._stop_worker("rescore")
        self._run_query_worker(lambda worker: run_library_query(lib, row, rid, worker.cancelled, method),
                               lib.short_names[row])

    def _run_query_worker(self, fn, name):
        def job(worker):
            q = fn(worker)
            if q is None:
                return None
            # The query's skeleton for the player is made here too, off the UI thread.
            return q, display_clip(q.clip, q.features, name)

        w = Worker(job, "query", self)
        self.status_label.setText(f"Searching for clips like {name}…")
        self._start_worker("query", w, self._on_query_done, self._on_query_failed)

    def _on_query_done(self, result):
        if result is None:
            return
        query, self._query_display = result
        s = self.session
        if query.method != s.method and self._rescores_on_worker():
            # The method was changed while the query ran: score it again off the UI thread.
            if s.is_current(query.request_id):
                self._rescore_on_worker(query)
            return
        if s.set_query(query):
            self._say_ranked()

    def _ranked_count(self) -> int:
        """Clips a query ranks: the library's indexed ones, but the query when it is one of them."""
        lib, q = self.session.library, self.session.query
        if lib is None:
            return 0
        return int(lib.valid.sum()) - (q is not None and q.library_row is not None)

    def _say_ranked(self):
        lib = self.session.library
        failed = len(lib) - int(lib.valid.sum())
        n = self._ranked_count()
        notes = [note for note in ("the query itself left out" if n < lib.valid.sum() else "",
                                   f"{failed} could not be indexed" if failed else "") if note]
        extra = f" ({'; '.join(notes)})" if notes else ""
        self.status_label.setText(f"{n} clips ranked by the {method_name(self.session.method)} method{extra}")

    # ------------------------------------------------------------------ method
    def _rescores_on_worker(self) -> bool:
        lib = self.session.library
        return lib is not None and len(lib) > self.rescore_on_worker_above

    def _on_method_chosen(self, index):
        method = self.method_combo.itemData(index)
        s = self.session
        self.method_combo.setToolTip(self._method_tip(method))
        if method == s.method:
            return
        # The methods' Sim scales differ: the grouping threshold starts from the new one's default.
        self.group_spin.setValue(default_group_threshold(method))
        if not self._rescores_on_worker():
            s.set_controls(method=method)  # O(N), a few milliseconds: here and now
            if s.query is not None:
                self._say_ranked()
                self._hide_query_message()
            return
        self._stop_worker("rescore")
        s.set_controls(method=method, rescore=False)  # t and L follow now; the ranking waits
        if s.awaiting_rescore and "query" not in self._workers:
            self._rescore_on_worker(s.query)
        # (A query still running arrives scored by the old method: _on_query_done rescores it.)

    def _hide_query_message(self) -> None:
        """Another ranking of the query: the last query's error or export was about another."""
        if self.message_bar.about_query:
            self.message_bar.hide()

    def _rescore_on_worker(self, query):
        lib, method = self.session.library, self.session.method
        w = Worker(lambda worker: rescored(lib, query, method), "rescore", self)
        self.status_label.setText(f"Re-scoring {len(lib)} clips with the {method_name(method)} method…")
        self._start_worker("rescore", w, self._on_rescored, self._on_query_failed)

    def _on_rescored(self, query):
        if query.method == self.session.method and self.session.set_query(query):
            self._say_ranked()
            self._hide_query_message()

    def _on_query_failed(self, message):
        # The previous query, ranking and player stay as they were.
        if self.session.query is not None:
            self.status_label.setText("The query could not be run; the results of the last one stay")
        else:
            self.status_label.setText("The query could not be run")
        # The command line's words for a role mapping, as the window takes one.
        message = message.replace("a role mapping file: --roles FILE,", "a role mapping file (start the window "
                                  "with mocapsearch gui --roles FILE),")
        self.show_error(message, about_query=True)
        self.query_failed.emit(message)

    def _on_query_change(self, query):
        rescored_only = self._shown_query is not None and query.clip is self._shown_query.clip
        self._shown_query = query
        if rescored_only:
            return  # the same clip scored by another method: label and player stay
        lib = self.session.library
        if query.library_row is not None:
            name, where = lib.short_names[query.library_row], ""
        else:  # (a library clip of its name is then told apart from it)
            name = os.path.basename(query.path)
            where = f"outside the library, in {html.escape(os.path.dirname(query.path))}; "
        self.query_label.setText(f"Query: <b>{html.escape(name)}</b> "
                                 f"<small>({query.clip.n_frames}&nbsp;frames, {query.clip.duration:.1f}&nbsp;s; "
                                 f"{where}orange, leftmost in the player)</small>")
        if self.message_bar.about_query:  # a successful query answers the last query's error
            self.message_bar.hide()
        self._play([])

    # ------------------------------------------------------------------ controls and ranking
    def _controls_changed(self, *_):
        self.t_label.setText(f"t = {self.t_slider.value() / 100:.2f}")
        self.level_label.setText(f"L = {self.level_slider.value()}")
        if not self._controls_pending:
            self._controls_pending = True
            QCoreApplication.postEvent(self, QEvent(_APPLY_CONTROLS))

    def customEvent(self, e):  # only events of the types registered here reach Python
        if e.type() == _APPLY_CONTROLS:
            self._controls_pending = False  # a move from here on posts again: the last value always lands
            self._apply_controls()
            return
        super().customEvent(e)

    def _apply_controls(self):
        self.t_label.setText(f"t = {self.t_slider.value() / 100:.2f}")
        self.level_label.setText(f"L = {self.level_slider.value()}")
        self.group_spin.setEnabled(self.group_check.isChecked())
        self.session.set_controls(t=self.t_slider.value() / 100, level=self.level_slider.value(),
                                  mirror=self.mirror_check.isChecked(), top=self.top_spin.value(),
                                  group_threshold=self.group_spin.value() if self.group_check.isChecked() else None)

    def _on_controls_change(self):
        """The controls mirror the session, whoever set it (a slider, the tuning view)."""
        s = self.session
        for widget, value in ((self.t_slider, int(round(s.t * 100))), (self.level_slider, s.level),
                              (self.top_spin, s.top)):
            if widget.value() != value:
                widget.blockSignals(True)
                widget.setValue(value)
                widget.blockSignals(False)
        grouped = s.group_threshold is not None
        for box, on in ((self.mirror_check, s.mirror), (self.group_check, grouped)):
            if box.isChecked() != on:
                box.blockSignals(True)
                box.setChecked(on)
                box.blockSignals(False)
        if grouped and abs(self.group_spin.value() - s.group_threshold) > 1e-9:
            self.group_spin.blockSignals(True)
            self.group_spin.setValue(s.group_threshold)
            self.group_spin.blockSignals(False)
        self.group_spin.setEnabled(grouped)
        self.t_label.setText(f"t = {self.t_slider.value() / 100:.2f}")
        self.level_label.setText(f"L = {self.level_slider.value()}")
        k = self.method_combo.findData(s.method)
        if self.method_combo.currentIndex() != k:
            self.method_combo.blockSignals(True)
            self.method_combo.setCurrentIndex(k)
            self.method_combo.blockSignals(False)
            self.method_combo.setToolTip(self._method_tip(s.method))
        self.results_dock.setWindowTitle(f"Results — {method_name(s.method)}")
        self.results_model.set_method(s.method)

    def show_tuning(self) -> None:
        """Open the tuning window (mAP over t × L of the open library)."""
        if self.tuning_dialog is None:
            from .qt_tuning import QtTuningDialog

            self.tuning_dialog = QtTuningDialog(self.session, self)
        self.tuning_dialog.show()
        self.tuning_dialog.raise_()
        self.tuning_dialog.activateWindow()

    def _on_ranking_change(self, rows):
        view, model = self.results_view, self.results_model
        selected = {(model.groups[g].leader if m < 0 else model.groups[g].members[m]).path
                    for g, m in view.selected_positions()}
        current = model.row_at(view.currentIndex())
        current = current.path if current is not None else None
        current_shown = current is not None and view.viewport().rect().intersects(view.visualRect(view.currentIndex()))
        if self.session.awaiting_rescore:  # the list empties until the rescored query comes
            if self._kept_selection is None:
                self._kept_selection = (selected, current)
        elif self._kept_selection is not None:
            (selected, current), self._kept_selection = self._kept_selection, None
            current_shown = current is not None
        expanded = {g.leader.path for k, g in enumerate(model.groups)
                    if g.members and view.isExpanded(model.index(k, 0))}
        groups = self.session.groups
        grouped = self.session.group_threshold is not None
        sm = view.selectionModel()
        # A re-rank of the same shape moves the rows in place (a layout change: the selection,
        # the current row and the open groups follow their clips); the selection is the same
        # clips', so nothing is told it changed (the player does not reload).
        sm.blockSignals(True)
        model.set_rows(rows, groups)
        sm.blockSignals(False)
        # Only on a change: each call lays the whole list out again.
        if view.rootIsDecorated() != grouped:
            view.setRootIsDecorated(grouped)
        if view.isColumnHidden(ResultsTreeModel.GROUP_COLUMN) == grouped:
            view.setColumnHidden(ResultsTreeModel.GROUP_COLUMN, not grouped)
        for k, g in enumerate(groups):  # a group stays open while its leader leads it
            if g.members and g.leader.path in expanded:
                view.expand(model.index(k, 0))
        # Keep the user's selection across a re-rank: same clips, new places (a folded clip's
        # group opens, so that nothing selected is hidden); after a reset, select them again.
        sm.blockSignals(True)
        current_idx = None
        for path in selected | ({current} if current else set()):
            idx = model.index_of(path)
            if not idx.isValid():
                continue
            if idx.parent().isValid():
                view.expand(idx.parent())
            if path in selected:
                sm.select(idx, QItemSelectionModel.Select | QItemSelectionModel.Rows)
            if path == current:
                sm.setCurrentIndex(idx, QItemSelectionModel.NoUpdate)
                current_idx = idx
        sm.blockSignals(False)
        # Lay the list out now: left to its paint, the layout asks for a second paint.
        view.layout_now()
        if current_idx is not None and current_shown:
            # The clip the user was on, shown before the move, stays in sight (it played and was
            # explained off-screen, and Export took it, with no row to be seen).
            view.scrollTo(current_idx, QAbstractItemView.EnsureVisible)
        if len(selected) > MAX_PLAYED_RESULTS and not self.session.awaiting_rescore:
            # The best-ranked of the selection may be others now: the player follows.
            self._play_selection(only_if_changed=True)
        lib = self.session.library
        n = self._ranked_count()
        name = method_name(self.session.method)
        text = f"{len(rows)} of {n} clips shown, ranked by the {name} method" if rows else ""
        if rows and grouped:
            text += (f", in {len(groups)} row{'s' if len(groups) != 1 else ''} (near-duplicates folded)"
                     if len(groups) < len(rows) else
                     f"; none is a near-duplicate of another at Sim ≥ {self.group_spin.value():.2f}")
        if self.session.awaiting_rescore:
            text = f"Re-scoring {len(lib)} clips with the {name} method…"
        self.results_count.setText(text)
        self._update_explanation()
        self.ranking_shown.emit()

    def selected_result_rows(self):
        """The results of the selected rows in rank order (a group's row: its leader)."""
        groups = self.results_model.groups
        rows = [groups[g].leader if m < 0 else groups[g].members[m] for g, m in self.results_view.selected_positions()]
        return sorted(rows, key=lambda r: r.rank)

    def selected_clip_rows(self):
        """What export and copy take: the selected rows' results, a selected collapsed group's
        every member included, in rank order."""
        view, model = self.results_view, self.results_model
        out = {}
        for k, m in view.selected_positions():
            g = model.groups[k]
            whole = m < 0 and g.members and not view.isExpanded(model.index(k, 0))
            for r in (g.rows if whole else [g.leader if m < 0 else g.members[m]]):
                out[r.path] = r
        return sorted(out.values(), key=lambda r: r.rank)

    def selected_result_paths(self) -> list[str]:
        """Library-relative paths of :meth:`selected_clip_rows`."""
        return [r.path for r in self.selected_clip_rows()]

    def select_results(self, ranks: list[int]) -> None:
        """Select rows of the results list by 0-based position (used by --screenshot and tests)."""
        sm = self.results_view.selectionModel()
        ranks = [k for k in ranks if k < self.results_model.rowCount()]
        if ranks:
            sm.setCurrentIndex(self.results_model.index(ranks[0], 0), QItemSelectionModel.NoUpdate)
        sm.clearSelection()
        for k in ranks:
            sm.select(self.results_model.index(k, 0), QItemSelectionModel.Select | QItemSelectionModel.Rows)

    def _on_result_selection_change(self, *_):
        self._update_explanation()
        self._play_selection()

    def _play_selection(self, only_if_changed: bool = False):
        """Play the best-ranked MAX_PLAYED_RESULTS of the selected results; say so when more are
        selected (the player shows no more)."""
        rows = self.selected_result_rows()
        wanted = rows[:MAX_PLAYED_RESULTS]
        if len(rows) > MAX_PLAYED_RESULTS:
            self.status_label.setText(f"{_PLAYING_SOME} {MAX_PLAYED_RESULTS} of the {len(rows)} selected "
                                      f"results (the player shows up to {MAX_PLAYED_RESULTS})")
        elif self.status_label.text().startswith(_PLAYING_SOME) and self.session.query is not None:
            self._say_ranked()  # (it would still speak of the larger selection)
        if only_if_changed and [(r.path, r.window) for r in wanted] == self._played:
            return
        self._play(wanted)

    def eventFilter(self, obj, event):
        """Enter on a library clip finds clips like it; Enter on a result plays it (as a
        double-click does)."""
        if event.type() == QEvent.Resize and obj in (self.library_dock, self.results_dock, self.explain_dock):
            self._dock_resized(obj)
            return False
        if event.type() == QEvent.KeyPress and event.key() in (Qt.Key_Return, Qt.Key_Enter) \
                and not event.modifiers() & ~Qt.KeypadModifier:
            if obj is self.library_view and self.library_view.currentIndex().isValid():
                self.find_similar(self._library_row(self.library_view.currentIndex()))
                return True
            if obj is self.results_view and self.results_view.currentIndex().isValid():
                self._on_result_double_click(self.results_view.currentIndex())
                return True
        return super().eventFilter(obj, event)

    def _on_result_double_click(self, index):
        row = self.results_model.row_at(index)
        self._play([row], autoplay=True)

    def _update_explanation(self):
        q, lib = self.session.query, self.session.library
        idx = self.results_view.currentIndex()
        self.explain_panel.set_method(self.session.method)
        if q is None or lib is None or not idx.isValid() or \
                not self.results_view.selectionModel().isRowSelected(idx.row(), idx.parent()):
            self.explain_panel.clear()
            return
        r = self.results_model.row_at(idx)
        s = self.session
        span = format_range(r.start, r.end)
        name = self.results_model.clip_name(r) + (f" {span}" if span else "")
        if q.method == "enhanced":
            motion, ap = q.enhanced_inputs(lib)
            # The image that won the row (⇋) is the one explained, as it is the one ranked.
            self.explain_panel.show_enhanced(name, explain_enhanced(lib, motion, ap, r.row, s.t, s.level,
                                                                    mirrored=r.mirrored, window=r.window,
                                                                    query_row=q.library_row, mirror=s.mirror))
            return
        e = explain_pair(q.features.ap, q.features.sd, q.features.gsd, *lib.features_of(r.row, r.window),
                         s.t, s.level, s.mirror)
        self.explain_panel.show_explanation(name, e)

    # ------------------------------------------------------------------ player
    def _play(self, rows, autoplay=False):
        """Show the query and ``rows`` in the player; result clips load on a worker."""
        if self.session.query is None:
            return
        lib = self.session.library
        self._play_request += 1
        rid = self._play_request
        # A long take matched in part plays that stretch, from its start (looping with the others).
        # (The name is the player's label: the list's, with folders where names repeat.)
        wanted = [(r.path, (os.path.join(lib.root, r.path), lib.window_frames(r.window) if r.window >= 0 else None,
                            self.results_model.clip_name(r))) for r in rows]
        played = [(r.path, r.window) for r in rows]
        cache = self._display_cache

        def job(worker):
            out = []
            for rel, key in wanted:
                d = cache.get(key)
                if d is None:
                    full, frames, name = key
                    clip = load_clip(full)
                    d = display_clip(clip, lib.features(clip), name, frames)
                out.append((key, d))
            return rid, out

        def done(result):
            got_id, out = result
            for key, d in out:
                cache[key] = d
                cache.move_to_end(key)
            while len(cache) > 32:
                cache.popitem(last=False)
            if got_id != self._play_request:
                return  # a newer selection is on its way
            self._played = played
            self.player.set_clips([self._query_display] + [d for _, d in out])
            self.results_model.set_played(
                {rel: skeleton_color(k + 1) for k, (rel, _) in enumerate(wanted)})
            if autoplay:
                self.player.playback.play()
            self.players_loaded.emit()

        self._stop_worker("play")
        w = Worker(job, "play", self)
        self._start_worker("play", w, done, lambda msg: self.show_error(f"cannot play: {msg}"))

    # ------------------------------------------------------------------ export
    def export_selected(self, destination: str | None = None) -> list[str]:
        """Copy the selected results (a selected collapsed group: all of it) and a manifest."""
        rows = self.selected_clip_rows()
        q = self.session.query
        if q is None or not rows:
            self.show_error("Select the results to export first (Edit → Select All Results, or Ctrl+A in the "
                            "results list, selects them all).")
            return []
        if "export" in self._workers:  # (one at a time: a second would plan names the first is taking)
            self.show_error("An export is running (its progress is in the status bar): wait for it, or "
                            "cancel it, before the next.")
            return []
        if destination is None:
            destination = QFileDialog.getExistingDirectory(
                self, f"Export {len(rows)} clip(s) to…", self.settings.value("export/last", os.path.expanduser("~")))
            if not destination:
                return []
        self.settings.setValue("export/last", destination)
        lib = self.session.library
        plan = plan_export(lib.root, rows, destination, q.path, self.session.t, self.session.level,
                           self.session.mirror, method=self.session.method)
        root = lib.root
        if len(plan.items) > self.export_on_worker_above:
            # Thousands of files take seconds: copied on a worker, with progress and Cancel.
            w = Worker(lambda worker: (plan, root, run_export(
                plan, lambda k, n, name: worker.report((k, n)), worker.cancelled)), "export", self)
            self._start_worker("export", w, self._on_exported, self._on_export_failed, self._on_export_progress)
            self.status_label.setText(f"Exporting {len(plan.items)} files to {destination}…")
            self.message_bar.show_message(f"Exporting {len(plan.items)} files to {destination}… (progress and "
                                          "Cancel in the status bar)", "info")
            self.message_bar.about_query = True
            self.progress_bar.setRange(0, len(plan.items))
            self.progress_bar.setValue(0)
            self.progress_bar.setFormat(f"0/{len(plan.items)}")
            self.progress_bar.show()
            self.cancel_button.show()
            return []
        try:
            written = run_export(plan)
        except Exception as exc:  # noqa: BLE001 - ExportError or a surprise: say it, lose nothing
            self._on_export_failed(str(exc))
            return []
        self._on_exported((plan, root, written))
        return written

    def _on_export_progress(self, ev) -> None:
        done, total = ev
        self.progress_bar.setRange(0, total)
        self.progress_bar.setValue(done)
        self.progress_bar.setFormat(f"{done}/{total}")

    def _on_exported(self, result) -> None:
        plan, root, written = result
        if "index" not in self._workers:
            self._hide_progress()
        msg = export_summary(plan, root)
        # (What it changes for the AMC files that were there is for the user to look at.)
        self.message_bar.show_message(msg, "info" if plan.notes else "ok")
        self.message_bar.about_query = True  # about these results: the next query's answer replaces it
        self.status_label.setText(msg)
        self.exported.emit(written)

    def _on_export_failed(self, message: str) -> None:
        if "index" not in self._workers:
            self._hide_progress()
        self.status_label.setText("The export was cancelled" if "export cancelled" in message else "The export failed")
        self.show_error(message)

    def copy_selected_paths(self):
        from PySide6.QtWidgets import QApplication

        lib = self.session.library
        if lib is None:
            return
        paths = [os.path.join(lib.root, p) for p in self.selected_result_paths()]
        if paths:
            QApplication.clipboard().setText("\n".join(paths))

    # ------------------------------------------------------------------ drag and drop
    def dragEnterEvent(self, event):
        if event.mimeData().hasUrls() and any(u.isLocalFile() for u in event.mimeData().urls()):
            event.acceptProposedAction()
        else:
            event.ignore()

    dragMoveEvent = dragEnterEvent

    def dropEvent(self, event):
        paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        event.acceptProposedAction()
        self.open_paths(paths)

    def open_paths(self, paths: list[str]) -> None:
        """What a drop does: a folder opens as a library, a motion file queries it."""
        if not paths:
            return
        p = paths[0]
        if len(paths) > 1:  # (shown first: the first file's own message, if any, replaces it)
            self.message_bar.show_message(
                f"{len(paths)} files or folders were dropped; MocapSearch opens one at a time: "
                f"{os.path.basename(p.rstrip(os.sep)) or p}.", "info")
        if os.path.isdir(p) and not is_motion_file(p):
            self.open_library(p)
        elif os.path.isfile(p) or is_motion_file(p):
            if not is_motion_file(p) and not p.lower().endswith(".asf"):
                self.show_error(f"{p}: not a motion file (MocapSearch reads .bvh, and .amc with its .asf)")
                return
            self.open_query(p)
        else:
            self.show_error(f"{p}: no such file or folder")

    # ------------------------------------------------------------------ misc
    def show_error(self, text: str, about_query: bool = False) -> None:
        self.message_bar.show_message(text, "error")
        self.message_bar.about_query = about_query

    def show_about(self):
        QMessageBox.about(self, "About MocapSearch",
                          f"<h3>MocapSearch {__version__}</h3>"
                          "<p>Finds similar motions in a motion-capture library (BVH, ASF/AMC).</p>"
                          "<p>Ranking (Results → Method): <b>Enhanced</b>, a metric learned across "
                          "styles over how the effectors and the body move and where the effectors go; "
                          "or <b>Paper</b>, Takebayashi, Nishio and Kobori, <i>Similarity Retrieval for "
                          "Motion Capture Data</i>: Sim = t·LSim + (1−t)·CSim.</p><p>MIT licence.</p>")

    def _start_worker(self, kind, w, on_success, on_failure, on_progress=None):
        """Start ``w`` as the current job of ``kind``; results of a replaced job are dropped."""
        self._workers[kind] = w

        def current():
            return self._workers.get(kind) is w

        w.succeeded.connect(lambda result: current() and on_success(result))
        w.failed.connect(lambda msg: current() and on_failure(msg))
        if on_progress is not None:
            w.progress.connect(lambda ev: current() and on_progress(ev))
        w.finished.connect(lambda: self._worker_finished(kind, w))
        w.start()

    def _worker_finished(self, kind, w):
        # Queued after succeeded/failed, so the result was handled while still current.
        if self._workers.get(kind) is w:
            del self._workers[kind]
        w.deleteLater()

    def _stop_worker(self, kind):
        w = self._workers.pop(kind, None)
        if w is not None:
            w.cancel()

    def active_workers(self) -> list[Worker]:
        return [w for w in self.findChildren(Worker) if w.isRunning()]

    def closeEvent(self, event):
        self.save_settings()
        for kind in list(self._workers):
            self._stop_worker(kind)
        for w in self.findChildren(Worker):
            w.cancel()
            w.wait(30000)
        self.player.shutdown()
        super().closeEvent(event)


def _library_name(root: str) -> str:
    """A library's short name: its folder's, with the parent's when the folder's says little
    (``bandai-namco-1/data``, not ``data``)."""
    root = os.path.normpath(root)
    name = os.path.basename(root) or root
    if name.lower() in {"data", "bvh", "motions", "motion", "clips", "mocap", "files", "export", "exports"}:
        parent = os.path.basename(os.path.dirname(root))
        if parent:
            return f"{parent}/{name}"
    return name


def demo_library_path() -> str:
    """The bundled demo library folder."""
    from importlib.resources import files

    return str(files("mocapsearch.resources") / "demo")
