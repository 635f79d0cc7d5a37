"""How query, re-rank and memory grow with the library: N = 1k, 10k, 100k, 1M clips.

Rows are real clips of ../shared/data (indexed first) repeated with noise. Both methods:

* enhanced (the default): the query's projection against the library's projection;
  floor = one numpy pass (a sum) over that projection;
* paper: the query's level sums against the stored AP/SD; floor = one numpy pass over the
  AP/SD/σ arrays. Its dense features take 10.3 kB a clip (10 GB at 1M), so 1M is run only
  with ``--paper-1m`` (on a machine with the memory).

Also the bytes of an index file per clip (written for N up to ``--disk-max``).

Run:  .venv/bin/python bench/bench_scale.py [--data ../shared/data] [--sizes 1000 10000 100000 1000000]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "data")


def best_of(fn, repeat=3):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None):
    from mocapsearch.core.enhanced import default_params, embed, mirror_inputs, score_embedding
    from mocapsearch.core.index import IndexTable, index_library, read_index, write_index
    from mocapsearch.core.similarity import score_library

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=DEFAULT_DATA)
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    p.add_argument("--paper-1m", action="store_true", help="also run the paper's method at 1M (10 GB of features)")
    p.add_argument("--disk-max", type=int, default=100000, help="largest N whose index file is written")
    args = p.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores, numpy {np.__version__}, python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        rep = index_library(os.path.abspath(args.data), index_path=os.path.join(tmp, "real.h5"),
                            checkpoint_seconds=None)
        table, _ = read_index(rep.index_path)
        ok = np.flatnonzero(table.valid)
        # Whole clips only: a take's windows would be copied with every repetition of it.
        real = IndexTable({k: v[ok] for k, v in table.columns.items()})
        params = default_params()
        rng = np.random.default_rng(0)
        print(f"{len(real)} real clips; rows below repeat them with noise\n")
        print("| N | enhanced: projection MB | query + mirror ms | floor pass ms | ratio | re-rank ms | "
              "re-rank / query | paper: features MB | query + mirror ms | floor pass ms | ratio | "
              "index file MB | peak RSS MB |")
        print("|" + "---|" * 13)
        for n in args.sizes:
            idx = rng.integers(0, len(real), n)
            motion = (real["motion"][idx] * rng.uniform(0.95, 1.05, (n, real["motion"].shape[1]))).astype(np.float32)
            ap = real["ap"][idx]
            e = embed(params, motion, ap)
            tiebreak, valid = np.arange(n), np.ones(n, bool)

            def enhanced_query():
                q = embed(params, motion[0], ap[0])
                qm = embed(params, *mirror_inputs(motion[0], ap[0]))
                return score_embedding(q, qm, e, params.tau, tiebreak, valid)

            t_floor_e, _ = best_of(lambda: float(e.local.sum()) + float(e.glob.sum()))
            t_q_e, sc = best_of(enhanced_query)
            t_rr, _ = best_of(lambda: sc.rank(0.37, 3, mirror=True, top=100), repeat=5)
            e_mb = (e.local.nbytes + e.glob.nbytes) / 1e6
            paper = "| – | – | – | – |"
            if n < 1_000_000 or args.paper_1m:
                sd = (real["sd"][idx] * rng.uniform(0.9, 1.1, (n, 1, 1, 1))).astype(np.float32)
                gsd = real["gsd"][idx]
                t_floor_p, _ = best_of(lambda: float(ap.sum()) + float(sd.sum()) + float(gsd.sum()))
                t_q_p, _ = best_of(lambda: score_library(ap[0], sd[0], gsd[0], ap, sd, gsd, tiebreak, valid,
                                                         mirror=True), repeat=2)
                p_mb = (ap.nbytes + sd.nbytes + gsd.nbytes) / 1e6
                paper = f"| {p_mb:.0f} | {t_q_p * 1e3:.0f} | {t_floor_p * 1e3:.1f} | {t_q_p / t_floor_p:.1f} |"
                del sd
            disk = "–"
            if n <= args.disk_max:
                big = real.take(idx)
                big.columns["path"] = np.array([f"c/{k:07d}.bvh" for k in range(n)], dtype=object)
                path = os.path.join(tmp, f"n{n}.h5")
                write_index(path, big)
                disk = f"{os.path.getsize(path) / 1e6:.0f}"
                os.unlink(path)
                del big
            print(f"| {n:,} | {e_mb:.0f} | {t_q_e * 1e3:.1f} | {t_floor_e * 1e3:.2f} | {t_q_e / t_floor_e:.1f} | "
                  f"{t_rr * 1e3:.2f} | {t_rr / t_q_e:.3f} {paper} {disk} | {rss_mb():.0f} |", flush=True)
            del e, motion, ap, sc


if __name__ == "__main__":
    main()
