# -*- mode: python ; coding: utf-8 -*-
# PyInstaller spec: a one-folder bundle of MocapSearch (dist/mocapsearch/mocapsearch + _internal/).
#
# Build it with packaging/build_bundle.sh, which stages the built wheel and runs
#   PYTHONPATH=packaging/build/stage pyinstaller packaging/mocapsearch.spec
# so the package is analysed as installed from the wheel, not through the editable install's
# import hook (PyInstaller cannot follow setuptools' editable finder: pyinstaller issue 7524).
import os
from pathlib import Path

from PyInstaller.utils.hooks import collect_data_files, collect_submodules, copy_metadata

ROOT = Path(SPECPATH).resolve().parent
STAGE = Path(os.environ.get("MS_STAGE", ROOT / "packaging" / "build" / "stage"))

import mocapsearch  # noqa: E402

if not Path(mocapsearch.__file__).resolve().is_relative_to(STAGE.resolve()):
    raise SystemExit(f"mocapsearch.spec: mocapsearch comes from {mocapsearch.__file__}, not the staged "
                     f"wheel in {STAGE}; run packaging/build_bundle.sh")

not_tests = lambda name: ".tests" not in name and not name.endswith(".tests")  # noqa: E731

datas = []
# vispy reads its GLSL shader sources (vispy/glsl/**/*.glsl), its bundled fonts and the text
# visual's data files from its package folder at run time; no hook ships with PyInstaller.
datas += collect_data_files("vispy", excludes=["**/tests/**"])
# pyqtgraph's colour maps and icons (its contrib hook does this too; kept explicit).
datas += collect_data_files("pyqtgraph", excludes=["**/examples/**"])
# The demo library, its README and the icon: mocapsearch.resources, found with importlib.resources.
datas += collect_data_files("mocapsearch.resources", excludes=["**/.mocapsearch/**"])
datas += copy_metadata("mocapsearch")

hiddenimports = []
# vispy picks its Qt backend by name (vispy.use(app="pyside6")), so analysis never sees it.
hiddenimports += ["vispy.app.backends._pyside6", "vispy.app.backends._qt"]
hiddenimports += collect_submodules("vispy.glsl") + collect_submodules("vispy.visuals", filter=not_tests)
hiddenimports += collect_submodules("vispy.util.fonts", filter=not_tests)
# (not pyqtgraph.opengl or .jupyter: they need PyOpenGL or jupyter_rfb; the player is vispy.)
hiddenimports += collect_submodules(
    "pyqtgraph", filter=lambda n: not n.startswith(("pyqtgraph.examples", "pyqtgraph.opengl", "pyqtgraph.jupyter"))
    and not_tests(n))
hiddenimports += collect_submodules("h5py", filter=not_tests)
hiddenimports += collect_submodules("mocapsearch")
# The window's icon is an SVG: QIcon needs the svg image-format plugin and QtSvg.
hiddenimports += ["PySide6.QtSvg", "PySide6.QtOpenGL", "PySide6.QtOpenGLWidgets"]

excludes = [
    # Other Qt bindings vispy and pyqtgraph could use: one binding only.
    "PyQt5", "PyQt6", "PySide2",
    # Development tools installed in the checkout's venv, never imported by the program.
    "pytest", "_pytest", "hypothesis", "pytestqt", "pytest_xvfb", "pyvirtualdisplay",
    "tkinter", "IPython", "matplotlib", "PyInstaller", "pyqtgraph.opengl", "OpenGL",
]

a = Analysis(
    [str(ROOT / "packaging" / "mocapsearch_main.py")],
    pathex=[str(STAGE)],
    binaries=[],
    datas=datas,
    hiddenimports=hiddenimports,
    hookspath=[],
    hooksconfig={},
    runtime_hooks=[],
    excludes=excludes,
    noarchive=False,
)
pyz = PYZ(a.pure)

exe = EXE(
    pyz,
    a.scripts,
    [],
    exclude_binaries=True,
    name="mocapsearch",
    debug=False,
    bootloader_ignore_signals=False,
    strip=False,
    upx=False,
    console=True,  # a command-line program too (index, query, ...); `gui` opens the window
)
coll = COLLECT(
    exe,
    a.binaries,
    a.datas,
    strip=False,
    upx=False,
    name="mocapsearch",
)
