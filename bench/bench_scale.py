"""How query, re-rank and memory grow with the library: N = 1k, 10k, 100k, 1M clips.

Rows are real clips of ../shared/data (indexed first) repeated with noise. Both methods:

* enhanced (the default): the query's projection against the library's projection;
  floor = one numpy pass (a sum) over that projection and its squared norms;
* paper: the query's level sums against the library's PaperStore (core/similarity.py: per
  (effector, region) cell only the rows occupying it, built in memory from the index's dense
  features, in blocks, so no second dense copy is ever held); floor = one numpy pass (a sum)
  over exactly the store's arrays the query reads (its occupied cells, and σ). "+ mirror":
  the query and its mirror image, against a pass over the cells either reads.

RAM: the paper store's bytes (what a query needs in memory) next to the dense float32
features the index holds (10.3 kB a clip), and the process's peak RSS. Disk: the bytes of an
index file (written for N up to ``--disk-max``; beyond it, its bytes per clip times N, marked ≈).

Run:  .venv/bin/python bench/bench_scale.py [--data ../shared/data] [--sizes 1000 10000 100000 1000000]
      [--only paper|enhanced]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import timing  # noqa: E402
from timing import best_of, paired  # noqa: E402

import numpy as np  # noqa: E402


HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "data")


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None):
    from mocapsearch.core.enhanced import default_params, embed, embed_query, score_embedding
    from mocapsearch.core.index import IndexTable, index_library, read_index, write_index
    from mocapsearch.core.similarity import PaperStore, score_store

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=DEFAULT_DATA)
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    p.add_argument("--only", choices=("paper", "enhanced"), help="run one method (default: both)")
    p.add_argument("--queries", type=int, default=3, help="paper: queries averaged per N")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall time (default) or this thread's CPU time (for a busy shared machine)")
    p.add_argument("--disk-max", type=int, default=100000, help="largest N whose index file is written")
    args = p.parse_args(argv)
    timing.use_cpu_clock(args.clock == "cpu")
    print(f"machine: {os.cpu_count()} cores, numpy {np.__version__}, python {sys.version.split()[0]}; "
          f"paper query clock: {'CPU time of this thread' if args.clock == 'cpu' else 'wall'}")
    with tempfile.TemporaryDirectory() as tmp:
        rep = index_library(os.path.abspath(args.data), index_path=os.path.join(tmp, "real.h5"),
                            checkpoint_seconds=None)
        table, _ = read_index(rep.index_path)
        ok = np.flatnonzero(table.valid)
        # Whole clips only: a take's windows would be copied with every repetition of it.
        real = IndexTable({k: v[ok] for k, v in table.columns.items()})
        dense_per_clip = real["ap"][0].nbytes + real["sd"][0].nbytes + real["gsd"][0].nbytes
        params = default_params()
        rng = np.random.default_rng(0)
        disk_per_clip = None
        print(f"{len(real)} real clips; rows below repeat them with noise\n")
        if args.only != "paper":
            print("Enhanced method")
            print("| N | projection MB | query + mirror ms | floor pass ms | ratio | re-rank, new L ms | re-rank / query | "
                  "re-rank, new t ms |")
            print("|" + "---|" * 8)
        rows_out = []
        for n in args.sizes:
            idx = rng.integers(0, len(real), n)
            ap = real["ap"][idx]
            if args.only != "paper":
                motion = (real["motion"][idx] * rng.uniform(0.95, 1.05, (n, real["motion"].shape[1]))).astype(np.float32)
                e = embed(params, motion, ap)
                tiebreak, valid = np.arange(n), np.ones(n, bool)

                def enhanced_query():
                    q, qm = embed_query(params, motion[0], ap[0])  # as Library does
                    return score_embedding(q, qm, e, params.tau, tiebreak, valid)

                # The floor and the query in turn, more rounds for a small library (a
                # millisecond is what a busy neighbour disturbs most).
                rounds = max(3, min(30, 3_000_000 // n))
                (t_floor_e, t_q_e), (_, sc) = paired(
                    [lambda: float(e.local.sum()) + float(e.glob.sum()) + float(e.sq.sum()), enhanced_query], rounds)
                # A new L (each call another level: the scores keep the sums of the last two
                # levels), then a drag of t at the last L.
                levels = iter([3, 4, 5, 6, 0, 1, 2] * (1 + 2 * rounds // 7))
                ts = iter(np.linspace(0.3, 0.8, 2 * rounds + 5))
                t_rr, _ = best_of(lambda: sc.rank(0.37, next(levels), mirror=True, top=100), repeat=max(5, 2 * rounds))
                t_rt, _ = best_of(lambda: sc.rank(next(ts), 0, mirror=True, top=100), repeat=max(5, 2 * rounds))
                e_mb = (e.local.nbytes + e.glob.nbytes + e.sq.nbytes) / 1e6
                print(f"| {n:,} | {e_mb:.0f} | {t_q_e * 1e3:.1f} | {t_floor_e * 1e3:.2f} | {t_q_e / t_floor_e:.2f} | "
                      f"{t_rr * 1e3:.2f} | {t_rr / t_q_e:.3f} | {t_rt * 1e3:.2f} |", flush=True)
                del e, motion, sc
            if args.only != "enhanced":
                rows_out.append(paper_row(n, idx, ap, real, rng, args.queries, PaperStore, score_store))
            disk = None
            if n <= args.disk_max:
                big = real.take(idx)
                big.columns["path"] = np.array([f"c/{k:07d}.bvh" for k in range(n)], dtype=object)
                path = os.path.join(tmp, f"n{n}.h5")
                write_index(path, big)
                disk = os.path.getsize(path)
                disk_per_clip = disk / n
                os.unlink(path)
                del big
            if rows_out and rows_out[-1]["n"] == n:
                rows_out[-1]["disk"] = disk
            del ap
        if rows_out:
            print("\nPaper's method (query: level sums + CSim + the LSim tables a re-rank reads; mean over "
                  f"{args.queries} queries, best of 3 rounds each)")
            print("| N | store MB | B / clip | dense features MB | build s | read MB | floor ms | query ms | ratio | "
                  "ns / clip | read MB (+mirror) | floor ms | query + mirror ms | ratio | re-rank ms | re-rank / query | "
                  "mirror re-rank ms | index file MB | peak RSS MB |")
            print("|" + "---|" * 19)
            for r in rows_out:
                disk = (f"{r['disk'] / 1e6:.0f}" if r.get("disk") is not None else
                        f"≈{disk_per_clip * r['n'] / 1e6:.0f}" if disk_per_clip else "–")
                print(f"| {r['n']:,} | {r['store'] / 1e6:.0f} | {r['store'] / r['n']:.0f} | "
                      f"{dense_per_clip * r['n'] / 1e6:.0f} | {r['build']:.1f} | {r['read'] / 1e6:.0f} | "
                      f"{r['floor'] * 1e3:.2f} | {r['query'] * 1e3:.1f} | {r['query'] / r['floor']:.2f} | "
                      f"{r['query'] / r['n'] * 1e9:.0f} | {r['read_m'] / 1e6:.0f} | {r['floor_m'] * 1e3:.2f} | "
                      f"{r['mirror'] * 1e3:.1f} | {r['mirror'] / r['floor_m']:.2f} | {r['rr'] * 1e3:.2f} | "
                      f"{r['rr'] / r['query']:.3f} | {r['rrm'] * 1e3:.2f} | {disk} | {r['rss']:.0f} |")


def paper_row(n, idx, ap, real, rng, n_queries, PaperStore, score_store):
    """The paper's method at N rows: the store built in blocks from real rows with noise on SD."""
    noise = rng.uniform(0.9, 1.1, n).astype(np.float32)
    gsd = real["gsd"][idx]
    sd_real = real["sd"]

    def rows(a, b):
        return ap[a:b], sd_real[idx[a:b]] * noise[a:b, None, None, None]

    t_build, store = best_of(lambda: PaperStore.from_blocks(n, rows, gsd, np.float32), repeat=1)
    tiebreak, valid = np.arange(n), np.ones(n, bool)
    acc = np.zeros(8)
    for q in rng.choice(n, n_queries, replace=False):
        q_ap, q_sd, q_gsd = ap[q], rows(q, q + 1)[1][0], gsd[q]
        (t_floor, t_query, t_floor_m, t_mirror), (_, sc, _, scm) = paired([
            lambda: store.floor_pass(q_ap),
            lambda: score_store(q_ap, q_sd, q_gsd, store, tiebreak, valid, mirror=False),
            lambda: store.floor_pass(q_ap, mirror=True),
            lambda: score_store(q_ap, q_sd, q_gsd, store, tiebreak, valid, mirror=True)])
        (t_rr, t_rrm), _ = paired([lambda: sc.rank(0.37, 3, top=100),
                                   lambda: scm.rank(0.37, 3, mirror=True, top=100)], repeat=5)
        acc += [store.bytes_read(q_ap), t_floor, t_query, store.bytes_read(q_ap, mirror=True), t_floor_m,
                t_mirror, t_rr, t_rrm]
        del sc, scm
    acc /= n_queries
    keys = ("read", "floor", "query", "read_m", "floor_m", "mirror", "rr", "rrm")
    out = dict(zip(keys, acc.tolist()), n=n, store=store.nbytes, build=t_build, rss=rss_mb())
    del store
    return out


if __name__ == "__main__":
    main()
