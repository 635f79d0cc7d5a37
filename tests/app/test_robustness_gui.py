"""The window under bad libraries, huge libraries and a stream of input (issue 5).

- The corpus of bad files (tests/core/test_robustness.py): every bad file is a row with
  "Failed only" ticked, its Status saying why.
- A read-only library: the message bar says where its index went.
- 100,000 files (``MOCAPSEARCH_SLOW=1``): the event loop keeps ticking while they are scanned
  and indexed, and all of them are listed.
- 1,000 slider moves and 100 queries in a row: the window keeps responding and comes back to
  its idle state (threads, workers, timers, canvases, memory).
"""

from __future__ import annotations

import gc
import os
import resource
import threading
import time

import numpy as np
import pytest
from PySide6.QtCore import Qt, QThread, QTimer
from PySide6.QtWidgets import QApplication

from mocapsearch.app.qt_models import ROW_ROLE
from mocapsearch.app.qt_workers import Worker

from ..core.test_robustness import _pretend_read_only, build_corpus, unreadable
from .test_window import WAIT, open_library, run_query

SLOW = os.environ.get("MOCAPSEARCH_SLOW") == "1"


class Ticks:
    """A 20 ms QTimer's ticks: the longest gap is the longest the event loop was blocked."""

    def __init__(self, interval_ms: int = 20):
        self.times: list[float] = []
        self.timer = QTimer()
        self.timer.setInterval(interval_ms)
        self.timer.timeout.connect(lambda: self.times.append(time.perf_counter()))

    def __enter__(self):
        self.timer.start()
        self.times.append(time.perf_counter())
        return self

    def __exit__(self, *exc):
        self.timer.stop()
        self.times.append(time.perf_counter())

    def worst(self) -> tuple[float, float]:
        """The longest gap and when it ended (perf_counter)."""
        gaps = np.diff(self.times)
        k = int(np.argmax(gaps))
        return float(gaps[k]), self.times[k + 1]

    @property
    def max_gap(self) -> float:
        return float(np.diff(self.times).max()) if len(self.times) > 1 else 0.0


def shown(w) -> list[tuple[str, str]]:
    """(path, status) of each row of the library view."""
    m, paths = w.library_proxy, w.session.library.paths
    return [(paths[m.index(r, 0).data(ROW_ROLE)], m.index(r, 7).data()) for r in range(m.rowCount())]


@pytest.mark.realdata
def test_the_bad_files_of_the_corpus_are_the_failed_rows(qtbot, make_window, tmp_path, monkeypatch):  # noqa: F811
    corpus = build_corpus(tmp_path / "library", truncations=30)
    # One process, so that the patched open (a file we may not read) applies to the indexing.
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    w = make_window()
    with unreadable([corpus.root / p for p in corpus.unreadable]):
        lib = open_library(qtbot, w, corpus.root)
    assert len(lib) == len(corpus.good) + len(corpus.bad)
    assert f"{len(corpus.bad)} file(s) of this library could not be indexed" in w.message_bar.label.text()
    w.failed_only.setChecked(True)
    rows = shown(w)
    assert {p for p, _ in rows} == set(corpus.bad) and len(rows) == len(corpus.bad)
    assert all(status.startswith("failed: ") for _, status in rows), rows
    for p, status in rows:
        assert any(ph in status.lower() for ph in corpus.bad[p].split("|")), (p, status)
    # Every row draws, tooltips too (a non-UTF-8 file name must not break the model).
    m = w.library_proxy
    for r in range(m.rowCount()):
        for c in range(m.columnCount()):
            m.index(r, c).data()
        assert m.index(r, 0).data(Qt.ToolTipRole)
    w.failed_only.setChecked(False)
    assert {p for p, _ in shown(w)} == corpus.good | set(corpus.bad)
    assert {p for p, s in shown(w) if s == "indexed"} == corpus.good
    # Sorting by status keeps every row; the failed ones come first.
    w.library_view.sortByColumn(7, Qt.AscendingOrder)
    statuses = [s for _, s in shown(w)]
    assert len(statuses) == len(lib) and statuses == sorted(statuses)


def test_a_read_only_library_says_where_its_index_is(qtbot, make_window, demo_lib, tmp_path, monkeypatch):  # noqa: F811
    _pretend_read_only(monkeypatch, demo_lib)
    (demo_lib / "empty.bvh").write_bytes(b"")
    w = make_window()
    open_library(qtbot, w, demo_lib)
    text = w.message_bar.label.text()
    cache = tmp_path / "cache" / "mocapsearch" / "libraries"
    assert "read-only" in text and str(cache) in text, text
    assert "1 file(s) of this library could not be indexed" in text  # the failure is not hidden
    assert "read-only" in w.status_label.text()
    assert not (demo_lib / ".mocapsearch").exists()
    assert any(p.name == "index.h5" for p in cache.rglob("index.h5"))


@pytest.mark.slow
@pytest.mark.skipif(not SLOW, reason="100,000 files: set MOCAPSEARCH_SLOW=1")
def test_a_library_of_100000_files_does_not_freeze_the_window(qtbot, make_window, tmp_path):  # noqa: F811
    root = tmp_path / "huge"
    n = 100_000
    t0 = time.perf_counter()
    for d in range(100):
        folder = root / f"take{d:02d}"
        folder.mkdir(parents=True)
        for k in range(n // 100):
            fd = os.open(folder / f"clip_{k:04d}.bvh", os.O_CREAT | os.O_WRONLY, 0o644)
            if k % 2:
                os.write(fd, b"HIERARCHY\n")  # one line: ends inside the hierarchy
            os.close(fd)
    made = time.perf_counter() - t0
    w = make_window()
    with Ticks() as ticks:
        t0 = time.perf_counter()
        with qtbot.waitSignal(w.library_loaded, timeout=600_000):
            w.open_library(str(root))
        loaded = time.perf_counter()
        elapsed = loaded - t0
        w.failed_only.setChecked(True)
        qtbot.wait(50)
    print(f"100k files: made in {made:.1f} s, scanned+indexed+listed in {elapsed:.1f} s, "
          f"longest event-loop gap {ticks.max_gap * 1000:.0f} ms, ending {ticks.worst()[1] - loaded:+.2f} s "
          "from the library's arrival")
    # Work stays off the GUI thread: no freeze a user would take for a hang. (Coarse on
    # purpose: on a loaded 2-core machine single gaps of 0.5 s occur with nothing wrong.)
    assert ticks.max_gap < 2.0, f"the event loop stalled for {ticks.max_gap:.2f} s"
    assert len(w.session.library) == n
    assert w.library_proxy.rowCount() == n
    m = w.library_proxy
    assert all(m.index(r, 7).data().startswith("failed: ") for r in range(0, n, 997))
    assert f"{n} file(s) of this library could not be indexed" in w.message_bar.label.text()
    index = w.session.library.index_path
    assert os.path.getsize(index) < 50_000_000  # failed rows store no features


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _idle_state(w):
    app = QApplication.instance()
    for _ in range(5):
        app.processEvents()
        QApplication.sendPostedEvents(None, 0)  # deleteLater of finished workers
    gc.collect()
    from vispy.scene import SceneCanvas

    return {
        "python threads": len(threading.enumerate()),
        "workers": len(w.findChildren(Worker)),
        "running QThreads": sum(t.isRunning() for t in w.findChildren(QThread)),
        "active timers": sum(t.isActive() for t in w.findChildren(QTimer)),
        "canvases": sum(isinstance(o, SceneCanvas) for o in gc.get_objects()),
        "display cache": len(w._display_cache),
    }


def test_a_stream_of_slider_moves_and_queries_returns_to_idle(qtbot, make_window, demo_lib):  # noqa: F811
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1])
    qtbot.waitUntil(lambda: not w.active_workers(), timeout=WAIT)
    baseline = _idle_state(w)
    rss0 = _rss_mb()
    clips = sorted(p for p in lib.paths if p.endswith(".bvh"))
    rng = np.random.default_rng(7)
    shown_count = []
    w.ranking_shown.connect(lambda: shown_count.append(1))
    with Ticks() as ticks:
        # 1,000 slider moves as drags deliver them: bursts of 10 between event-loop passes.
        for k in range(1000):
            (w.t_slider if k % 3 else w.level_slider).setValue(
                int(rng.integers(0, 101)) if k % 3 else int(rng.integers(0, 7)))
            if k % 10 == 9:
                QApplication.processEvents()
        qtbot.waitUntil(lambda: w.session.t == w.t_slider.value() / 100
                        and w.session.level == w.level_slider.value(), timeout=5000)
        # 100 queries in a row, each replacing the one before (as fast clicking does), every
        # tenth waited for, and a selection to play each time.
        for k in range(100):
            w.open_query(str(demo_lib / clips[k % len(clips)]))
            if k % 10 == 9:
                with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
                    pass
                w.select_results([0])
            QApplication.processEvents()
        qtbot.waitUntil(lambda: not w.active_workers(), timeout=WAIT)
    # Work stays off the GUI thread: no freeze a user would take for a hang. (Coarse on
    # purpose: on a loaded 2-core machine single gaps of 0.5 s occur with nothing wrong.)
    assert ticks.max_gap < 2.0, f"the event loop stalled for {ticks.max_gap:.2f} s"
    assert w.session.query is not None and w.results_model.rowCount() > 0
    last = clips[99 % len(clips)]
    assert w.session.query.library_row == lib.row_of(last)  # the last query won
    assert len(shown_count) < 400  # bursts were coalesced
    after = _idle_state(w)
    after["display cache"] = min(after["display cache"], baseline["display cache"])  # a cache, bounded
    assert after == baseline, (baseline, after)
    assert len(w._display_cache) <= 32
    growth = _rss_mb() - rss0
    assert growth < 150, f"RSS grew by {growth:.0f} MB"
    print(f"stream: longest gap {ticks.max_gap * 1000:.0f} ms, RSS +{growth:.0f} MB, "
          f"{len(shown_count)} rankings shown, maxrss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")
