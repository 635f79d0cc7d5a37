"""Fixtures of the Qt tests: the vispy backend, and settings kept out of the user's folders."""

from __future__ import annotations

import pytest
import vispy

# Before anything imports vispy.scene: the canvases must live in the tests' QApplication.
vispy.use(app="pyside6")


@pytest.fixture(autouse=True)
def _fresh_settings(tmp_path, qapp):
    """Point QSettings at a temporary folder so no test reads or writes the user's settings."""
    from PySide6.QtCore import QCoreApplication, QSettings

    old = (QCoreApplication.organizationName(), QCoreApplication.applicationName())
    QCoreApplication.setOrganizationName("MocapSearchTests")
    QCoreApplication.setApplicationName("mocapsearch-tests")
    QSettings.setDefaultFormat(QSettings.IniFormat)
    QSettings.setPath(QSettings.IniFormat, QSettings.UserScope, str(tmp_path / "settings"))
    QSettings.setPath(QSettings.IniFormat, QSettings.SystemScope, str(tmp_path / "settings-system"))
    yield
    QCoreApplication.setOrganizationName(old[0])
    QCoreApplication.setApplicationName(old[1])


@pytest.fixture
def demo_lib(tmp_path):
    """A writable copy of the demo library (its index goes beside it)."""
    import shutil

    from ..conftest import DEMO, need

    dest = tmp_path / "demo"
    shutil.copytree(need(DEMO), dest, ignore=shutil.ignore_patterns(".mocapsearch"))
    return dest


@pytest.fixture
def make_window(qtbot, tmp_path, monkeypatch):
    """A factory of main windows that closes them and checks nothing was left running."""
    from PySide6.QtCore import QSettings

    from mocapsearch.app.qt_main_window import QtMainWindow

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    made = []

    def make(size=None, **options):
        """``size``: (width, height) of the window from its first layout on, as a screen of
        that size gives it (the panels take their first-start shares of it)."""
        settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
        w = QtMainWindow(settings, **options)
        if size is not None:
            w.resize(*size)
        qtbot.addWidget(w)
        w.show()
        qtbot.waitExposed(w)
        made.append(w)
        return w

    yield make
    for w in made:
        w.close()
        assert not w.active_workers(), "a worker thread outlived its window"
        assert not w.player.timer.isActive(), "the player's timer outlived its window"
