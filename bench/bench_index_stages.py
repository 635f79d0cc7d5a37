"""Where indexing time goes: each stage of the indexer run on its own over the same files,
as a multiple of the floor (``numpy.loadtxt`` converting the files' motion numbers) measured
in the same run.

The stages are the indexer's own functions called one after the other, so their sum is close
to ``index_library`` with one process (printed last, for comparison). Best of three, CPU time
of this process (``time.process_time``), which a busy shared machine disturbs less than the
wall clock.

Run:  .venv/bin/python bench/bench_index_stages.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import io
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from timing import best_of  # noqa: E402

import numpy as np  # noqa: E402

from mocapsearch.core import bvh, features as fe
from mocapsearch.core.index import _take_windows, index_library
from mocapsearch.core.loading import load_clip_bytes
from mocapsearch.core.motion import motion_descriptor
from mocapsearch.core.roles import map_roles
from mocapsearch.core.subsequence import TakeFrames, is_long_take

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "data")


def cpu_best(fn, repeat=3):
    return best_of(fn, repeat, clock=time.process_time)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=DEFAULT_DATA)
    args = p.parse_args(argv)
    files = sorted(glob.glob(os.path.join(args.data, "*", "data", "*.bvh")))
    if not files:
        sys.exit(f"no BVH files under {args.data}/*/data")
    datas = [(f, open(f, "rb").read()) for f in files]
    blocks = [d[d.index(b"\n", d.index(b"Frame Time:")) + 1:] for _, d in datas]

    rows = []
    t_floor, frames = cpu_best(lambda: sum(np.loadtxt(io.BytesIO(b), comments=None, ndmin=2).shape[0]
                                           for b in blocks))
    rows.append(("floor: numpy.loadtxt of the motion numbers", t_floor))
    rows.append(("read the files and SHA-256 them", cpu_best(
        lambda: [hashlib.sha256(open(f, "rb").read()).digest() for f, _ in datas])[0]))

    def headers():
        bvh._HIERARCHIES.clear()
        return [bvh.parse_header(bvh.decode_text(d, f), f) for f, d in datas]

    rows.append(("BVH headers (a hierarchy seen before is reused)", cpu_best(headers)[0]))
    t_parse, clips = cpu_best(lambda: [load_clip_bytes(f, d) for f, d in datas])
    rows.append(("parse whole files (headers + loadtxt + checks)", t_parse))
    roles = [map_roles(c) for c in clips]
    joints = [[r.joints[k] for k in r.joints] for r in roles]
    rows.append(("forward kinematics of the 11 role joints", cpu_best(
        lambda: [c.positions(j) for c, j in zip(clips, joints)])[0]))
    t_feat, feats = cpu_best(lambda: [fe.compute_features(c, roles=r) for c, r in zip(clips, roles)])
    rows.append(("all features of whole clips (FK included), one by one", t_feat))
    batches = [list(range(i, min(i + 16, len(clips)))) for i in range(0, len(clips), 16)]
    rows.append(("same, a batch's clips joined (as the indexer does)", cpu_best(
        lambda: [fe.compute_features_many([clips[i] for i in b], [roles[i] for i in b]) for b in batches])[0]))
    rows.append(("  of which: region statistics (AP, SD)", cpu_best(
        lambda: [fe.cell_moments(f.local_positions) for f in feats])[0]))
    rows.append(("  of which: the motion descriptor", cpu_best(
        lambda: [motion_descriptor(f.local_positions, f.track, f.heading, f.frame_time, f.gsd)
                 for f in feats])[0]))
    takes = [(TakeFrames(c), f) for c, f in zip(clips, feats) if is_long_take(c.n_frames, c.frame_time)]
    takes = [(t, fe.compute_features(t, roles=f.roles)) for t, f in takes]
    rows.append((f"windows of the {len(takes)} long takes", cpu_best(
        lambda: [_take_windows(t, f, {}) for t, f in takes])[0]))
    with tempfile.TemporaryDirectory() as tmp:
        def run():
            path = os.path.join(tmp, "i.h5")
            if os.path.exists(path):
                os.unlink(path)
            return index_library(args.data, index_path=path, jobs=1)
        rows.append(("index_library, 1 process (all of it + HDF5)", cpu_best(run, repeat=2)[0]))

    print(f"{len(files)} files, {frames} frames; CPU seconds, best of 3")
    print(f"{'stage':<52}{'seconds':>9}{'x floor':>9}")
    for name, t in rows:
        print(f"{name:<52}{t:9.3f}{t / t_floor:9.2f}")


if __name__ == "__main__":
    main()
