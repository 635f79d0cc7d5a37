"""Peak memory while indexing one very long clip, against the floors measured in the same run.

A real clip (../shared/spec/clips/wave_right_cmu.bvh, 31 joints, 60 channels) is repeated to
``--frames`` frames (default 500,000) and indexed in a fresh process; printed beside it:

* the peak RSS of a process that only imports the package and numpy (the fixed cost);
* the bytes the motion numbers would take held whole as float64 (what a reader that loads
  the clip needs before any forward kinematics).

Files over 64 MB are streamed (core/streaming.py): the peak does not grow with the clip.

Run:  .venv/bin/python bench/bench_memory.py [--frames 500000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
CLIP = os.path.join(HERE, "..", "..", "shared", "spec", "clips", "wave_right_cmu.bvh")

_INDEX = """
import resource, sys, time
from mocapsearch.core.index import index_library
t0 = time.perf_counter()
rep = index_library(sys.argv[1], index_path=sys.argv[2], jobs=1, checkpoint_seconds=None)
print(rep.frames, len(rep.failures), time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""
_IMPORT = """
import resource
import numpy, h5py
import mocapsearch.core.index, mocapsearch.core.features
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def write_long_clip(path: str, frames: int) -> int:
    lines = open(CLIP, "rb").read().split(b"\n")
    m = next(i for i, ln in enumerate(lines) if ln.strip().upper() == b"MOTION")
    rows = [ln for ln in lines[m + 3:] if ln.strip()]
    with open(path, "wb") as fh:
        fh.write(b"\n".join(lines[:m + 1] + [b"Frames: %d" % frames, lines[m + 2]]) + b"\n")
        block = b"\n".join(rows) + b"\n"
        for _ in range(frames // len(rows)):
            fh.write(block)
        fh.write(b"".join(r + b"\n" for r in rows[:frames % len(rows)]))
    return len(rows[0].split())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=500_000)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        lib = os.path.join(tmp, "lib")
        os.mkdir(lib)
        clip = os.path.join(lib, "long.bvh")
        channels = write_long_clip(clip, args.frames)
        size = os.path.getsize(clip)
        base = int(subprocess.run([sys.executable, "-c", _IMPORT], capture_output=True, text=True,
                                  check=True).stdout) / 1024
        out = subprocess.run([sys.executable, "-c", _INDEX, lib, os.path.join(tmp, "i.h5")],
                             capture_output=True, text=True, check=True).stdout.split()
        frames, failed, seconds, peak = int(out[0]), int(out[1]), float(out[2]), int(out[3]) / 1024
    whole = args.frames * channels * 8 / 1e6
    print(f"clip: {frames:,} frames x {channels} channels, {size / 1e6:.0f} MB on disk ({failed} failures)")
    print(f"| what | MB |\n|---|---|")
    print(f"| peak RSS indexing it (1 process, {seconds:.1f} s) | {peak:.0f} |")
    print(f"| floor: peak RSS of importing the package | {base:.0f} |")
    print(f"| the motion numbers held whole as float64 | {whole:.0f} |")
    print(f"| peak above the import floor | {peak - base:.0f} ({(peak - base) / whole:.2f} x the whole motion) |")


if __name__ == "__main__":
    main()
