"""How well sub-sequence search finds a stretch inside a long take, on real clips.

Long takes are built by joining 3-5 bandai-namco-2 clips of different actions and one style
(:func:`mocapsearch.core.subsequence.join_clips`, written to a temporary folder, never into
the checkout), indexed as a library, and queried with other takes of the same actions and
styles that are in no long take. For each (query, take holding its action) the found range is
compared with the true one; printed: the share with IoU >= 0.5, the IoU distribution, per
action, at each t.

Run:  .venv/bin/python tools/eval_subsequence.py [--takes 120] [--seed 1] [--t 0.5 0.75 1]
      [--method paper|enhanced] [--level L]
      [--all-lengths]  (compare a query with windows of every length: the max-over-windows
                        behaviour without the length match, for comparison)
      [--steps 2 --hop 0.25]  (another window scheme: lengths per octave, hop per length)
      [--takes 40 --with-clips]  (also put the clips in no take into the library, and rank: mAP, P@10
                        with relevant = clips of the query's action and takes holding it,
                        whole clips only against with windows)
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import sys
import tempfile
import time

import numpy as np

from mocapsearch.core import subsequence as ss
from mocapsearch.core.evaluate import metrics_for_ranking
from mocapsearch.core.features import compute_features
from mocapsearch.core.index import index_library
from mocapsearch.core.library import Library
from mocapsearch.core.loading import load_clip

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "data", "bandai-namco-2", "data")


def ranking(lib, plans, groups, level: int) -> None:
    """mAP, P@10 and takes in the top 10 over the library, whole clips only against with windows."""
    action = {os.path.basename(f): a for (a, _), files in groups.items() for f in files}
    holds = {p.name: set(p.labels) for p in plans}
    queries = sorted({q for p in plans for q in p.queries})
    out = collections.defaultdict(list)
    for q in queries:
        clip = load_clip(q)
        feats = compute_features(clip)
        a = action[os.path.basename(q)]
        rel = np.array([a in holds[p] if p in holds else action.get(p) == a for p in lib.paths])
        take = np.array([p in holds for p in lib.paths])
        for how, duration in (("whole clips only", None), ("with windows", clip.duration)):
            order = lib.score(feats, mirror=False, duration=duration).rank(0.5, level)
            ap, p10, _ = metrics_for_ranking(order, rel[order])
            top = order[:10]
            out[how].append((ap, p10, np.sum(take[top] & rel[top]), np.sum(take[top] & ~rel[top])))
    print(f"\nRanking {len(lib)} files ({len(plans)} takes) with {len(queries)} queries, t = 0.5: relevant = clips "
          "of the query's action and takes that hold it")
    for how, v in out.items():
        m = np.mean(v, axis=0)
        print(f"  {how:<17} mAP {m[0]:.3f}  P@10 {m[1]:.3f}  takes in the top 10: {m[2]:.1f} holding the action, "
              f"{m[3]:.1f} not")


def histogram(v: np.ndarray) -> str:
    counts, _ = np.histogram(v, bins=np.linspace(0, 1, 11))
    return "  ".join(f"{lo / 10:.1f}-{(lo + 1) / 10:.1f}: {c:3d}" for lo, c in enumerate(counts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=DEFAULT_DATA, help="bandai-namco-2 data folder")
    ap.add_argument("--takes", type=int, default=120, help="long takes to build (default 120)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--t", type=float, nargs="+", default=[0.5, 0.75, 1.0])
    ap.add_argument("--method", choices=("paper", "enhanced"), default="paper")
    ap.add_argument("--level", type=int, default=None, help="default: the method's (paper 4, enhanced fitted)")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--all-lengths", action="store_true",
                    help="compare queries with windows of every length (no length match)")
    ap.add_argument("--steps", type=int, default=None,
                    help="window lengths per octave, 2^(k/steps) s up to 16 s (default: the shipped scheme)")
    ap.add_argument("--hop", type=float, default=None, help="hop as a fraction of the length (default: shipped)")
    ap.add_argument("--with-clips", action="store_true",
                    help="add the clips in no take to the library and report ranking figures too")
    args = ap.parse_args(argv)
    if args.level is None:
        from mocapsearch.core.methods import default_controls

        args.level = default_controls(args.method)[1]
    if not os.path.isdir(args.data):
        print(f"no data at {args.data} (give --data)", file=sys.stderr)
        return 2
    if args.all_lengths:
        ss.LENGTH_RATIO = float("inf")
    if args.steps:  # another scheme, to compare (the index is made in a fresh folder anyway)
        ss.WINDOW_SECONDS = tuple(round(2 ** (k / args.steps), 4) for k in range(1, 4 * args.steps + 1))
    if args.hop:
        ss.HOP_FRACTION = args.hop

    groups = ss.group_clips(args.data)
    clips = {f: load_clip(f) for files in groups.values() for f in files}
    seconds = {f: c.duration for f, c in clips.items()}
    plans = ss.plan_long_takes(groups, args.takes, seed=args.seed, seconds=seconds)
    with tempfile.TemporaryDirectory(prefix="mocapsearch-subseq-") as root:
        cases = ss.write_takes(root, plans, clips)
        if args.with_clips:
            in_takes = {f for p in plans for f in p.parts} | {f for p in plans for f in p.queries}
            for f in clips:
                if f not in in_takes:
                    shutil.copy2(f, root)
        t0 = time.perf_counter()
        rep = index_library(root, jobs=args.jobs, checkpoint_seconds=None)
        t_index = time.perf_counter() - t0
        lib, _ = Library.open(root, index_path=rep.index_path, update=False)
        index_mb = os.path.getsize(rep.index_path) / 1e6
        long_takes = len(set(lib.windows["parent"].tolist()))
        motion = float(lib.table["duration"].sum())
        print(f"{len(plans)} takes ({long_takes} long), {motion:.0f} s of motion, {len(lib.windows)} windows "
              f"({len(lib.windows) / motion:.1f} a second), index {index_mb:.1f} MB, indexed in {t_index:.1f} s")
        print(f"{len(cases)} queries (another take of the same action and style, in no long take); "
              f"windows within a factor {ss.LENGTH_RATIO:.3g} of the query's length; method {args.method}, "
              f"L = {args.level}")
        t0 = time.perf_counter()
        ious = ss.localise(lib, cases, ts=args.t, level=args.level, method=args.method)
        t_query = time.perf_counter() - t0
        if args.with_clips:
            ranking(lib, plans, groups, args.level)
    labels = np.array([c[3] for c in cases])
    parts = collections.defaultdict(list)  # take -> its parts: (start, stop, action)
    for _, take, (a, z), label in cases:
        parts[take].append((a, z, label))
    for t in args.t:
        v = ious[t].iou
        print(f"\nt = {t:g}: IoU >= 0.5 for {np.mean(v >= 0.5):.1%} of the queries "
              f"(median IoU {np.median(v):.2f}, mean {v.mean():.2f})")
        print("  IoU  " + histogram(v))
        for a in sorted(set(labels)):
            x = v[labels == a]
            print(f"  {a:<22} {np.mean(x >= 0.5):6.1%}  ({len(x)} queries)")
        missed = collections.Counter()
        for (_, take, _, label), (a, z), ok in zip(cases, ious[t].found, v >= 0.5):
            if not ok:
                mid = (a + z) / 2
                there = [lab for s0, s1, lab in parts[take] if s0 <= mid < s1]
                missed["its own stretch, too little of it" if there == [label] else
                       f"{label} found in {there[0] if there else '?'}"] += 1
        print("  missed: " + "; ".join(f"{n}x {what}" for what, n in missed.most_common(6)))
    print(f"\n{len(cases)} queries scored in {t_query:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
