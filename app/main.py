"""Starting the window: ``mocapsearch`` with no arguments, or ``mocapsearch gui``."""

from __future__ import annotations

import os
import sys

__all__ = ["run_gui"]

ORG = "MocapSearch"
APP = "MocapSearch"


def _qt_app():
    import vispy

    vispy.use(app="pyside6")
    from PySide6.QtCore import QCoreApplication
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance()
    if app is None:
        QCoreApplication.setOrganizationName(ORG)
        QCoreApplication.setApplicationName(APP)
        app = QApplication(sys.argv[:1])
    return app


def run_gui(library: str | None = None, query: str | None = None, screenshot: str | None = None,
            screenshot_results: int = 3, role_override: dict | None = None, up: str | None = None) -> int:
    """Open the window; returns the exit code.

    With ``screenshot``: open, load the library, run the query, select the first
    ``screenshot_results`` results, let the player draw, save a PNG of the whole window, exit.
    With no library given: the last one used, else the bundled demo library.
    """
    app = _qt_app()
    from PySide6.QtCore import QSettings, QTimer
    from PySide6.QtGui import QIcon

    from .qt_main_window import QtMainWindow, demo_library_path

    if screenshot:
        # A picture for a README or a check: the user's own settings are neither read nor changed.
        import tempfile

        settings = QSettings(os.path.join(tempfile.mkdtemp(prefix="mocapsearch-shot-"), "settings.ini"),
                             QSettings.IniFormat)
    else:
        settings = QSettings()
    win = QtMainWindow(settings, role_override=role_override, up=up)
    icon = os.path.join(demo_library_path(), "..", "icon.svg")
    if os.path.exists(icon):
        app.setWindowIcon(QIcon(icon))
    if library is None:
        last = settings.value("library/last")
        library = last if last and os.path.isdir(last) and screenshot is None else demo_library_path()
    demo = demo_library_path()
    if query is None and os.path.isdir(demo) and os.path.samefile(library, demo):
        # A newcomer sees the whole flow at once: the demo library with a query run.
        query = os.path.join(demo, "wave-right-hand_slow-large.bvh")
    win.show()
    result = {"code": 0}

    if screenshot:
        def fail(msg):
            print(f"mocapsearch: error: {msg}", file=sys.stderr)
            result["code"] = 2
            app.quit()

        def shoot():
            app.processEvents()
            img = win.grab()
            if not img.save(screenshot):
                fail(f"{screenshot}: cannot write the screenshot")
                return
            lib = win.session.library
            q = win.session.query
            print(f"library: {lib.root if lib is not None else '-'}; query: {q.path if q else '-'}; "
                  f"{win.results_model.rowCount()} results shown")
            print(f"screenshot saved to {screenshot}")
            app.quit()

        def on_players_loaded():
            win.player.playback.play()
            QTimer.singleShot(1200, shoot)  # let the player draw some frames

        def on_ranking():
            if win.results_model.rowCount() and not win.selected_result_paths():
                win.select_results(list(range(screenshot_results)))

        win.library_failed.connect(fail)
        win.query_failed.connect(fail)
        win.ranking_shown.connect(on_ranking)
        win.players_loaded.connect(on_players_loaded)
        if query is None:
            win.library_loaded.connect(lambda lib: QTimer.singleShot(500, shoot))
        QTimer.singleShot(120_000, lambda: fail("timed out before the window was ready"))
    win.open_library(library, then_query=query)
    app.exec()
    win.close()
    return result["code"]
