#!/usr/bin/env python3
"""Ablation study of the enhanced method: what each part does to the figures.

    .venv/bin/python tools/ablation.py [--shared ../shared] [--quick]

For every variant: the leave-one-style-out mean over the four styles of bandai-namco-2
(every parameter chosen on the other three styles, as ``mocapsearch evaluate --method
enhanced`` does), and bandai-namco-1 scored with parameters fitted on all of
bandai-namco-2 (nothing tuned on dataset 1). The paper's method and the DTW baseline are
measured in the same run. Prints a Markdown table (docs/enhanced-method.md holds its output).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None) -> int:
    from mocapsearch.core import enhanced as E
    from mocapsearch.core.evaluate import (all_pairs, evaluate_dtw, evaluate_scores, library_labels,
                                           metrics_of_sim)
    from mocapsearch.core.labels import style_labels
    from mocapsearch.core.library import Library
    from mocapsearch.core.motion import BLOCKS
    from mocapsearch.core.temporal import dtw_many, series

    ap_ = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap_.add_argument("--shared", default=os.path.join(HERE, "..", "..", "shared"))
    ap_.add_argument("--quick", action="store_true", help="only the full method and the baselines")
    args = ap_.parse_args(argv)
    bn2, _ = Library.open(os.path.join(args.shared, "data", "bandai-namco-2"))
    bn1, _ = Library.open(os.path.join(args.shared, "data", "bandai-namco-1"))
    lab2 = np.array(library_labels(bn2), dtype=object)
    lab1 = np.array(library_labels(bn1), dtype=object)
    sty2 = np.array(style_labels(bn2.root, bn2.paths), dtype=object)

    starts = np.cumsum([0] + [n for _, n in BLOCKS])
    cols = {name: np.arange(starts[k], starts[k + 1]) for k, (name, _) in enumerate(BLOCKS)}

    def without(*names):
        return np.concatenate([cols[n] for n in names])

    def sims(params, lib, queries, t=None, level=None):
        e = E.embed(params, lib.table["motion"], lib.table["ap"])
        t = params.t if t is None else t
        level = params.level if level is None else level
        return np.array([E.similarity(E.part_terms(e.take(q), e), params.tau, t, level) for q in queries])

    def run(drop=None, no_ap=False, alphas=(0.5, 1.0, 2.0), lda=True, rerank=None):
        m2, a2 = np.array(bn2.table["motion"], np.float64), np.array(bn2.table["ap"], np.float64)
        m1, a1 = np.array(bn1.table["motion"], np.float64), np.array(bn1.table["ap"], np.float64)
        if drop is not None:
            m2[:, drop] = 0.0
            m1[:, drop] = 0.0
        if no_ap:
            a2[:] = 0.0
            a1[:] = 0.0
        saved = (bn2.table.columns["motion"], bn2.table.columns["ap"], bn1.table.columns["motion"],
                 bn1.table.columns["ap"])
        bn2.table.columns["motion"], bn2.table.columns["ap"] = m2, a2
        bn1.table.columns["motion"], bn1.table.columns["ap"] = m1, a1
        try:
            folds = []
            for s in sorted(set(sty2)):
                tr = sty2 != s
                p, _ = E.choose_params(m2[tr], a2[tr], lab2[tr], sty2[tr], alphas=alphas, lda=lda)
                q = np.flatnonzero(~tr)
                S = sims(p, bn2, q)
                if rerank is not None:
                    S = rerank(S, q, dtw2)
                folds.append(metrics_of_sim(S, lab2, bn2.valid, q))
            p, _ = E.choose_params(m2, a2, lab2, sty2, alphas=alphas, lda=lda)
            q1 = np.flatnonzero(lab1 != "")
            S1 = sims(p, bn1, q1)
            if rerank is not None:
                S1 = rerank(S1, q1, dtw1)
            m1_ = metrics_of_sim(S1, lab1, bn1.valid, q1)
        finally:
            (bn2.table.columns["motion"], bn2.table.columns["ap"], bn1.table.columns["motion"],
             bn1.table.columns["ap"]) = saved
        return (np.mean([f.map for f in folds]), np.mean([f.p_at_10 for f in folds]),
                np.mean([f.r_precision for f in folds]), m1_.map, m1_.p_at_10)

    rows = []
    t0 = time.perf_counter()
    ls, cs, _ = all_pairs(bn2)
    p2 = evaluate_scores(ls, cs, lab2, bn2.valid, 0.5, 4)
    ls, cs, _ = all_pairs(bn1)
    p1 = evaluate_scores(ls, cs, lab1, bn1.valid, 0.5, 4)
    rows.append(("paper, t = 0.5, L = 4 (METHOD.md; no fitted parameter)",
                 (p2.map, p2.p_at_10, p2.r_precision, p1.map, p1.p_at_10)))
    d2 = evaluate_dtw(bn2, lab2)
    d1 = evaluate_dtw(bn1, lab1)
    rows.append(("DTW baseline (core/temporal.py; no fitted parameter)",
                 (d2.map, d2.p_at_10, d2.r_precision, d1.map, d1.p_at_10)))
    rows.append(("**enhanced** (all parts)", run()))
    if not args.quick:
        rows.append(("− positions (mean, std, range)", run(without("mean", "std", "range"))))
        rows.append(("− speeds and accelerations (speed, vstd, accel)", run(without("speed", "vstd", "accel"))))
        rows.append(("− limb coupling", run(without("coupling"))))
        rows.append(("− oscillation (zero crossings)", run(without("zero_cross"))))
        rows.append(("− pelvis velocity (forward, sideways, vertical)", run(without("pelvis_vel"))))
        rows.append(("− turning", run(without("turning"))))
        rows.append(("− pelvis spread and height (the paper's σ + height)", run(without("pelvis_sd", "height"))))
        rows.append(("− occupancy AP (the level L then does nothing)", run(no_ap=True)))
        rows.append(("− Mahalanobis part (alpha = 0: discriminant only)", run(alphas=(0.0,))))
        rows.append(("− discriminant part (Mahalanobis only)", run(lda=False)))

        # Temporal re-ranking of the top 20 by the DTW baseline's distance (not adopted).
        def series_of(lib):
            from mocapsearch.core.features import compute_features
            from mocapsearch.core.loading import load_clip

            out = []
            for rel in lib.paths:
                f = compute_features(load_clip(os.path.join(lib.root, *rel.split("/"))))
                out.append(series(f.local_positions, f.track, f.heading, f.frame_time))
            return out

        s2, s1 = series_of(bn2), series_of(bn1)
        dtw2 = np.array([dtw_many(s2[q], s2) for q in range(len(s2))])
        dtw1 = np.array([dtw_many(s1[q], s1) for q in range(len(s1))])

        def rerank_top(K, w):
            def f(S, q, D):
                S = S.copy()
                masked = S.copy()
                masked[np.arange(len(q)), q] = -np.inf
                top = np.argsort(-masked, axis=1)[:, :K]
                r = np.arange(len(q))[:, None]
                S[r, top] = 2 + S[r, top] * np.exp(-w * D[q][r, top] / np.median(D))
                return S
            return f

        rows.append(("+ DTW re-rank of the top 20 (w = 0.3; not adopted)", run(rerank=rerank_top(20, 0.3))))
    print(f"| variant | bn-2 LOSO mAP | P@10 | R-prec | bn-1 mAP (fitted on bn-2) | bn-1 P@10 |")
    print("|---|---|---|---|---|---|")
    for name, v in rows:
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in v) + " |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
