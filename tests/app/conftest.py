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
