"""The packaging is coherent without building anything: one version, the console script, the
resources the wheel must carry, the desktop entry, the PyInstaller spec and the scripts.

The one real build (a wheel into tmp_path, its file list read) is marked ``slow`` and runs
only with MOCAPSEARCH_SLOW=1; packaging/check_wheel.sh and packaging/build_bundle.sh do the
full install and bundle checks.
"""

from __future__ import annotations

import ast
import configparser
import fnmatch
import importlib.metadata
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from importlib.resources import files
from pathlib import Path

import pytest

import mocapsearch

REPO = Path(__file__).resolve().parents[1]
PACKAGING = REPO / "packaging"
DEMO = REPO / "resources" / "demo"


def _pyproject() -> dict:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))


def test_one_version_string():
    from packaging.version import Version

    installed = importlib.metadata.version("mocapsearch")
    assert installed == mocapsearch.__version__, (
        f"installed metadata says {installed}, mocapsearch_pkg/__init__.py says {mocapsearch.__version__}: "
        "reinstall (pip install -e .)")
    assert str(Version(mocapsearch.__version__)) == mocapsearch.__version__  # PEP 440, normalised
    assert _pyproject()["project"]["dynamic"] == ["version"]


def test_console_script_resolves_to_the_cli():
    (ep,) = [e for e in importlib.metadata.entry_points(group="console_scripts") if e.name == "mocapsearch"]
    assert ep.value == _pyproject()["project"]["scripts"]["mocapsearch"] == "mocapsearch.core.cli:main"
    main = ep.load()
    assert callable(main)
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0


def test_bundled_resources_hold_the_demo_library_and_the_icon():
    res = files("mocapsearch.resources")
    clips = sorted(p.name for p in (res / "demo").iterdir() if p.name.endswith(".bvh"))
    assert clips == sorted(p.name for p in DEMO.glob("*.bvh")) and len(clips) >= 40
    assert (res / "demo" / "README.md").is_file()
    svg = ET.fromstring((res / "icon.svg").read_bytes())
    assert svg.tag == "{http://www.w3.org/2000/svg}svg" and svg.get("viewBox")
    png = (res / "icon.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_resource_file_is_matched_by_package_data():
    """A new kind of file under resources/ that no package-data pattern names would be left
    out of the wheel (and the bundle) without any error."""
    cfg = _pyproject()["tool"]["setuptools"]
    patterns = cfg["package-data"]
    assert {"mocapsearch.resources", "mocapsearch.resources.demo"} <= set(cfg["packages"])
    dirs = {"mocapsearch.resources": REPO / "resources", "mocapsearch.resources.demo": DEMO}
    missed = []
    for pkg, folder in dirs.items():
        for f in folder.iterdir():
            if f.is_dir() or f.suffix in {".py", ".pyc"} or f.name.startswith("."):
                continue
            if not any(fnmatch.fnmatch(f.name, pat) for pat in patterns.get(pkg, [])):
                missed.append(str(f.relative_to(REPO)))
    assert not missed, f"not in any package-data pattern, so not in the wheel: {missed}"


def test_only_the_mocapsearch_package_is_installed():
    cfg = _pyproject()["tool"]["setuptools"]
    assert all(p == "mocapsearch" or p.startswith("mocapsearch.") for p in cfg["packages"])
    assert set(cfg["package-dir"]) <= set(cfg["packages"])
    top = (importlib.metadata.distribution("mocapsearch").read_text("top_level.txt") or "mocapsearch").split()
    assert top == ["mocapsearch"]


def test_dependency_bounds():
    deps = {d.split(">")[0].split("<")[0].split("=")[0].strip(): d for d in _pyproject()["project"]["dependencies"]}
    assert {"numpy", "h5py", "PySide6-Essentials", "vispy", "pyqtgraph"} <= set(deps)
    assert "<6.12" in deps["PySide6-Essentials"]  # 6.12.0 aborts on Python 3.11 (none_dealloc)
    assert all(">=" in d for d in deps.values()), deps


def _desktop_entry() -> configparser.SectionProxy:
    cp = configparser.ConfigParser(interpolation=None, strict=True)
    cp.optionxform = str  # keys are case-sensitive
    cp.read_string((PACKAGING / "mocapsearch.desktop").read_text(encoding="utf-8"))
    assert cp.sections()[0] == "Desktop Entry"
    return cp["Desktop Entry"]


def test_desktop_entry():
    d = _desktop_entry()
    assert d["Type"] == "Application" and d["Name"] == "MocapSearch"
    assert d["Exec"].split()[0] == "mocapsearch"
    assert d["Icon"] == "mocapsearch"  # installed as .../icons/hicolor/scalable/apps/mocapsearch.svg
    assert d["Categories"].endswith(";") and "Graphics" in d["Categories"].split(";")
    assert d.get("Terminal") == "false"
    if shutil.which("desktop-file-validate"):
        r = subprocess.run(["desktop-file-validate", str(PACKAGING / "mocapsearch.desktop")],
                           capture_output=True, text=True)
        assert r.returncode == 0 and not r.stdout.strip(), r.stdout + r.stderr


def test_pyinstaller_spec_collects_what_vispy_needs():
    text = (PACKAGING / "mocapsearch.spec").read_text(encoding="utf-8")
    tree = ast.parse(text)
    collected = {"collect_data_files": set(), "collect_submodules": set()}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in collected and node.args:
            collected[node.func.id].add(ast.literal_eval(node.args[0]))
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    # vispy reads its shaders (vispy/glsl/**/*.glsl) from files, and is told its backend by name.
    assert {"vispy", "pyqtgraph", "mocapsearch.resources"} <= collected["collect_data_files"]
    assert "glsl" in text
    assert "vispy.app.backends._pyside6" in strings
    assert {"pyqtgraph", "h5py", "mocapsearch"} <= collected["collect_submodules"]
    assert any(s.endswith("mocapsearch_main.py") for s in strings)
    assert (PACKAGING / "mocapsearch_main.py").is_file()


@pytest.mark.parametrize("script", ["build_bundle.sh", "fresh_machine_check.sh", "check_wheel.sh"])
def test_scripts_parse_and_are_executable(script):
    path = PACKAGING / script
    assert os.access(path, os.X_OK), f"{script} is not executable"
    r = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_build_outputs_are_ignored_by_git():
    if not shutil.which("git") or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    paths = ["dist/x.whl", "build/lib/x.py", "packaging/build/stage/x", "packaging/dist/mocapsearch/x"]
    r = subprocess.run(["git", "-C", str(REPO), "check-ignore", *paths], capture_output=True, text=True)
    assert sorted(r.stdout.split()) == sorted(paths)


def test_png_check_tells_a_blank_window_from_a_drawn_one(tmp_path):
    import numpy as np
    from PySide6.QtGui import QColor, QImage

    sys.path.insert(0, str(PACKAGING))
    try:
        import check_png
    finally:
        sys.path.remove(str(PACKAGING))
    blank = QImage(800, 600, QImage.Format_RGB32)
    blank.fill(QColor(40, 40, 40))
    blank.save(str(tmp_path / "blank.png"))
    assert check_png.main([str(tmp_path / "blank.png")]) == 1
    rng = np.random.default_rng(0)
    pixels = np.ascontiguousarray((rng.integers(0, 2**24, (600, 800)) | 0xFF000000).astype(np.uint32))
    drawn = QImage(pixels.data, 800, 600, QImage.Format_RGB32)
    drawn.save(str(tmp_path / "drawn.png"))
    assert check_png.main([str(tmp_path / "drawn.png")]) == 0


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("MOCAPSEARCH_SLOW") != "1", reason="builds a wheel; set MOCAPSEARCH_SLOW=1")
def test_built_wheel_holds_only_the_mocapsearch_package(tmp_path):
    pytest.importorskip("build")
    r = subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path), str(REPO)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (wheel,) = tmp_path.glob("mocapsearch-*.whl")
    assert wheel.name.startswith(f"mocapsearch-{mocapsearch.__version__}-")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"mocapsearch", f"mocapsearch-{mocapsearch.__version__}.dist-info"}, tops
    demo = {n.rsplit("/", 1)[1] for n in names if n.startswith("mocapsearch/resources/demo/")}
    assert {p.name for p in DEMO.glob("*.bvh")} | {"README.md"} <= demo
    assert "mocapsearch/resources/icon.svg" in names
    assert "mocapsearch/resources/enhanced-params.npz" in names  # the default method needs it
    assert not any("/.mocapsearch/" in n or "__pycache__" in n for n in names)
