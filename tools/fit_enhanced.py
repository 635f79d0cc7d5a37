#!/usr/bin/env python3
"""Fit the enhanced method's parameters and write them to resources/enhanced-params.npz.

    .venv/bin/python tools/fit_enhanced.py [LIBRARY] [-o OUT]

LIBRARY (default ../shared/data/bandai-namco-2) must hold labelled clips (sidecar or file
name labels) of at least two styles (sidecar ``{"style": i}``). The regularisation, the
weight of the Mahalanobis part and the default t and L are chosen by leave-one-style-out
over its styles (core/enhanced.py: choose_params), then the metric is fitted on all of it.
Nothing of any other library is used. The clips themselves are not stored: the file holds
only the projection matrices, the standardisation and the chosen numbers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_LIBRARY = os.path.join(HERE, "..", "..", "shared", "data", "bandai-namco-2")
DEFAULT_OUT = os.path.join(HERE, "..", "resources", "enhanced-params.npz")


def main(argv=None) -> int:
    from mocapsearch.core.enhanced import choose_params, T_GRID
    from mocapsearch.core.errors import MocapSearchError
    from mocapsearch.core.evaluate import library_labels
    from mocapsearch.core.labels import style_labels
    from mocapsearch.core.library import Library

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("library", nargs="?", default=DEFAULT_LIBRARY)
    ap.add_argument("-o", "--out", default=DEFAULT_OUT)
    ap.add_argument("--regs", default="0.03,0.1,0.3", help="regularisations to try (comma-separated)")
    ap.add_argument("--alphas", default="0.5,1,2", help="Mahalanobis weights to try")
    ap.add_argument("--index", default=None, help="index file (default: the library's usual one)")
    args = ap.parse_args(argv)
    try:
        t0 = time.perf_counter()
        lib, _ = Library.open(args.library, args.index)
        labels = np.array(library_labels(lib), dtype=object)
        styles = np.array(style_labels(lib.root, lib.paths), dtype=object)
        ok = lib.valid & (labels != "") & (styles != "")
        if ok.sum() < 4:
            raise MocapSearchError(f"{args.library}: fewer than four clips have both a label and a style")
        regs = tuple(float(x) for x in args.regs.split(","))
        alphas = tuple(float(x) for x in args.alphas.split(","))
        params, table = choose_params(lib.table["motion"][ok], lib.table["ap"][ok], labels[ok], styles[ok],
                                      regs, alphas)
        params.meta["fitted_on"] = os.path.basename(os.path.normpath(args.library))
        params.meta["fit_command"] = "tools/fit_enhanced.py " + " ".join(argv if argv is not None else sys.argv[1:])
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        params.save(args.out)
    except MocapSearchError as exc:
        print(f"fit_enhanced: {exc}", file=sys.stderr)
        return 1
    print(f"{int(ok.sum())} clips, {len(set(labels[ok]))} labels, {len(set(styles[ok]))} styles")
    print("leave-one-style-out mAP (best t, L) per regularisation and Mahalanobis weight:")
    for (reg, alpha), grid in table.items():
        a, L = np.unravel_index(int(np.argmax(grid)), grid.shape)
        print(f"  reg {reg:<5g} alpha {alpha:<4g}  {grid.max():.3f}  at t={T_GRID[a]:g} L={L}")
    print(f"chosen: reg {params.meta['reg']:g}, alpha {params.meta['alpha']:g}, t {params.t:g}, L {params.level}")
    print(f"wrote {os.path.relpath(args.out)} ({os.path.getsize(args.out) / 1024:.0f} KiB) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
