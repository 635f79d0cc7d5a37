"""Render resources/icon.svg to resources/icon.png (for places that want a bitmap icon).

Usage: .venv/bin/python packaging/render_icon.py [SIZE]      (default 256)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

RESOURCES = Path(__file__).resolve().parents[1] / "resources"


def main() -> int:
    size = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtGui import QColor, QGuiApplication, QImage, QPainter
    from PySide6.QtSvg import QSvgRenderer

    app = QGuiApplication([])  # noqa: F841 - QPainter needs an application
    renderer = QSvgRenderer(str(RESOURCES / "icon.svg"))
    if not renderer.isValid():
        print("render_icon: resources/icon.svg is not a valid SVG", file=sys.stderr)
        return 1
    img = QImage(size, size, QImage.Format_ARGB32)
    img.fill(QColor(0, 0, 0, 0))
    painter = QPainter(img)
    painter.setRenderHint(QPainter.Antialiasing)
    renderer.render(painter)
    painter.end()
    out = RESOURCES / "icon.png"
    if not img.save(str(out)):
        print(f"render_icon: cannot write {out}", file=sys.stderr)
        return 1
    print(f"wrote {out} ({size}x{size})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
