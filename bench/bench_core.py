"""Benchmark of the engine: indexing throughput, query and re-rank time.

Every figure is printed with a floor measured in the same run, so the ratio means
something on a shared, noisy machine:

* indexing (read + FK + features + HDF5 write) against ``numpy.loadtxt`` converting the
  same motion numbers of the same files, page cache warm;
* a query against one plain numpy pass over the feature arrays the ranking reads (for the
  paper's method: the PaperStore's arrays of the query's occupied cells, and σ; the previous
  dense query against a pass over the dense arrays, in the same run);
* a t/L re-rank against the query;
* the same for the enhanced method (core/enhanced.py), whose query reads the library's
  projection instead of the paper's features.

Run:  .venv/bin/python bench/bench_core.py [--data ../shared/data] [--rows 100000] [--clock wall|cpu]
      [--only index|open|query|enhanced|float16]   (float16: what float16 AP/SD would do to the
      paper's rankings and mAP on the real data; not run otherwise)
"""

from __future__ import annotations

import argparse
import glob
import io
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import timing  # noqa: E402
from timing import best_of, paired  # noqa: E402

import numpy as np  # noqa: E402

from mocapsearch.core.index import index_library, read_index

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "data")


def motion_blocks(files):
    blocks = []
    for f in files:
        data = open(f, "rb").read()
        i = data.index(b"Frame Time:")
        blocks.append(data[data.index(b"\n", i) + 1:])
    return blocks


def bench_index(data_dir, tmp):
    files = sorted(glob.glob(os.path.join(data_dir, "*", "data", "*.bvh")))
    size = sum(os.path.getsize(f) for f in files)
    blocks = motion_blocks(files)  # also warms the page cache

    def floor():
        return sum(np.loadtxt(io.BytesIO(b), comments=None, ndmin=2).shape[0] for b in blocks)

    t_floor, frames = best_of(floor)
    rows = []
    for jobs in (1, os.cpu_count() or 1):
        def run():
            cache = os.path.join(tmp, f"index-{jobs}.h5")
            if os.path.exists(cache):
                os.unlink(cache)
            # Index both datasets as one library: their common parent folder.
            return index_library(data_dir, index_path=cache, jobs=jobs)
        t, rep = best_of(run, repeat=5)  # a shared machine: the 2-process figure varies most
        assert rep.frames == frames, (rep.frames, frames)
        rows.append((jobs, t))
    print(f"\nIndexing {len(files)} files, {frames} frames, {size / 1e6:.1f} MB (page cache warm)")
    print(f"{'what':<34}{'seconds':>9}{'frames/s':>11}{'MB/s':>8}{'ratio to floor':>16}")
    print(f"{'floor: numpy.loadtxt, 1 core':<34}{t_floor:9.3f}{frames / t_floor:11.0f}{size / t_floor / 1e6:8.1f}{1.0:16.2f}")
    for jobs, t in rows:
        label = f"mocapsearch index, {jobs} process{'es' if jobs > 1 else ''}"
        print(f"{label:<34}{t:9.3f}{frames / t:11.0f}{size / t / 1e6:8.1f}{t / t_floor:16.2f}")
    if len(rows) > 1:
        print(f"speed-up {rows[-1][0]} processes over 1: {rows[0][1] / rows[-1][1]:.2f}x")
        machine_scaling(data_dir, blocks)
    bench_peers(files, frames / rows[0][1])
    return os.path.join(tmp, "index-1.h5")


def _one_then_two(halves, repeat=3):
    """Best wall time of ``halves`` (two callables) run one after the other here, and at once in
    two forked processes (no pool, no results sent back: what the machine gives two cores)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    t_one = t_two = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for fn in halves:
            fn()
        t_one = min(t_one, time.perf_counter() - t0)
        procs = [ctx.Process(target=fn) for fn in halves]
        t0 = time.perf_counter()
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        t_two = min(t_two, time.perf_counter() - t0)
    return t_one, t_two


def pool_part(data_dir, entries, repeat=3):
    """Best wall time of the indexer's pool over ``entries``: its batches (``_plan_batches``) on
    two forked workers, results sent back, without the scan and the HDF5 write."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from mocapsearch.core.index import _index_batch, _plan_batches

    order, bounds = _plan_batches([e.size for e in entries], 2)
    todo = [entries[i] for i in order]
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        with cf.ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
            futures = [pool.submit(_index_batch, data_dir, todo[a:b], {}, [None] * (b - a))
                       for a, b in zip(bounds[:-1], bounds[1:])]
            for f in futures:
                f.result()
        best = min(best, time.perf_counter() - t0)
    return best


def machine_scaling(data_dir, blocks):
    """How much two processes gain on this machine for the same work split in two halves with
    no coordination at all: the floor (loadtxt), and the indexer's per-file work."""
    from mocapsearch.core.index import _index_batch, scan_library

    def floor_half(k):
        return lambda: [np.loadtxt(io.BytesIO(b), comments=None, ndmin=2) for b in blocks[k::2]]

    entries, _ = scan_library(data_dir)

    def index_half(k):
        mine = entries[k::2]
        return lambda: [_index_batch(data_dir, mine[i:i + 16], {}, [None] * len(mine[i:i + 16]))
                        for i in range(0, len(mine), 16)]

    print("\nThe machine's own 2-process gain: each half of the files in its own process, no pool")
    print(f"{'work':<44}{'1 process s':>12}{'2 at once s':>12}{'speed-up':>10}")
    for name, halves in (("floor: loadtxt of the motion numbers", [floor_half(0), floor_half(1)]),
                         ("read + features of each file (no HDF5)", [index_half(0), index_half(1)])):
        one, two = _one_then_two(halves)
        print(f"{name:<44}{one:12.3f}{two:12.3f}{one / two:9.2f}x")
    label = "read + features through the indexer's pool"
    print(f"{label:<44}{'':>12}{pool_part(data_dir, entries):12.3f}   (its batches, results sent back)")


def bench_peers(files, ours_fps, n_files=24):
    """Peer libraries reading the same files to world positions, one core (a subset: they are slow)."""
    import peers

    found = peers.available()
    if not found:
        print("(peers bvh and bvhio not installed: pip install -e '.[bench]')")
        return
    subset = files[:: max(1, len(files) // n_files)][:n_files]
    print(f"\nPeers: read + forward kinematics to world positions, 1 core, {len(subset)} of the files")
    print(f"{'library':<22}{'frames/s':>11}{'mocapsearch is faster by':>27}")
    for name, fn in found.items():
        t0 = time.perf_counter()
        n = sum(fn(f) for f in subset)
        fps = n / (time.perf_counter() - t0)
        print(f"{name:<22}{fps:11.0f}{ours_fps / fps:26.1f}x")
    print(f"{'mocapsearch (index)':<22}{ours_fps:11.0f}  (read + FK + features + hash + HDF5)")


def bench_open(index_path, n_rows, tmp, repeat=5):
    """Opening an index of ``n_rows`` (real rows repeated) against reading its bytes with numpy."""
    from mocapsearch.core.index import write_index

    from mocapsearch.core.index import IndexTable

    table, _ = read_index(index_path)
    table = IndexTable(table.columns)  # whole clips: a take's windows would repeat with it
    rows = np.random.default_rng(1).integers(0, len(table), n_rows)
    big = table.take(rows)
    big.columns["path"] = np.array([f"clips/{k:07d}_{p}" for k, p in enumerate(big["path"])], dtype=object)
    path = os.path.join(tmp, f"open-{n_rows}.h5")
    write_index(path, big)
    size = os.path.getsize(path)

    def floor():
        return np.fromfile(path, dtype=np.uint8).size

    t_floor, t_open = float("inf"), float("inf")
    for _ in range(repeat):  # alternated, so both see the same load of a shared machine
        t_floor = min(t_floor, best_of(floor, repeat=1)[0])
        t_open = min(t_open, best_of(lambda: read_index(path), repeat=1)[0])
    print(f"\nOpening an index of {n_rows} rows ({size / 1e6:.0f} MB, page cache warm)")
    print(f"numpy.fromfile of its bytes {t_floor * 1e3:.0f} ms; read_index {t_open * 1e3:.0f} ms "
          f"({t_open / t_floor:.2f}x)")
    # As a library opened for searching does (core.library.ON_DISK): the SDs stay in the file.
    from mocapsearch.core.library import ON_DISK

    t_lazy, (lazy, _) = best_of(lambda: read_index(path, on_disk=ON_DISK), repeat=3)

    def held(t):
        cols = [v for v in t.columns.values() if isinstance(v, np.ndarray)]
        return sum(v.nbytes for v in cols) + sum(len(v) * 8 for v in cols if v.dtype == object)

    full, _ = read_index(path)
    print(f"read_index leaving {', '.join(ON_DISK)} in the file: {t_lazy * 1e3:.0f} ms "
          f"({t_lazy / t_floor:.2f}x); held in memory {held(lazy) / 1e6:.0f} MB instead of "
          f"{held(full) / 1e6:.0f} MB ({held(lazy) / n_rows:.0f} B a clip)")
    del full
    lazy["sd"].close()
    os.unlink(path)


def bench_query(index_path, n_rows_synthetic, n_queries=5):
    """The paper's method. A query reads the library's PaperStore (built once, when the library
    is first scored): the rows of the query's own occupied cells (dense rows, or the lists of
    rows that occupy a cell) and σ. Its floor is one plain numpy pass (a sum) over exactly those
    arrays. "Before": the dense (N, 5, 127[, 3]) arrays scored by level_sums (the previous
    query, kept as the reference), against a pass over the dense arrays."""
    from mocapsearch.core.similarity import PaperStore, csim, level_sums, score_store

    table, _ = read_index(index_path)
    ok = table.valid
    ap_r, sd_r, gsd_r = table["ap"][ok], table["sd"][ok], table["gsd"][ok]
    rng = np.random.default_rng(0)
    print(f"\nPaper's method: query and re-rank ({len(ap_r)} real clips; larger libraries repeat real rows "
          f"with noise; mean over {n_queries} queries, each the best of 5 rounds)")
    print("floor = one numpy pass (sum) over exactly the arrays the query reads: the PaperStore's rows of "
          "the query's occupied cells, and sigma")
    print("(+mirror: the query and its mirror image, against a pass over the union of the cells the two read; "
          "before: the same query through level_sums on the dense arrays, against a pass over them)")
    print(f"{'clips':>8}{'store B/clip':>14}{'build s':>9}{'read MB':>9}{'floor ms':>10}{'query ms':>10}{'ratio':>7}"
          f"{'read MB':>9}{'floor ms':>10}{'+mirror ms':>12}{'ratio':>7}{'re-rank ms':>12}{'/query':>8}"
          f"{'mirror rr':>12}{'/query':>8}   | {'dense floor':>14}{'before ms':>10}{'ratio':>7}")
    for n in (3000, n_rows_synthetic):
        idx = rng.integers(0, len(ap_r), n)
        ap = ap_r[idx].copy()
        sd = (sd_r[idx] * rng.uniform(0.9, 1.1, (n, 1, 1, 1))).astype(np.float32)
        gsd = gsd_r[idx] * rng.uniform(0.9, 1.1, (n, 1))
        tiebreak = np.arange(n)
        valid = np.ones(n, bool)
        t_build, store = best_of(lambda: PaperStore.from_arrays(ap, sd, gsd), repeat=1)
        fig = np.zeros(9)
        for q in rng.choice(n, n_queries, replace=False):
            (t_floor, t_query, t_floor_m, t_mirror), (_, scores, _, scores_m) = paired([
                lambda: store.floor_pass(ap[q]),
                lambda: score_store(ap[q], sd[q], gsd[q], store, tiebreak, valid, mirror=False),
                lambda: store.floor_pass(ap[q], mirror=True),
                lambda: score_store(ap[q], sd[q], gsd[q], store, tiebreak, valid, mirror=True)], repeat=5)
            (t_rr, t_rrm), _ = paired([lambda: scores.rank(0.37, 3, top=100),
                                       lambda: scores_m.rank(0.37, 3, mirror=True, top=100)], repeat=5)
            fig += [store.bytes_read(ap[q]), t_floor, t_query, t_mirror, t_rr, t_rrm, t_floor_m,
                    store.bytes_read(ap[q], mirror=True), 0]
        fig /= n_queries
        # Before: the dense arrays, one query (the figures of the first of the queries above).
        (t_dfloor, t_old), _ = paired([lambda: float(ap.sum()) + float(sd.sum()) + float(gsd.sum()),
                                       lambda: (level_sums(ap[0], sd[0], ap, sd), csim(gsd[0], gsd))], repeat=2)
        read, t_floor, t_query, t_mirror, t_rr, t_rrm, t_floor_m, read_m = fig[:8]
        print(f"{n:>8}{store.nbytes / n:14.0f}{t_build:9.2f}{read / 1e6:9.1f}{t_floor * 1e3:10.2f}{t_query * 1e3:10.2f}"
              f"{t_query / t_floor:7.2f}{read_m / 1e6:9.1f}{t_floor_m * 1e3:10.2f}{t_mirror * 1e3:12.2f}"
              f"{t_mirror / t_floor_m:7.2f}{t_rr * 1e3:12.2f}{t_rr / t_query:8.3f}{t_rrm * 1e3:12.2f}"
              f"{t_rrm / t_mirror:8.3f}   | {t_dfloor * 1e3:14.2f}{t_old * 1e3:10.2f}{t_old / t_dfloor:7.2f}", flush=True)


def bench_float16(data, tmp):
    """What storing AP and SD in float16 would do to the paper's method on the real data: every
    clip queries all others (as ``mocapsearch evaluate``) with the features rounded to float16
    (the arithmetic stays float32), against float32 as stored."""
    from mocapsearch.core.evaluate import all_pairs, evaluate_scores
    from mocapsearch.core.library import Library
    from mocapsearch.core.similarity import sim

    print("\nfloat16 AP/SD (rounded, float32 arithmetic) against float32: scores, rankings, mAP")
    for name in ("bandai-namco-2", "bandai-namco-1"):
        lib, _ = Library.open(os.path.join(data, name), index_path=os.path.join(tmp, f"{name}.h5"))
        labels, valid, n = lib.labels(), lib.valid, len(lib)
        ls32, cs32, _ = all_pairs(lib)
        for col in ("ap", "sd"):
            lib.table.columns[col] = lib.table[col].astype(np.float16).astype(np.float32)
        lib._stores.clear()
        ls16, cs16, _ = all_pairs(lib)
        for t, level in ((0.5, 4), (1.0, 6), (0.75, 2)):
            m32 = evaluate_scores(ls32, cs32, labels, valid, t, level)
            m16 = evaluate_scores(ls16, cs16, labels, valid, t, level)
            s32, s16 = sim(ls32, cs32, t, level), sim(ls16, cs16, t, level)
            same = top10 = 0
            for i in range(n):
                others = np.flatnonzero(np.arange(n) != i)
                o32 = others[np.lexsort((others, -np.round(s32[i, others], 12)))]
                o16 = others[np.lexsort((others, -np.round(s16[i, others], 12)))]
                same += np.array_equal(o32, o16)
                top10 += np.array_equal(o32[:10], o16[:10])
            print(f"{name} t={t} L={level}: mAP {m32.map:.5f} -> {m16.map:.5f}, P@10 {m32.p_at_10:.4f} -> "
                  f"{m16.p_at_10:.4f}, max |dSim| {np.abs(s32 - s16).max():.1e} (spec tolerance 1e-4); "
                  f"rankings identical for {same}/{n} queries, top 10 for {top10}/{n}")


def bench_enhanced_query(index_path, n_rows_synthetic):
    """The enhanced method: a query is the query's projection plus one pass over the library's
    projection (N x 474 float32) and its squared norms (N x 24); its floor is one numpy pass
    over those arrays."""
    from mocapsearch.core.enhanced import default_params, embed, embed_query, score_embedding

    params = default_params()
    table, _ = read_index(index_path)
    ok = table.valid
    m_r, ap_r = table["motion"][ok], table["ap"][ok]
    rng = np.random.default_rng(0)
    print(f"\nEnhanced method: query and re-rank (rows as above; the projection of the library is "
          "computed once, when it is opened)")
    print(f"{'clips':>8}{'project s':>11}{'floor pass ms':>15}{'query ms':>10}{'ratio':>7}{'+mirror ms':>12}{'ratio':>7}"
          f"{'re-rank ms':>12}{'re-rank/query':>15}{'MB':>7}   (re-rank: a new L, with the mirror image; /query: of the mirror query)")
    for n in (3000, n_rows_synthetic):
        idx = rng.integers(0, len(m_r), n)
        motion = (m_r[idx] * rng.uniform(0.9, 1.1, (n, m_r.shape[1]))).astype(np.float32)
        ap = ap_r[idx]
        tiebreak = np.arange(n)
        valid = np.ones(n, bool)
        t_embed, lib_e = best_of(lambda: embed(params, motion, ap), repeat=1)

        def floor():
            return float(lib_e.local.sum()) + float(lib_e.glob.sum()) + float(lib_e.sq.sum())

        def query(mirror):
            q, qm = embed_query(params, motion[0], ap[0])  # as Library does
            qm = qm if mirror else None
            return score_embedding(q, qm, lib_e, params.tau, tiebreak, valid)

        # The floor and both queries in turn, more rounds for a small library.
        rounds = max(3, min(30, 3_000_000 // n))
        (t_floor, t_query, t_mirror), (_, scores, scores_m) = paired(
            [floor, lambda: query(False), lambda: query(True)], rounds)
        # A re-rank at a new L each call (the scores keep the sums of the last two levels asked for).
        levels = iter([3, 4, 5, 6, 0, 1, 2] * (1 + 2 * rounds // 7))
        t_rerank, _ = best_of(lambda: scores_m.rank(0.37, next(levels), mirror=True, top=100), repeat=max(5, 2 * rounds))
        mb = (lib_e.local.nbytes + lib_e.glob.nbytes + lib_e.sq.nbytes) / 1e6
        print(f"{n:>8}{t_embed:11.2f}{t_floor * 1e3:15.2f}{t_query * 1e3:10.2f}{t_query / t_floor:7.2f}"
              f"{t_mirror * 1e3:12.2f}{t_mirror / t_floor:7.2f}{t_rerank * 1e3:12.2f}{t_rerank / t_mirror:15.3f}{mb:7.0f}")


def bench_windows(data, tmp, n_takes=60):
    """Query and re-rank over a library of long takes with their windows, against whole clips only."""
    from mocapsearch.core import subsequence as ss
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.library import Library
    from mocapsearch.core.loading import load_clip

    folder = os.path.join(data, "bandai-namco-2", "data")
    groups = ss.group_clips(folder)
    clips = {f: load_clip(f) for files in groups.values() for f in files}
    plans = ss.plan_long_takes(groups, n_takes, seed=1, seconds={f: c.duration for f, c in clips.items()})
    root = os.path.join(tmp, "takes")
    os.makedirs(root)
    ss.write_takes(root, plans, clips)
    t_index, rep = best_of(lambda: index_library(root, index_path=os.path.join(tmp, "takes.h5"),
                                                 checkpoint_seconds=None), repeat=1)
    lib, _ = Library.open(root, index_path=rep.index_path, update=False)
    query = load_clip(plans[0].queries[0])
    feats = compute_features(query)
    t_whole, whole = best_of(lambda: lib.score(feats, mirror=False))
    t_query, scores = best_of(lambda: lib.score(feats, mirror=False, duration=query.duration))
    t_rerank_whole, _ = best_of(lambda: whole.rank(0.37, 3, top=100), repeat=5)
    t_rerank, _ = best_of(lambda: scores.rank(0.37, 3, top=100), repeat=5)
    motion = float(lib.table["duration"].sum())
    print(f"\nLong takes: {len(lib)} takes, {motion:.0f} s, {len(lib.windows)} windows, indexed in {t_index:.1f} s "
          f"({motion / t_index:.0f} s of motion a second); a {query.duration:.1f} s query is compared with "
          f"{len(scores.windows.index)} windows of about its length")
    print(f"query: whole clips only {t_whole * 1e3:.2f} ms, with windows {t_query * 1e3:.2f} ms; "
          f"re-rank: {t_rerank_whole * 1e3:.3f} ms, with windows {t_rerank * 1e3:.3f} ms")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=DEFAULT_DATA, help="folder holding bandai-namco-1/ and bandai-namco-2/")
    p.add_argument("--rows", type=int, default=100_000, help="rows of the large synthetic library")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall time (default) or this thread's CPU time (for a busy shared machine)")
    p.add_argument("--only", choices=("index", "open", "query", "enhanced", "float16"),
                   help="index the data, then run only this part (default: everything)")
    args = p.parse_args(argv)
    timing.use_cpu_clock(args.clock == "cpu")
    if not os.path.isdir(args.data):
        sys.exit(f"no data at {args.data}")
    print(f"machine: {os.cpu_count()} cores, numpy {np.__version__}, python {sys.version.split()[0]}; "
          f"paper query clock: {'CPU time of this thread' if args.clock == 'cpu' else 'wall'}")
    with tempfile.TemporaryDirectory() as tmp:
        if args.only == "open":  # opening an index only: the data indexed once, not timed
            index_path = os.path.join(tmp, "index.h5")
            index_library(os.path.abspath(args.data), index_path=index_path, checkpoint_seconds=None)
            bench_open(index_path, args.rows, tmp)
            return
        if args.only == "float16":
            return bench_float16(os.path.abspath(args.data), tmp)
        index_path = bench_index(os.path.abspath(args.data), tmp)
        if args.only == "index":
            return
        if args.only is None:
            bench_open(index_path, args.rows, tmp)
        if args.only in (None, "query"):
            bench_query(index_path, args.rows)
        if args.only is None:
            bench_windows(os.path.abspath(args.data), tmp)
        bench_enhanced_query(index_path, args.rows)


if __name__ == "__main__":
    main()
