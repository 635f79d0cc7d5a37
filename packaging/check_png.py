"""Check that a screenshot of the window shows something: not blank, not one flat colour.

Usage: python packaging/check_png.py SHOT.png [--min-colours N]

Looks at the whole window and at its centre (where the OpenGL player draws): a window whose
GL context failed comes out as widgets around a flat black or grey hole, so the centre must
have colours of its own too. Exits 0 when the picture passes, 1 (with the reason) when not.
Needs PySide6 (QImage only; no display).
"""

from __future__ import annotations

import argparse
import sys


def colour_stats(path: str) -> dict:
    """Distinct colours of the whole picture and of its centre third, and the most common share."""
    import numpy as np
    from PySide6.QtGui import QImage

    img = QImage(path)
    if img.isNull():
        raise ValueError(f"{path}: not a readable image")
    img = img.convertToFormat(QImage.Format_RGB32)
    w, h = img.width(), img.height()
    ptr = img.constBits()
    arr = np.frombuffer(ptr, dtype=np.uint32, count=img.bytesPerLine() * h // 4)
    arr = arr.reshape(h, img.bytesPerLine() // 4)[:, :w] & 0x00FFFFFF
    centre = arr[h // 3: 2 * h // 3, w // 3: 2 * w // 3]
    _, counts = np.unique(arr, return_counts=True)
    return {
        "size": (w, h),
        "colours": int(counts.size),
        "centre_colours": int(np.unique(centre).size),
        "top_share": float(counts.max() / arr.size),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("png")
    ap.add_argument("--min-colours", type=int, default=64)
    args = ap.parse_args(argv)
    try:
        s = colour_stats(args.png)
    except (OSError, ValueError) as e:
        print(f"check_png: {e}", file=sys.stderr)
        return 1
    w, h = s["size"]
    print(f"check_png: {args.png}: {w}x{h}, {s['colours']} colours "
          f"({s['centre_colours']} in the centre), most common colour {s['top_share']:.0%}")
    problems = []
    if w < 400 or h < 300:
        problems.append("too small for the window")
    if s["colours"] < args.min_colours:
        problems.append(f"fewer than {args.min_colours} colours: blank")
    if s["centre_colours"] < 8:
        problems.append("the centre (the player) is flat: OpenGL drew nothing")
    if s["top_share"] > 0.95:
        problems.append("one colour covers more than 95% of it")
    for p in problems:
        print(f"check_png: FAIL: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
